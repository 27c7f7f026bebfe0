"""This tree's code against commit REV in one run: the stage-1 and preprocess benches, interleaved, with ratios.

Usage: python -m bench.throughput.compare REV [--scenes 500] [--rounds 3] [--threads 2] [--batch-size 64]
       [--hidden 128] [--steps 6] [--preprocess-repeat 5] [--own-data] [--json FILE]
       (bench/throughput/compare.sh REV ... runs the same)

REV is checked out into a temporary `git worktree add --detach`; "here" is this checkout's src/ (uncommitted
changes included). Synthetic Argoverse 1 raw files (--scenes) are generated once by this tree's `dtnt synth`, then
preprocessed and goal-sampled once by this tree's code; if REV's code cannot read those shards (or with
--own-data) each side preprocesses and goal-samples its own from the same raw files. Then, per round, one process
per side and bench, alternating A B A B (PYTHONPATH at each tree's src/, each side's own bench scripts, wrapped by
compare_worker.py): collate, stage-1 training step and inference samples/s (bench/throughput/train.py), goal
candidates per sample generated / kept after lane filtering, and Argoverse 1 preprocess samples per CPU second
(bench/throughput/preprocess.py, on the real samples if found, else on the synthetic raw files).
Every figure is given per wall second and per CPU second (process time, all threads): on a loaded machine compare
the CPU columns. The median over rounds is printed for both sides with the ratio here / REV. Exits 1 when any
figure is missing or zero.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from bench.common import REPO, default_real_samples

WORKER = Path(__file__).resolve().parent / "compare_worker.py"
RATES = ("train", "inference", "collate", "preprocess")
LABELS = {
    "train": "stage-1 training step, samples/s",
    "inference": "stage-1 inference, samples/s",
    "collate": "collate (Arrow to tensors), samples/s",
    "preprocess": "preprocess AV1, samples/s",
}


@dataclass(frozen=True)
class Side:
    """One tree under test: a label, its root (src/ and bench/ below it) and the work directory it benches on."""

    label: str
    tree: Path
    work: Path

    def env(self) -> dict[str, str]:
        """The environment of its processes: PYTHONPATH at its src/ only."""
        return {**os.environ, "PYTHONPATH": str(self.tree / "src"), "OMP_WAIT_POLICY": "PASSIVE"}


def _run(cmd: list[str], side: Side, what: str) -> str:
    """stdout of `cmd` run with `side`'s code; exits naming `what` and the tail of stderr when it fails."""
    done = subprocess.run(cmd, env=side.env(), cwd=side.tree, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-8:])
        raise SystemExit(f"compare: {what} failed with {side.label}'s code (exit {done.returncode}):\n{tail}")
    return done.stdout


def _cli(side: Side, *args: str) -> None:
    _run([sys.executable, "-m", "dtnt_pipeline", *args], side, f"dtnt {args[0]}")


def prepare(side: Side, raw: Path) -> None:
    """`dtnt preprocess` + `dtnt sample-goals` of the raw files into side.work, with side's code, one worker."""
    _cli(side, "preprocess", "--format", "argoverse1", "--input", str(raw / "data"), "--map-dir",
         str(raw / "map_files"), "--data", str(side.work), "--workers", "1")  # fmt: skip
    _cli(side, "sample-goals", "--data", str(side.work), "--workers", "1")


def worker(side: Side, *args: str) -> dict[str, dict[str, float]]:
    """The JSON figures one worker process prints (its last stdout line)."""
    out = _run([sys.executable, str(WORKER), "--tree", str(side.tree), *args], side, f"bench {args[0]}")
    return json.loads(out.strip().splitlines()[-1])


def reads(side: Side, work: Path) -> bool:
    """Whether side's code reads and collates the shards in `work`."""
    cmd = [sys.executable, str(WORKER), "--tree", str(side.tree), "probe", "--data", str(work)]
    done = subprocess.run(cmd, env=side.env(), cwd=side.tree, capture_output=True, text=True, check=False)
    return done.returncode == 0


def preprocess_input(raw: Path) -> tuple[Path, Path]:
    """(csv folder, map folder) of the preprocess bench: the real Argoverse 1 samples if found, else `raw`'s."""
    real = default_real_samples() / "argoverse1"
    if (real / "map_files").is_dir() and any(real.rglob("*.csv")):
        return real, real / "map_files"
    return raw / "data", raw / "map_files"


def run_rounds(sides: list[Side], args: argparse.Namespace, pre: tuple[Path, Path]) -> list[list[dict]]:
    """Per side, one merged figure dict per round; the sides alternate within each bench (A B A B ...)."""
    train_args = ["--threads", str(args.threads), "--batch-size", str(args.batch_size), "--hidden",
                  str(args.hidden), "--steps", str(args.steps), "--chunk", str(args.chunk)]  # fmt: skip
    pre_args = ["--input", str(pre[0]), "--map-dir", str(pre[1]), "--repeat", str(args.preprocess_repeat)]
    results: list[list[dict]] = [[] for _ in sides]
    for r in range(args.rounds):
        merged: list[dict] = [{} for _ in sides]
        for i, side in enumerate(sides):
            merged[i].update(worker(side, "train", "--data", str(side.work), *train_args))
        for i, side in enumerate(sides):
            merged[i].update(worker(side, "preprocess", *pre_args))
        for i in range(len(sides)):
            results[i].append(merged[i])
        print(f"round {r + 1}/{args.rounds} done, load average {os.getloadavg()[0]:.1f}", file=sys.stderr)
    return results


def medians(rounds: list[dict]) -> dict[str, dict[str, float]]:
    """Each figure's median over the rounds (0.0 where a round lacks it)."""
    names = {name: set(fig) for rnd in rounds for name, fig in rnd.items()}
    return {
        name: {key: statistics.median(float(rnd.get(name, {}).get(key, 0.0)) for rnd in rounds) for key in keys}
        for name, keys in names.items()
    }


def _ratio(new: float, old: float) -> str:
    return f"{new / old:.2f}x" if old > 0 else "n/a"


def table(labels: tuple[str, str], old: dict, new: dict) -> list[str]:
    """Markdown rows: each rate per wall and per CPU second for REV and here with the ratios, then the goals."""
    a = labels[0]
    lines = [
        f"| figure | {a} wall | here wall | ratio wall | {a} per CPU s | here per CPU s | ratio CPU |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in RATES:
        o, n = old.get(name, {}), new.get(name, {})
        ow, nw, oc, nc = (float(d.get(k, 0.0)) for d, k in ((o, "wall"), (n, "wall"), (o, "cpu"), (n, "cpu")))
        lines.append(f"| {LABELS[name]} | {ow:,.0f} | {nw:,.0f} | {_ratio(nw, ow)} | {oc:,.0f} | {nc:,.0f} | "
                     f"{_ratio(nc, oc)} |")  # fmt: skip
    og, ng = old.get("goals", {}), new.get("goals", {})
    for key in ("generated", "kept"):
        o, n = float(og.get(key, 0.0)), float(ng.get(key, 0.0))
        lines.append(f"| goal candidates per sample, {key} | {o:,.0f} | {n:,.0f} | {_ratio(n, o)} | | | |")
    return lines


def missing(figures: dict) -> list[str]:
    """The figures that measured nothing (absent or zero)."""
    out = [f"{name} {key}" for name in RATES for key in ("wall", "cpu") if not figures.get(name, {}).get(key)]
    return out + [f"goals {key}" for key in ("generated", "kept") if not figures.get("goals", {}).get(key)]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", help="the commit to compare this tree's code with (e.g. 875054b, main, HEAD)")
    parser.add_argument("--scenes", type=int, default=500, help="synthetic Argoverse 1 scenes (default 500)")
    parser.add_argument("--rounds", type=int, default=3, help="A B rounds per bench (default 3)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--steps", type=int, default=6, help="timed repeats per figure and process")
    parser.add_argument("--chunk", type=int, default=256, help="goal_chunk of the model config")
    parser.add_argument("--preprocess-repeat", type=int, default=5, help="passes over the preprocess inputs")
    parser.add_argument("--own-data", action="store_true", help="each side preprocesses its own shards")
    parser.add_argument("--json", type=Path, help="also write both sides' medians and every round here")
    return parser


def compare(args: argparse.Namespace, tmp: Path) -> int:
    """Check REV out, prepare the data, run the rounds, print the table; 1 when a figure is missing."""
    rev_tree = tmp / "rev"
    subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(rev_tree), args.rev], cwd=REPO, check=True)
    try:
        here = Side("here", REPO, tmp / "work-here")
        old = Side(args.rev, rev_tree, tmp / "work-rev")
        raw = tmp / "raw"
        _cli(here, "synth", "--format", "argoverse1", "--scenarios", str(args.scenes), "--out", str(raw),
             "--futures", "1", "--workers", "1")  # fmt: skip
        prepare(here, raw)
        shared = not args.own_data and reads(old, here.work)
        if shared:
            old = Side(old.label, old.tree, here.work)
        else:
            prepare(old, raw)
        pre = preprocess_input(raw)
        load = os.getloadavg()
        started = time.strftime("%Y-%m-%d %H:%M %Z")
        rounds = run_rounds([old, here], args, pre)
        old_m, new_m = medians(rounds[0]), medians(rounds[1])
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(rev_tree)], cwd=REPO, check=False)
    data = "shared (this tree's shards)" if shared else "each side its own shards from the same raw files"
    print(f"# {args.rev} vs here, {started}; {args.scenes} synthetic AV1 scenes, data: {data}; preprocess on {pre[0]}")
    after = os.getloadavg()[0]
    print(f"# threads {args.threads}, batch {args.batch_size}, hidden {args.hidden}, {args.rounds} interleaved "
          f"rounds x {args.steps} steps; load average {load[0]:.1f} before, {after:.1f} after")  # fmt: skip
    print("\n".join(table((args.rev, "here"), old_m, new_m)))
    if args.json:
        args.json.write_text(json.dumps({"rev": args.rev, "old": old_m, "here": new_m, "rounds": rounds}, indent=1))
    bad = [f"{side}: {name}" for side, m in ((args.rev, old_m), ("here", new_m)) for name in missing(m)]
    if bad:
        print(f"compare: measured nothing for {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


def main() -> None:
    """Parse the arguments and exit with compare's status."""
    args = _parser().parse_args()
    with tempfile.TemporaryDirectory(prefix="dtnt-compare-") as tmp:
        sys.exit(compare(args, Path(tmp)))


if __name__ == "__main__":
    main()
