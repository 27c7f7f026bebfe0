"""The README's "Python API" examples run as written (extracted from README.md, executed in order)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def api_blocks(text: str) -> list[str]:
    """The ```python blocks of the README's "## Python API" section, in order."""
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_section_has_every_promised_example() -> None:
    code = "\n".join(api_blocks(README.read_text()))
    for needle in ("read_unit(", "WorkDirDataset(", "collate_fn", "displacement_metrics(", "optimize_goal_set(",
                   "plot_scene(", "pd.read_parquet(", "load_model(", "predict_batch(", "to_world("):  # fmt: skip
        assert needle in code, needle


def test_readme_python_api_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "readme"}
    blocks = api_blocks(README.read_text())
    assert len(blocks) >= 6
    for number, block in enumerate(blocks):
        exec(compile(block, f"README.md Python API block {number}", "exec"), namespace)
    dataset = namespace["dataset"]
    batch = namespace["batch"]
    assert len(dataset) == len(namespace["vectors"])  # type: ignore[arg-type]
    assert len(batch.sample_ids) == min(4, len(dataset))  # type: ignore[attr-defined,arg-type]
    assert namespace["result"].goals.shape == (6, 2)  # type: ignore[attr-defined]
