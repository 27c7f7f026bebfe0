"""Tests of dtnt_pipeline.viz."""
