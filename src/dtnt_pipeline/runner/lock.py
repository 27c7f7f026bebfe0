"""One run at a time per stage directory: an exclusive, non-blocking `flock` on a lock file beside it.

A second `dtnt` run on the same work directory stops at once with a message naming the other run's process
id, instead of both doing the whole work. Independent jobs of one split stage (--shard-index / --num-shards)
take one lock each, so they still run side by side. The lock file lies next to the stage directory (which
--overwrite deletes) and stays; the lock on it goes when the run ends (the kernel drops a killed run's).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from dtnt_pipeline.errors import StageError


def lock_path(out_dir: Path, job: str = "") -> Path:
    """WORK/.vectors.lock for WORK/vectors (with a job name: WORK/.vectors.JOB.lock)."""
    out_dir = Path(out_dir)
    return out_dir.parent / f".{out_dir.name}{'.' + job if job else ''}.lock"


@contextlib.contextmanager
def exclusive(out_dir: Path, job: str = "") -> Iterator[None]:
    """Hold the lock of `out_dir` (StageError when another process holds it)."""
    path = lock_path(out_dir, job)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path, "a+")  # noqa: SIM115 (held open for the whole run, closed below)
    except OSError as exc:
        raise StageError(f"cannot create output directory {out_dir}: {exc.strerror or exc}") from exc
    with handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            other = handle.read().strip() or "unknown"
            raise StageError(
                f"another dtnt run (process {other}) is writing {out_dir}: wait for it to finish, or stop it, "
                "or use another work directory"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield
        finally:
            handle.seek(0)
            handle.truncate()
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def exclusive_if(condition: bool, out_dir: Path, job: str = "") -> contextlib.AbstractContextManager[None]:
    """`exclusive(out_dir, job)` when `condition` (rank 0 of a training run), else nothing."""
    return exclusive(out_dir, job) if condition else contextlib.nullcontext()
