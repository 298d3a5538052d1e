"""The lidar above the hook: ray fan geometry and one batched pybullet ray cast per scan.

128 columns over 2 pi (azimuth) and 16 rows over the vertical field of view, cast from the lidar
origin between min_range and max_range. A scan is a (rows, cols) array of distances in metres,
max_range where nothing is hit; `normalise` maps it to [0, 1] for the networks.
"""

from __future__ import annotations

import numpy as np

from .config import LidarConfig

# Collision group of the bodies the rays see (the obstacles' ray meshes, see scene.py). The load
# is in no such group: rays start above it and would otherwise hit its own top face.
RAY_GROUP = 1


def azimuths(cfg: LidarConfig) -> np.ndarray:
    return np.arange(cfg.columns) * (2 * np.pi / cfg.columns)


def elevations(cfg: LidarConfig) -> np.ndarray:
    return np.linspace(-cfg.vertical_fov / 2, cfg.vertical_fov / 2, cfg.rows) + cfg.pitch


def ray_directions(cfg: LidarConfig) -> np.ndarray:
    """(rows * cols, 3) unit vectors, row-major: row i is elevation i, column j azimuth j."""
    az, el = azimuths(cfg), elevations(cfg)
    el_g, az_g = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(el_g) * np.cos(az_g), np.cos(el_g) * np.sin(az_g), np.sin(el_g)], axis=-1)
    return d.reshape(-1, 3)


def scan_points(scan: np.ndarray, origin: np.ndarray, cfg: LidarConfig,
                dirs: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) world points of the returns of a scan (metres, (rows, cols)) cast from `origin`.

    Rays that hit nothing (at max_range) give no point. The inverse of `Lidar.scan` up to noise
    and quantisation: what a planner can know of the obstacles from its own sensor. `dirs`: the
    fan of `ray_directions(cfg)`, when the caller keeps it.
    """
    dist = np.asarray(scan, dtype=np.float64).ravel()
    hit = dist < cfg.max_range - 1e-3
    fan = ray_directions(cfg) if dirs is None else dirs
    return np.asarray(origin, dtype=np.float64) + fan[hit] * dist[hit, None]


class Lidar:
    """Casts the fan from an origin with `rayTestBatch`; all geometry precomputed once."""

    def __init__(self, client, cfg: LidarConfig):
        self.client = client
        self.cfg = cfg
        self.dirs = ray_directions(cfg)
        self._near = self.dirs * cfg.min_range
        self._far = self.dirs * cfg.max_range
        self._span = cfg.max_range - cfg.min_range
        self._az, self._el = azimuths(cfg), elevations(cfg)

    def candidate_rays(self, origin: np.ndarray, centres: np.ndarray,
                       half_extents: np.ndarray) -> np.ndarray:
        """(rows * cols,) mask of rays that may hit a box: a conservative cull before Bullet.

        Each box within range covers an azimuth interval (the angular span of its footprint seen
        from the lidar, all of 2 pi when the lidar is above it) and an elevation interval (from its
        lowest to its highest point at the nearest/farthest horizontal distance). A ray outside every
        box's intervals cannot hit, so only the others are cast: the result is identical to casting
        all rays, at a fraction of the cost when few obstacles are near.
        """
        cfg = self.cfg
        rel = centres - origin
        lo, hi = rel - half_extents, rel + half_extents
        gap = np.maximum(np.maximum(lo, -hi), 0.0)
        near = np.linalg.norm(gap, axis=1) <= cfg.max_range
        if not near.any():
            return np.zeros(cfg.rows * cfg.columns, dtype=bool)
        lo, hi, rel, gap = lo[near], hi[near], rel[near], gap[near]
        d_near = np.linalg.norm(gap[:, :2], axis=1)
        cx = np.stack([lo[:, 0], hi[:, 0], lo[:, 0], hi[:, 0]], axis=1)
        cy = np.stack([lo[:, 1], lo[:, 1], hi[:, 1], hi[:, 1]], axis=1)
        d_far = np.hypot(cx, cy).max(axis=1)
        zlo, zhi = lo[:, 2], hi[:, 2]
        e_max = np.arctan2(zhi, np.where(zhi > 0, np.maximum(d_near, 1e-9), d_far))
        e_min = np.arctan2(zlo, np.where(zlo < 0, np.maximum(d_near, 1e-9), d_far))
        rows = (self._el[None, :] >= e_min[:, None] - 1e-6) & (self._el[None, :] <= e_max[:, None] + 1e-6)
        # Azimuth span of the footprint corners around the centre's direction (wrap-safe).
        c_ang = np.arctan2(rel[:, 1], rel[:, 0])
        ang = np.angle(np.exp(1j * (np.arctan2(cy, cx) - c_ang[:, None])))
        a_lo, a_hi = ang.min(axis=1) - 1e-6, ang.max(axis=1) + 1e-6
        above = d_near <= 1e-9  # the lidar is over the footprint: every azimuth
        diff = np.angle(np.exp(1j * (self._az[None, :] - c_ang[:, None])))
        cols = ((diff >= a_lo[:, None]) & (diff <= a_hi[:, None])) | above[:, None]
        mask = (rows[:, :, None] & cols[:, None, :]).any(axis=0)
        return mask.ravel()

    def scan(self, origin: np.ndarray, rng: np.random.Generator | None = None,
             boxes: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(rows, cols) float32 distances in metres from `origin`; seeded Gaussian noise if set.

        Column 0 looks along +x. With `boxes` (centres, half extents of the obstacles now), rays that
        cannot hit are culled before the Bullet cast (see `candidate_rays`); without, every ray is cast.
        """
        o = np.asarray(origin, dtype=np.float64)
        dist = np.full(self.dirs.shape[0], self.cfg.max_range)
        if boxes is None:
            idx = None
            near, far = self._near, self._far
        else:
            idx = np.flatnonzero(self.candidate_rays(o, *boxes))
            near, far = self._near[idx], self._far[idx]
        near, far = o + near, o + far
        if idx is None or idx.size:
            res = self.client.rayTestBatch(near, far, collisionFilterMask=RAY_GROUP,
                                           numThreads=self.cfg.ray_threads)
            frac = np.fromiter((r[2] for r in res), dtype=np.float64, count=len(res))
            hit = np.fromiter((r[0] for r in res), dtype=np.int64, count=len(res)) >= 0
            got = np.where(hit, self.cfg.min_range + frac * self._span, self.cfg.max_range)
            if idx is None:
                dist = got
            else:
                dist[idx] = got
        if self.cfg.noise_std > 0 and rng is not None:
            dist = dist + rng.normal(0.0, self.cfg.noise_std, size=dist.shape)
            dist = np.clip(dist, self.cfg.min_range, self.cfg.max_range)
        return dist.reshape(self.cfg.rows, self.cfg.columns).astype(np.float32)

    def normalise(self, scan: np.ndarray) -> np.ndarray:
        return (scan / self.cfg.max_range).astype(np.float32)
