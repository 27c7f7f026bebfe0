"""Executors: one interface to map a top-level function over tasks, results streamed back.

`LocalExecutor` runs in-process for one worker and on joblib (loky) processes for more; `DaskExecutor`
(runner/dask_executor.py) on a dask.distributed cluster. Results come back as they finish (unordered); callers must
not depend on their order. Errors are per task: a task that raises stops the map and its own exception is
re-raised by the iterator (results already yielded stay valid); a worker process that dies (SIGKILL, out of
memory) is a StageError saying so. Tasks must be pure (same task, same result), so re-running one is safe.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol, TypeVar

from dtnt_pipeline.errors import StageError

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """Anything that can map a picklable top-level function over picklable tasks."""

    def map(self, fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[R]:
        """Apply `fn` to each task, yielding results as they complete."""
        ...


class LocalExecutor:
    """joblib process pool (loky) when workers > 1, plain loop when workers == 1."""

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers = workers

    def map(self, fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[R]:
        """Apply `fn` to each task; with several workers, results stream back unordered."""
        task_list = list(tasks)
        if self.workers == 1 or len(task_list) <= 1:
            for task in task_list:
                yield fn(task)
            return
        from joblib import Parallel, delayed
        from joblib.externals.loky.process_executor import BrokenProcessPool

        # never more processes than tasks: --workers 100000 on 3 shards starts 3 (docs/bounds.md)
        parallel = Parallel(n_jobs=min(self.workers, len(task_list)), return_as="generator_unordered", backend="loky")
        try:
            yield from parallel(delayed(fn)(task) for task in task_list)
        except BrokenProcessPool as exc:
            raise StageError(
                f"a worker process died while running tasks ({type(exc).__name__}: {str(exc).splitlines()[0]}); "
                "results already committed are kept: run the same command again to resume"
            ) from exc


def make_executor(kind: str = "local", workers: int = 1, scheduler: str | None = None) -> Any:
    """Build the executor named on the command line (`local`; `dask` with a scheduler address)."""
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "dask":
        from dtnt_pipeline.runner.dask_executor import DaskExecutor

        return DaskExecutor(scheduler)
    raise ValueError(f"unknown executor {kind!r}; choose 'local' or 'dask'")
