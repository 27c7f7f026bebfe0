"""bench/experiments/setpred_collapse.py and setpred_levers.py: the helpers their figures rest on."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from bench.experiments import setpred_levers
from bench.experiments.setpred_collapse import min_dist, span

from dtnt_pipeline.goals.heatmap import HeatmapBatch


def test_the_ragged_copy_holds_each_samples_masked_goals_in_order() -> None:
    goals = torch.arange(24, dtype=torch.float32).reshape(3, 4, 2)
    probs = torch.tensor([[0.5, 0.2, 0.0, 0.0], [0.1, 0.0, 0.3, 0.6], [0.0, 0.0, 0.0, 0.0]])
    mask = probs > 0
    batch = HeatmapBatch.from_padded(["a", "b", "c"], goals, probs, mask)  # what the collapse script reads
    assert batch.sample_ids == ["a", "b", "c"] and batch.labels is None
    for b in range(3):
        g, p = batch.heatmap(b)
        np.testing.assert_array_equal(g, goals[b][mask[b]].numpy())
        np.testing.assert_allclose(p, probs[b][mask[b]].numpy())
    assert len(batch.heatmap(2)[0]) == 0


def test_distances_and_spans_by_hand() -> None:
    sets = np.array([[[0.0, 0.0], [3.0, 4.0]], [[1.0, 1.0], [1.0, 1.0]]])
    np.testing.assert_allclose(min_dist(sets, np.array([[3.0, 0.0], [1.0, 2.0]])), [3.0, 1.0])
    np.testing.assert_allclose(span(sets), [5.0, 0.0])


def test_the_levers_table_and_its_refusals() -> None:
    base = {"optimiser, 100 ms": {"MR": 0.1, "minFDE": 1.4, "E[MR]": 0.11}}
    rows = [{"lever": "paper", "options": "", "MR": 0.2, "E[MR]": 0.19, "minFDE": 1.6}]
    table = setpred_levers.markdown(rows, base)
    assert "| paper | `(defaults)` | 20.0% | 19.0% | 1.60 m | 2.00x |" in table
    assert "| optimiser, 100 ms | | 10.0% | 11.0% | 1.40 m | |" in table
    required = ["--train", "t", "--val", "v", "--stage1", "s", "--truth", "x", "--out", "o"]
    assert setpred_levers.parse(required).levers == list(setpred_levers.LEVERS)
    with pytest.raises(SystemExit):
        setpred_levers.parse([*required, "--levers", "paper,nonsense"])
