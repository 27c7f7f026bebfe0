"""viz: --out's figure format and --random's grid size are checked before anything is drawn."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtnt_pipeline.bounds import BoundError
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.viz.figures import figure_format, figure_formats, new_figure, save_figure
from dtnt_pipeline.viz.run import PlotConfig, plot


@pytest.mark.parametrize(("name", "fmt"), [("a.png", "png"), ("a.PDF", "pdf"), ("a.svg", "svg"), ("a", "png")])
def test_known_suffixes(name: str, fmt: str) -> None:
    assert figure_format(Path(name)) == fmt


@pytest.mark.parametrize("name", ["fig.xyz", "fig.pgf", "fig.png.bak"])
def test_unknown_suffixes_are_refused_naming_the_file(tmp_path: Path, name: str) -> None:
    out = tmp_path / name
    with pytest.raises(StageError, match="is not a figure format") as info:
        save_figure(new_figure((2.0, 2.0)), out)
    assert str(out) in str(info.value) and ".png" in str(info.value)
    assert not list(tmp_path.iterdir())


def test_every_listed_format_is_written(tmp_path: Path) -> None:
    for fmt in ("png", "pdf", "svg", "eps"):
        assert fmt in figure_formats()
        assert save_figure(new_figure((1.0, 1.0)), tmp_path / f"f.{fmt}").stat().st_size > 0


def test_random_grid_is_bounded_before_reading_the_work_dir(tmp_path: Path) -> None:
    PlotConfig(data_dir=tmp_path / "missing", out=tmp_path / "g.png", random_count=100)  # docs/bounds.md: 100
    with pytest.raises(BoundError, match="random_count must be an integer with 1 <= x <= 100: 101 is out of range"):
        plot(PlotConfig(data_dir=tmp_path / "missing", out=tmp_path / "g.png", random_count=101))
    with pytest.raises(StageError, match="is not a figure format"):
        plot(PlotConfig(data_dir=tmp_path / "missing", out=tmp_path / "g.xyz", random_count=1))
