"""Shard writing, manifests, error logs, executors and the generic stage runner."""
