"""Throughput and memory of the stages (quick at small sizes: `make bench`)."""
