"""Tests of dtnt_pipeline.goals."""
