"""The stage framework: the generic stage runner (stage.py), shards and their summaries, manifests and their
merge, error records, executors, RunOptions, execution-only config fields, progress, the resume check, the run
lock, the verified stage reader and the data fingerprint of predictions. Built on the file I/O of `io/`."""
