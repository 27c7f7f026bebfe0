"""Evaluation: displacement metrics, Waymo miss rate, expected goal-set metrics and NMS goal selection."""

from dtnt_pipeline.evaluation.metrics import (
    RaggedPoints,
    displacement_metrics,
    expected_goal_metrics,
    metrics_report,
    summarise,
    waymo_miss,
    waymo_report,
    waymo_speed_scale,
)
from dtnt_pipeline.evaluation.nms import nms_select, nms_select_batch

__all__ = [
    "RaggedPoints",
    "displacement_metrics",
    "expected_goal_metrics",
    "metrics_report",
    "nms_select",
    "nms_select_batch",
    "summarise",
    "waymo_miss",
    "waymo_report",
    "waymo_speed_scale",
]
