"""Stage 1b, the surrogates: data normalisation and splits, the deep ensemble and its training, the
exact-GP baseline and its memory guard, evaluation, hyperparameter search, Experiment 1, the
surrogate benchmark, the ONNX export and the predictor the later stages query."""
