"""Where torch runs: device choice, worker threads and the data-parallel process context (no files, no models)."""
