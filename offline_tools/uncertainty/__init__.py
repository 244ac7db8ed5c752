"""Stage 2a, the surrogate's uncertainty: ENCE/ZVE metrics, variance calibrators (BVS and the
baselines), reliability and Z-variance plots, Experiment 2.1."""
