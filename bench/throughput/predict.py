"""Online prediction speed: latency per sample at batch 1 on one core, throughput at batch 64.

Usage: python -m bench.throughput.predict [--real-samples ../shared/real_samples] [--repeat 3]
       [--train-epochs 8] [--threads 1]

Preprocesses the 43 real Argoverse 1 samples (and their dense goals) into a temporary directory, builds a
paper-size stage 1 (hidden 128) -- untrained, and trained for --train-epochs on these samples so that lane
filtering keeps few lanes, as a trained model does -- and a paper-size goal set predictor (12 heads, K = 6,
hidden 128, at most 512 encoded goals; its speed does not depend on its weights). Times, per sample:
collate (Arrow rows -> tensors), stage 1 (encoder + lane-filtered heatmap), goal selection (set predictor and
explained-mass probabilities, with the paper's head choice, the heatmap's, and that refined online by swaps;
NMS; the 100 ms optimiser for reference), completion of the 6 trajectories,
and the world transform. CPU-time medians over samples x repeats (time.process_time: robust to the other
jobs of a shared machine; with --threads > 1 it sums the threads). Also the heatmap statistics behind
max_goals: goals with p >= 1e-5 and the mass outside the 512 most probable, and a max_goals sweep.
Figures go to docs/bench/predict.md by hand. No samples, or a timing of no work, exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from bench.common import REPO, measured
from dtnt_pipeline.dataset.pairs import open_dataset, read_pair
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.model.batch import Stage1Batch, collate
from dtnt_pipeline.model.setpred_checkpoint import LoadedPredictor, stage1_from_payload
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.optimize.settings import Budget
from dtnt_pipeline.predict.run import BatchPrediction, Predictor, to_world_frame
from dtnt_pipeline.predict.selectors import Selector, select_goals
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess

CPU = torch.device("cpu")


def default_real_samples() -> Path:
    """The nearest shared/real_samples above this file (as tests/conftest.py finds it)."""
    here = REPO
    for base in [here, *here.parents]:
        if (base / "shared" / "real_samples").is_dir():
            return base / "shared" / "real_samples"
    return here / "shared" / "real_samples"


def build_work(real: Path, work: Path) -> None:
    """WORK/vectors + WORK/goals of the real Argoverse 1 samples."""
    av1 = real / "argoverse1"
    try:
        run_preprocess(
            PreprocessConfig(format="argoverse1", inputs=(str(av1),), map_dir=str(av1 / "map_files")),
            work,
            RunOptions(progress=False),
        )
        run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    except StageError as exc:
        raise SystemExit(f"bench: predict: {exc}") from exc


def load_rows(work: Path) -> tuple[pa.Table, pa.Table, dict[str, tuple[float, float, float]]]:
    """All samples' (vectors, goals) tables, row-aligned, and their frames."""
    shards = open_dataset(work).pairs
    pairs = [read_pair(v, g) for v, g in shards]
    vectors, goals = pa.concat_tables([v for v, _ in pairs]), pa.concat_tables([g for _, g in pairs])
    columns = [vs.SAMPLE_ID, vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD]
    meta = pa.concat_tables([pq.read_table(v, columns=columns) for v, _ in shards]).to_pydict()
    frames = dict(zip(meta[vs.SAMPLE_ID], zip(meta[vs.ORIGIN_X_M], meta[vs.ORIGIN_Y_M], meta[vs.THETA_RAD],
                                              strict=True), strict=True))  # fmt: skip
    return vectors, goals, frames


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """(fn(), CPU seconds of this process): with one torch thread, the time of one core, whatever the
    other jobs on a shared machine do (time.process_time, as bench/goals.py)."""
    start = time.process_time()
    out = fn()
    return out, time.process_time() - start


def predictor_for(stage1: Stage1Model, max_goals: int = 512) -> Predictor:
    """A Predictor with `stage1` and a paper-size set predictor (fixed seed)."""
    torch.manual_seed(0)
    setpred = GoalSetPredictor(SetPredictorConfig(max_goals=max_goals))
    return Predictor(LoadedPredictor(stage1.eval(), {}, setpred.eval(), {}), CPU)


def run_once(
    predictor: Predictor, batch_rows: tuple[pa.Table, pa.Table], frames: dict[str, Any], selector: Selector
) -> dict[str, float]:
    """Seconds of each step for one batch."""
    cfg = predictor.stage1.config
    batch, t_collate = timed(lambda: collate(*batch_rows, cfg.future_steps, cfg.layout))
    (ctx, heat), t_stage1 = timed(lambda: predictor.heatmaps(batch))
    (goals, probs), t_select = timed(lambda: select_goals(heat, selector, predictor.setpred))
    paths, t_complete = timed(lambda: predictor.complete(ctx, goals))
    pred = BatchPrediction(batch.sample_ids, paths.numpy().astype(np.float64), goals.numpy().astype(np.float64),
                           probs.numpy().astype(np.float64))  # fmt: skip
    _, t_world = timed(lambda: to_world_frame(pred, frames))
    total = t_collate + t_stage1 + t_select + t_complete + t_world
    return {"collate": t_collate, "stage1": t_stage1, "select": t_select, "complete": t_complete,
            "world": t_world, "total": total}  # fmt: skip


def latency(predictor: Predictor, rows: tuple[pa.Table, pa.Table], frames: dict[str, Any], selector: Selector,
            repeat: int) -> dict[str, float]:  # fmt: skip
    """Median milliseconds per step at batch 1 over every sample, `repeat` times."""
    vectors, goals = rows
    runs = []
    for _ in range(repeat):
        for i in range(vectors.num_rows):
            runs.append(run_once(predictor, (vectors.slice(i, 1), goals.slice(i, 1)), frames, selector))
    measured(f"predict {selector.label}, batch 1", len(runs), sum(r["total"] for r in runs))
    return {k: 1000.0 * statistics.median(r[k] for r in runs) for k in runs[0]} | {
        "total_p90": 1000.0 * float(np.percentile([r["total"] for r in runs], 90))
    }


def throughput(predictor: Predictor, rows: tuple[pa.Table, pa.Table], frames: dict[str, Any], selector: Selector,
               repeat: int, batch: int = 64) -> dict[str, float]:  # fmt: skip
    """Samples per second (CPU) of each step and in total at batch 64 (rows cycled), median of `repeat`."""
    vectors, goals = rows
    index = pa.array(np.arange(batch) % vectors.num_rows)
    batch_rows = (vectors.take(index), goals.take(index))
    run_once(predictor, batch_rows, frames, selector)  # warm-up
    runs = [run_once(predictor, batch_rows, frames, selector) for _ in range(repeat)]
    measured(f"predict {selector.label}, batch {batch}", batch * len(runs), sum(r["total"] for r in runs))
    return {k: batch / max(statistics.median(r[k] for r in runs), 1e-9) for k in runs[0]}


def heatmap_stats(predictor: Predictor, rows: tuple[pa.Table, pa.Table], max_goals: int) -> dict[str, float]:
    """Goals with p >= 1e-5 per heatmap (median, max) and the mass outside the `max_goals` most probable."""
    cfg = predictor.stage1.config
    batch: Stage1Batch = collate(*rows, cfg.future_steps, cfg.layout)
    _, heat = predictor.heatmaps(batch)
    probs = torch.where(heat.mask, heat.probs, torch.zeros_like(heat.probs))
    counts = heat.mask.sum(1).numpy()
    top = torch.sort(probs, dim=1, descending=True).values[:, :max_goals].sum(1)
    outside = (probs.sum(1) - top).numpy()
    return {"goals_median": float(np.median(counts)), "goals_max": float(counts.max()),
            "mass_outside_mean": float(outside.mean()), "mass_outside_max": float(outside.max())}  # fmt: skip


def report(name: str, predictor: Predictor, rows: tuple[pa.Table, pa.Table], frames: dict[str, Any],
           repeat: int) -> None:  # fmt: skip
    """Print the latency and throughput tables of one stage-1 model."""
    print(f"\n### {name}")
    print("heatmaps:", {k: round(v, 4) for k, v in heatmap_stats(predictor, rows, 512).items()})
    heads = [Selector("setpred", head_choice=how) for how in ("confidence", "heatmap", "refined")]
    selectors = [*heads, Selector("nms"), Selector("optimize", budget=Budget(time_ms=100.0))]
    print("| selector | batch | collate | stage 1 | selection | completion | world | total | total p90 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for sel in selectors:
        lat = latency(predictor, rows, frames, sel, repeat if sel.name != "optimize" else 1)
        cells = " | ".join(f"{lat[k]:.2f}" for k in ("collate", "stage1", "select", "complete", "world", "total"))
        print(f"| {sel.label} | 1 (ms/sample) | {cells} | {lat['total_p90']:.2f} |")
    for sel in selectors[:-1]:
        thr = throughput(predictor, rows, frames, sel, repeat)
        cells = " | ".join(f"{thr[k]:.0f}" for k in ("collate", "stage1", "select", "complete", "world", "total"))
        print(f"| {sel.label} | 64 (samples/s) | {cells} | |")


def sweep_max_goals(stage1: Stage1Model, rows: tuple[pa.Table, pa.Table], frames: dict[str, Any],
                    repeat: int) -> None:  # fmt: skip
    """Set-predictor selection time and the heatmap mass it does not see, per max_goals."""
    print("\n| max_goals | mass not encoded (mean / max) | selection ms/sample, batch 1 | samples/s, batch 64 |")
    print("|---|---|---|---|")
    for max_goals in (64, 128, 256, 512, 1024):
        predictor = predictor_for(stage1, max_goals)
        stats = heatmap_stats(predictor, rows, max_goals)
        lat = latency(predictor, rows, frames, Selector("setpred"), repeat)
        thr = throughput(predictor, rows, frames, Selector("setpred"), repeat)
        print(f"| {max_goals} | {stats['mass_outside_mean']:.1%} / {stats['mass_outside_max']:.1%} | "
              f"{lat['select']:.2f} | {thr['select']:.0f} |")  # fmt: skip


def main() -> None:
    """Build the data and models, then print the figures."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--real-samples", type=Path, default=default_real_samples())
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--train-epochs", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), load average {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "work"
        build_work(args.real_samples, work)
        rows = load_rows(work)
        if rows[0].num_rows == 0 or args.repeat < 1:
            raise SystemExit(f"bench: predict: no sample preprocessed from {args.real_samples} (or --repeat < 1)")
        frames = rows[2]
        data = (rows[0], rows[1])
        torch.manual_seed(0)
        report("stage 1 untrained (hidden 128: lane filtering keeps most lanes)",
               predictor_for(Stage1Model(Stage1Config())), data, frames, args.repeat)  # fmt: skip
        config = Stage1TrainConfig(epochs=args.train_epochs, batch_size=8, lr_step=3, device="cpu")
        train_stage1(work, Path(tmp) / "stage1", config, Stage1Config())
        payload = torch.load(Path(tmp) / "stage1" / "model.pt", weights_only=True)
        trained = stage1_from_payload(payload)
        report(f"stage 1 trained {args.train_epochs} epochs on these samples (hidden 128)",
               predictor_for(trained), data, frames, args.repeat)  # fmt: skip
        sweep_max_goals(trained, data, frames, args.repeat)
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
