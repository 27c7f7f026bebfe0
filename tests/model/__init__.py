"""Tests of dtnt_pipeline.model."""
