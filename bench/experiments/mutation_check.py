"""Mutation check: apply one-line bugs to the modules that compute frames, labels, objectives, metrics and
selections, run the tests that cover each module, and report the share of mutants the tests catch.

    nice -n 10 python -m bench.experiments.mutation_check [--only SUBSTRING] [--list] [--check] [--out FILE.json]

`--check` runs nothing: it only verifies that every mutant's source text occurs exactly once in its module and
that every test it names exists (tests/test_mutation_table.py runs it, so the table cannot rot).

Each mutant replaces one exact, unique piece of one line of a copy of src/ (the worktree is never touched) and
runs `pytest -x -q` on that mutant's test files with PYTHONPATH pointing at the copy. A mutant is caught when
the tests fail (exit status 1); an exit status other than 0 / 1 (collection error, timeout) is reported as an
error and counts as not caught. The unmutated sources are run first on every test selection: a red baseline
aborts the check. One mutant at a time (the machine is shared): run it under `nice -n 10`.
"""

# ruff: noqa: E501  (the mutant table keeps one mutant per entry, each as written in its source line)
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PKG = "dtnt_pipeline"


@dataclass(frozen=True)
class Mutant:
    """One one-line bug: in src/dtnt_pipeline/`path`, the unique text `old` becomes `new`; `tests` cover it."""

    path: str
    old: str
    new: str
    tests: tuple[str, ...]
    what: str


# fmt: off
R = "tests/vectors/test_frame_reference.py::"
FRAME = (R + "test_to_world_and_to_normalised_on_hand_worked_points", R + "test_estimate_heading_window_fallback_and_stationary",
         "tests/vectors/test_frame_reference.py")
G = "tests/goals/test_lattice.py::"
LABELS = ("tests/goals/test_labels_reference.py", G + "test_unknown_future_gives_missing_labels",
          G + "test_lane_label_uses_segments_like_goal_lane", G + "test_labels_equal_bruteforce")
OPT = "tests/optimize/test_api.py::"
OBJECTIVE = ("tests/optimize/test_objective_reference.py", OPT + "test_prepare_heatmap_subdivides_and_normalises",
             OPT + "test_miss_is_strictly_beyond_the_threshold", OPT + "test_six_peaks_minfde_objective", OPT + "test_single_peak",
             OPT + "test_all_cells_below_min_prob_keep_the_spread", OPT + "test_neighbourhood_search")
TARGETS = ("tests/optimize/test_objective_reference.py", "tests/train/test_setpred_trainer.py::test_matching_undoes_a_permutation")
METRICS = ("tests/metrics/test_metrics.py",)
HEATMAP = ("tests/goals/test_heatmap.py", "tests/dataset/test_heatmap_stage.py",
           "tests/predict/test_run.py::test_the_heatmap_filter_keeps_the_mass_of_a_diffuse_heatmap",
           "tests/hostile/test_counting_and_options.py::test_the_heatmaps_stage_stores_by_density_and_mass",
           "tests/predict/test_setpred_input.py")
AV1_METRICS = ("tests/metrics/test_argoverse1.py",)
WAYMO = ("tests/metrics/test_waymo_reference.py", "tests/metrics/test_waymo_motion.py",
         "tests/evaluation/test_evaluate_waymo_reference.py")
EVALUATE = ("tests/evaluation/test_evaluate_waymo_reference.py", "tests/evaluation/test_evaluate.py",
            "tests/evaluation/test_evaluate_waymo.py")
SELECT = ("tests/predict/test_selectors_reference.py", "tests/predict/test_run.py::test_goal_probabilities_explained_mass_and_nms")
NMS = ("tests/predict/test_selectors_reference.py", "tests/metrics/test_metrics.py")
ABLATION = ("tests/evaluation/test_ablation_rows.py",)
HEADS = ("tests/model/test_setpred_heads.py",)
SEEDED = ("tests/optimize/test_seeded.py",)
TIME_BASE = ("tests/raw/test_time_base.py", "tests/raw/test_argoverse1_grid.py", "tests/dataset/test_time_base.py")
FRAMING = ("tests/raw/test_tfrecord.py",)
ENDPOINT = ("tests/predict/test_endpoint.py",)
ABLATION_RUN = ("tests/predict/test_run.py::test_ablation_writes_the_table",)
CAP = ("tests/optimize/test_budget_cap.py",)
PERTURB = ("tests/optimize/test_perturbation_search.py",)
LEVERS = ("tests/train/test_setpred_levers.py",)
DECODERS = ("tests/model/test_setpred_decoders.py",)
BOUNDS = ("tests/goals/test_bounds.py",)
LANE_BOUND = ("tests/goals/test_bounds.py", "tests/hostile/test_tracebacks_and_bounds.py::"
              "test_a_sample_whose_lanes_exceed_the_cap_is_a_recorded_skip")
OPT_BOUNDS = ("tests/optimize/test_bounds.py",)
BUDGET_RULE = ("tests/cli/test_budget_rule.py",)
SPACING = ("tests/goals/test_spacing_sources.py",)
SYNTH_BOUNDS = ("tests/synth/test_size_bounds.py",)
FALLBACK = ("tests/model/test_inference_fallbacks.py",
            "tests/model/test_model.py::test_lane_filter_keeps_lanes_until_cumulative_probability")

M = Mutant
MUTANTS: tuple[Mutant, ...] = (
    # ---- frames (vectors/frame.py, vectors/build.py)
    M("vectors/frame.py", "max(0, len(points) - 1 - HEADING_WINDOW_STEPS)", "max(0, len(points) - HEADING_WINDOW_STEPS)",
      FRAME, "heading window one step short"),
    M("vectors/frame.py", "MIN_HEADING_DISPLACEMENT_M = 0.2", "MIN_HEADING_DISPLACEMENT_M = 0.5", FRAME, "default changed"),
    M("vectors/frame.py", ">= MIN_HEADING_DISPLACEMENT_M", "> MIN_HEADING_DISPLACEMENT_M", FRAME, "strict displacement"),
    M("vectors/frame.py", "np.arctan2(delta[1], delta[0])", "np.arctan2(delta[0], delta[1])", FRAME, "atan2 swapped"),
    M("vectors/frame.py", "return float(np.pi / 2 - heading_rad)", "return float(heading_rad - np.pi / 2)", FRAME,
      "theta sign"),
    M("vectors/frame.py", "[[c, -s], [s, c]]", "[[c, s], [-s, c]]", FRAME, "rotation transposed (round trips cancel)"),
    M("vectors/frame.py", "pts @ rotation(theta_rad) +", "pts @ rotation(theta_rad).T +", FRAME, "to_world not inverse"),
    M("vectors/frame.py", "pts - np.array([origin_x_m, origin_y_m])", "pts - np.array([origin_y_m, origin_x_m])", FRAME,
      "origin x/y swapped"),
    M("vectors/frame.py", "(np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi", "np.asarray(angle_rad) % (2 * np.pi) - np.pi",
      FRAME, "wrap_angle shifted by pi"),
    M("vectors/build.py", "now = scenario.num_observed_steps - 1", "now = scenario.num_observed_steps", FRAME,
      "heading taken one step late"),
    M("vectors/build.py", "wrap_angle(tracks.headings_rad[target] + theta)", "wrap_angle(tracks.headings_rad[target] - theta)",
      FRAME, "future heading rotated the wrong way"),
    M("vectors/build.py", "origin = tracks.positions_m[target, n_obs - 1]", "origin = tracks.positions_m[target, n_obs - 2]",
      FRAME, "origin one step early"),
    M("vectors/build.py", "float(np.hypot(vel[0], vel[1]))", "float(np.hypot(vel[0], vel[0]))", FRAME, "speed from vx only"),
    M("vectors/build.py", "a, b = idx[-2], idx[-1]", "a, b = idx[0], idx[-1]", FRAME, "speed over the whole history"),
    M("vectors/build.py", "hist = slice(0, scenario.num_observed_steps)", "hist = slice(0, scenario.num_observed_steps - 1)",
      FRAME, "estimated heading misses the last step"),
    # ---- labels (goals/labels.py)
    M("goals/labels.py", "return future[index[-1]] if len(index)", "return future[index[0]] if len(index)", LABELS,
      "endpoint = first valid point"),
    M("goals/labels.py", "index = int(np.argmin(d2))", "index = int(np.argmax(d2))", LABELS, "farthest goal"),
    M("goals/labels.py", "return int(lane[d2 == best].min())", "return int(lane[d2 == best].max())", LABELS,
      "lane tie rule"),
    M("goals/labels.py", "d2 <= (radius_m + TOL_M) ** 2", "d2 <= (radius_m + TOL_M) * 2", LABELS,
      "squared radius written as a product"),
    M("goals/labels.py", "[: len(future)] & np.isfinite(future).all(axis=1)", "[: len(future)]", LABELS,
      "non-finite endpoint accepted"),
    M("goals/labels.py", "return index, float(np.sqrt(d2[index]))", "return index, float(d2[index])", LABELS,
      "squared goal distance"),
    # ---- objective and optimiser (optimize/objective.py, optimize/api.py)
    M("optimize/objective.py", "keep[order[: min(needed, len(norm))]] = True", "keep[order[: min(needed - 1, len(norm))]] = True",
      OBJECTIVE, "one cell short of the kept mass"),
    M("optimize/settings.py", "return float(min_prob) * float(cell_size_m) ** 2 / REFERENCE_CELL_M2",
      "return float(min_prob)", OBJECTIVE, "cut-off not scaled with the cell area"),
    M("optimize/objective.py", "return dropped + self.kept_mass * miss, self.kept_mass * fde + dropped_fde",
      "return self.kept_mass * miss, self.kept_mass * fde + dropped_fde", OBJECTIVE, "dropped mass not missed"),
    M("optimize/objective.py", "((np.arange(subdivide) + 0.5) / subdivide - 0.5)", "(np.arange(subdivide) / subdivide - 0.5)",
      OBJECTIVE, "sub-goals at sub-cell corners"),
    M("optimize/objective.py", "t2 = float(miss_threshold_m) ** 2", "t2 = float(miss_threshold_m) * 2", OBJECTIVE,
      "squared threshold written as a product"),
    M("optimize/objective.py", "(d2 > t2) @ wts", "(d2 >= t2) @ wts", OBJECTIVE, "miss not strict"),
    M("optimize/objective.py", "return mr_weight * miss + (1.0 - mr_weight) * fde",
      "return (1.0 - mr_weight) * miss + mr_weight * fde", OBJECTIVE, "objective weights swapped"),
    M("optimize/objective.py", "c = mr if best > t2 else 0.0", "c = 1.0 if best > t2 else 0.0", OBJECTIVE,
      "numba miss term unweighted"),
    M("optimize/objective.py", "        if mr < 1.0:\n", "        if mr < 0.5:\n", OBJECTIVE, "numba FDE term skipped"),
    M("optimize/objective.py", "fde += weights[i] * math.sqrt(best)", "fde += weights[i] * best", OBJECTIVE,
      "squared FDE"),
    M("optimize/objective.py", "PreparedHeatmap(points, weights / weights.sum(),", "PreparedHeatmap(points, weights,",
      OBJECTIVE, "weights not renormalised"),
    M("optimize/api.py", "    t2, mr = float(miss_threshold_m) ** 2, float(mr_weight)\n    if k >= points",
      "    t2, mr = float(miss_threshold_m) * 2, float(mr_weight)\n    if k >= points", OBJECTIVE,
      "optimiser threshold squared as a product"),
    M("optimize/api.py", "k=int(k), t2=t2, mr=mr, budget=running, rng=rng, cells=cells",
      "k=int(k), t2=t2, mr=1.0, budget=running, rng=rng, cells=cells", OBJECTIVE, "default optimiser ignores mr_weight"),
    M("optimize/api.py", "expected_cost=float(mr * miss + (1.0 - mr) * fde)", "expected_cost=float(mr * miss + mr * fde)",
      OBJECTIVE, "reported cost mixes the wrong weight"),
    # ---- stage-2 targets (train/setpred_labels.py)
    M("train/setpred_labels.py", "best = np.argmin(costs, axis=1)", "best = np.argmax(costs, axis=1)", TARGETS,
      "worst head"),
    M("train/setpred_labels.py", "costs[b] = objective.mr_weight * miss + (1.0 - objective.mr_weight) * fde",
      "costs[b] = miss", TARGETS, "head costs ignore mr_weight"),
    M("train/setpred_labels.py", "report_many(goal_sets[b], objective.miss_threshold_m)",
      "report_many(goal_sets[b], 2.0)", TARGETS, "head costs ignore the threshold"),
    M("train/setpred_labels.py", "starts[b], *batch.heatmap(b), objective, num_perturbations",
      "starts[b], *batch.heatmap(b), Objective(miss_threshold_m=objective.miss_threshold_m, "
      "cell_size_m=objective.cell_size_m), num_perturbations", TARGETS, "label search ignores mr_weight"),
    M("train/setpred_labels.py", "head_cost = costs[np.arange(len(best)), best]", "head_cost = costs[np.arange(len(best)), 0]",
      TARGETS, "head cost of head 0"),
    M("train/setpred_labels.py", "start = goal_sets[np.arange(len(best)), best]", "start = goal_sets[:, 0]", TARGETS,
      "search starts from head 0"),
    M("train/setpred_labels.py", "order[b, rows] = cols", "order[b, cols] = rows", TARGETS, "inverse matching"),
    # ---- the set predictor's levers (issue 25 part 2)
    M("optimize/api.py", "        still = ~moved.any(axis=1)\n    delta", "        still = moved.all(axis=1)\n    delta",
      PERTURB, "sets without a moved goal kept"),
    M("optimize/api.py", "return start[None] + delta * moved[..., None]", "return start[None] + delta", PERTURB,
      "every goal moved"),
    M("optimize/api.py", "best = sets[int(np.argmin(costs))]", "best = sets[-1]", PERTURB, "last perturbation kept"),
    M("train/configs.py", "return self.label_step_m * self.label_step_decay ** max(int(epoch), 0)",
      "return self.label_step_m",
      LEVERS, "label step never decays"),
    M("train/setpred_labels.py", 'find = perturbation_search if search == "independent" else',
      'find = neighbourhood_search if search == "independent" else', LEVERS, "independent search is the chain"),
    M("train/setpred_labels.py", "better = np.isfinite(offline_cost) & (offline_cost < costs)",
      "better = np.isfinite(offline_cost)", LEVERS, "best labels always offline"),
    M("train/setpred_trainer.py", "loss = config.set_loss_weight * l_set + l_head", "loss = l_set + l_head", LEVERS,
      "set-loss weight ignored"),
    M("model/setpred_net.py", "target = torch.softmax(-costs.to(prediction.logits.dtype) / temperature, dim=1)",
      "target = torch.softmax(costs.to(prediction.logits.dtype) / temperature, dim=1)", LEVERS,
      "soft head target favours the worst head"),
    M("model/setpred_net.py", "near = torch.sigmoid((COVERAGE_RADIUS_M - dist) / COVERAGE_SOFTNESS_M)",
      "near = torch.sigmoid((dist - COVERAGE_RADIUS_M) / COVERAGE_SOFTNESS_M)", LEVERS, "coverage counts the far mass"),
    M("model/setpred_net.py", "logits = prediction.logits + self.coverage_scale * cover.to(prediction.logits.dtype)",
      "logits = prediction.logits + cover.to(prediction.logits.dtype)", LEVERS, "coverage scale ignored"),
    # ---- metrics (metrics/displacement.py, metrics/candidates.py, metrics/expected.py)
    M("metrics/displacement.py", "last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)",
      "last = np.argmax(valid[:, ::-1], axis=1)", METRICS, "FDE at the wrong step"),
    M("metrics/displacement.py", "(min_fde > miss_threshold_m).astype", "(min_fde >= miss_threshold_m).astype", METRICS,
      "miss not strict"),
    M("metrics/displacement.py", "min_fde + (1.0 - p_best) ** 2", "min_fde + (1.0 - p_best) * 2", METRICS, "brier product"),
    M("metrics/displacement.py", '"minADE": np.where(evaluated, _pick(ade, best), np.nan)',
      '"minADE": np.where(evaluated, np.where(top.present, ade, np.inf).min(axis=1), np.nan)', METRICS,
      "minADE over candidates"),
    M("metrics/candidates.py", 'order = np.argsort(-key, axis=1, kind="stable")[:, :k]',
      'order = np.argsort(key, axis=1, kind="stable")[:, :k]', METRICS, "least probable kept"),
    # ---- metrics/argoverse1.py: argoverse-api's p-minADE / p-minFDE / p-MR and DAC
    M("metrics/argoverse1.py", "np.minimum(-np.log(p), -np.log(LOW_PROB_THRESHOLD_FOR_METRICS))",
      "-np.log(p)", AV1_METRICS, "p-min penalty not capped"),
    M("metrics/argoverse1.py", '"p-MR": np.where(miss == 1.0, 1.0, 1.0 - p)', '"p-MR": np.where(miss == 1.0, 1.0, p)',
      AV1_METRICS, "p-MR of a hit is p"),
    M("metrics/argoverse1.py", "city = np.round(np.asarray(points_m, dtype=np.float64)).astype(np.int64)",
      "city = np.floor(np.asarray(points_m, dtype=np.float64)).astype(np.int64)", AV1_METRICS, "DAC floors"),
    M("metrics/argoverse1.py", "inside = (row > 0) & (row < raster.shape[0])", "inside = (row >= 0) & (row < raster.shape[0])",
      AV1_METRICS, "DAC row 0 on the raster"),
    M("metrics/argoverse1.py", "counted = present & (np.cumsum(present, axis=1) <= k)", "counted = present",
      AV1_METRICS, "DAC counts every trajectory"),
    M("metrics/expected.py", "weights=weights * (dmin > miss_threshold_m)", "weights=weights * (dmin >= miss_threshold_m)",
      METRICS, "expected miss not strict"),
    # ---- Waymo motion metrics (metrics/waymo_motion.py, metrics/waymo_section.py)
    M("metrics/waymo_motion.py", "heading = np.asarray(inputs.gt_heading_rad, np.float64)[:, m, None]",
      "heading = np.asarray(inputs.gt_heading_rad, np.float64)[:, 0, None]", WAYMO,
      "Waymo heading of the first future step"),
    M("metrics/waymo_motion.py", "heading = np.asarray(inputs.gt_heading_rad, np.float64)[:, m, None]",
      "heading = np.asarray(inputs.gt_heading_rad, np.float64)[:, max(m - 1, 0), None]", WAYMO,
      "Waymo heading one step early"),
    M("metrics/waymo_motion.py", "* ratio - 1\n", "* ratio\n", WAYMO, "horizon index off by one"),
    M("metrics/waymo_motion.py", "lateral = (-s * err[..., 0] + c * err[..., 1]) / scale",
      "lateral = (s * err[..., 0] + c * err[..., 1]) / scale", WAYMO, "lateral sign"),
    M("metrics/waymo_motion.py", "(np.abs(lateral) > lat_m) | (np.abs(longitudinal) > lon_m)",
      "(np.abs(lateral) > lon_m) | (np.abs(longitudinal) > lat_m)", WAYMO, "lateral / longitudinal thresholds swapped"),
    M("metrics/waymo_motion.py", "speed_upper_bound_mps: float = 11.0", "speed_upper_bound_mps: float = 10.0", WAYMO,
      "speed bound changed"),
    M("metrics/waymo_motion.py", "known = valid[:, m] & np.isfinite(", "known = np.isfinite(", WAYMO,
      "invalid GT step measured"),
    M("metrics/waymo_motion.py", "StepConfig(9, 1.8, 3.6)", "StepConfig(9, 1.8, 3.0)", WAYMO, "5 s longitudinal threshold"),
    M("metrics/waymo_section.py", "order = np.argsort(-np.nan_to_num(probs, nan=-np.inf)",
      "order = np.argsort(np.nan_to_num(probs, nan=np.inf)", WAYMO, "Waymo scores the least probable candidates"),
    # ---- evaluate() (evaluation/evaluate.py)
    M("evaluation/evaluate.py", "[c * dx - s * dy, s * dx + c * dy]", "[c * dx + s * dy, -s * dx + c * dy]", EVALUATE,
      "predictions rotated the wrong way"),
    M("evaluation/evaluate.py", "per = displacement_metrics(pred, probs, future, valid, k=k, miss_threshold_m=miss_threshold_m)",
      "per = displacement_metrics(pred, probs, future, valid, k=k, miss_threshold_m=2.0)", EVALUATE, "threshold not passed"),
    M("evaluation/evaluate.py", "gap = np.nan_to_num(np.hypot(*(at - gt.origin_m[rows]).T), nan=np.inf)",
      "gap = np.nan_to_num(np.hypot(*(at - gt.origin_m[rows]).T), nan=0.0) * 0", EVALUATE,
      "a truth file never compared with the samples"),
    M("evaluation/evaluate.py", 'waymo = gt.datasets[rows] == "waymo"', 'waymo = gt.datasets[rows] == "waymo_open"',
      EVALUATE, "Waymo branch never taken"),
    M("evaluation/evaluate.py", "gt.heading_rad[every],", "gt.heading_rad[every] * 0,",
      EVALUATE, "Waymo heading dropped"),
    # ---- selections (predict/nms.py, predict/selectors.py, evaluation/ablation.py)
    M("predict/nms.py", "< threshold_m\n", "<= threshold_m\n", NMS, "NMS suppression not strict"),
    M("predict/nms.py", "j = np.argmax(np.where(alive, score, -np.inf), axis=1)",
      "j = np.argmin(np.where(alive, score, np.inf), axis=1)", NMS, "least probable first"),
    M("predict/nms.py", 'order = np.argsort(-np.where(candidates, score, -np.inf), axis=1, kind="stable")',
      'order = np.argsort(np.where(candidates, score, np.inf), axis=1, kind="stable")', NMS,
      "fill with the least probable"),
    M("predict/selectors.py", "all_probs[b][keep], selector.objective,\n",
      "all_probs[b][keep], Objective(k=selector.k),\n", SELECT,
      "optimize selector uses the library defaults"),
    M("predict/selectors.py", "budget.with_seed(sample_seed(budget.seed, sid))", "budget", SELECT,
      "optimize selector seed not per sample"),
    M("predict/selectors.py", "heat.mask & (nearest_d <= radius_m)", "heat.mask", SELECT,
      "explained mass ignores the radius"),
    M("predict/selectors.py", "np.where(picked >= 0, np.take_along_axis(probs, index, axis=1), 0.0)",
      "np.where(picked >= 0, 1.0, 0.0)", SELECT, "NMS probabilities uniform"),
    M("predict/selectors.py", "threshold_m=selector.nms_threshold_m", "threshold_m=2.0", SELECT,
      "NMS threshold not passed"),
    M("evaluation/ablation.py", 'best = min(nms, key=lambda r: (r["k6"][metric], r["threshold_m"]))',
      'best = max(nms, key=lambda r: (r["k6"][metric], r["threshold_m"]))', ABLATION, "worst NMS row"),
    M("evaluation/ablation.py", 'best = min(nms, key=lambda r: (r["k6"][metric], r["threshold_m"]))',
      'best = min(nms, key=lambda r: (r["k1"][metric], r["threshold_m"]))', ABLATION, "NMS row chosen by k=1"),
    M("evaluation/ablation.py", '{0.0: "optimisation (minFDE objective)", 1.0: "optimisation (MR objective)"}',
      '{1.0: "optimisation (minFDE objective)", 0.0: "optimisation (MR objective)"}', ABLATION, "titles swapped"),
    M("evaluation/ablation.py", '"selector": _label(entry), **report["k6"]', '"selector": _label(entry), **report["k1"]',
      ABLATION, "table row from k = 1"),
    M("evaluation/ablation.py", 'Selector("optimize", replace(objective, mr_weight=w), config.budget)',
      'Selector("optimize", replace(DEFAULT_OBJECTIVE, mr_weight=w))',
      ABLATION, "optimiser budget and K not passed"),
    M("evaluation/ablation.py", 'Selector("nms", objective, nms_threshold_m=t)', 'Selector("nms", nms_threshold_m=t)',
      ABLATION, "NMS K not passed"),
    # ---- the set predictor's head choice (model/setpred_heads.py)
    M("model/setpred_heads.py", "return ((d > radius_m).to(p.dtype)", "return ((d >= radius_m).to(p.dtype)", HEADS,
      "a goal exactly at the radius misses"),
    M("model/setpred_heads.py", "p = p / p.sum(dim=1, keepdim=True).clamp_min(1e-30)", "p = p", HEADS,
      "heatmap mass not renormalised over the mask"),
    M("model/setpred_heads.py", "index = score.argmin(dim=1)", "index = score.argmax(dim=1)", HEADS,
      "head with the most missed mass"),
    M("model/setpred_heads.py", "score = miss - 1e-6 *", "score = miss + 1e-6 *", HEADS,
      "ties to the least confident head"),
    # ---- the online refinement (optimize/seeded.py) and the candidate decoder (model/setpred_decoders.py,
    #      model/setpred_net.py), issue 16
    M("optimize/seeded.py", "d2[:, j] = np.inf", "pass", SEEDED, "a candidate taken twice"),
    M("optimize/seeded.py", "if mr < 1.0:", "if mr <= 1.0:", SEEDED, "the miss rate polished by compass only"),
    M("optimize/seeded.py", "refine_goals(pos, points, weights, MR_GRIDS,", "refine_goals(pos, points, weights, (),",
      SEEDED, "no grid refinement"),
    M("model/setpred_decoders.py", "< radius_m**2", "<= radius_m**2", DECODERS,
      "a peak exactly at the radius suppressed"),
    M("model/setpred_net.py", 'target = far.masked_fill(~choice.mask[:, None, :], float("inf")).argmin(dim=2)',
      "target = far.argmin(dim=2)", DECODERS, "an invalid candidate as the target"),
    M("model/setpred_net.py", "+ choice.query_offset[rows, best_head]", "", DECODERS,
      "the query's offset left out of the loss"),
    # ---- time base and framing, issue 24 (raw/time_base.py, raw/argoverse1_grid.py, raw/tfrecord.py,
    #      dataset/time_base.py)
    M("raw/time_base.py", "if num_observed != spec.num_observed:", "if num_observed > spec.num_observed:", TIME_BASE,
      "too few observed steps accepted (current_time_index 0)"),
    M("raw/time_base.py", "outside = (steps < low * spec.dt_s) | (steps > high * spec.dt_s)",
      "outside = steps < low * spec.dt_s", TIME_BASE, "a gap in the time base accepted"),
    M("raw/argoverse1_grid.py", 'times = _grid_times(cols, is_target | (cols["OBJECT_TYPE"] == "AV"), distinct)',
      'times = np.unique(cols["TIMESTAMP"][is_target])', TIME_BASE, "the AGENT's own rows as the grid"),
    M("dataset/time_base.py", "        bases.update(shard_bases)\n", "        bases.update(shard_bases if not bases else {})\n",
      TIME_BASE, "the time base of the first shard only"),
    M("raw/tfrecord.py", "found = next_header(handle, offset + 1, file_size)", "found = None", FRAMING,
      "no resynchronisation after a corrupt length"),
    M("raw/tfrecord.py", "return masked_crc32c(payload[:length]) == _FOOTER.unpack(payload[length:])[0]",
      "return True", FRAMING, "an unconfirmed header taken"),
    # ---- issue 25: trajectories ending at their goals (predict/run.py, evaluation/ablation.py) and the true
    #      evaluation cap (optimize/_coverage.py, optimize/_refine.py, optimize/budget.py)
    M("predict/run.py", "paths[:, :, -1, :] = pred.goals", "paths[:, :, -2, :] = pred.goals", ENDPOINT,
      "the goal written over the wrong point"),
    M("predict/run.py", 'return end_at_goals(pred) if endpoint == "goal" else pred', "return pred", ENDPOINT,
      "the endpoint option ignored"),
    M("evaluation/ablation.py", 'row["minFDE_raw_endpoint"] = report["raw_endpoint"]["minFDE"]',
      'row["minFDE_raw_endpoint"] = report["k6"]["minFDE"]', ABLATION_RUN, "the raw column scored on the goal-ended file"),
    M("optimize/_coverage.py", "if evals + sel.shape[0] * gain.shape[0] > max_evals:\n            return evals",
      "if evals > max_evals:\n            return evals", CAP, "a swap pass past the cap"),
    M("optimize/_refine.py", "if evals + offsets.shape[0] + 1 > max_evals:", "if evals >= max_evals:", CAP,
      "a refinement step past the cap"),
    M("optimize/budget.py", "min(evals, max(int(evals * fraction), int(at_least)))",
      "max(int(evals * fraction), int(at_least))", CAP, "a sub-budget larger than what is left"),
    # ---- fallbacks (model/inference.py)
    M("model/inference.py", "pair_kept.long()) > 0", "pair_kept.long()) > 1", FALLBACK,
      "a goal needs two kept covering lanes"),
    M("model/inference.py", "return keep | (kept == 0)[batch.goal_sample]", "return keep", FALLBACK,
      "no-goal-kept fallback removed"),
    M("model/inference.py", "before = torch.cumsum(ordered, dim=1) - ordered", "before = torch.cumsum(ordered, dim=1)",
      FALLBACK, "lane crossing the keep mass dropped"),
    # ---- bounds on a run's size (goals/bounds.py, the bounds.py table, synth/run.py; docs/bounds.md)
    M("goals/bounds.py", "return math.floor(extent_m / Fraction(spacing_m)) + 1",
      "return math.floor(extent_m / Fraction(spacing_m))", BOUNDS, "lattice cells off by one"),
    M("goals/bounds.py", "side = _cells(2 * (Fraction(half_width_m) + Fraction(radius_m)), spacing_m)",
      "side = _cells(2 * Fraction(half_width_m), spacing_m)", BOUNDS, "window bound without the radius"),
    M("goals/bounds.py", "if count <= limit:", "if count < limit:", BOUNDS, "window cap not inclusive"),
    M("goals/run.py", "if cells > config.max_candidates:", "if cells > 2 * config.max_candidates:", LANE_BOUND,
      "per-sample lane bound loosened"),
    M("bounds.py", '"time_ms": _real(0.0, 60_000.0, low_open=True),', '"time_ms": _real(0.0, 600_000.0, low_open=True),',
      OPT_BOUNDS, "optimiser time cap loosened"),
    M("synth/run.py", "if draws > MAX_TRUTH_DRAWS:", "if draws > 2 * MAX_TRUTH_DRAWS:", SYNTH_BOUNDS,
      "truth draws cap loosened"),
    # ---- issue 26 part 1: the one heatmap type (goals/heatmap.py), its builder and its reader (dataset/)
    M("goals/heatmap.py", "lo, hi = self.offsets[b], self.offsets[b + 1]",
      "lo, hi = self.offsets[b], self.offsets[b + 1] - 1", HEATMAP, "the per-sample accessor drops a cell"),
    M("goals/heatmap.py", "mask[row, slot] = True", "mask[row] = True", HEATMAP, "padding marked as real cells"),
    M("dataset/stage1_heatmaps.py", "counts[b] = keep[lo:hi].sum()", "counts[b] = hi - lo", HEATMAP,
      "offsets of every candidate, not of the stored cells"),
    M("dataset/stage1_heatmaps.py", "kept_cells(p, cutoff, 1.0, keep_mass=STORED_MASS)", "kept_cells(p, cutoff, 1.0)",
      HEATMAP, "the optimiser's keep mass (99%) stored instead of 99.9%"),
    M("dataset/heatmap_stage.py", "if not np.array_equal(offsets, prob_offsets):", "if False:", HEATMAP,
      "goals and probs of different lengths read"),
    # ---- issue 26: one budget rule, one spacing reader (optimize/settings.py, goals/spacing.py, cli/config_file.py,
    #      pseudolabel/goal_sets.py)
    M("optimize/settings.py", "if time_ms is None and max_evals is None:\n            time_ms = DEFAULT_TIME_MS",
      "if time_ms is None:\n            time_ms = DEFAULT_TIME_MS", BUDGET_RULE, "--max-evals alone keeps a time limit"),
    M("goals/spacing.py", "or not math.isfinite(spacing) or spacing <= 0", "or not math.isfinite(spacing) or spacing < 0",
      SPACING, "a zero spacing accepted"),
    M("goals/spacing.py", "    if stage is GOALS and not (stage_dir / MANIFEST_FILE).exists():\n",
      "    if False:\n", SPACING, "a missing goals stage before the vectors"),
    M("cli/config_file.py", "if legacy is not None and FORMAT_LINE not in text.splitlines():",
      "if legacy is not None:", BUDGET_RULE, "a current predict file refused as an old one"),
    M("pseudolabel/goal_sets.py", "spacing = lattice_spacing_m(data_dir, HEATMAPS, stage_dir=heatmaps_dir)",
      "spacing = lattice_spacing_m(data_dir, GOALS)", SPACING, "pseudo-label's cell from the goals, not the heatmaps"),
)
# fmt: on


def apply(mutant: Mutant, root: Path) -> str:
    """Write the mutant into the copy at `root`; return the original text (ValueError unless `old` is unique)."""
    path = root / PKG / mutant.path
    text = path.read_text()
    if text.count(mutant.old) != 1:
        raise ValueError(f"{mutant.path}: {mutant.old!r} occurs {text.count(mutant.old)} times")
    path.write_text(text.replace(mutant.old, mutant.new))
    return text


def check_mutants(src: Path = REPO / "src", repo: Path = REPO) -> list[str]:
    """The problems of the mutant table: source text not found exactly once, new text equal to the old, a
    test file or test function that does not exist (empty: every mutant can be applied and run)."""
    problems = []
    for i, m in enumerate(MUTANTS):
        path = src / PKG / m.path
        count = path.read_text().count(m.old) if path.is_file() else -1
        if count != 1:
            problems.append(f"mutant {i} ({m.what}): {m.path}: the text occurs {count} times, not once")
        if m.old == m.new:
            problems.append(f"mutant {i} ({m.what}): the new text equals the old")
        for test in m.tests:
            file, _, name = test.partition("::")
            if not (repo / file).is_file():
                problems.append(f"mutant {i} ({m.what}): no test file {file}")
            elif name and f"def {name}(" not in (repo / file).read_text():
                problems.append(f"mutant {i} ({m.what}): no test {name} in {file}")
    return problems


def clear_numba_cache(root: Path) -> None:
    """Remove numba's cached compilations under `root` (the next run recompiles from the sources there)."""
    for path in [*root.rglob("*.nbi"), *root.rglob("*.nbc")]:
        path.unlink()


def run_tests(tests: tuple[str, ...], root: Path, timeout_s: float) -> tuple[int, str]:
    """pytest's exit status on `tests` with the sources at `root` (124 on a timeout) and its output's tail."""
    env = {**os.environ, "PYTHONPATH": str(root), "PYTHONDONTWRITEBYTECODE": "1"}
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    try:
        done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        return 124, "timeout"
    return done.returncode, (done.stdout + done.stderr).decode(errors="replace")[-3000:]


def main() -> None:
    """Run the baseline, then every (selected) mutant; print the table and the share caught."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", default=None, help="Run only mutants whose module path contains this.")
    parser.add_argument("--list", action="store_true", help="List the mutants and exit.")
    parser.add_argument("--check", action="store_true", help="Only check that every mutant applies; exit 1 if not.")
    parser.add_argument("--timeout-s", type=float, default=600.0, help="Per test run.")
    parser.add_argument("--out", type=Path, default=None, help="Write the results as JSON here.")
    args = parser.parse_args()
    mutants = [m for m in MUTANTS if args.only is None or args.only in m.path]
    if args.check:
        problems = check_mutants()
        print("\n".join(problems) or f"all {len(MUTANTS)} mutants apply exactly once; every named test exists")
        sys.exit(1 if problems else 0)
    if args.list:
        for i, m in enumerate(mutants):
            print(f"{i:3d} {m.path:28s} {m.what}")
        return
    with tempfile.TemporaryDirectory(prefix="mutants-") as tmp:
        root = Path(tmp) / "src"
        shutil.copytree(REPO / "src", root, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        for tests in sorted({m.tests for m in mutants}):
            status, tail = run_tests(tests, root, args.timeout_s)
            print(f"baseline exit {status}: {' '.join(tests)}", flush=True)
            if status != 0:
                print(tail)
                sys.exit(f"baseline is not green (exit {status}) on {' '.join(tests)}")
        results = []
        for i, m in enumerate(mutants):
            if "numba" in (root / PKG / m.path).read_text():
                clear_numba_cache(root)  # numba's cache does not see changes in the jitted functions a caller uses
            original = apply(m, root)
            start = time.perf_counter()
            try:
                status, tail = run_tests(m.tests, root, args.timeout_s)
            finally:
                (root / PKG / m.path).write_text(original)
                if "numba" in original:
                    clear_numba_cache(root)
            verdict = {0: "SURVIVED", 1: "caught"}.get(status, f"error {status}")
            if status not in (0, 1):
                print(tail[-1500:])
            results.append({"module": m.path, "what": m.what, "verdict": verdict})
            print(f"{i:3d} {verdict:9s} {time.perf_counter() - start:6.1f}s {m.path:28s} {m.what}", flush=True)
    per_module: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for r in results:
        per_module[r["module"]][0] += r["verdict"] == "caught"
        per_module[r["module"]][1] += 1
    for module, (caught, total) in sorted(per_module.items()):
        print(f"{module:28s} {caught}/{total}")
    caught = sum(c for c, _ in per_module.values())
    print(f"caught {caught}/{len(results)} = {caught / max(len(results), 1):.1%}")
    if args.out is not None:
        args.out.write_text(json.dumps({"results": results, "caught": caught, "total": len(results)}, indent=1))


if __name__ == "__main__":
    main()
