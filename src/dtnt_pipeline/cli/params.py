"""Click parameter types of every numeric option, built from the one table of bounds (`dtnt_pipeline.bounds`).

`bounded("lr")` is the type of `--lr`: click's FloatRange / IntRange with the table's ends (so `--help` shows
the range) that also refuses NaN and infinities; `bounded_list("nms_thresholds_m")` a comma-separated list
whose every item is checked. A bad value is click's usage error (exit 2) naming the option and the range,
raised while the command line is parsed, before any work. The configs check the same table in
`__post_init__`, so the Python API refuses the same values.
"""

from __future__ import annotations

from typing import Any

import click

from dtnt_pipeline.bounds import BOUNDS, Bound


class _Checked:
    """The table's check after click's own conversion (which lets NaN through every range)."""

    bound: Bound

    def _checked(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        why = self.bound.problem(value)
        if why is not None:
            self.fail(f"{why}: it must be {self.bound.describe()}", param, ctx)  # type: ignore[attr-defined]
        return value


class BoundedFloat(_Checked, click.FloatRange):
    """A finite real option within its BOUNDS entry."""

    def __init__(self, key: str) -> None:
        self.key, self.bound = key, BOUNDS[key]
        b = self.bound
        super().__init__(min=b.low, max=b.high, min_open=b.low_open, max_open=b.high_open)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        """Parse, then check against the table (NaN, infinities and the range)."""
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number: it must be {self.bound.describe()}", param, ctx)
        return self._checked(number, param, ctx)


class BoundedInt(_Checked, click.IntRange):
    """An integer option within its BOUNDS entry."""

    def __init__(self, key: str) -> None:
        self.key, self.bound = key, BOUNDS[key]
        b = self.bound
        low = None if b.low is None else int(b.low)
        high = None if b.high is None else int(b.high)
        super().__init__(min=low, max=high, min_open=b.low_open, max_open=b.high_open)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        """Parse (an integer only: "1.5" and "nan" are refused), then check the range."""
        if isinstance(value, int) and not isinstance(value, bool):
            return self._checked(value, param, ctx)
        try:
            number = int(str(value).strip())
        except ValueError:
            self.fail(f"{value!r} is not an integer: it must be {self.bound.describe()}", param, ctx)
        return self._checked(number, param, ctx)


class BoundedList(click.ParamType):
    """A comma-separated list of reals, each within the BOUNDS entry `key`; converts to a tuple of floats."""

    name = "list"

    def __init__(self, key: str) -> None:
        self.key, self.item = key, BoundedFloat(key)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        """'1,2.5' -> (1.0, 2.5); an empty list or a bad item is refused."""
        items = list(value) if isinstance(value, tuple) else [t for t in str(value).split(",") if t.strip()]
        if not items:
            self.fail(
                f"{value!r} holds no value: each item must be {self.item.bound.describe()}, comma-separated", param, ctx
            )
        return tuple(float(self.item.convert(t, param, ctx)) for t in items)


def bounded(key: str) -> BoundedFloat | BoundedInt:
    """The click type of the numeric option whose bounds are BOUNDS[key]."""
    return BoundedInt(key) if BOUNDS[key].integer else BoundedFloat(key)


def bounded_list(key: str) -> BoundedList:
    """The click type of a comma-separated list option whose items have the bounds BOUNDS[key]."""
    return BoundedList(key)
