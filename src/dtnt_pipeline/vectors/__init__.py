"""Normalisation and VectorNet vectorisation of scenarios (`dtnt preprocess`)."""

from dtnt_pipeline.vectors.frame import to_normalised, to_world

__all__ = ["to_normalised", "to_world"]
