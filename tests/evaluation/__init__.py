"""Tests of dtnt_pipeline.evaluation."""
