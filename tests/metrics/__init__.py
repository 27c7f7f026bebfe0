"""Tests of dtnt_pipeline.metrics."""
