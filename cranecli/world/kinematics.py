"""Crane kinematics: joints (slew theta, trolley r, hoist h) to load positions, vectorised.

The mast stands at the origin; theta turns from +x toward +y; the load's bottom centre is at
(r cos theta, r sin theta, h). Its body centre is half a load height above that.
"""

from __future__ import annotations

import numpy as np

from .config import CraneConfig


def joints_to_cartesian(joints: np.ndarray) -> np.ndarray:
    """(..., 3) joints -> (..., 3) load bottom-centre positions in metres."""
    j = np.asarray(joints, dtype=np.float64)
    th, r, h = j[..., 0], j[..., 1], j[..., 2]
    return np.stack([r * np.cos(th), r * np.sin(th), h], axis=-1)


def load_centre(joints: np.ndarray, crane: CraneConfig) -> np.ndarray:
    """(..., 3) centre of the load body."""
    p = joints_to_cartesian(joints)
    p[..., 2] += crane.load_half_extents[2]
    return p


def lidar_origin(joints: np.ndarray, crane: CraneConfig, mount_height: float) -> np.ndarray:
    """(..., 3) the lidar position: above the top centre of the load."""
    p = joints_to_cartesian(joints)
    p[..., 2] += 2 * crane.load_half_extents[2] + mount_height
    return p


def clip_joints(joints: np.ndarray, crane: CraneConfig) -> np.ndarray:
    return np.clip(joints, crane.low, crane.high)


def discrete_steps_needed(start: np.ndarray, goal: np.ndarray, crane: CraneConfig) -> np.ndarray:
    """Empty-world step count with Guo et al.'s action set (trolley+slew combos move both).

    max(|d theta| / 1 deg, |d r| / 1 m) + |d h| / 1 m, rounded up: the fairness rule of the tasks.
    """
    d = np.abs(np.asarray(goal, dtype=np.float64) - np.asarray(start, dtype=np.float64))
    s = np.asarray(crane.discrete_step)
    n = d / s
    return np.ceil(np.maximum(n[..., 0], n[..., 1]) + n[..., 2] - 1e-9)
