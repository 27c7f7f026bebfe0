"""`dtnt ablation`: the paper's Table 5 (goal selection) on one dataset, every method on the same heatmaps.

One stage-1 pass per batch feeds every selector: NMS at each threshold of a sweep, the offline optimiser with
the minFDE objective (mr_weight 0) and with the MR objective (mr_weight 1), and the set predictor when the
checkpoint has one (its head chosen by confidence, on the heatmap, and on the heatmap then refined), and the
MR-objective optimiser at an online budget (ONLINE_EVALS evaluations, deterministic).
Each selector's predictions are written to OUT/predictions/<name>.parquet and scored by
`evaluation.evaluate.evaluate` (K = 6; with --truth also the expected MR / minFDE over the true future
distribution). As in the paper, NMS is reported at its best threshold for each metric (minFDE and MR).
OUT/ablation.json holds every row and the whole sweep; OUT/ablation.md the table.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate
from dtnt_pipeline.goals.spacing import goal_spacing_m
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.io.atomic import open_atomic, write_json_atomic
from dtnt_pipeline.io.fingerprint import with_fingerprint
from dtnt_pipeline.optimize.bounds import check_optimizer_bounds
from dtnt_pipeline.optimize.settings import DEFAULT_SETTINGS, OptimizerSettings
from dtnt_pipeline.predict.run import Predictor, iter_batches, open_data, prediction_table, to_world_frame
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.runtime.device import resolve_device
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.workdir import VECTORS, WorkDir

MAX_NMS_THRESHOLDS = 32  # docs/bounds.md
ONLINE_EVALS = 6000  # the optimiser's row at an online budget: ~2.5 ms per sample on one core, deterministic


@dataclass(frozen=True)
class AblationConfig:
    """Sweep and budgets: NMS thresholds (metres); the optimiser's settings (k, budget, seed; its mr_weight is
    swept over 0 and 1)."""

    nms_thresholds_m: tuple[float, ...] = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
    optimizer: OptimizerSettings = DEFAULT_SETTINGS
    batch_size: int = 64
    device: str = "auto"


def check_ablation_bounds(config: AblationConfig) -> None:
    """StageError, before any work, for a sweep above MAX_NMS_THRESHOLDS thresholds (each is one more
    predictions file and one more pass over the split) or optimiser settings above their bounds."""
    if len(config.nms_thresholds_m) > MAX_NMS_THRESHOLDS:
        raise StageError(
            f"--nms-thresholds-m gives {len(config.nms_thresholds_m)} thresholds, above the limit of "
            f"{MAX_NMS_THRESHOLDS} (each one writes a predictions file and evaluates it): sweep fewer"
        )
    check_optimizer_bounds(config.optimizer, "dtnt ablation")


def ablation_selectors(config: AblationConfig, has_setpred: bool) -> list[Selector]:
    """NMS at every threshold, the optimiser with both objectives, and the set predictor if there is one."""
    opt = config.optimizer
    selectors = [Selector("nms", k=opt.k, nms_threshold_m=t) for t in config.nms_thresholds_m]
    budget = {f.name: getattr(opt, f.name) for f in fields(OptimizerSettings) if f.name != "mr_weight"}
    selectors += [Selector("optimize", mr_weight=w, **budget) for w in (0.0, 1.0)]
    selectors.append(online_selector(config))
    setpred = [Selector("setpred", k=opt.k, head_choice=how) for how in ("confidence", "heatmap", "refined")]
    return selectors + (setpred if has_setpred else [])


def online_selector(config: AblationConfig) -> Selector:
    """The MR-objective optimiser at an online budget: ONLINE_EVALS evaluations, no time limit (deterministic)."""
    budget: dict[str, Any] = {f.name: getattr(config.optimizer, f.name) for f in fields(OptimizerSettings)}
    online: dict[str, Any] = {**budget, "mr_weight": 1.0, "time_ms": None, "max_evals": ONLINE_EVALS}
    return Selector("optimize", **online)


def _file_name(selector: Selector, online: bool = False) -> str:
    if selector.name == "nms":
        return f"nms-{selector.nms_threshold_m:g}m.parquet"
    if selector.name == "optimize":
        return f"optimize-mr{selector.mr_weight:g}{f'-evals{selector.max_evals}' if online else ''}.parquet"
    return "setpred.parquet" if selector.head_choice == "confidence" else f"setpred-{selector.head_choice}.parquet"


def write_predictions(
    predictor: Predictor, data_dir: Path, out_dir: Path, selectors: list[Selector], batch_size: int,
    online: Selector | None = None,
) -> dict[Selector, dict[str, Any]]:  # fmt: skip
    """One pass over DATA writing each selector's predictions file; per selector {path, ms_per_sample}.
    online: the optimiser at its online budget (its file is named with the budget)."""
    info = open_data(predictor, data_dir)
    cfg = predictor.stage1.config
    paths = {s: WorkDir(out_dir).predictions / _file_name(s, s == online) for s in selectors}
    paths[selectors[0]].parent.mkdir(parents=True, exist_ok=True)
    seconds = dict.fromkeys(selectors, 0.0)
    samples = 0
    with contextlib.ExitStack() as stack:
        writers = {}
        schema = with_fingerprint(P.ARROW_SCHEMA, info.hashes[VECTORS.name])  # evaluate checks it
        for s, path in paths.items():
            sink = stack.enter_context(open_atomic(path, "wb"))
            writers[s] = stack.enter_context(pq.ParquetWriter(sink, schema, compression="zstd"))
        for item in iter_batches(info, batch_size, cfg.future_steps, cfg.layout):
            for s, pred in predictor.predict_batch(item.batch, selectors).items():
                writers[s].write_table(prediction_table(to_world_frame(pred, item.frames), item.ids, s))
                seconds[s] += pred.select_s
            samples += item.batch.num_samples
    return {s: {"path": str(paths[s]), "ms_per_sample": 1000.0 * seconds[s] / max(samples, 1)} for s in selectors}


def _label(entry: dict[str, Any]) -> str:
    """A sweep entry's selector label; the online-budget optimiser's names its budget."""
    label = entry["selector"].label
    return f"{label[:-1]}, {entry['selector'].max_evals} evals)" if entry.get("online") else label


def _row(name: str, entry: dict[str, Any], report: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"method": name, "selector": _label(entry), **report["k6"], **extra}
    if "expected" in report:
        row["expected_MR"] = report["expected"]["k6"]["expected_MR"]
        row["expected_minFDE"] = report["expected"]["k6"]["expected_minFDE"]
    return row


_HEAD_NOTES = {"confidence": "", "heatmap": ", heads chosen on the heatmap",
               "refined": ", heads chosen on the heatmap, refined by the optimiser's local moves"}  # fmt: skip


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
            title = titles.get(r["selector"].mr_weight, f"optimisation (mr_weight {r['selector'].mr_weight:g})")
            if r.get("online"):
                title = f"{title[:-1]}, online budget: {r['selector'].max_evals:,} evaluations)"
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
    """The Markdown table of `summary_rows` (expected columns only when the rows carry them)."""
    truth = any("expected_MR" in r for r in rows)
    head = ["goal selection", "selector", "minADE", "minFDE", "MR", "MR (all samples)"]
    head += ["E[MR]", "E[minFDE]"] if truth else []
    lines = [f"## {title}", "", "| " + " | ".join([*head, "ms/sample"]) + " |", "|" + "---|" * (len(head) + 1)]
    for r in rows:
        cells = [r["method"], r["selector"], _fmt(r["minADE"]), _fmt(r["minFDE"]), _fmt(r["MR"], True)]
        cells.append(_fmt(r.get("MR_all_samples"), True))
        if truth:
            cells += [_fmt(r.get("expected_MR"), True), _fmt(r.get("expected_minFDE"))]
        lines.append("| " + " | ".join([*cells, f"{r['ms_per_sample']:.1f}"]) + " |")
    return "\n".join(lines) + "\n"


def run_ablation(
    data_dir: Path, checkpoint: Path, out_dir: Path, config: AblationConfig, truth: Path | None = None
) -> dict[str, Any]:
    """Write OUT/predictions/*.parquet, OUT/ablation.json and OUT/ablation.md; return the JSON payload.

    ms_per_sample: goal selection + completion per sample (stage 1 excluded: it is shared). StageError on
    an unusable checkpoint or dataset.
    """
    check_ablation_bounds(config)
    predictor = Predictor.load(checkpoint, resolve_device(config.device))
    spacing = goal_spacing_m(Path(data_dir))
    selectors = [replace(s, cell_size_m=spacing) for s in ablation_selectors(config, predictor.setpred is not None)]
    online = replace(online_selector(config), cell_size_m=spacing)
    out_dir = Path(out_dir)
    written = write_predictions(predictor, data_dir, out_dir, selectors, config.batch_size, online)
    sweep = []
    for s in selectors:
        report = evaluate(WorkDir(data_dir).vectors, Path(written[s]["path"]), truth, allow_missing=True)
        sweep.append({"name": s.name, "selector": s, "threshold_m": s.nms_threshold_m, "online": s == online,
                      **written[s], **report})  # fmt: skip
    rows = summary_rows(sweep, predictor.setpred.config.decoder if predictor.setpred is not None else "regress")
    payload = {
        "data_dir": str(data_dir), "checkpoint": str(checkpoint), "truth": str(truth) if truth else None,
        "config": config_dict(config), "rows": rows,
        "sweep": [{**r, "selector": _label(r)} for r in sweep],
    }  # fmt: skip
    write_json_atomic(out_dir / "ablation.json", payload)
    with open_atomic(out_dir / "ablation.md", "w") as handle:
        handle.write(markdown(rows, f"Goal selection on {data_dir} (K = {config.optimizer.k})"))
    return payload
