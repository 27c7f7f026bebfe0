"""Tests of dtnt_pipeline.predict."""
