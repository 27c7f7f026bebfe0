"""Tests of dtnt_pipeline.synth."""
