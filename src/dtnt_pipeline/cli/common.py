"""Options and reporting shared by the commands; no stage logic lives here."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import click

from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.io.naming import ERRORS_FILE, MANIFEST_FILE
from dtnt_pipeline.io.os_errors import os_error_message
from dtnt_pipeline.runner.executor import make_executor
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.shards import StageResult

F = TypeVar("F", bound=Callable[..., Any])


def run_options(func: F) -> F:
    """--workers, --overwrite, --max-error-rate, --fail-fast, --executor, --scheduler, --shard-index, --num-shards,
    passed to the command as one `options: RunOptions` (its executor built here, once)."""
    options = [
        click.option(
            "--workers",
            type=bounded("workers"),
            default=1,
            show_default=True,
            help="Worker processes (joblib) for the local executor.",
        ),
        click.option("--overwrite", is_flag=True, help="Replace an existing output instead of resuming it."),
        click.option(
            "--max-error-rate",
            type=bounded("max_error_rate"),
            default=0.05,
            show_default=True,
            help="Exit 1 when the share of skipped inputs exceeds this.",
        ),
        click.option("--fail-fast", is_flag=True, help="Stop at the first skipped input (exit 1)."),
        click.option(
            "--executor",
            type=click.Choice(["local", "dask"]),
            default="local",
            show_default=True,
            help="Where shards run: local processes, or a dask.distributed cluster.",
        ),
        click.option("--scheduler", default=None, help="Dask scheduler address (tcp://HOST:PORT) for --executor dask."),
        click.option(
            "--shard-index",
            type=bounded("shard_index"),
            default=None,
            help="Run only shards with index % num-shards == shard-index (array jobs).",
        ),
        click.option(
            "--num-shards",
            type=bounded("num_shards"),
            default=None,
            help="Number of independent jobs the stage is split into (with --shard-index).",
        ),
    ]

    @functools.wraps(func)
    def command(*args: Any, **kwargs: Any) -> Any:
        return func(*args, options=build_run_options(kwargs), **kwargs)

    for option in reversed(options):
        command = option(command)
    return command  # type: ignore[return-value]


def build_run_options(kwargs: dict[str, Any]) -> RunOptions:
    """Pop the shared run options out of a command's keyword arguments into a RunOptions."""
    workers = kwargs.pop("workers")
    executor, scheduler = kwargs.pop("executor"), kwargs.pop("scheduler")
    with stage_errors():
        pool = make_executor(executor, workers, scheduler)
    return RunOptions(
        executor=pool,
        overwrite=kwargs.pop("overwrite"),
        fail_fast=kwargs.pop("fail_fast"),
        shard_index=kwargs.pop("shard_index"),
        num_shards=kwargs.pop("num_shards"),
        workers=workers,
        max_error_rate=kwargs.pop("max_error_rate"),
    )


def plural(count: int, noun: str) -> str:
    """'1 epoch', '2 epochs'."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


def report(result: StageResult, max_error_rate: float, noun: str = "samples") -> None:
    """Print the one-line summary; exit 1 when the skipped share exceeds `max_error_rate` or when no input
    was read (a stage of 0 readable inputs is a failure, not an empty success)."""
    reused = f", {result.num_shards_reused} shards reused" if result.num_shards_reused else ""
    warnings = f", {result.num_warnings} warnings" if result.num_warnings else ""
    click.echo(
        f"{result.out_dir}: {result.num_rows} {noun} written from {result.num_inputs} inputs, "
        f"{result.num_skipped} skipped{warnings}{reused} in {result.elapsed_s:.1f} s"
    )
    _report_job(result)
    if result.num_skipped:
        click.echo(f"see {result.out_dir / ERRORS_FILE} for the reasons", err=True)
    check_error_rate(result, max_error_rate)


def check_error_rate(result: StageResult, max_error_rate: float) -> None:
    """Exit 1 (with the reason) when no input was read or the skipped share exceeds `max_error_rate`."""
    if result.num_inputs == 0 and (result.num_skipped or result.num_shards):
        click.echo(f"error: {result.out_dir}: no input could be read ({result.num_skipped} skipped)", err=True)
        raise SystemExit(1)
    if result.error_rate > max_error_rate:
        click.echo(
            f"error: {result.error_rate:.1%} of inputs were skipped, above --max-error-rate {max_error_rate:.1%}",
            err=True,
        )
        raise SystemExit(1)


def _report_job(result: StageResult) -> None:
    """For one job of several (--num-shards): whether the stage is now complete, or what to run when it is."""
    if result.manifest_path is None or result.manifest_path.name == MANIFEST_FILE:
        return
    if result.complete:
        click.echo(f"every job has finished: {result.out_dir / MANIFEST_FILE} written")
    else:
        click.echo(
            f"job manifest {result.manifest_path.name} written; when every job has finished run "
            f"`dtnt merge-manifests --stage-dir {result.out_dir}`"
        )


@contextlib.contextmanager
def stage_errors() -> Iterator[None]:
    """Turn a StageError into a one-line `error: ...` message and exit status 1 (no traceback).

    An InputError that reaches a command (a reader's refusal of a file the whole command needs, such as
    `dtnt synth --map-dir` with a broken map) is reported the same way: one line, exit status 1.
    """
    try:
        yield
    except (StageError, InputError) as exc:
        click.echo(f"error: {exc}", err=True)
        raise SystemExit(1) from exc
    except OSError as exc:  # a full disk, a read-only directory: one line naming the file, not a traceback
        click.echo(f"error: {os_error_message(exc)}", err=True)
        raise SystemExit(1) from exc
