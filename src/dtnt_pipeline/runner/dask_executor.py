"""`DaskExecutor`: run tasks on a dask.distributed cluster (`--executor dask --scheduler tcp://HOST:PORT`).

Every worker must import the same dtnt_pipeline version and see the stage directories (inputs and outputs) at
the same absolute paths, on a shared filesystem: a task writes its shard itself and sends back only a summary.
Tasks are pure, so re-running one is safe: the scheduler re-runs the tasks of a worker that dies
(`distributed.scheduler.allowed-failures`), and `retries` re-runs a task that raised.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from dtnt_pipeline.errors import StageError

T = TypeVar("T")
R = TypeVar("R")

INSTALL_HINT = "pip install 'dtnt-pipeline[dask]' (or: pip install 'dask[distributed]')"


def _require_distributed() -> None:
    try:
        import distributed  # noqa: F401
    except ImportError as exc:
        raise StageError(f"--executor dask needs dask.distributed, which is not installed: {INSTALL_HINT}") from exc


class DaskExecutor:
    """Map tasks over the workers of the dask scheduler at `scheduler_address`, results streamed back.

    connect_timeout_s: how long to try to reach the scheduler (None: dask's `distributed.comm.timeouts.connect`,
    30 s unless configured, e.g. DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=5s); retries: re-runs of a task that
    raised.
    """

    def __init__(
        self, scheduler_address: str | None, *, connect_timeout_s: float | None = None, retries: int = 1
    ) -> None:
        if not scheduler_address:
            raise StageError("--executor dask needs --scheduler tcp://HOST:PORT (the address `dask scheduler` prints)")
        _require_distributed()
        self.scheduler_address = scheduler_address
        self.connect_timeout_s = connect_timeout_s
        self.retries = retries

    def connect(self) -> Any:
        """A new `distributed.Client` on the scheduler; StageError with the address and a hint when unreachable."""
        from distributed import Client

        timeout = {} if self.connect_timeout_s is None else {"timeout": self.connect_timeout_s}
        try:
            return Client(self.scheduler_address, set_as_default=False, **timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise StageError(
                f"cannot reach the dask scheduler at {self.scheduler_address}: {exc}. Start one with "
                f"`dask scheduler` and workers with `dask worker {self.scheduler_address}`, check the host, port "
                "and firewall, or run with --executor local"
            ) from exc

    def map(self, fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[R]:
        """Submit every task (client.map), yield results as they complete (as_completed), close the client."""
        task_list = list(tasks)
        if not task_list:
            return
        client = self.connect()
        try:
            futures = client.map(fn, task_list, pure=False, retries=self.retries)
            yield from _stream(client, futures, self.scheduler_address)
        finally:
            client.close()


def _stream(client: Any, futures: list[Any], address: str) -> Iterator[Any]:
    """Results of `futures` in completion order, each released once read; lost workers become a StageError."""
    from concurrent.futures import CancelledError

    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    try:
        for future in as_completed(futures, loop=client.loop):
            result = future.result()
            future.release()
            yield result
    except KilledWorker as exc:
        raise StageError(
            f"a task kept killing the dask workers of {address} ({exc}): out of memory? Results already "
            "committed are kept: run the same command again to resume"
        ) from exc
    except CancelledError as exc:
        raise StageError(
            f"lost the dask scheduler at {address} ({exc}); results already committed are kept: run the same "
            "command again to resume"
        ) from exc
