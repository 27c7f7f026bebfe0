"""Sites: road networks placed in synthetic cities, each seeded from (seed, site index) alone.

Scenario i happens at site i % num_sites (num_sites = min(N, MAX_SITES)), so small runs give every scenario
its own road network and large runs reuse a bounded set (city files stay small). Sites 0-5 have one layout
each (FIRST_KINDS); the layouts of the others are drawn with LAYOUT_WEIGHTS. Site j lies in city
j % NUM_CITIES, at its own slot on a 1 km grid of that city, rotated by a random angle.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dtnt_pipeline.synth import naming
from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.layouts import LAYOUT_WEIGHTS, make_layout

NUM_CITIES = 3
MAX_SITES = 96
SITE_SPACING_M = 1000.0
SITE_KEY, SCENARIO_KEY = 1, 0  # first spawn-key element of the site / scenario seed sequences
# The first sites take every layout once (so even a handful of scenarios shows them all); the others are drawn
# with LAYOUT_WEIGHTS.
FIRST_KINDS = ("four_way", "roundabout", "t_junction", "merge", "curve", "straight")


@dataclass(frozen=True)
class Site:
    """One road network: `graph` in its city's world frame (metres). On a real city map (synth/realmap.py)
    `city_name` is the map's city and `lane_ids` (L,) the map's lane ids; both empty on synthetic maps."""

    index: int
    city: int
    kind: str
    graph: LaneGraph
    city_name: str = ""
    lane_ids: tuple[str, ...] = ()

    def lane_id(self, lane: int) -> str:
        """The id lane `lane` is written with (the map's id on a real map)."""
        return self.lane_ids[lane] if self.lane_ids else str(naming.lane_id(self.index, lane))

    def city_label(self, fmt: str) -> str:
        """The city name as written in format `fmt`."""
        return self.city_name or naming.city_name(fmt, self.city)


def num_sites(num_scenarios: int) -> int:
    """How many sites a run of `num_scenarios` uses."""
    return max(1, min(num_scenarios, MAX_SITES))


def site_origin(site: int) -> np.ndarray:
    """(2,) world position (m) of the site's local origin in its city."""
    slot = site // NUM_CITIES
    return SITE_SPACING_M * np.array([1.0 + slot % 8, 1.0 + slot // 8])


@lru_cache(maxsize=2 * MAX_SITES)
def make_site(seed: int, site: int) -> Site:
    """Site `site` of a run with `seed` (cached per process)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SITE_KEY, site)))
    kinds = sorted(LAYOUT_WEIGHTS)
    weights = np.array([LAYOUT_WEIGHTS[k] for k in kinds])
    drawn = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
    kind = FIRST_KINDS[site] if site < len(FIRST_KINDS) else drawn
    graph = make_layout(kind, rng)
    angle = float(rng.uniform(0.0, 2 * np.pi))
    return Site(site, site % NUM_CITIES, kind, graph.transformed(angle, site_origin(site)))


def scenario_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of scenario `index` (independent of workers and of the other scenarios)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SCENARIO_KEY, index)))


@lru_cache(maxsize=2 * MAX_SITES)
def make_real_site(map_paths: tuple[str, ...], seed: int, site: int) -> Site:
    """Site `site` on the real maps `map_paths` (Argoverse 1 XML or Argoverse 2 JSON): map site % len(map_paths),
    a window of its lane graph around a junction drawn from (seed, site) alone (see synth/realmap.py)."""
    from dtnt_pipeline.synth import realmap

    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SITE_KEY, site)))
    path = map_paths[site % len(map_paths)]
    centres = realmap.junction_centres(path)
    graph, ids = realmap.window_graph(path, centres[int(rng.integers(len(centres)))])
    city = realmap.read_lanes(path).city if graph.kind == "real_av1" else ""
    return Site(site, site % len(map_paths), graph.kind, graph, city, ids)
