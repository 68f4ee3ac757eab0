"""``mapl ui``: a local browser page to inspect a run's labelled pairs and to label pairs by hand."""
