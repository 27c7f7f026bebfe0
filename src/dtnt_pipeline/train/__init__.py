"""Training: streaming shard data, the training loops of both stages, checkpoints, metrics, validation.

Constants the command line needs live here, so that it can name them without importing torch or numba.
"""

# Where the set predictor's training labels come from (train/setpred_labels.py; `--label-source`).
# best: per sample the better (lower expected cost) of the neighbourhood label and the offline one.
LABEL_SOURCES = ("neighbourhood", "offline", "best")
# L, the neighbourhood search's steps per label (the paper's 100; `--perturbations`, SetpredTrainConfig)
DEFAULT_PERTURBATIONS = 100

# How the neighbourhood label is searched (train/setpred_labels.py; `--label-search`): chain, Algorithm 1's steps
# and acceptance (this project's reading of the paper); independent, the authors' code (independent perturbations
# of the head's own set, the best kept).
LABEL_SEARCHES = ("chain", "independent")
