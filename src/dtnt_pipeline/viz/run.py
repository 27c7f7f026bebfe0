"""`dtnt plot`: a config -> the figure it names, written to disk."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.viz.figures import figure_format, plot_comparison, plot_grid, plot_scene, save_figure
from dtnt_pipeline.viz.load import (
    Selection,
    load_scene,
    load_scenes,
    load_selections,
    pick_selections,
    random_sample_ids,
)
from dtnt_pipeline.workdir import WorkDir, check_output_path


@dataclass(frozen=True)
class PlotConfig:
    """What `dtnt plot` draws.

    Exactly one of sample_id / random_count. predictions: predictions.parquet files (world frame), each
    row's selector naming its panel; compare: panel names to draw, in order (None: every selector found).
    heatmaps: True requires WORK/heatmaps, False leaves them out, None draws them when present.
    """

    data_dir: Path
    out: Path
    sample_id: str | None = None
    random_count: int | None = None
    seed: int = 0
    predictions: tuple[Path, ...] = ()
    compare: tuple[str, ...] | None = None
    heatmaps: bool | None = None

    def __post_init__(self) -> None:
        check_fields(self, random_count="random")  # --random: the panels of one figure (docs/bounds.md)


def _check(config: PlotConfig) -> None:
    figure_format(config.out)
    check_output_path(config.out)
    if (config.sample_id is None) == (config.random_count is None):
        raise StageError("give exactly one of --sample-id and --random")
    if config.compare is not None and not config.predictions:
        raise StageError("--compare picks among the selectors of --predictions files: give at least one")


def _plot_sample(config: PlotConfig, sample_id: str) -> None:
    scene = load_scene(config.data_dir, sample_id, heatmaps=config.heatmaps)
    found = load_selections(config.predictions, [scene], WorkDir(config.data_dir).vectors)[0]
    if config.predictions and not found:
        files = ", ".join(str(p) for p in config.predictions)
        raise StageError(f"no prediction for {sample_id} in {files}")
    picked = pick_selections(found, config.compare)
    if config.compare is not None or len(picked) > 1:
        fig = plot_comparison(scene, picked)
    else:
        fig = plot_scene(scene, next(iter(picked.values()), None))
    save_figure(fig, config.out)


def _grid_selection(found: dict[str, Selection], compare: tuple[str, ...] | None) -> Selection | None:
    """The first --compare selector (or the first found) of one grid sample; None when it has none."""
    if compare:
        return found.get(compare[0])
    return next(iter(found.values()), None)


def _plot_random(config: PlotConfig, count: int) -> None:
    ids = random_sample_ids(WorkDir(config.data_dir).vectors, count, config.seed)
    if not ids:
        raise StageError(f"{WorkDir(config.data_dir).vectors} holds no samples")
    scenes = load_scenes(config.data_dir, ids, heatmaps=config.heatmaps)
    found = load_selections(config.predictions, scenes, WorkDir(config.data_dir).vectors)
    save_figure(plot_grid(scenes, [_grid_selection(f, config.compare) for f in found]), config.out)


def plot(config: PlotConfig) -> Path:
    """Draw the figure `config` names and write it to config.out (StageError on bad input); returns the path."""
    _check(config)
    if config.sample_id is not None:
        _plot_sample(config, config.sample_id)
    elif config.random_count is not None:
        _plot_random(config, config.random_count)
    return Path(config.out)
