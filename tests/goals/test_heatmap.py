"""goals/heatmap.py, the one heatmap type: its ragged and padded views against hand-built arrays, the one
per-sample accessor, the constructors' round trip, and no torch for a reader that needs no tensor."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import torch

from dtnt_pipeline.goals.heatmap import Heatmap, HeatmapBatch, pad_ragged
from tests.conftest import REPO

GOALS = [np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]]), np.zeros((0, 2)), np.array([[6.5, -7.25]])]
PROBS = [np.array([0.5, 0.25, 0.125]), np.zeros(0), np.array([1.0])]


def _batch() -> HeatmapBatch:
    return HeatmapBatch.from_heatmaps(["a", "empty", "c"], list(zip(GOALS, PROBS, strict=True)))


def test_pad_ragged_by_hand() -> None:
    values = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    padded, mask = pad_ragged(np.array([0, 2, 2, 3]), values, fill=-1.0)
    want = np.array([[[1, 2], [3, 4]], [[-1, -1], [-1, -1]], [[5, 6], [-1, -1]]], dtype=float)
    np.testing.assert_array_equal(padded, want)
    np.testing.assert_array_equal(mask, [[True, True], [False, False], [True, False]])
    empty, none = pad_ragged(np.array([0, 0]), np.zeros((0, 2)))
    assert empty.shape == (1, 0, 2) and none.shape == (1, 0)


def test_ragged_view_and_the_per_sample_accessor() -> None:
    batch = _batch()
    assert batch.num_samples == 3 and batch.offsets.tolist() == [0, 3, 3, 4]
    assert batch.flat_goals.dtype == batch.flat_probs.dtype == np.float32 and batch.flat_goals.shape == (4, 2)
    for b in range(3):
        heat = batch.heatmap(b)
        assert isinstance(heat, Heatmap) and heat.goals.dtype == heat.probs.dtype == np.float64
        np.testing.assert_array_equal(heat.goals, GOALS[b])
        np.testing.assert_array_equal(heat.probs, PROBS[b])
        goals, probs = heat  # unpacks as (goals, probs)
        assert goals is heat.goals and probs is heat.probs


def test_padded_view_by_hand_and_on_host() -> None:
    batch = _batch()
    assert batch.goals.shape == (3, 3, 2) and batch.goals.dtype == torch.float32
    assert batch.mask.tolist() == [[True, True, True], [False, False, False], [True, False, False]]
    assert batch.probs.tolist() == [[0.5, 0.25, 0.125], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    assert batch.goals[2, 0].tolist() == [6.5, -7.25] and batch.goals[2, 1:].abs().sum() == 0
    goals, probs, mask = batch.on_host()
    assert goals.dtype == probs.dtype == np.float64
    np.testing.assert_array_equal(goals, batch.goals.numpy())
    np.testing.assert_array_equal(probs, batch.probs.numpy())
    np.testing.assert_array_equal(mask, batch.mask.numpy())
    assert batch.padded is batch.padded  # made once


def test_from_padded_keeps_the_masked_cells_in_order() -> None:
    goals = torch.arange(12, dtype=torch.float32).reshape(2, 3, 2)
    probs = torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    mask = torch.tensor([[True, False, True], [False, False, True]])
    batch = HeatmapBatch.from_padded(["x", "y"], goals, probs, mask)
    assert batch.offsets.tolist() == [0, 2, 3]
    np.testing.assert_array_equal(batch.heatmap(0).goals, [[0, 1], [4, 5]])
    np.testing.assert_array_equal(batch.heatmap(1).goals, [[10, 11]])
    np.testing.assert_allclose(batch.heatmap(0).probs, [0.1, 0.3], rtol=1e-7)
    assert batch.goals.shape == (2, 2, 2) and batch.mask.tolist() == [[True, True], [True, False]]


def test_to_moves_the_padded_view_and_labels() -> None:
    labels = torch.zeros(3, 6, 2)
    batch = HeatmapBatch.from_heatmaps(["a", "empty", "c"], list(zip(GOALS, PROBS, strict=True)))
    moved = HeatmapBatch(batch.sample_ids, batch.offsets, batch.flat_goals, batch.flat_probs, labels).to("meta")
    assert moved.goals.device.type == "meta" and moved.labels is not None and moved.labels.device.type == "meta"
    assert moved.flat_goals is batch.flat_goals  # the ragged view stays on the host


def test_reading_heatmaps_needs_no_torch() -> None:
    """The heatmap type, the stage reader and the figures' loader import without torch (`dtnt plot` stays
    light); the padded view imports it on first use."""
    code = ("import sys, dtnt_pipeline.viz.load, dtnt_pipeline.dataset.heatmap_stage as s\n"
            "from dtnt_pipeline.goals.heatmap import HeatmapBatch\n"
            "b = HeatmapBatch.from_heatmaps(['a'], [([[0.0, 1.0]], [1.0])]); b.heatmap(0)\n"
            "print('torch' in sys.modules); b.goals; print('torch' in sys.modules)")  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["False", "True"]
