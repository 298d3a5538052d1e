"""Closed-form box geometry, vectorised: the analytic twin of the pybullet queries.

Used by the world generator (clearance of start and goal over the obstacles' whole motion) and
by the tests as an oracle for the pybullet lidar and clearance.
"""

from __future__ import annotations

import numpy as np


def box_box_distance(c1: np.ndarray, h1: np.ndarray, c2: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Euclidean distance between axis-aligned boxes (0 where they overlap); broadcasts over (..., 3)."""
    gap = np.abs(np.asarray(c1) - np.asarray(c2)) - (np.asarray(h1) + np.asarray(h2))
    return np.linalg.norm(np.maximum(gap, 0.0), axis=-1)


def ray_box_distance(origins: np.ndarray, dirs: np.ndarray, centres: np.ndarray,
                     half_extents: np.ndarray) -> np.ndarray:
    """Distance along each unit ray to the nearest box (slab method); inf where none is hit.

    origins, dirs: (R, 3); centres, half_extents: (B, 3). Returns (R,). A ray starting inside
    a box reports 0.
    """
    o = origins[:, None, :]
    d = dirs[:, None, :]
    lo = (centres - half_extents)[None]
    hi = (centres + half_extents)[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    # A ray parallel to a slab: inside it -> (-inf, inf), outside -> empty.
    par = d == 0
    inside = (o >= lo) & (o <= hi)
    tmin_ax = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    tmax_ax = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    tnear = tmin_ax.max(axis=-1)
    tfar = tmax_ax.min(axis=-1)
    hit = (tfar >= np.maximum(tnear, 0.0))
    t = np.where(hit, np.maximum(tnear, 0.0), np.inf)
    return t.min(axis=-1)
