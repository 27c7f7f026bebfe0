"""Training: streaming shard data, the training loops of both stages, checkpoints, metrics, validation.

Constants the command line needs live here, so that it can name them without importing torch or numba.
"""

# Where the set predictor's training labels come from (train/setpred_labels.py; `--label-source`).
LABEL_SOURCES = ("neighbourhood", "offline")
# L, the neighbourhood search's steps per label (the paper's 100; `--perturbations`, SetpredTrainConfig)
DEFAULT_PERTURBATIONS = 100
