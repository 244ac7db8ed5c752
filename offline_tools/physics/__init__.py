"""Stage 1a, the physics: rotor model files, bearings, the ROSS adapter (the only module that imports
ROSS), the exact 1X solver, critical speeds and modes, the model report, the design of experiments and
the datasets the surrogates learn from."""
