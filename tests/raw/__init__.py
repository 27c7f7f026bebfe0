"""Tests of dtnt_pipeline.raw."""
