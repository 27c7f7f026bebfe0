"""The DenseTNT models: features, batches, VectorNet encoder, heads, loss, inference, the goal set predictor.

Constants the command line needs live here, so that it can name them without importing torch.
"""

# The goal set predictor's decoders (model/setpred_decoders.py; `train-setpred --decoder`).
DECODERS = ("regress", "candidates")

# How the set predictor's head is chosen (model/setpred_heads.py; `predict --head-choice`).
HEAD_CHOICES = ("confidence", "heatmap", "refined")
