"""The robots' sensors, played by the world: who neighbours whom, and what each perceives.

Neighbour identity comes from geometry alone (the CCW ring around the target), as
an anonymous robot's sensors would find it. One argsort per tick serves every robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from world import libm


def angles_about(pos: np.ndarray, target_pos: np.ndarray) -> np.ndarray:
    """Each robot's polar angle about the target, (N,) rad in (-π, π]."""
    # Column by column: broadcasting an (N, 2) array against a (2,) one is slow in numpy.
    return libm.atan2(pos[:, 1] - target_pos[1], pos[:, 0] - target_pos[0])  # not np.arctan2: its bits depend on the CPU


def ring_from_angles(phi: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Ids of the live robots in CCW order of angle; ties (one ray) go by id.

    A stable sort is also the fast one here: in a formation labelled CCW the angles
    by id are already a rotated sorted run.
    """
    if alive is not None:
        alive = np.asarray(alive, dtype=bool)
    if alive is None or (alive.size and alive.all()):  # everyone: the ids need no gathering
        return np.argsort(phi, kind="stable")
    ids = np.flatnonzero(alive)
    return ids[np.argsort(phi[ids], kind="stable")]


def ccw_ring(pos: np.ndarray, target_pos: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Ids of the live robots in CCW order of their angle about the target (ties by id)."""
    return ring_from_angles(angles_about(pos, np.asarray(target_pos, dtype=float)), alive)


def _ring_neighbours(ring: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    if ring.size == n:  # everyone in the ring: the scatters fill every slot
        next_idx, prev_idx = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    else:
        next_idx, prev_idx = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
    if ring.size >= 2:
        next_idx[ring[:-1]] = ring[1:]
        next_idx[ring[-1]] = ring[0]
        prev_idx[ring[1:]] = ring[:-1]
        prev_idx[ring[0]] = ring[-1]
    elif ring.size == 1:
        next_idx[ring] = prev_idx[ring] = -1
    return next_idx, prev_idx


@dataclass(frozen=True)
class Geometry:
    """One tick's ring geometry about the target, computed once for the metrics and the sensing.

    `phi` holds every robot's angle (present or not), `ring` the ids of the robots in
    the ring in CCW order (ties by id), `next_idx`/`prev_idx` each robot's CCW
    neighbours (-1 outside the ring, or for a lone robot); `alive` is the mask it was
    computed for (None: everyone). Valid only for the positions and target it came from.
    """

    phi: np.ndarray
    ring: np.ndarray
    next_idx: np.ndarray
    prev_idx: np.ndarray
    alive: np.ndarray | None = None


def geometry(pos: np.ndarray, target_pos: np.ndarray, alive: np.ndarray | None = None) -> Geometry:
    """The angles about the target, the CCW ring and the neighbours, from one arctan2 and one sort.

    Exactly what `angles_about`, `ring_from_angles` and `neighbours` give for the same
    arguments; pass the result to `Metrics.record(..., geometry=)` and read the sensing's
    neighbours from `next_idx`/`prev_idx`.
    """
    phi = angles_about(pos, np.asarray(target_pos, dtype=float))
    live = None if alive is None else np.asarray(alive, dtype=bool)
    ring = ring_from_angles(phi, live)
    next_idx, prev_idx = _ring_neighbours(ring, pos.shape[0])
    return Geometry(phi, ring, next_idx, prev_idx, live)


def neighbours(pos: np.ndarray, target_pos: np.ndarray,
               alive: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(next_idx, prev_idx), each (N,) int: every live robot's CCW neighbours around the target.

    Dead robots are not in the ring and get -1. A lone robot has no neighbours (-1);
    of two, each is the other's next and previous. With a `Geometry` of this tick at
    hand, read its `next_idx`/`prev_idx` instead: they are the same arrays.
    """
    return _ring_neighbours(ccw_ring(pos, target_pos, alive), pos.shape[0])


def _as_complex(a: np.ndarray) -> np.ndarray:
    """An (N, 2) float array's rows as N complex numbers (a view when it can be)."""
    return np.ascontiguousarray(a, dtype=float).reshape(-1, 2).view(np.complex128).ravel()


def relative_measurements(
    pos: np.ndarray, vel: np.ndarray, target_pos: np.ndarray, target_vel: np.ndarray,
    next_idx: np.ndarray, prev_idx: np.ndarray, noise_rng: np.random.Generator | None = None,
    noise_std_m: float = 0.0, noise_std_mps: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each robot's view, "other minus me": (target_rel, next_rel, prev_rel), each (N, 4).

    Rows are (dx, dy, dvx, dvy); a missing neighbour's row is NaN. With a generator
    and a positive std, independent Gaussian noise is added to every position
    (std_m) and velocity (std_mps) component.
    """
    n = pos.shape[0]
    # A row (x, y) as one complex number: numpy is slow on short rows (an (N, 4) array
    # against a (4,) one, or made by concatenating (N, 2) ones), and a complex difference
    # is the two float differences.
    zp, zv = _as_complex(pos), _as_complex(vel)
    me = np.empty((n, 2), dtype=np.complex128)  # (position, velocity): one gather per neighbour
    me[:, 0], me[:, 1] = zp, zv
    rel = np.empty((3, n, 2), dtype=np.complex128)
    tp, tv = np.asarray(target_pos, dtype=float), np.asarray(target_vel, dtype=float)
    np.subtract(complex(tp[0], tp[1]), zp, out=rel[0, :, 0])
    np.subtract(complex(tv[0], tv[1]), zv, out=rel[0, :, 1])
    for k, idx in ((1, next_idx), (2, prev_idx)):
        missing = idx < 0
        any_missing = bool(missing.any())
        # np.take, not me[idx]: far cheaper for row gathers
        np.subtract(np.take(me, np.where(missing, 0, idx) if any_missing else idx, axis=0), me, out=rel[k])
        if any_missing:
            rel[k][missing] = complex(math.nan, math.nan)
    out = rel.view(np.float64)  # (3, N, 4)
    if noise_rng is not None:
        # Drawn only when used, so turning noise on never shifts another stream.
        if noise_std_m > 0.0:
            out[:, :, :2] += noise_rng.normal(0.0, noise_std_m, size=(3, n, 2))
        if noise_std_mps > 0.0:
            out[:, :, 2:] += noise_rng.normal(0.0, noise_std_mps, size=(3, n, 2))
    return out[0], out[1], out[2]


def ring_is_ordered(ring: np.ndarray) -> bool:
    """Whether a cyclic sequence of ids is a rotation of increasing ids.

    A rotation of a sorted sequence has exactly one cyclic descent; any swap adds more.
    """
    if ring.size <= 2:
        return True
    descents = int(np.count_nonzero(ring[1:] < ring[:-1])) + int(ring[0] < ring[-1])
    return descents == 1


def ring_order_ok(pos: np.ndarray, target_pos: np.ndarray, alive: np.ndarray | None = None) -> bool:
    """Whether the live robots' cyclic CCW order around the target is their id order (rotated)."""
    return ring_is_ordered(ccw_ring(pos, target_pos, alive))
