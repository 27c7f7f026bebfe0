"""A failed write names its file (io.atomic, io.shard_writer) and says what to do (io.os_errors)."""

from __future__ import annotations

import errno
import resource
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pytest

from dtnt_pipeline.io.atomic import INCOMPLETE_SUFFIX, open_atomic, write_bytes_atomic, write_parquet_atomic
from dtnt_pipeline.io.os_errors import os_error_message, os_error_parts, os_reason
from dtnt_pipeline.io.shard_writer import ShardWriter
from dtnt_pipeline.runner.shards import os_reason as shards_os_reason

LIMIT = 4096


@contextmanager
def small_file_limit() -> Iterator[None]:
    """RLIMIT_FSIZE (soft) of LIMIT bytes for this process; Python ignores SIGXFSZ, so writes fail with EFBIG.

    A context manager around the write alone, never a fixture: the limit applies to every file this process
    writes, pytest's own report included (redirected to a log file past LIMIT bytes, it would fail with EFBIG).
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def _big_table() -> pa.Table:
    return pa.table({"x": pa.array(range(100_000), type=pa.int64())})


def _no_temp(folder: Path) -> None:
    assert not [p for p in folder.iterdir() if p.name.endswith(INCOMPLETE_SUFFIX)]


def test_os_error_parts_reads_arrows_errno_from_the_text() -> None:
    arrow = OSError(27, "Error writing bytes to file. Detail: [errno 27] File too large")
    assert os_error_parts(arrow) == (errno.EFBIG, "File too large")
    assert os_error_parts(OSError("IOError: [Errno 28] No space left on device")) == (28, "No space left on device")
    assert os_error_parts(OSError(errno.EACCES, "Permission denied")) == (errno.EACCES, "Permission denied")
    assert os_error_parts(OSError()) == (0, "OSError")


def test_messages_name_the_file_and_the_fix() -> None:
    exc = OSError(errno.EFBIG, "File too large", "/out/sub.h5")
    assert os_reason(exc) == shards_os_reason(exc) == "File too large (/out/sub.h5)"
    message = os_error_message(exc)
    assert message.startswith("cannot use /out/sub.h5: File too large: ") and "ulimit -f" in message


@pytest.mark.parametrize("writer", ["bytes", "open_atomic", "parquet"])
def test_atomic_writes_name_the_file_keep_the_old_one_and_leave_no_temp(tmp_path: Path, writer: str) -> None:
    target = tmp_path / "out.bin"
    target.write_bytes(b"valid")
    with pytest.raises(OSError) as info, small_file_limit():
        if writer == "bytes":
            write_bytes_atomic(target, b"x" * (LIMIT * 4))
        elif writer == "open_atomic":
            with open_atomic(target, "wb") as handle:
                for _ in range(8):
                    handle.write(b"x" * LIMIT)
        else:
            write_parquet_atomic(target, _big_table())
    assert info.value.filename == str(target)
    assert os_error_parts(info.value)[0] == errno.EFBIG
    assert target.read_bytes() == b"valid"
    _no_temp(tmp_path)


def test_shard_writer_names_its_shard_and_leaves_no_temp(tmp_path: Path) -> None:
    shard = tmp_path / "part-00000.parquet"
    table = _big_table()
    with (
        pytest.raises(OSError) as info,
        small_file_limit(),
        ShardWriter(shard, table.schema, row_group_rows=10_000) as writer,
    ):
        writer.write(table)
        writer.commit()
    assert info.value.filename == str(shard) and not shard.exists()
    _no_temp(tmp_path)


def test_an_error_that_names_its_file_keeps_that_name(tmp_path: Path) -> None:
    with pytest.raises(OSError) as info, open_atomic(tmp_path / "a.txt") as handle:
        handle.write("x")
        raise OSError(errno.EACCES, "Permission denied", "/elsewhere")
    assert info.value.filename == "/elsewhere"


def test_synth_and_tfrecord_writers_name_the_file_and_leave_no_temp(tmp_path: Path) -> None:
    from dtnt_pipeline.raw.tfrecord import write_tfrecord
    from dtnt_pipeline.synth.writers import write_file

    for target, write in ((tmp_path / "a.csv", lambda p: write_file(p, b"x" * LIMIT * 4)),
                          (tmp_path / "b.tfrecord", lambda p: write_tfrecord(p, [b"x" * LIMIT] * 4))):  # fmt: skip
        with pytest.raises(OSError) as info, small_file_limit():
            write(target)
        assert info.value.filename == str(target) and not target.exists()
    _no_temp(tmp_path)
