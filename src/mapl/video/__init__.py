"""Videos of trained policies: offscreen MuJoCo rendering (EGL or OSMesa) to MP4 (``mapl render``)."""
