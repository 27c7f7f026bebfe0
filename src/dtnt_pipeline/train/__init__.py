"""Stage-1 training: streaming shard data, the training loop, checkpoints, metrics, validation."""
