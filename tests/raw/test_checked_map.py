"""A city map checked once when loaded (issue 28): raw.validate.clean_map_bounds is what check_scenario finds for
a clean map and None otherwise, and check_scenario trusts it only for the very polylines it was computed on."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from dtnt_pipeline.raw import read_unit
from dtnt_pipeline.raw.argoverse1_map import find_city_maps
from dtnt_pipeline.raw.scenario import MapPolylines
from dtnt_pipeline.raw.validate import CHECKED_MAP, MAP_MARGIN_M, check_scenario, clean_map_bounds

GENERATED = Path(__file__).resolve().parents[2] / "data_samples" / "argoverse1"


def _scenario():  # type: ignore[no-untyped-def]
    maps = {city: str(path) for city, path in find_city_maps(GENERATED / "map_files").items()}
    csv = sorted((GENERATED / "data").glob("*.csv"))[0]
    return next(iter(read_unit("argoverse1", str(csv), maps)))


def _with_points(polylines: MapPolylines, points: np.ndarray) -> MapPolylines:
    return dataclasses.replace(polylines, points_m=points)


def test_clean_bounds_are_the_map_box_widened_by_the_margin() -> None:
    polylines = _scenario().map_polylines
    lo, hi = clean_map_bounds(polylines)  # type: ignore[misc]
    points = polylines.points_m
    np.testing.assert_array_equal(lo, points.min(axis=0) - MAP_MARGIN_M)  # brute force, per axis
    np.testing.assert_array_equal(hi, points.max(axis=0) + MAP_MARGIN_M)
    bad = points.copy()
    bad[3, 1] = np.nan
    assert clean_map_bounds(_with_points(polylines, bad)) is None
    bad[3, 1] = 2.0e7  # finite but beyond MAX_ABS_COORD_M
    assert clean_map_bounds(_with_points(polylines, bad)) is None


def test_the_reader_marks_a_clean_city_map_and_the_check_matches_a_full_one() -> None:
    scenario = _scenario()
    marked, bounds = scenario.extra[CHECKED_MAP]  # type: ignore[misc]
    assert marked is scenario.map_polylines
    for got, want in zip(bounds, clean_map_bounds(scenario.map_polylines), strict=True):  # type: ignore[arg-type]
        np.testing.assert_array_equal(got, want)
    full = check_scenario(dataclasses.replace(scenario, extra={"warnings": []}))  # no mark: every point checked
    fast = check_scenario(scenario)
    assert fast.target_errors.keys() == full.target_errors.keys()
    assert fast.scenario.extra["warnings"] == full.scenario.extra["warnings"]
    np.testing.assert_array_equal(fast.scenario.tracks.valid, full.scenario.tracks.valid)
    assert fast.scenario.map_polylines is full.scenario.map_polylines  # a clean map is kept as it is


def test_a_mark_for_other_polylines_is_not_trusted() -> None:
    """A map whose points changed after the mark (another object) is checked point by point: its bad polyline is
    dropped with a warning although the mark says "clean"."""
    scenario = _scenario()
    points = scenario.map_polylines.points_m.copy()
    points[0, 0] = np.inf
    changed = dataclasses.replace(scenario, map_polylines=_with_points(scenario.map_polylines, points))
    checked = check_scenario(changed)
    assert checked.scenario.map_polylines.num_polylines == scenario.map_polylines.num_polylines - 1
    assert any("map polyline(s)" in reason for _, reason in checked.scenario.extra["warnings"])
