"""Stage-1 validation figures of a checkpoint on any work directory (e.g. the real Argoverse 1 samples).

Usage: python -m bench.experiments.stage1_eval --data WORK_DIR --checkpoint RUN/model.pt [--batch-size 64]
Prints the validation record `dtnt train-stage1 --val-data` logs: goal NLL (nats), top-1 goal FDE (metres,
lane-filtered argmax vs the true endpoint), lane-filter recall, loss parts, samples.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from dtnt_pipeline.dataset.pairs import check_dataset, ordered_batches
from dtnt_pipeline.model.inference import load_stage1, read_checkpoint
from dtnt_pipeline.train.validate import evaluate


def main() -> None:
    """Evaluate and print the record as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--batch-size", type=int, default=64)
    args = parser.parse_args()
    model = load_stage1(args.checkpoint).eval()
    info = check_dataset(read_checkpoint(args.checkpoint), args.data)
    batches = ordered_batches(info, args.batch_size, model.config.layout, model.config.future_steps)
    print(json.dumps(evaluate(model, batches, torch.device("cpu")), indent=2))


if __name__ == "__main__":
    main()
