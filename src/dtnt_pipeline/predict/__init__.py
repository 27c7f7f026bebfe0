"""Prediction: goal selectors (NMS, offline optimisation, set predictor) and the `dtnt predict` run."""
