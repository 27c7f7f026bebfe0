"""The DenseTNT models: features, batches, VectorNet encoder, heads, loss, inference, the goal set predictor.

Constants the command line needs live here, so that it can name them without importing torch.
"""

# The goal set predictor's decoders (model/setpred_decoders.py; `train-setpred --decoder`).
DECODERS = ("regress", "candidates")

# How the set predictor's confidences are made (model/setpred_net.py; `train-setpred --confidence`): logit, the
# paper's (a logit of each head's decoder); coverage, that logit plus a learned multiple of the heatmap mass the
# head's own set covers (a soft 2 m coverage over the encoded goals), in the forward pass.
CONFIDENCES = ("logit", "coverage")

# How the set predictor's head is chosen (model/setpred_heads.py; `predict --head-choice`).
HEAD_CHOICES = ("confidence", "heatmap", "refined")
