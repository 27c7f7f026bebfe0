"""A tiny seeded generator usable inside numba code (splitmix64), identical on every machine.

The state is a (1,) uint64 array owned by the caller; numba's own `np.random` is per-thread global
state and is not used anywhere in this package.
"""

from __future__ import annotations

import numba
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0


def new_state(rng: np.random.Generator) -> np.ndarray:
    """A fresh (1,) uint64 generator state drawn from `rng`."""
    return rng.integers(0, 2**63 - 1, size=1, dtype=np.int64).astype(np.uint64)


@numba.njit(cache=True, nogil=True)
def next_u64(state: np.ndarray) -> np.uint64:
    """Advance `state` and return 64 random bits."""
    state[0] += _GOLDEN
    z = state[0]
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@numba.njit(cache=True, nogil=True)
def uniform(state: np.ndarray) -> float:
    """A float in [0, 1)."""
    return float(next_u64(state) >> _S11) * _INV53


@numba.njit(cache=True, nogil=True)
def randint(state: np.ndarray, n: int) -> int:
    """An int in [0, n) (n >= 1)."""
    return min(int(uniform(state) * n), n - 1)
