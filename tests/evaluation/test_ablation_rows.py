"""The ablation table on a fixture where every method has a different, known MR and minFDE.

Each selector's predictions are built here on generated and real Argoverse 1 samples (the ground truth shifted sideways
by designed distances), scored by the real `evaluate()`, and collected into the sweep as `run_ablation` does;
the table must pick NMS at its best threshold for each metric (ties: the lower threshold) and report every
other method from its own K = 6 scores.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.evaluation.ablation import (
    ONLINE_EVALS,
    AblationConfig,
    ablation_selectors,
    dac_line,
    markdown,
    online_selector,
    summary_rows,
)
from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir

# selector -> (per-sample sideways offset of the second candidate (p = 0.4), offset of the top candidate)
DESIGN: list[tuple[Selector, list[float], float]] = [
    (Selector("nms", nms_threshold_m=1.0), [0.5, 0.5, 0.5, 3.0, 3.0], 4.0),  # minFDE 1.5, MR 0.4
    (Selector("nms", nms_threshold_m=2.0), [1.9] * 5, 6.0),  # minFDE 1.9, MR 0.0
    (Selector("nms", nms_threshold_m=3.0), [0.1, 0.1, 0.1, 0.1, 5.0], 8.0),  # minFDE 1.08, MR 0.2
    (Selector("nms", nms_threshold_m=4.0), [1.95] * 5, 5.0),  # minFDE 1.95, MR 0.0 (ties with 2 m)
    (Selector("optimize", Objective(mr_weight=0.0)), [1.0] * 5, 9.0),  # minFDE 1.0, MR 0.0
    (Selector("optimize", Objective(mr_weight=1.0)), [1.5, 1.5, 1.5, 1.5, 2.5], 9.0),  # minFDE 1.7, MR 0.2
    (Selector("optimize", Objective(mr_weight=0.5)), [2.5] * 5, 9.0),  # minFDE 2.5, MR 1.0
    (Selector("setpred"), [0.2, 0.2, 0.2, 2.2, 2.2], 7.0),  # minFDE 1.0, MR 0.4
]


@pytest.fixture(scope="module")
def sweep(av1_source: Path, tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    work = tmp_path_factory.mktemp("ablation_rows")
    inputs = (str(av1_source / "forecasting_sample"),)
    config = PreprocessConfig("argoverse1", inputs, str(av1_source / "map_files"))
    run_preprocess(config, work, RunOptions(progress=False))
    gt = load_ground_truth(WorkDir(work).vectors)
    assert len(gt.sample_ids) == 5
    rows = []
    for i, (selector, offsets, top) in enumerate(DESIGN):
        trajectories, goals = [], []
        for b in range(5):
            local = np.stack([gt.future_m[b] + np.array([top, 0.0]), gt.future_m[b] + np.array([offsets[b], 0.0])])
            world = to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b])
            trajectories.append(world)
            goals.append(world[:, -1])
        table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * 5, trajectories,
                                  [np.array([0.6, 0.4])] * 5, goals, selector.name)  # fmt: skip
        path = work / f"{i}.parquet"
        pq.write_table(table, path)
        report = evaluate(WorkDir(work).vectors, path)
        rows.append({"name": selector.name, "selector": selector, "threshold_m": selector.nms_threshold_m,
                     "path": str(path), "ms_per_sample": 10.0 + i, **report})  # fmt: skip
    return rows


def test_every_design_scores_as_built(sweep: list[dict]) -> None:
    for row, (_, offsets, top) in zip(sweep, DESIGN, strict=True):
        assert row["k6"]["minFDE"] == pytest.approx(np.mean(offsets), abs=1e-4)
        assert row["k6"]["minADE"] == pytest.approx(np.mean(offsets), abs=1e-4)
        assert row["k6"]["MR"] == pytest.approx(np.mean(np.array(offsets) > 2.0))
        assert row["k1"]["minFDE"] == pytest.approx(top, abs=1e-4) and row["k1"]["MR"] == 1.0


def test_table_rows_pick_the_right_entries(sweep: list[dict]) -> None:
    rows = summary_rows(sweep)
    got = [(r["method"], r["selector"], round(r["minFDE"], 4), round(r["MR"], 4), r["ms_per_sample"]) for r in rows]
    assert got == [
        ("NMS (threshold best for minFDE)", "nms(3 m)", 1.08, 0.2, 12.0),
        ("NMS (threshold best for MR)", "nms(2 m)", 1.9, 0.0, 11.0),
        ("optimisation (minFDE objective)", "optimize(mr=0)", 1.0, 0.0, 14.0),
        ("optimisation (MR objective)", "optimize(mr=1)", 1.7, 0.2, 15.0),
        ("optimisation (mr_weight 0.5)", "optimize(mr=0.5)", 2.5, 1.0, 16.0),
        ("goal set predictor (online)", "setpred", 1.0, 0.4, 17.0),
    ]
    assert all("expected_MR" not in r for r in rows)
    text = markdown(rows, "T")
    lines = text.splitlines()
    assert lines[0] == "## T"
    # Argoverse 1 data: the probability-weighted columns (the best candidate has p = 0.4: + -ln 0.4 = 0.92 m;
    # p-MR = 1 for a miss, else 1 - 0.4) and DAC ("-": neither sample set ships a raster)
    assert lines[2] == ("| goal selection | selector | minADE | minFDE | MR | MR (all samples) | p-minADE | p-minFDE "
                        "| p-MR | DAC | ms/sample |")  # fmt: skip
    assert lines[4] == ("| NMS (threshold best for minFDE) | nms(3 m) | 1.08 | 1.08 | 20.0% | 20.0% | 2.00 | 2.00 "
                        "| 68.0% | - | 12.0 |")  # fmt: skip
    assert lines[5] == ("| NMS (threshold best for MR) | nms(2 m) | 1.90 | 1.90 | 0.0% | 0.0% | 2.82 | 2.82 | 60.0% "
                        "| - | 11.0 |")  # fmt: skip
    assert lines[9] == ("| goal set predictor (online) | setpred | 1.00 | 1.00 | 40.0% | 40.0% | 1.92 | 1.92 | 76.0% "
                        "| - | 17.0 |")  # fmt: skip
    plain = [{key: v for key, v in r.items() if key not in ("p-minADE", "p-minFDE", "p-MR", "DAC")} for r in rows]
    assert markdown(plain, "T").splitlines()[2] == (
        "| goal selection | selector | minADE | minFDE | MR | MR (all samples) | ms/sample |"
    )  # other datasets: no Argoverse 1 columns
    # another decoder than the paper's is named in the set predictor's rows, and so are the head choices
    refined = {**sweep[-1], "selector": Selector("setpred", head_choice="refined")}
    named = summary_rows([sweep[-1], refined], decoder="candidates")
    assert [r["method"] for r in named] == [
        "goal set predictor (online, candidates decoder)",
        "goal set predictor (online, candidates decoder), heads chosen on the heatmap, as the start of the "
        "optimiser's local search",
    ]
    # the optimiser at its online budget: its own title and a label that names the budget
    at_online_budget = replace(sweep[5]["selector"], budget=Budget(time_ms=None, max_evals=6000))
    online = {**sweep[5], "selector": at_online_budget, "online": True}
    row = summary_rows([online])[0]
    assert (row["method"], row["selector"]) == (
        "optimisation (MR objective, online budget: 6,000 evaluations)",
        "optimize(mr=1, 6000 evals)",
    )


def test_the_dac_note_follows_the_evaluate_report(sweep: list[dict]) -> None:
    note = sweep[0]["DAC_note"]  # neither Argoverse 1 sample set ships no driveable-area raster
    assert note.startswith("not available: no driveable-area raster in MAP_DIR")
    assert dac_line({"DAC_note": note}) == f"\nDAC: {note}.\n"
    assert dac_line({"DAC_note": "/maps"}) == "" and dac_line({}) == ""  # rasters found / not Argoverse 1


def test_expected_columns_come_from_the_k6_expectations(sweep: list[dict]) -> None:
    entry = {**sweep[4], "expected": {"k6": {"expected_MR": 0.25, "expected_minFDE": 1.5},
                                      "k1": {"expected_MR": 0.75, "expected_minFDE": 4.0}}}  # fmt: skip
    rows = summary_rows([entry])
    assert (rows[0]["expected_MR"], rows[0]["expected_minFDE"]) == (0.25, 1.5)
    assert "| 25.0% | 1.50 | 1.92 | 1.92 | 60.0% | - | 14.0 |" in markdown(rows, "T")  # E[...], then Argoverse 1


def test_ablation_selectors_carry_the_budget_and_k() -> None:
    config = AblationConfig(nms_thresholds_m=(1.5, 3.0), objective=Objective(k=4, miss_threshold_m=2.5),
                            budget=Budget(time_ms=None, max_evals=123, seed=9))  # fmt: skip
    selectors = ablation_selectors(config, has_setpred=True)
    assert [(s.name, s.nms_threshold_m) for s in selectors if s.name == "nms"] == [("nms", 1.5), ("nms", 3.0)]
    assert all(s.budget is None for s in selectors if s.name != "optimize")  # only the optimiser has a budget
    *optimisers, online = [s for s in selectors if s.name == "optimize"]
    assert sorted(s.objective.mr_weight for s in optimisers) == [0.0, 1.0]
    assert all(s.budget == Budget(time_ms=None, max_evals=123, seed=9) for s in optimisers)
    assert all(s.objective.miss_threshold_m == 2.5 for s in optimisers)
    assert online == online_selector(config) and online.objective.mr_weight == 1.0
    assert online.budget == Budget(time_ms=None, max_evals=ONLINE_EVALS, seed=9)
    assert (online.objective.miss_threshold_m, online.k) == (2.5, 4)
    assert all(s.k == 4 for s in selectors) and selectors[-1].name == "setpred"
    assert [s.head_choice for s in selectors if s.name == "setpred"] == ["confidence", "heatmap", "refined"]
    assert [s.name for s in ablation_selectors(config, has_setpred=False)].count("setpred") == 0
