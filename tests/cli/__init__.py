"""Tests of the dtnt command line."""
