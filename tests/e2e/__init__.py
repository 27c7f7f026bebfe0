"""End-to-end and scale tests: whole stage chains, split jobs, interrupted runs, data-parallel training."""
