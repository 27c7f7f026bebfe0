"""The GPU check behind bench/gpu_check.sh: synthetic data through every command on a CUDA device (or, with
--mode cpu, on the CPU with small sizes: what the test suite runs so the script cannot rot).

Steps: synth -> preprocess -> sample-goals; stage 1 on the CPU and on the device from the same start (first-epoch
losses within 1 %); the device run resumed there, and the CPU run resumed on the device; pseudo-label,
train-setpred and predict on the device; predictions CPU vs device (max difference); training and predict
throughput; data parallelism: with 2+ GPUs a 2-rank nccl run resumed on one GPU, else the DDP code paths on a
1-rank group (nccl on a GPU, gloo on the CPU) resumed the same way. Prints one line per check and writes
OUT/gpu_check.json; exits 1 when a check fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

LOSS_TOLERANCE = 0.01


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How much work the check does."""

    scenarios: int
    epochs: int
    batch_size: int
    hidden: int
    workers: int
    max_evals: int


SIZES = {"cuda": Sizes(scenarios=1200, epochs=1, batch_size=64, hidden=128, workers=8, max_evals=3000),
         "cpu": Sizes(scenarios=24, epochs=1, batch_size=8, hidden=16, workers=1, max_evals=300)}  # fmt: skip


def dtnt(*args: str, env: dict[str, str] | None = None) -> tuple[str, float]:
    """Run `python -m dtnt_pipeline ARGS`; (stdout, seconds). Raises CalledProcessError with its stderr shown."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "dtnt_pipeline", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, check=False)  # fmt: skip
    if done.returncode != 0:
        sys.stderr.write(done.stdout[-2000:] + done.stderr[-4000:])
        raise subprocess.CalledProcessError(done.returncode, ["dtnt", *args])
    return done.stdout, time.perf_counter() - start


def metrics(run: Path) -> list[dict[str, Any]]:
    """RUN/metrics.jsonl records."""
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]


def make_data(out: Path, sizes: Sizes) -> Path:
    """OUT/work: vectors + goals of `sizes.scenarios` synthetic Argoverse 1 scenarios."""
    work, synth, w = out / "work", out / "synth", str(sizes.workers)
    dtnt("synth", "--format", "argoverse1", "--scenarios", str(sizes.scenarios), "--seed", "7", "--out", str(synth),
         "--workers", w, "--futures", "8")  # fmt: skip
    dtnt("preprocess", "--format", "argoverse1", "--input", str(synth / "data"), "--map-dir",
         str(synth / "map_files"), "--data", str(work), "--workers", w)  # fmt: skip
    dtnt("sample-goals", "--data", str(work), "--workers", w)
    return work


def train_args(work: Path, run: Path, sizes: Sizes, device: str, epochs: int) -> list[str]:
    """train-stage1 arguments of the check (seed 0, so every run starts from the same weights)."""
    return ["train-stage1", "--data", str(work), "--val-data", str(work), "--out", str(run), "--epochs", str(epochs),
            "--batch-size", str(sizes.batch_size), "--hidden", str(sizes.hidden), "--lr-step", "1", "--seed", "0",
            "--device", device]  # fmt: skip


def first_epoch_losses(work: Path, runs: Path, sizes: Sizes, device: str) -> dict[str, Any]:
    """Stage 1 on the CPU and on `device` from the same start, and both resumed on `device` for one more epoch."""
    cpu, dev = runs / "stage1_cpu", runs / "stage1_dev"
    dtnt(*train_args(work, cpu, sizes, "cpu", sizes.epochs))
    dtnt(*train_args(work, dev, sizes, device, sizes.epochs))
    a, b = metrics(cpu)[0]["train"], metrics(dev)[0]["train"]
    rel = abs(a["loss"] - b["loss"]) / max(abs(a["loss"]), 1e-12)
    dtnt(*train_args(work, dev, sizes, device, sizes.epochs + 1), "--resume")
    shutil.copytree(cpu, runs / "stage1_cpu_on_dev")
    dtnt(*train_args(work, runs / "stage1_cpu_on_dev", sizes, device, sizes.epochs + 1), "--resume")
    resumed = [len(metrics(dev)), len(metrics(runs / "stage1_cpu_on_dev"))]
    return {"loss_cpu": a["loss"], "loss_device": b["loss"], "loss_rel_diff": rel,
            "train_samples_per_s_cpu": a["samples_per_s"], "train_samples_per_s_device": b["samples_per_s"],
            "resumed_epochs": resumed,
            "ok": rel < LOSS_TOLERANCE and resumed == [sizes.epochs + 1] * 2
                  and min(a["samples_per_s"], b["samples_per_s"]) > 0}  # fmt: skip


def stage2(work: Path, runs: Path, sizes: Sizes, device: str) -> dict[str, Any]:
    """pseudo-label, train-setpred and predict on `device`; predict on the CPU; the CPU-vs-device difference."""
    stage1 = runs / "stage1_dev" / "model.pt"
    _, heat_s = dtnt("pseudo-label", "--data", str(work), "--checkpoint", str(stage1), "--device", device,
                     "--max-evals", str(sizes.max_evals), "--workers", str(sizes.workers))  # fmt: skip
    setpred = runs / "setpred_dev"
    dtnt("train-setpred", "--data", str(work), "--checkpoint", str(stage1), "--out", str(setpred), "--epochs", "1",
         "--batch-size", str(sizes.batch_size), "--hidden", str(sizes.hidden), "--perturbations", "10",
         "--device", device)  # fmt: skip
    out: dict[str, Any] = {
        "pseudo_label_s": heat_s,
        "setpred_samples_per_s": metrics(setpred)[0]["train"]["samples_per_s"],
    }
    tables = {}
    for name, where in (("device", device), ("cpu", "cpu")):
        path = runs / f"predictions-{name}.parquet"
        text, seconds = dtnt("predict", "--data", str(work), "--checkpoint", str(setpred / "model.pt"), "--out",
                             str(path), "--device", where, "--batch-size", str(sizes.batch_size),
                             "--workers", str(sizes.workers))  # fmt: skip
        tables[name] = pq.read_table(path).sort_by("sample_id")
        out[f"predict_ms_per_sample_{name}"] = float(re.findall(r"([0-9.]+) ms/sample", text)[-1])
        out[f"predict_s_{name}"] = seconds
    a, b = (np.asarray(tables[n].column("trajectories").to_pylist(), dtype=float) for n in ("device", "cpu"))
    out["prediction_max_abs_diff_m"] = float(np.abs(a - b).max()) if a.shape == b.shape and a.size else float("nan")
    out["ok"] = tables["device"].column("sample_id").equals(tables["cpu"].column("sample_id"))
    return out


def data_parallel(work: Path, runs: Path, sizes: Sizes, device: str, gpus: int) -> dict[str, Any]:
    """2 nccl ranks with 2+ GPUs, else a 1-rank group (nccl / gloo) through the DDP code; resumed on one device."""
    run = runs / "ddp"
    args = train_args(work, run, sizes, "cuda" if gpus >= 2 else device, sizes.epochs)
    env = {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(29500 + os.getpid() % 1000)}
    if gpus >= 2:
        done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
                               "--master-port", env["MASTER_PORT"], "-m", "dtnt_pipeline", *args],
                              capture_output=True, text=True, check=False)  # fmt: skip
        if done.returncode != 0:
            sys.stderr.write(done.stderr[-4000:])
            raise subprocess.CalledProcessError(done.returncode, "torchrun")
        kind = "2-rank nccl"
    else:
        one_rank(args, env)
        one_rank([*train_args(work, run, sizes, device, sizes.epochs + 1), "--resume"], env)
        kind = f"1-rank {'nccl' if device.startswith('cuda') else 'gloo'}"
    dtnt(*train_args(work, run, sizes, "cuda:0" if device.startswith("cuda") else "cpu", sizes.epochs + 2),
         "--resume")  # fmt: skip
    records = metrics(run)
    return {"kind": kind, "epochs": len(records), "loss": records[-1]["train"]["loss"],
            "ok": len(records) == sizes.epochs + 2 and bool(np.isfinite(records[-1]["train"]["loss"]))}  # fmt: skip


def one_rank(args: list[str], env: dict[str, str]) -> None:
    """`train-stage1 ARGS` through the data-parallel code on a 1-rank process group (a separate process)."""
    code = "import sys; from bench.throughput.gpu_check import one_rank_main; one_rank_main(sys.argv[1:])"
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          env={**os.environ, **env}, check=False)  # fmt: skip
    if done.returncode != 0:
        sys.stderr.write(done.stderr[-4000:])
        raise subprocess.CalledProcessError(done.returncode, "one-rank group")


def one_rank_main(argv: list[str]) -> None:
    """Entry of `one_rank`: train-stage1's library call with a 1-rank DistContext that takes the DDP paths."""
    from dtnt_pipeline.model.stage1_net import Stage1Config
    from dtnt_pipeline.runtime.distributed import DistContext
    from dtnt_pipeline.train.configs import Stage1TrainConfig as TrainConfig
    from dtnt_pipeline.train.stage1_trainer import train_stage1

    @dataclasses.dataclass(frozen=True)
    class OneRankGroup(DistContext):
        @property
        def enabled(self) -> bool:
            return True

    opts = dict(zip(argv[1::2], argv[2::2], strict=False))
    config = TrainConfig(epochs=int(opts["--epochs"]), batch_size=int(opts["--batch-size"]), lr_step=1, seed=0,
                         device=opts["--device"])  # fmt: skip
    model = Stage1Config(hidden=int(opts["--hidden"]))
    train_stage1(Path(opts["--data"]), Path(opts["--out"]), config, model, val_dir=Path(opts["--val-data"]),
                 resume="--resume" in argv, progress=False, dist=OneRankGroup())  # fmt: skip


def main() -> int:
    """Run every check; print and write OUT/gpu_check.json; 1 when one fails."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=sorted(SIZES), default="cuda")
    parser.add_argument("--out", type=Path, default=Path("build/gpu_check"))
    parser.add_argument("--scenarios", type=int, default=None)
    args = parser.parse_args()
    import torch

    sizes = SIZES[args.mode]
    if args.scenarios:
        sizes = dataclasses.replace(sizes, scenarios=args.scenarios)
    if args.mode == "cuda" and not torch.cuda.is_available():
        print("no CUDA device: run with --mode cpu (bench/gpu_check.sh --cpu)", file=sys.stderr)
        return 2
    device, gpus = ("cuda", torch.cuda.device_count()) if args.mode == "cuda" else ("cpu", 0)
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    runs = args.out / "runs"
    start = time.perf_counter()
    work = make_data(args.out, sizes)
    report: dict[str, Any] = {"mode": args.mode, "sizes": dataclasses.asdict(sizes), "gpus": gpus,
                              "device_name": torch.cuda.get_device_name(0) if gpus else "cpu",
                              "torch": torch.__version__}  # fmt: skip
    report["stage1"] = first_epoch_losses(work, runs, sizes, device)
    report["stage2"] = stage2(work, runs, sizes, device)
    report["data_parallel"] = data_parallel(work, runs, sizes, device, gpus)
    report["total_s"] = time.perf_counter() - start
    (args.out / "gpu_check.json").write_text(json.dumps(report, indent=2) + "\n")
    for name in ("stage1", "stage2", "data_parallel"):
        print(f"{name}: {'ok' if report[name]['ok'] else 'FAILED'} {json.dumps(report[name])}")
    print(f"total {report['total_s']:.0f} s; figures in {args.out / 'gpu_check.json'}")
    return 0 if all(report[n]["ok"] for n in ("stage1", "stage2", "data_parallel")) else 1


if __name__ == "__main__":
    sys.exit(main())
