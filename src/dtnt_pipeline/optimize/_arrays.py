"""Element-wise copies for numba code: slice assignment (a[:] = b) is slow to compile, loops are not."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def copy_1d(dst: np.ndarray, src: np.ndarray) -> None:
    """dst[i] = src[i] for every i (same length)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@numba.njit(cache=True, nogil=True)
def copy_2d(dst: np.ndarray, src: np.ndarray) -> None:
    """dst[i, j] = src[i, j] for every i, j (same shape)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@numba.njit(cache=True, nogil=True)
def fill_1d(dst: np.ndarray, value: float) -> None:
    """dst[i] = value for every i."""
    for i in range(dst.shape[0]):
        dst[i] = value


@numba.njit(cache=True, nogil=True)
def fill_2d(dst: np.ndarray, value: float) -> None:
    """dst[i, j] = value for every i, j."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = value
