"""Metrics by family: Argoverse displacement (minADE/minFDE/MR), Waymo miss rate, expected goal-set errors."""

from dtnt_pipeline.metrics.displacement import MISS_THRESHOLD_M, displacement_metrics, metrics_report, summarise
from dtnt_pipeline.metrics.expected import RaggedPoints, expected_goal_metrics
from dtnt_pipeline.metrics.waymo import waymo_miss, waymo_report, waymo_speed_scale

__all__ = [
    "MISS_THRESHOLD_M",
    "RaggedPoints",
    "displacement_metrics",
    "expected_goal_metrics",
    "metrics_report",
    "summarise",
    "waymo_miss",
    "waymo_report",
    "waymo_speed_scale",
]
