"""Stage-1 model: features, batching, masks, padding invariance, heads, inference, overfitting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch

from dtnt_pipeline.dataset.pairs import open_dataset, read_pair
from dtnt_pipeline.model.batch import Stage1Batch, collate
from dtnt_pipeline.model.features import FeatureLayout, agent_features, map_features
from dtnt_pipeline.model.goal import pruned_softmax
from dtnt_pipeline.model.inference import (
    complete_trajectories,
    heatmap_tensors,
    lane_keep_mask,
    predict_heatmaps,
)
from dtnt_pipeline.model.loss import goal_nll, stage1_loss
from dtnt_pipeline.model.segments import chunk_layout, segment_argmax, segment_log_softmax, to_padded
from dtnt_pipeline.model.stage1_net import MASKED_LOGIT, Stage1Config, Stage1Model
from tests.support import av1_work_dir

SMALL = Stage1Config(hidden=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tables(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> tuple[pa.Table, pa.Table]:
    """All 43 real samples: (vectors, goals) tables, row-aligned."""
    work = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_all")
    pairs = [read_pair(v, g) for v, g in open_dataset(work).pairs]
    return pa.concat_tables([v for v, _ in pairs]), pa.concat_tables([g for _, g in pairs])


def make_batch(tables: tuple[pa.Table, pa.Table], rows: list[int], config: Stage1Config = SMALL) -> Stage1Batch:
    vectors, goals = tables
    return collate(vectors.take(rows), goals.take(rows), config.future_steps, config.layout)


def _lengths(table: pa.Table, column: str) -> np.ndarray:
    return np.diff(table.column(column).combine_chunks().offsets.to_numpy())


def model(config: Stage1Config = SMALL, seed: int = 0) -> Stage1Model:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return Stage1Model(config).eval()


def test_feature_layout_blocks_are_disjoint_and_typed() -> None:
    layout = FeatureLayout()
    covered = np.zeros(layout.width, dtype=int)
    for name, width in layout.blocks:
        cols = layout.columns(name)
        assert cols.stop - cols.start == width
        covered[cols] += 1
    assert (covered == 1).all()
    agent = agent_features(
        layout, np.array([[10.0, 20.0, 11.0, 22.0, -0.2, -0.1]], np.float32), np.array([1]), np.array([True])
    )
    assert agent[0, layout.columns("start")].tolist() == [1.0, 2.0]
    assert agent[0, layout.columns("delta")].tolist() == [1.0, 2.0]
    assert agent[0, layout.columns("agent_type")].tolist()[1] == 1.0
    assert agent[0, layout.columns("kind")].sum() == 0
    lane = map_features(
        layout,
        np.array([[0, 0, 1, 0, 3]], np.float32),
        np.array([0]),
        np.array([2]),
        np.array([True]),
        np.array([False]),
        np.array([99]),
    )
    assert lane[0, layout.columns("kind")].tolist()[0] == 1.0
    assert lane[0, layout.columns("turn")].tolist() == [0.0, 0.0, 1.0]
    assert lane[0, layout.columns("lane_type")].tolist()[-1] == 1.0  # out-of-range codes clip to the last class
    assert lane[0, layout.columns("index")].tolist() == pytest.approx([0.3])
    assert FeatureLayout().width == Stage1Config(hidden=256).layout.width  # independent of the hidden width


def test_collate_shapes_and_masks(tables: tuple[pa.Table, pa.Table]) -> None:
    batch = make_batch(tables, [0, 1, 2])
    goals = tables[1]
    num_poly = batch.polyline_offsets.diff()
    assert batch.vector_features.shape == (len(batch.vector_polyline), SMALL.layout.width)
    assert int(batch.polyline_lengths.sum()) == len(batch.vector_polyline)
    assert bool((batch.vector_polyline.diff() >= 0).all())  # sorted by polyline
    assert batch.max_polylines == int(num_poly.max())
    assert bool((batch.polyline_slot < num_poly[batch.polyline_sample]).all())
    assert bool((batch.polyline_slot[batch.polyline_is_lane] > 0).all())  # slot 0 is the target agent
    assert batch.goals.shape == (int(_lengths(goals, "goals")[:3].sum()), 2)
    lane_grid = (
        to_padded(
            batch.polyline_is_lane[:, None].float(),
            batch.polyline_sample,
            batch.polyline_slot,
            3,
            batch.max_polylines,
        )[..., 0]
        > 0
    )
    assert bool(lane_grid[batch.goal_sample, batch.goal_lane_slot].all())  # goals point at lanes
    assert bool(lane_grid[torch.arange(3), batch.lane_label_slot].all())
    assert batch.future.shape == (3, 30, 2) and bool(batch.future_valid.all())
    assert torch.allclose(batch.endpoint, batch.future[:, -1])
    label = batch.goals[batch.goal_offsets[:-1] + batch.goal_label]
    assert bool(((label - batch.endpoint).norm(dim=1) < 1.0).all())


def test_forward_shapes_and_lane_mask(tables: tuple[pa.Table, pa.Table]) -> None:
    batch = make_batch(tables, [3, 4])
    net = model()
    ctx = net.encode(batch)
    out = net.heads(ctx, batch)
    assert ctx.polylines.shape == (2, batch.max_polylines, SMALL.hidden)
    assert out.lane_logits.shape == (2, batch.max_polylines)
    assert bool((out.lane_logits[~ctx.lane_mask] == MASKED_LOGIT).all())
    assert out.goal_logits.shape == (len(batch.goals),)
    assert out.trajectory.shape == (2, 30, 2)
    parts = stage1_loss(out, batch)
    assert all(np.isfinite(v) and v > 0 for v in parts.as_floats().values())


def test_folded_goal_scorer_equals_plain_attention(tables: tuple[pa.Table, pa.Table]) -> None:
    batch = make_batch(tables, [5, 6, 7])
    net = model(Stage1Config(hidden=32, goal_chunk=100, goal_key_buckets=1))  # one bucket: padded keys
    with torch.no_grad():
        ctx = net.encode(batch)
        flat = net.goal_logits(ctx, batch.goals, batch.goal_sample)
        slot = torch.arange(len(batch.goals)) - batch.goal_offsets[batch.goal_sample]
        width = int(batch.goal_offsets.diff().max())
        plain = net.goal_logits_plain(ctx, to_padded(batch.goals, batch.goal_sample, slot, 3, width))
    torch.testing.assert_close(flat, plain[batch.goal_sample, slot], atol=1e-5, rtol=1e-5)


def test_padding_does_not_change_outputs(tables: tuple[pa.Table, pa.Table]) -> None:
    vectors, goals = tables
    sizes = _lengths(vectors, "map_vectors") + _lengths(goals, "goals")
    small, big = int(np.argmin(sizes)), [int(i) for i in np.argsort(sizes)[-2:]]
    alone, mixed = make_batch(tables, [small]), make_batch(tables, [big[0], small, big[1]])
    net = model(Stage1Config(hidden=32, goal_chunk=64, goal_key_buckets=1))  # one bucket: padded keys
    goals_k = torch.tensor([[[0.0, 10.0], [3.0, 25.0]]])
    with torch.no_grad():
        a, b = net(alone), net(mixed)
        ha, hb = heatmap_tensors(net, alone).probs, heatmap_tensors(net, mixed).probs
        ta = complete_trajectories(net, alone, goals_k)
        tb = complete_trajectories(net, mixed, goals_k.expand(3, 2, 2))
    n_poly, (g0, g1) = int(alone.max_polylines), (int(mixed.goal_offsets[1]), int(mixed.goal_offsets[2]))
    close = {"atol": 1e-5, "rtol": 1e-5}
    torch.testing.assert_close(a.lane_logits[0], b.lane_logits[1, :n_poly], **close)
    assert bool((b.lane_logits[1, n_poly:] == MASKED_LOGIT).all())
    torch.testing.assert_close(a.goal_logits, b.goal_logits[g0:g1], **close)
    torch.testing.assert_close(a.trajectory[0], b.trajectory[1], **close)
    torch.testing.assert_close(ha, hb[g0:g1], **close)
    torch.testing.assert_close(ta[0], tb[1], **close)


def test_segment_ops_match_per_segment_reference() -> None:
    gen = torch.Generator().manual_seed(0)
    segment = torch.tensor([0, 0, 0, 2, 2, 3, 3, 3, 3, 3])
    logits = torch.randn(10, generator=gen)
    log_p = segment_log_softmax(logits, segment, 4)
    for s in (0, 2, 3):
        torch.testing.assert_close(log_p[segment == s], torch.log_softmax(logits[segment == s], 0))
    best = segment_argmax(logits, segment, 4)
    assert best[1] == -1 and all(
        int(best[s]) == int(torch.nonzero(segment == s)[0] + logits[segment == s].argmax()) for s in (0, 2, 3)
    )
    position, chunk_segment = chunk_layout(segment, 4, 2)
    assert chunk_segment.tolist() == [0, 0, 2, 3, 3, 3]
    assert position.tolist() == [0, 1, 2, 4, 5, 6, 7, 8, 9, 10]


def test_pruned_softmax_matches_softmax_and_its_gradient() -> None:
    gen = torch.Generator().manual_seed(1)
    scores = (torch.randn(4, 5, 9, generator=gen) * 3).requires_grad_(True)
    pad = torch.arange(9) >= 7

    def masked() -> torch.Tensor:
        return scores.masked_fill(pad, float("-inf"))

    upstream = torch.randn(4, 5, 9, generator=gen)
    (grad,) = torch.autograd.grad((pruned_softmax(masked()) * upstream).sum(), scores)
    (want,) = torch.autograd.grad((torch.softmax(masked(), -1) * upstream).sum(), scores)
    torch.testing.assert_close(pruned_softmax(masked()), torch.softmax(masked(), -1))
    torch.testing.assert_close(grad, want)
    wide = torch.tensor([[0.0, -40.0, -200.0]])
    assert pruned_softmax(wide)[0, 1:].tolist() == [0.0, 0.0]  # no denormal weights


def test_lane_filter_keeps_lanes_until_cumulative_probability() -> None:
    probs = torch.tensor([[0.5, 0.3, 0.15, 0.05, 0.0]])
    logits = torch.log(probs.clamp_min(1e-12))
    lanes = torch.tensor([[True, True, True, True, False]])
    assert lane_keep_mask(logits, lanes, 0.95).tolist() == [[True, True, True, False, False]]
    assert lane_keep_mask(logits, lanes, 0.5).tolist() == [[True, False, False, False, False]]
    assert lane_keep_mask(logits, lanes, 0.8).tolist() == [[True, True, False, False, False]]
    assert lane_keep_mask(logits, lanes, 1.0).tolist() == lanes.tolist()


def test_predict_heatmaps_and_completion(tables: tuple[pa.Table, pa.Table]) -> None:
    batch = make_batch(tables, [8, 9])
    net = model(Stage1Config(hidden=32, lane_keep_prob=0.5))
    heatmaps = predict_heatmaps(net, batch)
    heat = heatmap_tensors(net, batch)
    assert len(heatmaps) == 2
    for i, (goals, probs) in enumerate(heatmaps):
        a, b = int(batch.goal_offsets[i]), int(batch.goal_offsets[i + 1])
        assert goals.shape == (b - a, 2) and probs.shape == (b - a,)
        assert probs.sum() == pytest.approx(1.0, abs=1e-5)
        kept = heat.kept[a:b].numpy()
        assert (probs[~kept] == 0).all() and (probs[kept] > 0).all() and not kept.all()
        keep_slots = torch.nonzero(heat.lane_keep[i])[:, 0]
        mine = (batch.goal_cover_goal >= a) & (batch.goal_cover_goal < b)
        covered = torch.zeros(b - a, dtype=torch.bool)
        hit = torch.isin(batch.goal_cover_slot[mine], keep_slots)
        covered[batch.goal_cover_goal[mine][hit] - a] = True
        assert bool((covered.numpy() == kept).all())  # kept iff some lane covering it is kept
    for _, probs in predict_heatmaps(net, batch, keep_prob=1.0):
        assert (probs > 0).all() and probs.sum() == pytest.approx(1.0, abs=1e-5)
    trajectories = complete_trajectories(net, batch, np.zeros((2, 6, 2), np.float32))
    assert trajectories.shape == (2, 6, 30, 2) and trajectories.dtype == torch.float32


def test_model_overfits_eight_real_samples(tables: tuple[pa.Table, pa.Table]) -> None:
    rows = [0, 5, 10, 15, 20, 25, 30, 35]
    # The default model's goal branch widths (64) on a narrower encoder, to keep the test short.
    config = Stage1Config(hidden=32, goal_point_hidden=64, goal_head_hidden=64)
    batch = make_batch(tables, rows, config)
    net = model(config, seed=1).train()
    steps = 200
    optimizer = torch.optim.Adam(net.parameters(), lr=5e-3)
    schedule = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=0.05 ** (1 / steps))
    goal_losses = []
    for _ in range(steps):
        parts = stage1_loss(net(batch), batch)
        optimizer.zero_grad()
        parts.total.backward()
        optimizer.step()
        schedule.step()
        goal_losses.append(float(parts.goal.detach()))
    net.eval()
    with torch.no_grad():
        final = float(goal_nll(net(batch).goal_logits, batch).mean())
    assert final < 0.1 * goal_losses[0], (goal_losses[0], final)
    for (goals, probs), end in zip(predict_heatmaps(net, batch), batch.endpoint.numpy(), strict=True):
        assert np.linalg.norm(goals[probs.argmax()] - end) < 2.0


def _row_reference(vectors: pa.Table, goals: pa.Table, row: int) -> tuple[np.ndarray, list[int], list[tuple[int, int]]]:
    """One sample from its Python lists: features in polyline order (agents, then map), each vector's polyline,
    and its (goal, padded slot) cover pairs, goal indices local to the sample."""
    v = {name: vectors.column(name)[row].as_py() for name in vectors.column_names}
    g = {name: goals.column(name)[row].as_py() for name in goals.column_names}
    rows = []  # (polyline, feature row)
    for vec, poly in zip(v["agent_vectors"], v["agent_vector_polyline"], strict=True):
        feat = agent_features(SMALL.layout, np.array([vec]), np.array([v["agent_type"][poly]]),
                              np.array([v["agent_is_target"][poly]]))  # fmt: skip
        rows.append((poly, feat[0]))
    agents = len(v["agent_type"])
    for vec, poly in zip(v["map_vectors"], v["map_vector_polyline"], strict=True):
        attrs = [np.array([v[c][poly]]) for c in ("map_polyline_kind", "map_turn_direction", "map_is_intersection",
                                                  "map_has_traffic_control", "map_lane_type")]  # fmt: skip
        rows.append((agents + poly, map_features(SMALL.layout, np.array([vec]), *attrs)[0]))
    rows.sort(key=lambda r: r[0])  # stable: row order within a polyline
    lanes = iter(g["goal_cover_lanes"])
    pairs = [(n, agents + next(lanes)) for n, count in enumerate(g["goal_cover_count"]) for _ in range(count)]
    return np.stack([f for _, f in rows]), [p for p, _ in rows], pairs


def test_collate_matches_a_sample_by_sample_reference(tables: tuple[pa.Table, pa.Table]) -> None:
    rows = [5, 0, 3, 5]
    batch = make_batch(tables, rows)
    vectors, goals = (t.take(rows) for t in tables)
    feats, polys, pairs = [], [], []
    goal_base = batch.goal_offsets.tolist()
    for b in range(len(rows)):
        f, p, c = _row_reference(vectors, goals, b)
        feats.append(f)
        polys += [int(batch.polyline_offsets[b]) + q for q in p]
        pairs += [(goal_base[b] + n, slot) for n, slot in c]
    assert np.array_equal(batch.vector_features.numpy(), np.concatenate(feats))
    assert batch.vector_polyline.tolist() == polys
    assert list(zip(batch.goal_cover_goal.tolist(), batch.goal_cover_slot.tolist(), strict=True)) == pairs
    assert batch.goals.numpy().flags.writeable  # its own memory, not Arrow's read-only buffer


def test_collate_refuses_cover_counts_that_do_not_match_the_goals(tables: tuple[pa.Table, pa.Table]) -> None:
    vectors, goals = (t.take([0, 1]) for t in tables)
    counts = goals.column("goal_cover_count").to_pylist()
    donor = next(n for n, c in enumerate(counts[1]) if c > 0)
    moved = [[counts[0][0] + 1, *counts[0][1:]], [c - (n == donor) for n, c in enumerate(counts[1])]]
    assert sum(map(sum, moved)) == sum(map(sum, counts))  # the same total, one pair in the wrong sample
    short = [counts[0][:-1], counts[1]]  # one count fewer than the sample's goals
    index = goals.column_names.index("goal_cover_count")
    for bad in (moved, short):
        broken = goals.set_column(index, goals.field(index), pa.array(bad, goals.field(index).type))
        with pytest.raises(ValueError, match="goal_cover_count / goal_cover_lanes do not match"):
            collate(vectors, broken, SMALL.future_steps, SMALL.layout)
