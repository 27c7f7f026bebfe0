"""vectors.check.check_row, the last finite guard before a row is written, on rows of the real samples."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors.check import check_row
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir


@pytest.fixture(scope="module")
def real_row(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> dict[str, Any]:
    """The first sample row of the real Argoverse 1 CSVs, as written (lists, not arrays)."""
    work = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)
    row: dict[str, Any] = read_table(WorkDir(work).vectors).slice(0, 1).to_pylist()[0]
    return row


def _with(row: dict[str, Any], column: str, step: int, value: float) -> dict[str, Any]:
    values = np.asarray(row[column], dtype=np.float64).copy()
    values.reshape(-1)[step] = value
    return {**row, column: values}


def test_a_real_row_passes(real_row: dict[str, Any]) -> None:
    check_row(real_row)


@pytest.mark.parametrize("column", [S.TARGET_FUTURE_SPEED_MPS, S.TARGET_FUTURE_HEADING_RAD])
def test_nan_unknown_columns_allow_nan_but_never_inf(real_row: dict[str, Any], column: str) -> None:
    assert len(real_row[column]) == 30  # a train-like sample: 3 s at 10 Hz
    check_row(_with(real_row, column, 7, float("nan")))
    for bad in (np.inf, -np.inf):
        with pytest.raises(InputError, match=f"column {column} would hold inf") as caught:
            check_row(_with(real_row, column, 7, bad))
        assert caught.value.kind == "non_finite"


@pytest.mark.parametrize("column", [S.ORIGIN_X_M, S.TARGET_SPEED_MPS, S.AGENT_VECTORS])
def test_finite_columns_refuse_nan_and_inf(real_row: dict[str, Any], column: str) -> None:
    for bad in (np.nan, np.inf):
        with pytest.raises(InputError, match=f"column {column} would hold a non-finite value"):
            check_row(_with(real_row, column, 0, bad))
