"""The `dtnt pseudo-label` stage: stage-1 heatmaps (WORK/heatmaps) and their optimised goal sets
(WORK/pseudo_labels)."""
