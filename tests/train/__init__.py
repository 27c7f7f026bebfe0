"""Tests of dtnt_pipeline.train."""
