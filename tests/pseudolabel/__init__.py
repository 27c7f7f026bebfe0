"""Tests of dtnt_pipeline.pseudolabel."""
