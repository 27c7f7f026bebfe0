"""Tests of dtnt_pipeline.vectors."""
