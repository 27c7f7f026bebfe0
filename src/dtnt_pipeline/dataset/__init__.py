"""Reading a work directory for the models: stage-1 shard pairs and the set predictor's heatmaps and labels.

Training, the heatmap stage and prediction all read their inputs through this package.
"""
