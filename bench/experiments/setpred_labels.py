"""Which pseudo-labels train the goal set predictor better: the paper's neighbourhood search or the offline optimum?

Usage: python -m bench.experiments.setpred_labels [--train 2048] [--val 256] [--epochs 8] [--batch-size 32]
       [--lr 1e-3] [--lr-decay 0.7] [--hidden 128] [--max-evals 1000] [--mr-weight 1.0]

Synthetic heatmaps (bench/common.py: lattice goals along 2-4 curved lanes, 1-6 elongated modes) are written as
WORK/heatmaps stages (train and validation), the offline optimiser writes WORK/pseudo_labels (--max-evals per
sample, reproducible), then `train_setpred` runs once per label source with the same seed and schedule. Printed
per epoch: the validation expected MR / minFDE (on the heatmaps, the optimiser's objective) of the most confident
head's set; at the end the same for the untrained predictor, NMS (2 m) and the offline optimum on the validation
heatmaps. Figures go to docs/bench/predict.md by hand.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import torch

from bench.common import synthetic_heatmaps
from dtnt_pipeline.dataset.heatmap_sets import open_heatmaps
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.optimize.objective import expected_errors, prepare_heatmap
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.predict.nms import nms_select
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.train.checkpoint import save_checkpoint
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.setpred_validate import evaluate_setpred
from dtnt_pipeline.workdir import WorkDir

MIN_PROB = 1e-5


def _read_unit(task: ShardTask) -> ShardOutput:
    table = pq.read_table(task.units[0])
    return ShardOutput(table=table, num_inputs=table.num_rows)


def write_heatmaps(work: Path, count: int, seed: int, shard_size: int = 256) -> list[tuple[str, Any, Any]]:
    """WORK/heatmaps/ with `count` synthetic heatmaps (p >= 1e-5 kept); returns them."""
    maps = [(f"{seed}-{sid}", g[p >= MIN_PROB], p[p >= MIN_PROB]) for sid, g, p in synthetic_heatmaps(count, seed)]
    staging = work / "rows"
    staging.mkdir(parents=True)
    units = []
    for i in range(0, count, shard_size):
        rows = [{H.SAMPLE_ID: s, H.GOALS: g.astype(np.float32), H.PROBS: p.astype(np.float32),
                 H.NUM_CANDIDATES: len(p), H.LANES_KEPT: 0} for s, g, p in maps[i : i + shard_size]]  # fmt: skip
        units.append(str(staging / f"{i:06d}.parquet"))
        pq.write_table(rows_to_table(rows, H.ARROW_SCHEMA), units[-1])
    run = StageRun(stage=H.STAGE, schema_version=H.SCHEMA_VERSION, out_dir=WorkDir(work).heatmaps, units=units,
                   process=_read_unit, config={"bench": "setpred_labels", "seed": seed, "cell_size_m": 1.0},
                   schema=H.ARROW_SCHEMA,
                   shard_size=1, input_fingerprint=f"synthetic-{count}-{seed}")  # fmt: skip
    run_stage(run, RunOptions(progress=False))
    return maps


def nms_errors(maps: list[tuple[str, Any, Any]], k: int) -> tuple[float, float]:
    """Mean expected MR and minFDE (metres) of NMS at 2 m on the heatmaps."""
    miss, fde = [], []
    for _, goals, probs in maps:
        chosen = goals[nms_select(goals, probs, k=k, threshold_m=2.0)]
        points, weights = prepare_heatmap(goals, probs)
        m, f = expected_errors(chosen[None], points, weights)
        miss.append(m[0])
        fde.append(f[0])
    return float(np.mean(miss)), float(np.mean(fde))


def main() -> None:
    """Build the data, train once per label source, print the comparison."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=int, default=2048)
    parser.add_argument("--val", type=int, default=256)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--lr-decay", type=float, default=0.7)
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--max-evals", type=int, default=1000)
    parser.add_argument("--mr-weight", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, load average {os.getloadavg()}; {vars(args)}")
    model_config = SetPredictorConfig(hidden=args.hidden)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        start = time.perf_counter()
        write_heatmaps(base / "train", args.train, seed=0)
        val_maps = write_heatmaps(base / "val", args.val, seed=1)
        for work in (base / "train", base / "val"):
            run_pseudo_labels(
                PseudoLabelConfig(
                    heatmaps_dir=str(WorkDir(work).heatmaps),
                    objective=Objective(mr_weight=args.mr_weight),
                    budget=Budget(time_ms=None, max_evals=args.max_evals),
                ),
                work,
                RunOptions(progress=False),
            )
        print(f"data and offline labels: {time.perf_counter() - start:.0f} s")
        stage1 = base / "stage1.pt"
        tiny = Stage1Config(hidden=8)
        save_checkpoint(stage1, {"model_config": config_dict(tiny), "state_dict": Stage1Model(tiny).state_dict()})
        print(
            "| label source | epoch | train L_set | train L_head | val E[MR] | val E[minFDE] m | "
            "val L1 to offline m/goal | samples/s |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for source in ("neighbourhood", "offline"):
            config = SetpredTrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                                        lr_decay=args.lr_decay, device="cpu", label_source=source,
                                        objective=Objective(mr_weight=args.mr_weight))  # fmt: skip

            def show(r: dict[str, Any], source: str = source) -> None:
                t, v = r["train"], r["val"]
                print(f"| {source} | {r['epoch']} | {t['set']:.2f} | {t['head']:.3f} | {v['expected_MR']:.1%} | "
                      f"{v['expected_minFDE']:.2f} | {v['offline_l1_m']:.2f} | {t['samples_per_s']:.0f} |",
                      flush=True)  # fmt: skip

            train_setpred(base / "train", stage1, base / source, config, model_config, val_dir=base / "val",
                          on_epoch=show)  # fmt: skip
        torch.manual_seed(0)
        untrained = evaluate_setpred(GoalSetPredictor(model_config).eval(), open_heatmaps(base / "val"), config,
                                     torch.device("cpu"))  # fmt: skip
        nms_mr, nms_fde = nms_errors(val_maps, model_config.k)
        print(f"\nvalidation ({args.val} heatmaps): untrained E[MR] {untrained['expected_MR']:.1%}, "
              f"E[minFDE] {untrained['expected_minFDE']:.2f} m; NMS 2 m {nms_mr:.1%}, {nms_fde:.2f} m; offline "
              f"optimum {untrained['offline_expected_MR']:.1%}, {untrained['offline_expected_minFDE']:.2f} m; "
              f"encoded mass {untrained['encoded_mass']:.1%}")  # fmt: skip
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
