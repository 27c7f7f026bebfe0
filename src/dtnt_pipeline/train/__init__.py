"""Training: streaming shard data, the training loops of both stages, checkpoints, metrics, validation.

Constants the command line needs live here, so that it can name them without importing torch or numba.
"""

# Where the set predictor's training labels come from (train/setpred_labels.py; `--label-source`).
LABEL_SOURCES = ("neighbourhood", "offline")
