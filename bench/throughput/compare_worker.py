"""One side of bench/throughput/compare.py: runs one tree's own benches in this process and prints their figures
as one JSON line.

Usage (compare.py runs it): PYTHONPATH=TREE/src python compare_worker.py --tree TREE train --data WORK ...
                            PYTHONPATH=TREE/src python compare_worker.py --tree TREE preprocess --input DIR ...
                            PYTHONPATH=TREE/src python compare_worker.py --tree TREE probe --data WORK

It is run by file path, never imported with the tree under test: the benches it wraps are TREE's own
(bench/throughput/train.py and preprocess.py, or bench/train.py and bench/preprocess.py in trees before the
bench/ folder was split), so each side measures with the project API of its own commit.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType


def load_bench(tree: Path, name: str) -> ModuleType:
    """TREE's bench module `name` (train / preprocess): bench.throughput.NAME, else the older bench/NAME.py."""
    sys.path.insert(0, str(tree))
    if (tree / "bench" / "throughput" / f"{name}.py").is_file():
        return importlib.import_module(f"bench.throughput.{name}")
    path = tree / "bench" / f"{name}.py"
    if not path.is_file():
        raise SystemExit(f"{tree}: neither bench/throughput/{name}.py nor bench/{name}.py")
    spec = importlib.util.spec_from_file_location(f"_tree_bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def train_figures(args: argparse.Namespace) -> dict[str, object]:
    """Collate, training step, inference (samples per wall / CPU second) and goals per sample (generated / kept)."""
    result = load_bench(args.tree, "train").bench(
        args.data, args.threads, args.batch_size, args.hidden, args.steps, args.chunk
    )
    figures: dict[str, object] = {
        name: {"wall": result[name][0], "cpu": 1000.0 / result[name][1] if result[name][1] > 0 else 0.0}
        for name in ("collate", "train", "inference")
    }
    figures["goals"] = {"generated": result["goals"][0], "kept": result["goals"][1]}
    return figures


def preprocess_figures(args: argparse.Namespace) -> dict[str, object]:
    """Argoverse 1 preprocess (the shard function in this process): samples per CPU / wall second."""
    module = load_bench(args.tree, "preprocess")
    units = sorted(str(p) for p in args.input.rglob("*.csv"))
    if not units:
        raise SystemExit(f"{args.input}: no Argoverse 1 .csv file")
    config = module.PreprocessConfig(format="argoverse1", inputs=(), map_dir=str(args.map_dir))
    cpu, wall = module._time_shard(config, units, args.repeat)
    return {"preprocess": {"wall": wall, "cpu": cpu}}


def probe(args: argparse.Namespace) -> dict[str, object]:
    """Whether this tree reads and collates WORK's shards (written by another tree's code)."""
    module = load_bench(args.tree, "train")
    vectors, goals = module._tables(args.data)
    config = module.Stage1Config(hidden=16)
    module.collate(vectors.slice(0, 2), goals.slice(0, 2), config.future_steps, config.layout)
    return {"readable": True}


def main() -> None:
    """Parse the arguments, run one bench, print its figures as JSON on the last line of stdout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", type=Path, required=True)
    sub = parser.add_subparsers(dest="what", required=True)
    train = sub.add_parser("train")
    train.add_argument("--data", type=Path, required=True)
    train.add_argument("--threads", type=int, default=2)
    train.add_argument("--batch-size", type=int, default=64)
    train.add_argument("--hidden", type=int, default=128)
    train.add_argument("--steps", type=int, default=6)
    train.add_argument("--chunk", type=int, default=256)
    pre = sub.add_parser("preprocess")
    pre.add_argument("--input", type=Path, required=True)
    pre.add_argument("--map-dir", type=Path, required=True)
    pre.add_argument("--repeat", type=int, default=5)
    check = sub.add_parser("probe")
    check.add_argument("--data", type=Path, required=True)
    args = parser.parse_args()
    run = {"train": train_figures, "preprocess": preprocess_figures, "probe": probe}[args.what]
    print(json.dumps(run(args)))


if __name__ == "__main__":
    if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
        sys.path.pop(0)  # this folder's train.py / preprocess.py must not shadow the tree's modules
    main()
