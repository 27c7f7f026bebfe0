"""The set predictor's learning curve (issue 25 part 1): miss rate against training-set size, on fixed heatmaps.

    python -m bench.experiments.learning_curve --out OUT [--sizes 2500,5000,10000,20000,40000] [--val 1000]
        [--stage1-epochs 16] [--setpred-epochs 6] [--device cpu] [--workers 2]

One `dtnt synth` train set of the largest size (the harder synth: `dtnt synth`'s defaults, rare intents included)
and one validation set (another seed); each training size is a prefix of the largest (scenarios 1..n of the same
run: only the amount of data varies, never which scenarios come first). One stage 1, trained on the largest; per
size the set predictor of the paper's design (defaults: neighbourhood labels, 12 heads; confidence head choice, no
search at inference) trained on that prefix's heatmaps. On the one validation set, from the same stage 1:
`dtnt ablation` with the stage-1 checkpoint for NMS (best threshold), the MR-objective optimiser at 100 ms and at
6,000 evaluations (a true cap), and per size `dtnt predict` with the paper's head choice and with
`--head-choice refined` (the optimiser's local search seeded by the network), each scored by `dtnt evaluate
--truth` (MR, E[MR] over the truth draws, minFDE).

Writes OUT/learning_curve.md (one row per size, the baselines and the fit), OUT/learning_curve.json and
OUT/learning_curve.png (MR against training size, log x, the optimiser's line and its 1.1x band). The fit:
ratio = MR(set predictor) / MR(optimiser, 100 ms) = a + b ln(n), least squares over the sizes; where b < 0 it
crosses 1.1 at n = exp((1.1 - a) / b) (Argoverse 1 has 205,942 training sequences). Every step resumes: a stage
whose output is complete is skipped, the stage runner skips committed shards, an interrupted training resumes
from its last epoch checkpoint. Runs the `dtnt` commands in this process (no start-up cost per command).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

SIZES = (2500, 5000, 10000, 20000, 40000)
ARGOVERSE1_TRAIN = 205_942
TARGET_RATIO = 1.1


def dtnt(*args: str) -> None:
    """Run one `dtnt` command in this process; RuntimeError when it fails."""
    from dtnt_pipeline.cli import main

    print("+ dtnt " + " ".join(args), flush=True)
    start = time.perf_counter()
    try:
        main.main(args=list(args), prog_name="dtnt", standalone_mode=False)
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise RuntimeError(f"dtnt {args[0]} failed (exit {exc.code})") from exc
    print(f"  ({args[0]}: {time.perf_counter() - start:.1f} s)", flush=True)


def _complete(stage_dir: Path) -> bool:
    from dtnt_pipeline.io.naming import MANIFEST_FILE

    manifest = stage_dir / MANIFEST_FILE
    return manifest.exists() and bool(json.loads(manifest.read_text()).get("complete", True))


def synth(out: Path, scenarios: int, seed: int, workers: int, futures: int = 256) -> None:
    """`dtnt synth` Argoverse 1 (skipped when out/synth.json says complete for that many scenarios)."""
    done = out / "synth.json"
    if done.exists() and json.loads(done.read_text()).get("complete") and _scenarios(done) == scenarios:
        return
    dtnt("synth", "--format", "argoverse1", "--scenarios", str(scenarios), "--seed", str(seed), "--out", str(out),
         "--futures", str(futures), "--workers", str(workers), "--overwrite")  # fmt: skip


def _scenarios(synth_json: Path) -> int:
    return int(json.loads(synth_json.read_text()).get("scenarios", -1))


def prefix_inputs(synth_dir: Path, dest: Path, n: int) -> Path:
    """dest/ with links to scenarios 1..n of a synth run (its files are named <index + 1>.csv)."""
    dest.mkdir(parents=True, exist_ok=True)
    for i in range(1, n + 1):
        link = dest / f"{i}.csv"
        if not link.exists():
            os.symlink((synth_dir / "data" / f"{i}.csv").resolve(), link)
    return dest


def work_dir(inputs: Path, maps: Path, work: Path, workers: int) -> Path:
    """preprocess + sample-goals into `work` (each skipped when complete; the runner resumes shards)."""
    from dtnt_pipeline.workdir import WorkDir

    if not _complete(WorkDir(work).vectors):
        dtnt("preprocess", "--format", "argoverse1", "--input", str(inputs), "--map-dir", str(maps), "--data",
             str(work), "--workers", str(workers))  # fmt: skip
    if not _complete(WorkDir(work).goals):
        dtnt("sample-goals", "--data", str(work), "--workers", str(workers))
    return work


def heatmaps(work: Path, stage1: Path, device: str, workers: int, max_evals: int) -> None:
    """`dtnt pseudo-label` (the heatmaps the set predictor trains on; its offline labels at an evaluation cap)."""
    from dtnt_pipeline.workdir import WorkDir

    if not _complete(WorkDir(work).pseudo_labels):
        dtnt("pseudo-label", "--data", str(work), "--checkpoint", str(stage1), "--max-evals", str(max_evals),
             "--device", device, "--workers", str(workers))  # fmt: skip


def train(command: str, out: Path, args: list[str]) -> Path:
    """train-stage1 / train-setpred into `out`: skipped when out/model.pt exists, resumed from its epoch checkpoints."""
    model = out / "model.pt"
    if model.exists():
        return model
    resume = ["--resume"] if (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir()) else []
    dtnt(command, "--out", str(out), *args, *resume)
    return model


def scored(val: Path, checkpoint: Path, truth: Path, out: Path, device: str, head_choice: str) -> dict[str, Any]:
    """`dtnt predict` (setpred, the given head choice) and `dtnt evaluate --truth`: the K=6 figures."""
    predictions, report = out / f"{head_choice}.parquet", out / f"{head_choice}.json"
    if not report.exists():
        if not predictions.exists():
            dtnt("predict", "--data", str(val), "--checkpoint", str(checkpoint), "--out", str(predictions),
                 "--selector", "setpred", "--head-choice", head_choice, "--device", device)  # fmt: skip
        dtnt("evaluate", "--data", str(val), "--predictions", str(predictions), "--truth", str(truth), "--out",
             str(report), "--allow-missing")  # fmt: skip
    data = json.loads(report.read_text())
    return _figures(data["k6"], data.get("expected", {}).get("k6", {}))


def _figures(k6: dict[str, Any], expected: dict[str, Any]) -> dict[str, Any]:
    return {"MR": k6["MR"], "minFDE": k6["minFDE"], "E[MR]": expected.get("expected_MR")}


def baselines(val: Path, stage1: Path, truth: Path, out: Path, device: str, time_ms: float) -> dict[str, Any]:
    """NMS (best threshold for MR) and the MR-objective optimiser at time_ms and at 6,000 evaluations, from
    `dtnt ablation` with the stage-1 checkpoint on the validation heatmaps."""
    result = out / "ablation.json"
    if not result.exists():
        dtnt("ablation", "--data", str(val), "--checkpoint", str(stage1), "--out", str(out), "--truth", str(truth),
             "--time-ms", f"{time_ms:g}", "--device", device)  # fmt: skip
    rows = {r["method"]: r for r in json.loads(result.read_text())["rows"]}
    pick = {"NMS (best MR threshold)": "NMS (threshold best for MR)",
            f"optimiser, {time_ms:g} ms": "optimisation (MR objective)"}  # fmt: skip
    online = next(m for m in rows if m.startswith("optimisation (MR objective, online budget"))
    pick["optimiser, 6,000 evaluations"] = online
    return {name: {"MR": rows[m]["MR"], "minFDE": rows[m]["minFDE"], "E[MR]": rows[m].get("expected_MR")}
            for name, m in pick.items()}  # fmt: skip


def fit_crossing(sizes: list[int], ratios: list[float]) -> dict[str, Any]:
    """ratio = a + b ln(n) by least squares; where b < 0, the n at which it reaches TARGET_RATIO."""
    if len(sizes) < 2:
        return {"fit": "ratio = a + b ln(n)", "a": None, "b": None, "crossing_n": None, "note": "one size: no fit"}
    xs = [math.log(n) for n in sizes]
    mx, my = sum(xs) / len(xs), sum(ratios) / len(ratios)
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ratios, strict=True)) / sxx
    a = my - b * mx
    if b >= 0:
        return {"fit": "ratio = a + b ln(n)", "a": a, "b": b, "crossing_n": None,
                "note": "the ratio does not fall with data: no crossing"}  # fmt: skip
    crossing = math.exp((TARGET_RATIO - a) / b)
    where = "beyond" if crossing > ARGOVERSE1_TRAIN else "within"
    return {"fit": "ratio = a + b ln(n)", "a": a, "b": b, "crossing_n": crossing,
            "note": f"{where} Argoverse 1's {ARGOVERSE1_TRAIN:,} training sequences"}  # fmt: skip


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def markdown(rows: list[dict[str, Any]], base: dict[str, Any], fit: dict[str, Any], reference: str) -> str:
    """The table: one row per training size, then the baselines and the fit."""
    lines = ["## Learning curve: the set predictor (paper's design) against training size", "",
             f"Ratio: MR of the set predictor / MR of the {reference}; target {TARGET_RATIO}x.", "",
             "| training scenarios | set predictor MR | E[MR] | minFDE | ratio | refined MR | E[MR] | minFDE | ratio |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        s, f = r["setpred"], r["refined"]
        lines.append(f"| {r['size']:,} | {_pct(s['MR'])} | {_pct(s['E[MR]'])} | {s['minFDE']:.2f} m | "
                     f"{r['ratio']:.2f}x | {_pct(f['MR'])} | {_pct(f['E[MR]'])} | {f['minFDE']:.2f} m | "
                     f"{r['refined_ratio']:.2f}x |")  # fmt: skip
    lines += ["", "| baseline (same validation heatmaps) | MR | E[MR] | minFDE |", "|---|---|---|---|"]
    lines += [f"| {name} | {_pct(v['MR'])} | {_pct(v['E[MR]'])} | {v['minFDE']:.2f} m |" for name, v in base.items()]
    if fit["b"] is None:
        lines += ["", f"Fit: {fit['note']}."]
    else:
        cross = "none" if fit["crossing_n"] is None else f"n = {fit['crossing_n']:,.0f}"
        lines += ["", f"Fit: {fit['fit']}, a = {fit['a']:.3f}, b = {fit['b']:.4f} (least squares over the sizes); "
                      f"ratio {TARGET_RATIO}x at {cross} ({fit['note']})."]  # fmt: skip
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], base: dict[str, Any], reference: str, path: Path) -> None:
    """MR against training size (log x): the set predictor, refined, the baselines and the 1.1x band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = [r["size"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(sizes, [100 * r["setpred"]["MR"] for r in rows], "o-", label="set predictor (paper's design)")
    ax.plot(sizes, [100 * r["refined"]["MR"] for r in rows], "s--", label="refined (optimiser seeded by the network)")
    opt = 100 * base[reference]["MR"]
    lo, hi = min(sizes) / 1.5, max(sizes) * 1.5
    ax.fill_between([lo, hi], opt, TARGET_RATIO * opt, color="tab:green", alpha=0.2, label=f"{reference} to 1.1x")
    ax.axhline(opt, color="tab:green", label=reference)
    for name, style in (("optimiser, 6,000 evaluations", ":"), ("NMS (best MR threshold)", "-.")):
        ax.axhline(100 * base[name]["MR"], color="grey", linestyle=style, label=name)
    ax.set(xscale="log", xlim=(lo, hi), xlabel="training scenarios", ylabel="MR (%)",
           title="Set predictor against training size (same stage 1, same validation heatmaps)")  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The whole curve (see the module docstring); returns the JSON payload."""
    out, sizes = Path(args.out), sorted(args.sizes)
    dev = args.device
    synth(out / "synth_train", sizes[-1], args.train_seed, args.workers, args.train_futures)
    synth(out / "synth_val", args.val, args.val_seed, args.workers)
    val = work_dir(out / "synth_val" / "data", out / "synth_val" / "map_files", out / "val", args.workers)
    works = {n: work_dir(prefix_inputs(out / "synth_train", out / f"train_{n}" / "input", n),
                         out / "synth_train" / "map_files", out / f"train_{n}" / "work", args.workers)
             for n in sizes}  # fmt: skip
    hidden = ["--hidden", str(args.hidden)] if args.hidden else []
    stage1_args = ["--data", str(works[sizes[-1]]), "--val-data", str(val), "--epochs", str(args.stage1_epochs),
                   "--device", dev, "--seed", "0", *hidden]  # fmt: skip
    stage1 = train("train-stage1", out / "stage1", stage1_args)
    for work in (val, *works.values()):
        heatmaps(work, stage1, dev, args.workers, args.pseudo_max_evals)
    truth = out / "synth_val" / "truth.parquet"
    base = baselines(val, stage1, truth, out / "baselines", dev, args.time_ms)
    reference = f"optimiser, {args.time_ms:g} ms"
    rows = []
    for n in sizes:
        model = train("train-setpred", out / f"setpred_{n}", [
            "--data", str(works[n]), "--val-data", str(val), "--checkpoint", str(stage1), "--epochs",
            str(args.setpred_epochs), "--device", dev, "--seed", "0", *hidden])  # fmt: skip
        s = scored(val, model, truth, out / f"eval_{n}", dev, "confidence")
        f = scored(val, model, truth, out / f"eval_{n}", dev, "refined")
        opt = base[reference]["MR"]
        rows.append({"size": n, "setpred": s, "refined": f, "ratio": s["MR"] / opt if opt else math.inf,
                     "refined_ratio": f["MR"] / opt if opt else math.inf})  # fmt: skip
    fit = fit_crossing([r["size"] for r in rows], [r["ratio"] for r in rows])
    payload = {"sizes": sizes, "val": args.val, "rows": rows, "baselines": base, "fit": fit, "reference": reference}
    (out / "learning_curve.json").write_text(json.dumps(payload, indent=2))
    (out / "learning_curve.md").write_text(markdown(rows, base, fit, reference))
    figure(rows, base, reference, out / "learning_curve.png")
    print((out / "learning_curve.md").read_text())
    return payload


def parse(argv: list[str]) -> argparse.Namespace:
    """The options (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="Output directory (resumable).")
    p.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",") if x.strip()], default=list(SIZES),
                   help="Comma-separated training sizes (prefixes of the largest).")  # fmt: skip
    p.add_argument("--val", type=int, default=1000, help="Validation scenarios.")
    p.add_argument("--stage1-epochs", type=int, default=16, help="Stage-1 epochs (train-stage1's default).")
    p.add_argument("--setpred-epochs", type=int, default=6, help="Set-predictor epochs (train-setpred's default).")
    p.add_argument("--hidden", type=int, default=0, help="Hidden width of both models (0: the commands' defaults).")
    p.add_argument("--time-ms", type=float, default=100.0, help="The reference optimiser's budget per sample.")
    p.add_argument("--pseudo-max-evals", type=int, default=6000,
                   help="pseudo-label's evaluation cap (the default labels do not use its offline sets).")  # fmt: skip
    p.add_argument("--device", default="cpu", help="--device of every command (cpu, cuda, auto).")
    p.add_argument("--workers", type=int, default=1, help="--workers of the data stages.")
    p.add_argument("--train-seed", type=int, default=25, help="dtnt synth seed of the training set.")
    p.add_argument("--val-seed", type=int, default=26, help="dtnt synth seed of the validation set.")
    p.add_argument("--train-futures", type=int, default=256,
                   help="Truth draws per training scenario (unused by training; fewer synthesise faster).")  # fmt: skip
    args = p.parse_args(argv)
    if not args.sizes or min(args.sizes) < 1 or args.val < 1:
        p.error("--sizes and --val must be positive")
    return args


if __name__ == "__main__":
    run(parse(sys.argv[1:]))
