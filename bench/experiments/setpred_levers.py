"""The set predictor's levers against the paper's design, on one training set (issue 25 part 2).

    python -m bench.experiments.setpred_levers --train WORK --val VAL_WORK --stage1 STAGE1/model.pt
        --truth SYNTH_VAL/truth.parquet --out OUT [--levers paper,schedule,...] [--baselines ABLATION.json]
        [--epochs 6] [--device cpu]

Per lever (LEVERS: train-setpred options on top of the defaults, i.e. the paper's design; every one keeps the
paper's inference: the most confident head, no search) `dtnt train-setpred` into OUT/<lever>/ and, on the
validation set, `dtnt predict --selector setpred --head-choice confidence` and `dtnt evaluate --truth
--allow-missing` (bench/experiments/learning_curve.py `scored`): MR, E[MR] over the truth draws, minFDE. The
baselines (NMS best for MR, the optimiser at 100 ms and at 6,000 evaluations) come from an existing `dtnt
ablation` run (--baselines, e.g. a learning curve's baselines/ablation.json) or from one run here into
OUT/baselines/ with the stage-1 checkpoint. Writes OUT/levers.md (the table, with each lever's MR over the
optimiser's) and OUT/levers.json; every step resumes (a trained lever or a scored one is not redone).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from bench.experiments.learning_curve import baselines, scored, train

# name -> train-setpred options on top of the defaults (docs/setpred_vs_authors.md)
LEVERS: dict[str, list[str]] = {
    "paper": [],
    "schedule": ["--lr-step", "2"],
    "loss_weight": ["--set-loss-weight", "0.1667"],
    "best_labels": ["--label-source", "best"],
    "offline_labels": ["--label-source", "offline"],
    "authors_search": ["--label-search", "independent", "--label-step-decay", "0.9"],
    "authors_inputs": ["--coord-scale-m", "1", "--log-prob-scale", "1"],
    "heads6": ["--heads", "6"],
    "soft_heads": ["--head-temperature", "0.02"],
    "soft_heads_weight": ["--head-temperature", "0.02", "--set-loss-weight", "0.1667"],
    "coverage": ["--confidence", "coverage"],
    "combined_coverage": ["--label-source", "best", "--lr-step", "2", "--set-loss-weight", "0.1667",
                          "--head-temperature", "0.02", "--confidence", "coverage"],
    "authors_coverage": ["--heads", "6", "--coord-scale-m", "1", "--log-prob-scale", "1", "--label-search",
                         "independent", "--label-step-decay", "0.9", "--set-loss-weight", "0.1667", "--lr-step", "2",
                         "--label-source", "best", "--confidence", "coverage"],
    "combined": ["--label-source", "best", "--lr-step", "2", "--set-loss-weight", "0.1667", "--head-temperature",
                 "0.02"],
    "authors": ["--heads", "6", "--coord-scale-m", "1", "--log-prob-scale", "1", "--label-search", "independent",
                "--label-step-decay", "0.9", "--set-loss-weight", "0.1667", "--lr-step", "2"],
    "best_schedule": ["--label-source", "best", "--lr-step", "2"],
    "best_schedule_weight": ["--label-source", "best", "--lr-step", "2", "--set-loss-weight", "0.1667"],
}  # fmt: skip
REFERENCE = "optimiser, 100 ms"


def lever_row(name: str, args: argparse.Namespace) -> dict[str, Any]:
    """Train lever `name` (resumable) and score its confidence head choice on the validation set."""
    out = Path(args.out)
    model = train("train-setpred", out / name, [
        "--data", str(args.train), "--val-data", str(args.val), "--checkpoint", str(args.stage1), "--epochs",
        str(args.epochs), "--device", args.device, "--seed", str(args.seed), *LEVERS[name]])  # fmt: skip
    figures = scored(Path(args.val), model, Path(args.truth), out / f"eval_{name}", args.device, "confidence")
    return {"lever": name, "options": " ".join(LEVERS[name]), **figures}


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def markdown(rows: list[dict[str, Any]], base: dict[str, Any]) -> str:
    """The table: one row per lever, then the baselines."""
    opt = base[REFERENCE]["MR"]
    lines = [
        "| lever | train-setpred options | MR | E[MR] | minFDE | MR / optimiser (100 ms) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = f"{r['MR'] / opt:.2f}x" if opt else "-"
        lines.append(f"| {r['lever']} | `{r['options'] or '(defaults)'}` | {_pct(r['MR'])} | {_pct(r['E[MR]'])} | "
                     f"{r['minFDE']:.2f} m | {ratio} |")  # fmt: skip
    for name, b in base.items():
        lines.append(f"| {name} | | {_pct(b['MR'])} | {_pct(b['E[MR]'])} | {b['minFDE']:.2f} m | |")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every lever asked for, the baselines, the table (module docstring)."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.baselines:
        source = Path(args.baselines)
        if not source.is_file():  # never run the ablation into another run's folder
            raise SystemExit(f"setpred_levers: --baselines {source} does not exist (leave it out to run the ablation)")
        base = baselines(Path(args.val), Path(args.stage1), Path(args.truth), source.parent, args.device, 100.0)
    else:
        base = baselines(Path(args.val), Path(args.stage1), Path(args.truth), out / "baselines", args.device, 100.0)
    rows = [lever_row(name, args) for name in args.levers]
    payload = {"rows": rows, "baselines": base, "reference": REFERENCE}
    (out / "levers.json").write_text(json.dumps(payload, indent=2))
    (out / "levers.md").write_text(markdown(rows, base))
    print((out / "levers.md").read_text())
    return payload


def parse(argv: list[str]) -> argparse.Namespace:
    """The options (module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, what in (("--train", "Training work directory (heatmaps, pseudo_labels)."),
                       ("--val", "Validation work directory (heatmaps, pseudo_labels)."),
                       ("--stage1", "The stage-1 model.pt of the heatmaps."),
                       ("--truth", "The validation set's truth.parquet (dtnt synth)."),
                       ("--out", "Output directory (resumable).")):  # fmt: skip
        p.add_argument(name, required=True, help=what)
    p.add_argument("--levers", type=lambda s: [x for x in s.split(",") if x], default=list(LEVERS),
                   help=f"Comma-separated levers among {', '.join(LEVERS)}.")  # fmt: skip
    p.add_argument("--baselines", default=None, help="An existing `dtnt ablation` ablation.json (its folder).")
    p.add_argument("--epochs", type=int, default=6, help="train-setpred --epochs.")
    p.add_argument("--seed", type=int, default=0, help="train-setpred --seed.")
    p.add_argument("--device", default="cpu", help="--device of every command.")
    args = p.parse_args(argv)
    unknown = [x for x in args.levers if x not in LEVERS]
    if unknown:
        p.error(f"unknown levers {unknown}; known: {list(LEVERS)}")
    return args


if __name__ == "__main__":
    run(parse(sys.argv[1:]))
