"""A dataset's time base is every sample's (dataset/time_base.py): a stage that mixes datasets, observed steps,
future lengths or steps is refused with one line, never read as its first row says."""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.dataset.pairs import open_dataset
from dtnt_pipeline.dataset.time_base import check_time_base, data_time_base
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import VECTORS, WorkDir
from tests.support import av1_work_dir, rewrite_shard, write_stage

Row = tuple[str, int, float, int]  # dataset, observed steps, dt_s, future steps


def _table(rows: list[Row]) -> pa.Table:
    """A vectors table holding only the four time-base columns of `rows`."""
    return pa.table(
        {
            vs.DATASET: pa.array([r[0] for r in rows], pa.string()),
            vs.NUM_OBSERVED_STEPS: pa.array([r[1] for r in rows], pa.int32()),
            vs.DT_S: pa.array([r[2] for r in rows], pa.float64()),
            vs.TARGET_FUTURE_VALID: pa.array([[True] * r[3] for r in rows], pa.list_(pa.bool_())),
        }
    )


def _stage(tmp_path: Path, *shards: list[Row]) -> Path:
    """A complete vectors stage (records and manifest vouching for its shards) of one shard per `shards` item."""
    folder = WorkDir(tmp_path).vectors
    write_stage(folder, VECTORS, [_table(rows) for rows in shards])
    return folder


AV1 = ("argoverse1", 20, 0.0991, 30)


def test_one_time_base_over_every_shard(tmp_path: Path) -> None:
    """Real Argoverse 1 medians vary (0.0991 .. 0.2807 s): one time base, reported as the format's 0.1 s."""
    folder = _stage(tmp_path, [AV1, AV1], [], [("argoverse1", 20, 0.2807, 30)])
    assert data_time_base(folder) == {"dataset": "argoverse1", "num_observed_steps": 20, "dt_s": 0.1,
                                      "future_steps": 30}  # fmt: skip
    other = _stage(tmp_path / "o", [("mine", 5, 0.5, 3), ("mine", 5, 0.51, 3)])
    assert data_time_base(other)["dt_s"] == 0.505  # a dataset without a format: the samples' middle step


@pytest.mark.parametrize(
    ("late", "words"),
    [
        (("argoverse1", 20, 1.0, 30), "mixes steps of 0.0991 s and 1 s"),  # a 1 Hz sample an older version kept
        (("argoverse1", 20, 0.1, 10), "1 of argoverse1, 20 observed + 10 future steps"),
        (("argoverse1", 20, 0.1, 0), "20 observed + 0 future steps"),  # a test-split sample among validation ones
        (("argoverse1", 5, 0.1, 30), "5 observed + 30 future"),
        (("waymo", 20, 0.1, 30), "1 of waymo"),
    ],
)
def test_a_mixture_is_refused_wherever_it_lies(tmp_path: Path, late: Row, words: str) -> None:
    folder = _stage(tmp_path, [AV1, AV1], [AV1, late])
    with pytest.raises(StageError) as caught:
        data_time_base(folder)
    message = str(caught.value)
    assert str(folder) in message and words in message and "\n" not in message
    assert "3 of argoverse1, 20 observed + 30 future steps" in message or "mixes steps" in message
    assert "--overwrite" in message


def test_an_empty_stage_is_refused(tmp_path: Path) -> None:
    """Refused when the stage is opened (runner/stage_reader: a stage with no rows), before any time base is read."""
    with pytest.raises(StageError, match="holds no rows"):
        data_time_base(_stage(tmp_path, []))


def test_a_model_of_another_time_base_is_refused(tmp_path: Path) -> None:
    data = {"dataset": "argoverse1", "num_observed_steps": 20, "dt_s": 0.1, "future_steps": 30}
    check_time_base({"time_base": data}, tmp_path, data)
    check_time_base({"time_base": data}, tmp_path, {**data, "future_steps": 0})  # a test split
    for change in ({"dt_s": 1.0}, {"future_steps": 10}, {"num_observed_steps": 10}, {"dataset": "waymo"}):
        with pytest.raises(StageError, match="use a model trained on this dataset"):
            check_time_base({"time_base": {**data, **change}}, tmp_path, data)
    with pytest.raises(StageError, match="records no dataset format"):
        check_time_base({}, tmp_path, data)


@pytest.fixture()
def mixed_work(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path, tmp_path: Path) -> Path:
    """16 real samples in two shards, the second shard's dt_s 1.0 (as an older version could write)."""
    work = tmp_path / "work"
    shutil.copytree(av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16), work)
    shard = sorted(WorkDir(work).vectors.glob("part-*.parquet"))[1]
    table = pq.read_table(shard)
    index = table.schema.get_field_index(vs.DT_S)
    rewrite_shard(shard, table.set_column(index, vs.DT_S, pa.array([1.0] * len(table), pa.float64())))
    return work


def test_training_and_the_datasets_refuse_a_mixture_before_any_work(mixed_work: Path, tmp_path: Path) -> None:
    with pytest.raises(StageError, match="mixes steps of"):
        open_dataset(mixed_work)
    run = tmp_path / "run"
    with pytest.raises(StageError, match="mixes steps of"):
        train_stage1(mixed_work, run, Stage1TrainConfig(epochs=1, batch_size=8, device="cpu"))
    assert not list(run.glob("**/*.pt"))
