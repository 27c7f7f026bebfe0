"""Benchmarks (run from the repository root: `python -m bench.throughput.NAME` / `python -m bench.experiments.NAME`)."""
