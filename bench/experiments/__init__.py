"""Experiments: quality of labels, the set predictor and stage 1 on given data (minutes to hours)."""
