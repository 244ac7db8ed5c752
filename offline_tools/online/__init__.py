"""Stage 3, offline side: synthetic sensor data from the exact solver and the edge runtime's benchmark."""
