"""Stage 3, offline side: the simulated sensor node (``sim-sensor``), its scenarios, and the online experiments."""
