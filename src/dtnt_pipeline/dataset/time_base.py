"""The dataset format and time base a model was trained on, recorded in every checkpoint and checked against
the data it is used on (`dtnt pseudo-label`, `dtnt train-setpred`, `dtnt predict`).

A time base is {"dataset", "num_observed_steps", "dt_s", "future_steps"}, read from the first row of the first
vectors shard (dt_s rounded to DT_DECIMALS, compared within DT_TOLERANCE). Data with no future (a test split)
matches a model of any future length of the same dataset, observed steps and step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow.compute as pc

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.manifest import MANIFEST_FILE
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.workdir import VECTORS

KEY = "time_base"
DT_DECIMALS = 3
DT_TOLERANCE = 0.05  # relative: Argoverse 1 steps are not all exactly 0.1 s (a sample's median may be 0.099)
_COLUMNS = [vs.DATASET, vs.NUM_OBSERVED_STEPS, vs.DT_S, vs.TARGET_FUTURE]


def data_time_base(vectors_dir: Path) -> dict[str, Any]:
    """The time base of a vectors stage directory (StageError when it has no rows)."""
    for shard in VECTORS.open(Path(vectors_dir), _COLUMNS, verify_hash=False).shards:  # size + schema checked
        if shard.rows == 0:
            continue
        table = next(shard.iter_batches(_COLUMNS, batch_size=1)).slice(0, 1)
        return {
            "dataset": str(table.column(vs.DATASET)[0].as_py()),
            "num_observed_steps": int(table.column(vs.NUM_OBSERVED_STEPS)[0].as_py()),
            "dt_s": round(float(table.column(vs.DT_S)[0].as_py()), DT_DECIMALS),
            "future_steps": int(pc.list_value_length(table.column(vs.TARGET_FUTURE))[0].as_py()),
        }
    raise StageError(f"{vectors_dir} holds no samples")


def _describe(base: dict[str, Any]) -> str:
    return (
        f"{base.get('dataset')}, {base.get('num_observed_steps')} observed + {base.get('future_steps')} future "
        f"steps of {base.get('dt_s')} s"
    )


def check_time_base(meta: dict[str, Any], data_dir: Path, vectors_dir: Path) -> None:
    """StageError when the checkpoint `meta` records another dataset or time base than the data (or none)."""
    trained = meta.get(KEY)
    if not isinstance(trained, dict):
        raise StageError(
            "the checkpoint records no dataset format or time base (it was written by an older "
            "version): retrain it with this version"
        )
    data = data_time_base(vectors_dir)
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
