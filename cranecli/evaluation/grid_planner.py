"""A full-knowledge classical reference planner: shortest axis-aligned path on a joint-space lattice.

Beyond the paper (DESIGN.md): an extra row of the comparison that bounds how short a lifting path
can be when the whole site is known. It reads the world from the env (no lidar), plans once per
episode in reset(), then replays the plan as `hybrid` actions, so it is executed in the same
simulator and scored by the same metrics as the learned planners.

The lattice. Each joint (slew, trolley, hoist) is sampled every `resolution` x its max step
(1.5 deg, 1 m, 1 m by default), with the spacing adjusted per axis so both the start and the goal
are lattice points. A move runs along one axis (one fundamental operation), so the plan is a valid
hybrid action sequence; runs of a move are cut into env steps of whole lattice spacings no longer
than the max step, so every position the env visits is a lattice node that was checked.

Free space. A node is free when the load box is at least safety distance + `margin` from every
obstacle box; a dynamic obstacle counts as its whole swept corridor (model.swept_boxes, widened by
half the sweep spacing, since distance is 1-Lipschitz in the offset), so the plan is safe for any
starting phase and needs no timing. Obstacles stand on the ground, so a column (slew, trolley) of
the lattice is blocked below one height: the check is the analytic box distance in xy over
(columns x boxes), then one comparison per height, all numpy.

The search. Cost = metres of load path (slew arcs r dtheta) + `step_cost` per full-speed env step
+ `switch_cost` per straight segment (each new segment is a change of operation). The exact
minimum over all lattice paths comes from Bellman sweeps: one sweep along an axis relaxes every
straight segment along that axis at once (a Python loop over the axis, numpy over the plane
across it), and rounds of the six sweeps (3 axes x 2 directions) converge after as many rounds as
the best path has segments. The path is read back from the converged cost field.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..world.config import CraneConfig
from ..world.kinematics import joints_to_cartesian
from ..world.model import World, swept_boxes


@dataclass(frozen=True)
class GridConfig:
    """Settings of the reference planner (recorded in summary.json as the planner's config)."""

    resolution: float = 0.5  # lattice spacing as a fraction of each operation's max step
    margin: float = 0.1  # metres kept beyond the env's safety distance
    sweep_spacing: float = 0.25  # metres between the boxes that cover a dynamic obstacle's corridor
    switch_cost: float = 1.0  # metres one more straight segment (operation switch) is worth
    step_cost: float = 1.0  # metres one full-speed env step is worth (transportation time)
    goal_fraction: float = 0.9  # plan to a node within this fraction of the goal tolerance
    max_rounds: int = 200  # sweep rounds; the search converges far sooner
    box_chunk: int = 32  # neighbouring boxes per vectorised block of the collision check


@dataclass(frozen=True)
class Lattice:
    """Per-axis sample coordinates (joint units), their spacings and the start node."""

    coords: tuple[np.ndarray, np.ndarray, np.ndarray]
    spacing: np.ndarray  # (3,)
    start: tuple[int, int, int]

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(len(c) for c in self.coords)  # type: ignore[return-value]

    def joints(self, idx: tuple[int, int, int]) -> np.ndarray:
        return np.array([self.coords[a][idx[a]] for a in range(3)])

    def all_joints(self) -> np.ndarray:
        """(Nθ, Nr, Nh, 3) joints of every node."""
        return np.stack(np.meshgrid(*self.coords, indexing="ij"), axis=-1)


def axis_coords(lo: float, hi: float, start: float, goal: float, spacing: float,
                min_spacing: float) -> tuple[np.ndarray, float, int]:
    """Samples of one joint through start and goal, at most `spacing` apart; (coords, spacing, start index).

    The spacing shrinks so the goal is a whole number of spacings from the start (never below
    half of `spacing` unless start and goal are closer than that), unless they are closer than
    `min_spacing` (a move that short is below the env's speed floor): then the goal is left off
    the axis and the goal region absorbs the difference. Keeping the spacing at most `spacing`
    (half a max step) lets a full-speed step cover two spacings.
    """
    d = abs(goal - start)
    sp = spacing if d < min_spacing else d / math.ceil(d / spacing - 1e-9)
    below = int(math.floor((start - lo) / sp + 1e-9))
    above = int(math.floor((hi - start) / sp + 1e-9))
    coords = np.clip(start + np.arange(-below, above + 1) * sp, lo, hi)
    return coords, sp, below


def build_lattice(start: np.ndarray, goal: np.ndarray, crane: CraneConfig, resolution: float,
                  speed_floor: float) -> Lattice:
    max_step = np.asarray(crane.max_step)
    out = [axis_coords(crane.low[a], crane.high[a], float(start[a]), float(goal[a]),
                       resolution * max_step[a], 1.05 * max(speed_floor, 0.01) * max_step[a])
           for a in range(3)]
    return Lattice(tuple(o[0] for o in out), np.array([o[1] for o in out]),  # type: ignore[arg-type]
                   tuple(o[2] for o in out))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- free space


def obstacle_boxes(world: World, sweep_spacing: float, dynamic_as_sweep: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Boxes to keep clear of: static ones, and each dynamic one's corridor (or its line centre)."""
    if dynamic_as_sweep:
        return swept_boxes(world, spacing=sweep_spacing)
    static = ~np.asarray(world.dynamic, dtype=bool)
    return world.centres[static], world.half_extents[static]


def free_mask(lattice: Lattice, crane: CraneConfig, centres: np.ndarray, half: np.ndarray,
              clearance: float, chunk: int = 32) -> np.ndarray:
    """(Nθ, Nr, Nh) bool: nodes whose load box is at least `clearance` from every box.

    For a box b and a column (θ, r) with horizontal gap g < clearance, the load (bottom at h,
    height 2 lz) is too close for h in (bottom_b - 2 lz - s, top_b + s), s = sqrt(c^2 - g^2).
    Ground-standing boxes (every lower bound below the lattice) reduce to one blocked height per
    column; any floating box is checked interval by interval. Boxes go in chunks of neighbours
    (a corridor's boxes are consecutive), each against only the window of columns its inflated
    footprint can reach.
    """
    th, r, h = lattice.coords
    lh = np.asarray(crane.load_half_extents, dtype=np.float64)
    blocked_below = np.full((len(th), len(r)), -np.inf)
    floating = np.zeros((len(th), len(r), len(h)), dtype=bool)
    reach = lh[:2] + clearance
    for s0 in range(0, len(centres), chunk):
        c, hb = centres[s0:s0 + chunk], half[s0:s0 + chunk]
        lo_xy = (c[:, :2] - hb[:, :2]).min(axis=0) - reach
        hi_xy = (c[:, :2] + hb[:, :2]).max(axis=0) + reach
        ti, ri = column_window(th, r, lo_xy, hi_xy)
        if ti.start >= ti.stop or ri.start >= ri.stop:
            continue
        TH, RR = np.meshgrid(th[ti], r[ri], indexing="ij")
        x, y = (RR * np.cos(TH))[..., None], (RR * np.sin(TH))[..., None]
        # Squared horizontal gap of the two boxes: geometry.box_box_distance in xy, without the sqrt.
        gx = np.maximum(np.abs(x - c[:, 0]) - (lh[0] + hb[:, 0]), 0.0)
        gy = np.maximum(np.abs(y - c[:, 1]) - (lh[1] + hb[:, 1]), 0.0)
        g2 = gx * gx + gy * gy
        near = g2 < clearance ** 2
        s = np.sqrt(np.maximum(clearance ** 2 - g2, 0.0))
        lo = (c[:, 2] - hb[:, 2] - 2 * lh[2]) - s
        hi = (c[:, 2] + hb[:, 2]) + s
        ground = near & (lo < h[0])
        window = blocked_below[ti, ri]
        np.maximum(window, np.where(ground, hi, -np.inf).max(axis=-1), out=window)
        it, ir, ib = np.nonzero(near & ~ground)
        if it.size:
            hit = (h > lo[it, ir, ib, None]) & (h < hi[it, ir, ib, None])
            np.logical_or.at(floating, (it + ti.start, ir + ri.start), hit)
    return (h[None, None, :] >= blocked_below[..., None]) & ~floating


def column_window(theta: np.ndarray, r: np.ndarray, lo_xy: np.ndarray,
                  hi_xy: np.ndarray) -> tuple[slice, slice]:
    """Index ranges of the (θ, r) columns whose load position may lie in an xy rectangle.

    Radii between the rectangle's nearest and farthest points from the mast; slews between its
    corners' angles (all slews when it holds the mast or straddles the -x axis, where angles wrap).
    """
    (x0, y0), (x1, y1) = lo_xy, hi_xy
    near = math.hypot(max(x0, 0.0, -x1), max(y0, 0.0, -y1))
    corners = np.array([[x0, y0], [x0, y1], [x1, y0], [x1, y1]])
    far = float(np.hypot(corners[:, 0], corners[:, 1]).max())
    ri = slice(int(np.searchsorted(r, near, "left")), int(np.searchsorted(r, far, "right")))
    if near == 0.0 or (x0 < 0.0 and y0 <= 0.0 <= y1):
        return slice(0, len(theta)), ri
    ang = np.arctan2(corners[:, 1], corners[:, 0])
    ti = slice(int(np.searchsorted(theta, ang.min(), "left")),
               int(np.searchsorted(theta, ang.max(), "right")))
    return ti, ri


# --------------------------------------------------------------------------- search


def edge_weights(lattice: Lattice, crane: CraneConfig, step_cost: float) -> list[np.ndarray]:
    """Cost of one lattice spacing along each axis, shaped to broadcast over the grid (axis a: size 1).

    Metres of load travel (a slew spacing at radius r is an arc r dθ) plus step_cost per full step.
    """
    sp, max_step = lattice.spacing, np.asarray(crane.max_step)
    r = lattice.coords[1]
    w_theta = (sp[0] * r + step_cost * sp[0] / max_step[0])[None, :, None]
    w_r = np.full((1, 1, 1), sp[1] * (1.0 + step_cost / max_step[1]))
    w_h = np.full((1, 1, 1), sp[2] * (1.0 + step_cost / max_step[2]))
    return [w_theta, w_r, w_h]


def _sweep(cost: np.ndarray, wall: np.ndarray, w: np.ndarray, axis: int, reverse: bool,
           seg_cost: float) -> None:
    """Relax every straight segment along `axis` in one direction, in place.

    `run` carries the best cost of arriving at plane i by a segment along the axis: continuing
    from plane i-1 (+ one spacing) or starting a new segment at i (+ seg_cost). `wall` is 0 on
    free nodes and inf on blocked ones, so adding it cuts the run.
    """
    c = np.moveaxis(cost, axis, 0)
    f = np.moveaxis(wall, axis, 0)
    w_plane = np.broadcast_to(np.moveaxis(w, axis, 0)[0], c.shape[1:])
    run = np.full(c.shape[1:], np.inf)
    order = range(c.shape[0] - 1, -1, -1) if reverse else range(c.shape[0])
    for i in order:
        run += w_plane
        np.minimum(run, c[i] + seg_cost, out=run)
        run += f[i]
        np.minimum(c[i], run, out=c[i])


def cost_field(free: np.ndarray, weights: list[np.ndarray], start: tuple[int, int, int],
               seg_cost: float, max_rounds: int) -> tuple[np.ndarray, int]:
    """Least cost from the start to every node (inf where unreachable) and the rounds it took."""
    cost = np.full(free.shape, np.inf)
    cost[start] = 0.0
    wall = np.where(free, 0.0, np.inf)
    for rounds in range(1, max_rounds + 1):
        before = cost.copy()
        for axis in range(3):
            for reverse in (False, True):
                _sweep(cost, wall, weights[axis], axis, reverse, seg_cost)
        if np.array_equal(before, cost):
            return cost, rounds
    return cost, max_rounds


def backtrack(cost: np.ndarray, free: np.ndarray, weights: list[np.ndarray],
              start: tuple[int, int, int], end: tuple[int, int, int],
              seg_cost: float) -> list[tuple[int, int, int]]:
    """The corner nodes of a least-cost path from start to end, read back from the cost field.

    At each corner the previous corner is a node p on a free straight run through it with
    cost[p] + seg_cost + distance = cost[corner]; the best such p over the three axes is taken.
    """
    corners = [end]
    node = end
    for _ in range(int(np.isfinite(cost).sum()) + 1):
        if node == start:
            return corners[::-1]
        best, best_val = None, np.inf
        for axis in range(3):
            cand, val = _best_predecessor(cost, free, weights[axis], node, axis, seg_cost)
            if val < best_val:
                best, best_val = cand, val
        if best is None or best_val > cost[node] + 1e-6 * (1.0 + cost[node]):
            raise RuntimeError("cost field is inconsistent: no predecessor found")
        corners.append(best)
        node = best
    raise RuntimeError("backtracking did not reach the start")


def _best_predecessor(cost, free, w, node, axis, seg_cost):
    line = list(node)
    line[axis] = slice(None)
    c_line, f_line = cost[tuple(line)], free[tuple(line)]
    widx = list(node)
    widx[axis] = 0
    step = float(np.broadcast_to(w, free.shape)[tuple(widx)])
    i = node[axis]
    blocked = np.flatnonzero(~f_line)
    lo = blocked[blocked < i].max() + 1 if (blocked < i).any() else 0
    hi = blocked[blocked > i].min() - 1 if (blocked > i).any() else len(f_line) - 1
    idx = np.arange(lo, hi + 1)
    vals = c_line[lo:hi + 1] + seg_cost + np.abs(idx - i) * step
    vals[idx == i] = np.inf
    k = int(np.argmin(vals))
    pred = list(node)
    pred[axis] = int(idx[k])
    return tuple(pred), float(vals[k])


def segments_to_actions(corners: list[tuple[int, int, int]], lattice: Lattice,
                        crane: CraneConfig) -> list[tuple[int, np.ndarray]]:
    """Hybrid actions (k, speeds) replaying the corners; every step ends on a lattice node.

    A segment of m spacings along axis a takes ceil(m / q) steps, q = the most whole spacings one
    max step holds, sized as evenly as possible so none falls below the speed floor.
    """
    max_step = np.asarray(crane.max_step)
    actions = []
    for a_node, b_node in zip(corners[:-1], corners[1:]):
        axis = next(k for k in range(3) if a_node[k] != b_node[k])
        m = abs(b_node[axis] - a_node[axis])
        sign = 1.0 if b_node[axis] > a_node[axis] else -1.0
        q = max(1, int(math.floor(max_step[axis] / lattice.spacing[axis] + 1e-9)))
        n = -(-m // q)
        for chunk in [m // n + (1 if i < m % n else 0) for i in range(n)]:
            speeds = np.zeros(3, dtype=np.float32)
            speeds[axis] = sign * min(1.0, chunk * lattice.spacing[axis] / max_step[axis])
            actions.append((axis, speeds))
    return actions


def goal_distance(lattice: Lattice, goal: np.ndarray) -> np.ndarray:
    """(Nθ, Nr, Nh) Cartesian distance of every node's load position to the goal's."""
    th, r, h = lattice.coords
    g = joints_to_cartesian(goal)
    d_xy = (np.outer(np.cos(th), r) - g[0]) ** 2 + (np.outer(np.sin(th), r) - g[1]) ** 2
    return np.sqrt(d_xy[..., None] + ((h - g[2]) ** 2)[None, None, :])


# --------------------------------------------------------------------------- the planner


@dataclass
class PlanResult:
    """What one reset's planning produced (kept on the planner for inspection and tests)."""

    status: str  # "swept": safe for any phase; "static": dynamic obstacles ignored; "none"
    actions: list[tuple[int, np.ndarray]] = field(default_factory=list)
    corners: list[np.ndarray] = field(default_factory=list)  # joints of the path's corners
    rounds: int = 0
    planning_ms: float = 0.0
    lattice_shape: tuple[int, int, int] = (0, 0, 0)


class GridPlanner:
    """The `grid` reference planner: full knowledge of the map, plans once, replays hybrid actions."""

    name = "grid"
    action_mode = "hybrid"

    def __init__(self, config: GridConfig | None = None):
        self.cfg = config or GridConfig()
        if not 0.0 < self.cfg.resolution <= 1.0:
            raise ValueError(f"grid resolution must be in (0, 1] of a max step (got {self.cfg.resolution})")
        self.config: dict[str, Any] = asdict(self.cfg)
        self.last: PlanResult = PlanResult("none")
        self._queue: deque = deque()
        self._crane: CraneConfig | None = None
        self._floor = 0.2

    def reset(self, env: Any, obs: dict) -> None:
        self._crane, self._floor = env.crane, float(env.cfg.speed_floor)
        self.last = self.plan(env.world, np.asarray(env.joints, dtype=np.float64),
                              np.asarray(env.goal, dtype=np.float64), env.crane,
                              safety=env.cfg.safety_distance,
                              tolerance=env.cfg.reward.goal_tolerance,
                              speed_floor=env.cfg.speed_floor, max_steps=env.cfg.max_steps)
        self._queue = deque(self.last.actions)

    def act(self, obs: dict) -> tuple[int, np.ndarray]:
        if self._queue:
            return self._queue.popleft()
        return self._greedy(obs)

    # -- planning
    def plan(self, world: World, start: np.ndarray, goal: np.ndarray, crane: CraneConfig,
             safety: float, tolerance: float, speed_floor: float, max_steps: int) -> PlanResult:
        """Plan around every obstacle's corridor; failing that, around the static ones only."""
        t0 = time.perf_counter()
        cfg = self.cfg
        lat = build_lattice(start, goal, crane, cfg.resolution, speed_floor)
        dist = goal_distance(lat, goal)
        goal_region = dist <= cfg.goal_fraction * tolerance
        result = PlanResult("none", lattice_shape=lat.shape)
        for status, sweep in (("swept", True), ("static", False)):
            centres, half = obstacle_boxes(world, cfg.sweep_spacing, sweep)
            clearance = safety + cfg.margin + (cfg.sweep_spacing / 2 if sweep else 0.0)
            free = free_mask(lat, crane, centres, half, clearance, cfg.box_chunk)
            free[lat.start] = True  # the load may always leave where it is
            try:
                found = self._search(lat, free, goal_region, dist, crane, max_steps)
            except RuntimeError:  # a numerically inconsistent field: count it as no plan
                found = None
            if found is not None:
                actions, corners, rounds = found
                result = PlanResult(status, actions, corners, rounds, lattice_shape=lat.shape)
                break
        result.planning_ms = (time.perf_counter() - t0) * 1e3
        return result

    def _search(self, lat: Lattice, free: np.ndarray, goal_region: np.ndarray, dist: np.ndarray,
                crane: CraneConfig, max_steps: int):
        """Least-cost plan into the goal region; step cost raised if the plan overruns the limit."""
        best = None
        for step_cost in (self.cfg.step_cost, 4 * self.cfg.step_cost, 16 * self.cfg.step_cost):
            weights = edge_weights(lat, crane, step_cost)
            cost, rounds = cost_field(free, weights, lat.start, self.cfg.switch_cost, self.cfg.max_rounds)
            target = np.where(goal_region & free, cost + 1e-3 * dist, np.inf)
            if not np.isfinite(target).any():
                return None  # unreachable: more step cost will not help
            end = tuple(int(i) for i in np.unravel_index(np.argmin(target), target.shape))
            corners = backtrack(cost, free, weights, lat.start, end, self.cfg.switch_cost)
            actions = segments_to_actions(corners, lat, crane)
            best = (actions, [lat.joints(c) for c in corners], rounds)
            if len(actions) <= max_steps:
                break
        return best

    def _greedy(self, obs: dict) -> tuple[int, np.ndarray]:
        """Off the plan (none found, or it ended short): move the joint farthest from the goal."""
        max_step = np.asarray(self._crane.max_step if self._crane else CraneConfig().max_step)
        rem = (np.asarray(obs["desired_goal"], np.float64) - np.asarray(obs["achieved_goal"], np.float64))
        rem = rem / max_step
        axis = int(np.argmax(np.abs(rem)))
        speeds = np.zeros(3, dtype=np.float32)
        speeds[axis] = float(np.clip(rem[axis], -1.0, 1.0)) or self._floor
        return axis, speeds
