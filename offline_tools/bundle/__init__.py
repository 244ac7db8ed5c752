"""The diagnostic bundle: `export-bundle` (ONNX ensemble + JSON calibration), the ISO 21940-11 alarm
threshold, and the measurement of candidate ensembles for the default bundle."""
