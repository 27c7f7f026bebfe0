"""The optimiser's budget options, one spelling for `dtnt pseudo-label`, `dtnt predict` and `dtnt ablation`.

`--time-ms` and `--max-evals` both default to "not given"; `optimize.settings.Budget.from_options` is the one
rule that turns them (and `--seed`) into a budget: each limit given applies and the search stops at the first
one reached; neither given: DEFAULT_TIME_MS; `--max-evals` alone: no time limit (reproducible).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import click

from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.optimize.settings import DEFAULT_TIME_MS

F = TypeVar("F", bound=Callable[..., object])

TIME_MS_HELP = (
    f"wall-clock budget per sample, milliseconds [default: {DEFAULT_TIME_MS:g}, or none when --max-evals is "
    "given]; with --max-evals as well, the search stops at whichever limit it reaches first."
)
MAX_EVALS_HELP = (
    "goal sets evaluated per sample, a true cap; without --time-ms the result depends only on the data and --seed."
)


def budget_options(prefix: str) -> Callable[[F], F]:
    """--time-ms and --max-evals (both None when not given), their help starting with `prefix`."""

    def add(func: F) -> F:
        func = click.option("--max-evals", type=bounded("max_evals"), default=None,
                            help=f"{prefix}{MAX_EVALS_HELP}")(func)  # fmt: skip
        return click.option("--time-ms", type=bounded("time_ms"), default=None,
                            help=f"{prefix}{TIME_MS_HELP}")(func)  # fmt: skip

    return add
