"""Elementwise functions whose bits do not depend on the CPU numpy runs on.

numpy picks an inner loop for many float64 ufuncs when it is imported, by the CPU's
features (`numpy._core._multiarray_umath.__cpu_targets_info__`): `np.arctan2`, `np.exp`,
`np.log`, `np.log1p`, `np.tanh`, `np.power`... run SIMD kernels (SVML on AVX-512) that can
differ from the C library's routine in the last bit, so a run recorded on one machine
would not re-simulate bit for bit on another (or under `NPY_DISABLE_CPU_FEATURES`). The
world's physics, sensing, metrics and scenario geometry use these instead: each element
through the C library's scalar routine (Python's `math`), as numpy's own baseline loop
does. Elementwise + - * / and sqrt, comparisons, min/max, hypot (numpy calls the C
library's for every CPU) and numpy's sums (one pairwise order on every CPU) need nothing.
float64 `np.sin` and `np.cos` give the C library's bits at every CPU level numpy offers
on x86-64 (tests/integration/test_resim_kernels.py checks it where it runs), so they stay.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["atan2", "log1p"]


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The angle of each point (x, y), rad in [-π, π], as the C library's atan2 gives it (arrays
    broadcast together; the bits of `np.arctan2` depend on the CPU's SIMD level)."""
    y, x = np.broadcast_arrays(np.asarray(y, dtype=float), np.asarray(x, dtype=float))
    return np.fromiter(map(math.atan2, y.ravel().tolist(), x.ravel().tolist()), float, y.size).reshape(y.shape)


def log1p(x: np.ndarray) -> np.ndarray:
    """Each log(1 + x) as the C library computes it (the bits of `np.log1p` depend on the CPU)."""
    x = np.asarray(x, dtype=float)
    return np.fromiter(map(math.log1p, x.ravel().tolist()), float, x.size).reshape(x.shape)
