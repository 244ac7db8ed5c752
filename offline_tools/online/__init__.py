"""Stage 3, offline side: synthetic sensor data from the exact solver, the simulated sensor node (``sim-sensor``)
and its scenarios, the online experiment, the demo and the edge runtime's benchmark."""
