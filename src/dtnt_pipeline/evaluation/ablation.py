"""`dtnt ablation`: the paper's Table 5 (goal selection) on one dataset, every method on the same heatmaps.

One stage-1 pass per batch feeds every selector: NMS at each threshold of a sweep, the offline optimiser with
the minFDE objective (mr_weight 0) and with the MR objective (mr_weight 1), and the set predictor when the
checkpoint has one (its head chosen by confidence, on the heatmap, and on the heatmap then refined), and the
MR-objective optimiser at an online budget (ONLINE_EVALS evaluations, deterministic).
Each selector's predictions are written to OUT/predictions/<name>.parquet (trajectories ending at their goals,
`dtnt predict`'s default) and OUT/predictions/raw_endpoint/<name>.parquet (the completion's own last point, the
same goals) and scored by `evaluation.evaluate.evaluate` (K = 6; with --truth also the expected MR / minFDE over
the true future distribution); the table's last two columns are the raw endpoint's MR and minFDE. As in the
paper, NMS is reported at its best threshold for each metric (minFDE and MR).
OUT/ablation.json holds every row and the whole sweep; OUT/ablation.md the table.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from dtnt_pipeline.bounds import MAX_NMS_THRESHOLDS, check_fields
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth, read_truth
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.io.atomic import open_atomic, write_json_atomic
from dtnt_pipeline.optimize.settings import DEFAULT_BUDGET, DEFAULT_OBJECTIVE, Budget, Objective, cell_cutoff
from dtnt_pipeline.predict.run import (
    MIN_PROB,
    Predictor,
    end_at_goals,
    iter_batches,
    open_data,
    prediction_table,
    predictions_schema,
    to_world_frame,
)
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.runner.errors_log import skipped_targets
from dtnt_pipeline.runtime.device import resolve_device
from dtnt_pipeline.workdir import VECTORS, WorkDir, check_output_path

ONLINE_EVALS = 6000  # the optimiser's row at an online budget: a true cap (issue 25), deterministic
RAW_DIR = "raw_endpoint"  # OUT/predictions/raw_endpoint/: the same predictions ending at the completion's point


@dataclass(frozen=True)
class AblationConfig:
    """Sweep and budgets: NMS thresholds (metres); the objective (k for every method; its mr_weight is swept
    over 0 and 1 for the optimiser, its cell_size_m set from the goals manifest) and the optimiser's budget
    (per sample, with its seed; the online row has its own, ONLINE_EVALS)."""

    nms_thresholds_m: tuple[float, ...] = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
    objective: Objective = DEFAULT_OBJECTIVE
    budget: Budget = DEFAULT_BUDGET
    batch_size: int = 64
    device: str = "auto"

    def __post_init__(self) -> None:
        check_fields(self, nms_thresholds_m="nms_threshold_m")
        check_ablation_bounds(self)


def check_ablation_bounds(config: AblationConfig) -> None:
    """StageError for a sweep above MAX_NMS_THRESHOLDS thresholds (each is one more predictions file and one
    more pass over the split); AblationConfig checks it when built, before any work. The objective and the
    budget check themselves (the bounds.py table)."""
    if len(config.nms_thresholds_m) > MAX_NMS_THRESHOLDS:
        raise StageError(
            f"--nms-thresholds-m gives {len(config.nms_thresholds_m)} thresholds, above the limit of "
            f"{MAX_NMS_THRESHOLDS} (each one writes a predictions file and evaluates it): sweep fewer"
        )


def ablation_selectors(config: AblationConfig, has_setpred: bool) -> list[Selector]:
    """NMS at every threshold, the optimiser with both objectives, and the set predictor if there is one."""
    objective = config.objective
    selectors = [Selector("nms", objective, nms_threshold_m=t) for t in config.nms_thresholds_m]
    selectors += [Selector("optimize", replace(objective, mr_weight=w), config.budget) for w in (0.0, 1.0)]
    selectors.append(online_selector(config))
    setpred = [Selector("setpred", objective, head_choice=how) for how in ("confidence", "heatmap", "refined")]
    return selectors + (setpred if has_setpred else [])


def online_selector(config: AblationConfig) -> Selector:
    """The MR-objective optimiser at an online budget: ONLINE_EVALS evaluations, no time limit (deterministic)."""
    online = Budget(time_ms=None, max_evals=ONLINE_EVALS, seed=config.budget.seed)
    return Selector("optimize", replace(config.objective, mr_weight=1.0), online)


def _file_name(selector: Selector, online: bool = False) -> str:
    if selector.name == "nms":
        return f"nms-{selector.nms_threshold_m:g}m.parquet"
    if selector.name == "optimize":
        evals = f"-evals{selector.search_budget.max_evals}" if online else ""
        return f"optimize-mr{selector.objective.mr_weight:g}{evals}.parquet"
    return "setpred.parquet" if selector.head_choice == "confidence" else f"setpred-{selector.head_choice}.parquet"


def write_predictions(
    predictor: Predictor, data_dir: Path, out_dir: Path, selectors: list[Selector], batch_size: int,
    online: Selector | None = None,
) -> dict[Selector, dict[str, Any]]:  # fmt: skip
    """One pass over DATA writing each selector's predictions, ending at the goals and raw (RAW_DIR); per
    selector {path, raw_path, ms_per_sample}. online: the optimiser at its online budget (its file is named with
    the budget)."""
    info = open_data(predictor, data_dir)
    cfg = predictor.stage1.config
    folder = WorkDir(out_dir).predictions
    paths = {(s, e): (folder if e == "goal" else folder / RAW_DIR) / _file_name(s, s == online)
             for s in selectors for e in ("goal", "raw")}  # fmt: skip
    (folder / RAW_DIR).mkdir(parents=True, exist_ok=True)
    seconds = dict.fromkeys(selectors, 0.0)
    samples = 0
    with contextlib.ExitStack() as stack:
        writers = {}
        for (s, e), path in paths.items():
            schema = predictions_schema(info.hashes[VECTORS.name], e)  # evaluate checks the fingerprint
            sink = stack.enter_context(open_atomic(path, "wb"))
            writers[s, e] = stack.enter_context(pq.ParquetWriter(sink, schema, compression="zstd"))
        for item in iter_batches(info, batch_size, cfg.future_steps, cfg.layout):
            for s, pred in predictor.predict_batch(item.batch, selectors, "raw").items():
                writers[s, "raw"].write_table(prediction_table(to_world_frame(pred, item.frames), item.ids, s))
                goal = to_world_frame(end_at_goals(pred), item.frames)
                writers[s, "goal"].write_table(prediction_table(goal, item.ids, s))
                seconds[s] += pred.select_s
            samples += item.batch.num_samples
    return {s: {"path": str(paths[s, "goal"]), "raw_path": str(paths[s, "raw"]),
                "ms_per_sample": 1000.0 * seconds[s] / max(samples, 1)} for s in selectors}  # fmt: skip


def _label(entry: dict[str, Any]) -> str:
    """A sweep entry's selector label; the online-budget optimiser's names its budget."""
    label = entry["selector"].label
    return f"{label[:-1]}, {entry['selector'].search_budget.max_evals} evals)" if entry.get("online") else label


def _row(name: str, entry: dict[str, Any], report: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"method": name, "selector": _label(entry), **report["k6"], **extra}
    if "raw_endpoint" in report:  # the same predictions ending at the completion's own last point
        row["MR_raw_endpoint"] = report["raw_endpoint"]["MR"]
        row["minFDE_raw_endpoint"] = report["raw_endpoint"]["minFDE"]
    if "expected" in report:
        row["expected_MR"] = report["expected"]["k6"]["expected_MR"]
        row["expected_minFDE"] = report["expected"]["k6"]["expected_minFDE"]
    return row


_HEAD_NOTES = {"confidence": "", "heatmap": ", heads chosen on the heatmap",
               "refined": ", heads chosen on the heatmap, as the start of the optimiser's local search"}  # fmt: skip


def summary_rows(sweep: list[dict[str, Any]], decoder: str = "regress") -> list[dict[str, Any]]:
    """The table: NMS at its best threshold for minFDE and for MR, the optimiser per objective, setpred (its
    decoder named unless it is the paper's regressor)."""
    decoder_note = "" if decoder == "regress" else f", {decoder} decoder"
    nms = [r for r in sweep if r["name"] == "nms"]
    rows = []
    for metric, title in (("minFDE", "NMS (threshold best for minFDE)"), ("MR", "NMS (threshold best for MR)")):
        if nms:
            best = min(nms, key=lambda r: (r["k6"][metric], r["threshold_m"]))
            rows.append(_row(title, best, best, {"ms_per_sample": best["ms_per_sample"]}))
    titles = {0.0: "optimisation (minFDE objective)", 1.0: "optimisation (MR objective)"}
    for r in sweep:
        if r["name"] == "optimize":
            mr_weight = r["selector"].objective.mr_weight
            title = titles.get(mr_weight, f"optimisation (mr_weight {mr_weight:g})")
            if r.get("online"):
                title = f"{title[:-1]}, online budget: {r['selector'].search_budget.max_evals:,} evaluations)"
            rows.append(_row(title, r, r, {"ms_per_sample": r["ms_per_sample"]}))
        elif r["name"] == "setpred":
            title = f"goal set predictor (online{decoder_note})" + _HEAD_NOTES[r["selector"].head_choice]
            rows.append(_row(title, r, r, {"ms_per_sample": r["ms_per_sample"]}))
    return rows


def _fmt(value: Any, percent: bool = False) -> str:
    if not isinstance(value, int | float) or not math.isfinite(value):
        return "-"
    return f"{100 * value:.1f}%" if percent else f"{value:.2f}"


def markdown(rows: list[dict[str, Any]], title: str) -> str:
    """The Markdown table of `summary_rows` (expected, raw-endpoint and Argoverse 1 columns only when the rows
    carry them)."""
    truth = any("expected_MR" in r for r in rows)
    raw = any("MR_raw_endpoint" in r for r in rows)
    av1 = any("p-minFDE" in r for r in rows)
    head = ["goal selection", "selector", "minADE", "minFDE", "MR", "MR (all samples)"]
    head += ["E[MR]", "E[minFDE]"] if truth else []
    head += ["MR (raw endpoint)", "minFDE (raw endpoint)"] if raw else []
    head += ["p-minADE", "p-minFDE", "p-MR", "DAC"] if av1 else []
    lines = [f"## {title}", "", "| " + " | ".join([*head, "ms/sample"]) + " |", "|" + "---|" * (len(head) + 1)]
    for r in rows:
        cells = [r["method"], r["selector"], _fmt(r["minADE"]), _fmt(r["minFDE"]), _fmt(r["MR"], True)]
        cells.append(_fmt(r.get("MR_all_samples"), True))
        if truth:
            cells += [_fmt(r.get("expected_MR"), True), _fmt(r.get("expected_minFDE"))]
        if raw:
            cells += [_fmt(r.get("MR_raw_endpoint"), True), _fmt(r.get("minFDE_raw_endpoint"))]
        if av1:
            cells += [_fmt(r.get("p-minADE")), _fmt(r.get("p-minFDE")), _fmt(r.get("p-MR"), True)]
            cells.append(_fmt(r.get("DAC"), True))
        lines.append("| " + " | ".join([*cells, f"{r['ms_per_sample']:.1f}"]) + " |")
    return "\n".join(lines) + "\n"


def dac_line(payload: dict[str, Any]) -> str:
    """The line under the table saying why the DAC column is empty (Argoverse 1 without rasters), else ''."""
    note = str(payload.get("DAC_note", ""))
    return f"\nDAC: {note}.\n" if note.startswith("not available") else ""


def refuse_skipped_targets(data_dir: Path) -> None:
    """StageError (before any prediction) when preprocess skipped targets: they are missing predictions of every
    method (counted in MR_all_samples), so the table is only written with `allow_missing`."""
    skipped = skipped_targets(WorkDir(data_dir).vectors)
    if skipped.count:
        raise StageError(
            f"{skipped.count} target(s) were skipped by preprocess ({WorkDir(data_dir).vectors}/_errors.jsonl: "
            f"{', '.join(skipped.examples)}) and have no prediction; pass --allow-missing to run the ablation "
            "anyway, counting each as a miss in MR_all_samples"
        )


def run_ablation(
    data_dir: Path,
    checkpoint: Path,
    out_dir: Path,
    config: AblationConfig,
    truth: Path | None = None,
    *,
    allow_missing: bool = False,
) -> dict[str, Any]:
    """Write OUT/predictions/*.parquet, OUT/ablation.json and OUT/ablation.md; return the JSON payload.

    ms_per_sample: goal selection + completion per sample (stage 1 excluded: it is shared). StageError on
    an unusable checkpoint or dataset, an output folder inside a stage folder, a truth file of other samples
    and (unless `allow_missing`) when preprocess skipped targets (all before any prediction). Samples a selector
    leaves without a prediction (no goal candidates) are always counted as misses in MR_all_samples.
    """
    check_output_path(out_dir)
    if not allow_missing:
        refuse_skipped_targets(data_dir)
    if truth is not None:
        gt = load_ground_truth(WorkDir(data_dir).vectors)
        read_truth(Path(truth), gt, np.arange(len(gt.sample_ids)))
    spacing = lattice_spacing_m(Path(data_dir))  # the cell: the optimiser's sub-goals and the heatmap's cut-off
    predictor = Predictor.load(checkpoint, resolve_device(config.device), cell_cutoff(MIN_PROB, spacing))
    config = replace(config, objective=config.objective.on_lattice(spacing))
    selectors = ablation_selectors(config, predictor.setpred is not None)
    online = online_selector(config)
    out_dir = Path(out_dir)
    written = write_predictions(predictor, data_dir, out_dir, selectors, config.batch_size, online)
    sweep = []
    for s in selectors:
        report = evaluate(WorkDir(data_dir).vectors, Path(written[s]["path"]), truth, allow_missing=True)
        raw = evaluate(WorkDir(data_dir).vectors, Path(written[s]["raw_path"]), None, allow_missing=True)
        report["raw_endpoint"] = raw["k6"]
        sweep.append({"name": s.name, "selector": s, "threshold_m": s.nms_threshold_m, "online": s == online,
                      **written[s], **report})  # fmt: skip
    rows = summary_rows(sweep, predictor.setpred.config.decoder if predictor.setpred is not None else "regress")
    payload = {
        "data_dir": str(data_dir), "checkpoint": str(checkpoint), "truth": str(truth) if truth else None,
        "config": config_dict(config), "rows": rows,
        "sweep": [{**r, "selector": _label(r)} for r in sweep],
    }  # fmt: skip
    if sweep and "DAC_note" in sweep[0]:
        payload["DAC_note"] = sweep[0]["DAC_note"]
    write_json_atomic(out_dir / "ablation.json", payload)
    with open_atomic(out_dir / "ablation.md", "w") as handle:
        handle.write(markdown(rows, f"Goal selection on {data_dir} (K = {config.objective.k})"))
        handle.write(dac_line(payload))
    return payload
