"""Executors: one interface to map a top-level function over tasks, results streamed back.

`LocalExecutor` runs in-process for one worker and on joblib (loky) processes for more. Results come back as
they finish (unordered); callers must not depend on their order.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol, TypeVar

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

        parallel = Parallel(n_jobs=self.workers, return_as="generator_unordered", backend="loky")
        yield from parallel(delayed(fn)(task) for task in task_list)


def make_executor(kind: str = "local", workers: int = 1, scheduler: str | None = None) -> Any:
    """Build the executor named on the command line (`local`; `dask` with a scheduler address)."""
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "dask":
        from dtnt_pipeline.io.dask_executor import DaskExecutor

        return DaskExecutor(scheduler)
    raise ValueError(f"unknown executor {kind!r}; choose 'local' or 'dask'")
