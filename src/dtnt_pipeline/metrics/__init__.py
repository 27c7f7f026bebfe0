"""Metrics by family: Argoverse displacement (minADE/minFDE/MR), expected goal-set errors; the Waymo Open Motion
metrics (minADE, minFDE, MR, mAP, soft mAP) are in `metrics.waymo_motion` (`metrics.waymo_section` for evaluate)."""

from dtnt_pipeline.metrics.displacement import MISS_THRESHOLD_M, displacement_metrics, metrics_report, summarise
from dtnt_pipeline.metrics.expected import RaggedPoints, expected_goal_metrics

__all__ = [
    "MISS_THRESHOLD_M",
    "RaggedPoints",
    "displacement_metrics",
    "expected_goal_metrics",
    "metrics_report",
    "summarise",
]
