"""The label store: one SQLite file per run with trajectories, pairs, labels and every reply."""
