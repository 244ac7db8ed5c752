"""Stage 2b, the clearance calibration: the run-up likelihood and priors, the DRAM sampler, MCMC
diagnostics, Experiment 2.2, the pymcmcstat reference and its benchmark; configs/ holds the TOML files."""
