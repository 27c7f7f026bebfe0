"""Tests of dtnt_pipeline.optimize."""
