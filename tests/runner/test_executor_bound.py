"""runner/executor.LocalExecutor never starts more worker processes than it has tasks."""

from __future__ import annotations

from typing import Any

import joblib
import pytest

from dtnt_pipeline.runner.executor import LocalExecutor


def test_pool_size_is_bounded_by_the_tasks(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[int] = []

    class Recording:
        def __init__(self, n_jobs: int, **kwargs: Any) -> None:
            seen.append(n_jobs)

        def __call__(self, calls: Any) -> Any:
            return (fn(*args, **kwargs) for fn, args, kwargs in calls)

    monkeypatch.setattr(joblib, "Parallel", Recording)
    assert sorted(LocalExecutor(100_000).map(abs, [-1, -2, -3])) == [1, 2, 3]
    assert sorted(LocalExecutor(2).map(abs, [-1, -2, -3])) == [1, 2, 3]
    assert seen == [3, 2]
