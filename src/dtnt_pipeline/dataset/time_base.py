"""The dataset format and time base a model was trained on, recorded in every checkpoint and checked against
the data it is used on (`dtnt pseudo-label`, `dtnt train-setpred`, `dtnt predict`).

A time base is {"dataset", "num_observed_steps", "dt_s", "future_steps"}. It is read from every row of every
vectors shard (four small columns): a stage whose samples mix datasets, observed steps, future lengths or steps
(dt_s outside one format's bounds, `raw.time_base.dt_compatible`) is refused with one line, so no command trains
or predicts on a mixture because its first row looked right. dt_s is the format's nominal step (the samples' median
step for a dataset without one), compared within DT_TOLERANCE. Data with no future (a test split) matches a
model of any future length of the same dataset, observed steps and step.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import pyarrow.compute as pc

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.raw.time_base import FORMAT_TIME_BASES, dt_compatible
from dtnt_pipeline.runner.manifest import MANIFEST_FILE
from dtnt_pipeline.runner.stage_reader import Shard
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.workdir import VECTORS

KEY = "time_base"
DT_DECIMALS = 3
DT_TOLERANCE = 0.05  # relative: Argoverse 1 steps are not all exactly 0.1 s (a sample's median may be 0.099)
_COLUMNS = [vs.DATASET, vs.NUM_OBSERVED_STEPS, vs.DT_S, vs.TARGET_FUTURE_VALID]
_MIX_FIX = (
    "its samples must share one: re-run dtnt preprocess with --overwrite (a sample of another time base is skipped "
    "with its reason), one format and split per work directory"
)


def _shard_bases(shard: Shard) -> tuple[Counter[tuple[str, int, int]], dict[str, list[float]]]:
    """(dataset, observed steps, future steps) -> samples, and dataset -> [lowest, highest] dt_s, of one shard."""
    table = shard.read(_COLUMNS)
    datasets = table.column(vs.DATASET).to_pylist()
    observed = table.column(vs.NUM_OBSERVED_STEPS).to_pylist()
    futures = pc.list_value_length(table.column(vs.TARGET_FUTURE_VALID)).fill_null(0).to_pylist()
    steps = table.column(vs.DT_S).to_pylist()
    bases = Counter(zip(datasets, observed, futures, strict=True))
    spans: dict[str, list[float]] = {}
    for dataset, step in zip(datasets, steps, strict=True):
        low, high = spans.setdefault(dataset, [step, step])
        spans[dataset] = [min(low, step), max(high, step)]
    return bases, spans


def _describe_key(key: tuple[str, int, int]) -> str:
    return f"{key[0]}, {key[1]} observed + {key[2]} future steps"


def _one_base(vectors_dir: Path) -> tuple[tuple[str, int, int], list[float]]:
    """The one (dataset, observed, future) key and [lowest, highest] dt_s of all samples; StageError otherwise."""
    bases: Counter[tuple[str, int, int]] = Counter()
    spans: dict[str, list[float]] = {}
    for shard in VECTORS.open(Path(vectors_dir), _COLUMNS, verify_hash=False).shards:  # size + schema checked
        shard_bases, shard_spans = _shard_bases(shard)
        bases.update(shard_bases)
        for dataset, (low, high) in shard_spans.items():
            old = spans.setdefault(dataset, [low, high])
            spans[dataset] = [min(old[0], low), max(old[1], high)]
    if not bases:
        raise StageError(f"{vectors_dir} holds no samples")
    if len(bases) > 1:
        mix = "; ".join(f"{count} of {_describe_key(key)}" for key, count in bases.most_common())
        raise StageError(f"{vectors_dir} mixes time bases ({mix}): {_MIX_FIX}")
    (key,) = bases
    low, high = spans[key[0]]
    if not dt_compatible(key[0], low, high):
        raise StageError(f"{vectors_dir} mixes steps of {low:.6g} s and {high:.6g} s ({key[0]}): {_MIX_FIX}")
    return key, [low, high]


def data_time_base(vectors_dir: Path) -> dict[str, Any]:
    """The one time base of a vectors stage directory; StageError when it has no rows or its samples mix them."""
    (dataset, observed, future), (low, high) = _one_base(Path(vectors_dir))
    spec = FORMAT_TIME_BASES.get(dataset)
    step = spec.dt_s if spec is not None else (low + high) / 2
    return {
        "dataset": dataset,
        "num_observed_steps": observed,
        "dt_s": round(step, DT_DECIMALS),
        "future_steps": future,
    }


def _describe(base: dict[str, Any]) -> str:
    return (
        f"{base.get('dataset')}, {base.get('num_observed_steps')} observed + {base.get('future_steps')} future "
        f"steps of {base.get('dt_s')} s"
    )


def check_time_base(meta: dict[str, Any], data_dir: Path, data: dict[str, Any]) -> None:
    """StageError when the checkpoint `meta` records another dataset or time base than the data's `data`
    (`data_time_base` of its vectors) or none."""
    trained = meta.get(KEY)
    if not isinstance(trained, dict):
        raise StageError(
            "the checkpoint records no dataset format or time base (it was written by an older "
            "version): retrain it with this version"
        )
    same = all(trained.get(k) == data[k] for k in ("dataset", "num_observed_steps"))
    step = trained.get("dt_s")
    same = same and isinstance(step, int | float) and abs(step - data["dt_s"]) <= DT_TOLERANCE * data["dt_s"]
    if not same or data["future_steps"] not in (0, trained.get("future_steps")):
        raise StageError(
            f"the checkpoint was trained on {_describe(trained)}; {data_dir} holds {_describe(data)}: "
            "use a model trained on this dataset"
        )


def time_base_or_none(vectors_dir: Path) -> dict[str, Any] | None:
    """`data_time_base`, or None for a work directory without vectors (heatmaps made elsewhere)."""
    if not (Path(vectors_dir) / MANIFEST_FILE).exists():
        return None
    return data_time_base(vectors_dir)
