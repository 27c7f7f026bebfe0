"""Deterministic identifiers and time bases of each format (no clocks, no random ids: hashes of the seed).

Formats: "argoverse1" (scenario id = CSV stem, a decimal integer; track ids UUID-like), "argoverse2"
(scenario id a UUID; track ids decimal strings, ego "AV"), "waymo" (scenario id 16 hex digits; integer
track ids). Lane ids are integers unique within a city: LANE_ID_BASE + site * LANE_ID_STRIDE + lane.
"""

from __future__ import annotations

import hashlib
import uuid
from dataclasses import dataclass

import numpy as np

FORMATS = ("argoverse1", "argoverse2", "waymo")
LANE_ID_BASE = 20_000_000
LANE_ID_STRIDE = 2_000
AV1_EGO_ID = "00000000-0000-0000-0000-000000000000"
AV1_EPOCH_S = 315_970_000.0
AV2_EPOCH_NS = 315_980_000_000_000_000


@dataclass(frozen=True)
class TimeBase:
    """num_steps T at DT_S = 0.1 s, of which the first num_observed are the history (the last one is "now")."""

    num_steps: int
    num_observed: int
    dt_s: float = 0.1

    @property
    def num_future(self) -> int:
        """Future steps T - num_observed."""
        return self.num_steps - self.num_observed


TIME_BASES = {
    "argoverse1": TimeBase(50, 20),
    "argoverse2": TimeBase(110, 50),
    "waymo": TimeBase(91, 11),
}


def _digest(*parts: object) -> bytes:
    return hashlib.sha256(":".join(str(p) for p in parts).encode()).digest()


def scenario_id(fmt: str, seed: int, index: int) -> str:
    """The scenario id of scenario `index` of a run with `seed`, as the format's reader reports it."""
    if fmt == "argoverse1":
        return str(index + 1)
    if fmt == "argoverse2":
        return str(uuid.UUID(bytes=_digest("av2", seed, index)[:16], version=4))
    if fmt == "waymo":
        return _digest("waymo", seed, index)[:8].hex()
    raise ValueError(f"unknown format {fmt!r}")


def track_ids(fmt: str, index: int, num_agents: int, ego: int) -> np.ndarray:
    """(A,) str track ids for the agents of scenario `index`; row `ego` is the recording vehicle."""
    base = 1000 + 100 * index
    ids = []
    for a in range(num_agents):
        if fmt == "argoverse1":
            ids.append(AV1_EGO_ID if a == ego else f"00000000-0000-0000-0000-{base + a:012d}")
        elif fmt == "argoverse2":
            ids.append("AV" if a == ego else str(base + a))
        else:
            ids.append(str(base + a))
    return np.array(ids, dtype=object)


def timestamps(fmt: str, index: int, tb: TimeBase, rng: np.random.Generator) -> np.ndarray:
    """(T,) float64 timestamps (s): Argoverse 1 absolute with +-3 ms jitter (rounded to 1 us), else 0.1 k."""
    t = tb.dt_s * np.arange(tb.num_steps)
    if fmt == "argoverse1":
        jitter = rng.uniform(-0.003, 0.003, tb.num_steps)
        return np.round(AV1_EPOCH_S + 20.0 * index + t + jitter, 6)
    return np.round(t, 6)


def lane_id(site: int, lane: int) -> int:
    """Map id of `lane` of site `site`."""
    return LANE_ID_BASE + site * LANE_ID_STRIDE + lane


def city_name(fmt: str, city: int) -> str:
    """City name as written: "SYN0" (Argoverse 1 CSV column and map file), "syn0" elsewhere."""
    return f"SYN{city}" if fmt == "argoverse1" else f"syn{city}"
