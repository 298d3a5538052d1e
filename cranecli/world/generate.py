"""Random construction sites and lifting tasks: the input of every later stage.

A world is 12 static boxes (buildings, material stacks) and 6 trucks driving back and forth on
straight lines, all in the half disk in front of the mast (y >= 0). Obstacles are placed one by one
from vectorised candidate batches: a candidate must keep its footprint (for a truck: the footprint
of its whole line) a couple of metres from the mast, and should keep a gap to what is already
placed; after a few batches without a clean candidate the least crowded one is taken, so a crowded
config still gives a site instead of failing.

Tasks are drawn after the world by rejection sampling of whole (start, goal) pairs, so a task is
uniform over the pairs that satisfy every rule: a useful Cartesian distance, the fairness rule
(reachable within the step limit by Guo et al.'s 1 deg / 1 m actions in an empty world) and
clearance of the load at start and goal from every obstacle over its whole motion. Because the
clearance holds over the whole motion, a task stays valid for any starting phase (eval repeats).

All randomness comes from the Generator passed in; `generate_set` gives each world its own child
streams keyed by (seed, stream, world_id), so a world does not depend on how many others are drawn.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import CraneError
from . import kinematics
from .config import CraneConfig, WorldGenConfig
from .model import Task, World, swept_boxes

# Choices of this module (recorded in a set's manifest via GENERATOR_CONSTANTS).
MAST_HALF_WIDTH = 1.0  # the mast as a square column around the z axis
MAST_CLEARANCE = 2.0  # metres between any obstacle's swept footprint and the mast column
OBSTACLE_GAP = 1.0  # wanted xy gap between footprints (lanes between buildings and trucks)
PLACEMENT_BATCH = 32  # candidates per placement round
PLACEMENT_ROUNDS = 4  # rounds before the least crowded mast-safe candidate is taken
FOOTPRINT_SPACING = 1.0  # metres between the sampled truck positions of a placement check
SWEEP_SPACING = 0.25  # metres between swept boxes of the task clearance check
TASK_BATCH = 64  # (start, goal) candidate pairs per task sampling round

GENERATOR_CONSTANTS = {
    "mast_half_width": MAST_HALF_WIDTH,
    "mast_clearance": MAST_CLEARANCE,
    "obstacle_gap": OBSTACLE_GAP,
    "placement_batch": PLACEMENT_BATCH,
    "placement_rounds": PLACEMENT_ROUNDS,
    "footprint_spacing": FOOTPRINT_SPACING,
    "sweep_spacing": SWEEP_SPACING,
    "task_batch": TASK_BATCH,
}


# --------------------------------------------------------------------------- obstacles


def _box_gap2(c1: np.ndarray, h1: np.ndarray, c2: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Squared `geometry.box_box_distance` (broadcasting), without the sqrt: half the time in batches."""
    gap = np.abs(c1 - c2)
    gap -= h1 + h2
    np.maximum(gap, 0.0, out=gap)
    return np.einsum("...i,...i->...", gap, gap)


def _sample_site_xy(rng: np.random.Generator, k: int, cfg: WorldGenConfig) -> np.ndarray:
    """(k, 2) points uniform by area in the half annulus y >= 0, site_min_radius..site_radius."""
    r2 = rng.uniform(cfg.site_min_radius**2, cfg.site_radius**2, size=k)
    phi = rng.uniform(0.0, np.pi, size=k)
    r = np.sqrt(r2)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def _static_candidates(rng: np.random.Generator, k: int, cfg: WorldGenConfig) -> dict[str, np.ndarray]:
    """k candidate buildings: centre on the ground, sizes from the config ranges."""
    xy = _sample_site_xy(rng, k, cfg)
    hxy = rng.uniform(*cfg.static_half_xy, size=(k, 2))
    hz = rng.uniform(*cfg.static_height, size=k) / 2.0
    half = np.column_stack([hxy, hz])
    centre = np.column_stack([xy, hz])
    zeros = np.zeros(k)
    return {"centre": centre, "half": half, "dir": np.zeros((k, 2)), "length": zeros,
            "speed": zeros, "phase": zeros}


def _dynamic_candidates(rng: np.random.Generator, k: int, cfg: WorldGenConfig) -> dict[str, np.ndarray]:
    """k candidate trucks: long side along the axis closest to their direction of travel."""
    xy = _sample_site_xy(rng, k, cfg)
    ang = rng.uniform(0.0, 2.0 * np.pi, size=k)
    direction = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    length = rng.uniform(*cfg.dynamic_line_length, size=k)
    speed = rng.uniform(*cfg.dynamic_speed, size=k)
    phase = rng.uniform(0.0, 1.0, size=k)
    along_x = np.abs(direction[:, 0]) >= np.abs(direction[:, 1])
    hl, hw, hz = cfg.dynamic_half_length, cfg.dynamic_half_width, cfg.dynamic_height / 2.0
    half = np.column_stack([np.where(along_x, hl, hw), np.where(along_x, hw, hl), np.full(k, hz)])
    centre = np.column_stack([xy, np.full(k, hz)])
    return {"centre": centre, "half": half, "dir": direction, "length": length,
            "speed": speed, "phase": phase}


def _footprints(cand: dict[str, np.ndarray], n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(k, s, 2) centres and (k, 1, 2) half sizes of xy boxes covering each candidate's motion."""
    t = np.linspace(-0.5, 0.5, n_samples)
    off = cand["length"][:, None] * t[None, :]  # (k, s)
    c = cand["centre"][:, None, :2] + cand["dir"][:, None, :] * off[..., None]
    return c, cand["half"][:, None, :2]


def _placement_scores(cand: dict[str, np.ndarray], placed_c: np.ndarray, placed_h: np.ndarray,
                      n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate: xy distance to the mast column and to the nearest placed footprint box."""
    c, h = _footprints(cand, n_samples)
    mast = np.sqrt(_box_gap2(c, h, np.zeros(2), np.full(2, MAST_HALF_WIDTH)).min(axis=1))
    if placed_c.shape[0] == 0:
        return mast, np.full(c.shape[0], np.inf)
    d2 = _box_gap2(c[:, :, None, :], h[:, :, None, :], placed_c[None, None], placed_h[None, None])
    return mast, np.sqrt(d2.min(axis=(1, 2)))


def _place_one(rng: np.random.Generator, draw: Callable, cfg: WorldGenConfig, placed_c: np.ndarray,
               placed_h: np.ndarray, n_samples: int) -> dict[str, np.ndarray]:
    """One obstacle: the first clean candidate of a few batches, else the least crowded safe one."""
    best, best_gap = None, -np.inf
    for _ in range(PLACEMENT_ROUNDS):
        cand = draw(rng, PLACEMENT_BATCH, cfg)
        mast, gap = _placement_scores(cand, placed_c, placed_h, n_samples)
        safe = mast >= MAST_CLEARANCE
        clean = np.flatnonzero(safe & (gap >= OBSTACLE_GAP))
        if clean.size:
            return {k: v[clean[0]] for k, v in cand.items()}
        if safe.any():
            i = int(np.argmax(np.where(safe, gap, -np.inf)))
            if gap[i] > best_gap:
                best, best_gap = {k: v[i] for k, v in cand.items()}, gap[i]
    if best is None:
        raise CraneError(
            f"cannot keep obstacles {MAST_CLEARANCE:g} m away from the crane mast: raise "
            "site_min_radius or shrink the obstacles in the world generator settings")
    return best


def generate_world(world_id: int, rng: np.random.Generator, cfg: WorldGenConfig) -> World:
    """Draw one site: trucks first (their long lines are hardest to fit), then the buildings."""
    max_len = max(cfg.dynamic_line_length)
    truck_samples = int(np.ceil(max_len / FOOTPRINT_SPACING)) + 1
    rows: list[dict[str, np.ndarray]] = []
    placed_c = np.zeros((0, 2))
    placed_h = np.zeros((0, 2))
    plan = [(_dynamic_candidates, truck_samples)] * cfg.n_dynamic + [(_static_candidates, 1)] * cfg.n_static
    for draw, n_samples in plan:
        ob = _place_one(rng, draw, cfg, placed_c, placed_h, n_samples)
        rows.append(ob)
        c, h = _footprints({k: v[None] for k, v in ob.items()}, n_samples)
        placed_c = np.concatenate([placed_c, c[0]])
        placed_h = np.concatenate([placed_h, np.repeat(h[0], n_samples, axis=0)])
    # Store statics first, then trucks: obstacle ids read like the paper's "12 fixed + 6 dynamic".
    order = list(range(cfg.n_dynamic, len(rows))) + list(range(cfg.n_dynamic))
    rows = [rows[i] for i in order]
    dynamic = np.array([i >= cfg.n_static for i in range(len(rows))], dtype=bool)
    n = len(rows)

    def stack(key: str) -> np.ndarray:
        return np.array([r[key] for r in rows], dtype=np.float64)

    return World(
        world_id=int(world_id),
        centres=stack("centre").reshape(n, 3),
        half_extents=stack("half").reshape(n, 3),
        dynamic=dynamic,
        directions=stack("dir").reshape(n, 2),
        lengths=stack("length").reshape(n),
        speeds=stack("speed").reshape(n),
        phases=stack("phase").reshape(n),
    )


# --------------------------------------------------------------------------- tasks


def world_sweep(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Boxes covering every obstacle over its whole motion; cache it for repeated `sample_task`."""
    return swept_boxes(world, spacing=SWEEP_SPACING)


def _draw_joints(rng: np.random.Generator, k: int, cfg: WorldGenConfig) -> np.ndarray:
    """(k, 3) joints uniform in the task ranges of slew, trolley and hoist."""
    th = rng.uniform(*cfg.task_theta_range, size=k)
    r = rng.uniform(*cfg.task_radius_range, size=k)
    h = rng.uniform(*cfg.task_height_range, size=k)
    return np.stack([th, r, h], axis=-1)


def load_clearance(joints: np.ndarray, sweep: tuple[np.ndarray, np.ndarray],
                   crane: CraneConfig) -> np.ndarray:
    """(k,) smallest distance of the load box at each joint state to the swept obstacle boxes."""
    centres = kinematics.load_centre(joints, crane)
    sc, sh = sweep
    if sc.shape[0] == 0:
        return np.full(centres.shape[0], np.inf)
    d2 = _box_gap2(centres[:, None, :], np.asarray(crane.load_half_extents), sc[None], sh[None])
    return np.sqrt(d2.min(axis=1))


def _valid_pairs(start: np.ndarray, goal: np.ndarray, sweep: tuple[np.ndarray, np.ndarray],
                 gen_cfg: WorldGenConfig, crane: CraneConfig) -> np.ndarray:
    """Mask of candidate pairs that satisfy distance, fairness and clearance rules."""
    dist = np.linalg.norm(kinematics.joints_to_cartesian(goal) - kinematics.joints_to_cartesian(start), axis=-1)
    ok = dist >= gen_cfg.task_min_distance
    ok &= kinematics.discrete_steps_needed(start, goal, crane) <= gen_cfg.task_max_discrete_steps
    # Sampled sweep boxes are SWEEP_SPACING apart; half of that covers positions between them
    # (the distance to a box moving along a line is 1-Lipschitz in its offset).
    need = gen_cfg.task_clearance + SWEEP_SPACING / 2.0
    if ok.any():
        both = np.concatenate([start[ok], goal[ok]])
        clear = load_clearance(both, sweep, crane) >= need
        n = int(ok.sum())
        ok[ok] = clear[:n] & clear[n:]
    return ok


def sample_task(world: World, rng: np.random.Generator, gen_cfg: WorldGenConfig,
                crane_cfg: CraneConfig, task_id: int,
                sweep: tuple[np.ndarray, np.ndarray] | None = None) -> Task:
    """One task uniform over valid (start, goal) pairs, drawn in vectorised batches.

    `sweep` (from `world_sweep`) may be passed by callers that draw many tasks in one world.
    """
    sweep = world_sweep(world) if sweep is None else sweep
    drawn = 0
    while drawn < gen_cfg.max_draws:
        k = min(TASK_BATCH, gen_cfg.max_draws - drawn)
        start, goal = _draw_joints(rng, k, gen_cfg), _draw_joints(rng, k, gen_cfg)
        drawn += k
        hits = np.flatnonzero(_valid_pairs(start, goal, sweep, gen_cfg, crane_cfg))
        if hits.size:
            i = hits[0]
            return Task(world.world_id, int(task_id), start[i].copy(), goal[i].copy())
    raise CraneError(
        f"could not draw a lifting task in world {world.world_id} within {gen_cfg.max_draws} tries: "
        f"the site leaves no start and goal {gen_cfg.task_clearance:g} m clear of the obstacles and "
        f"{gen_cfg.task_min_distance:g} m apart within {gen_cfg.task_max_discrete_steps} steps; "
        "use fewer or smaller obstacles or looser task settings")


def generate_tasks(world: World, n_tasks: int, rng: np.random.Generator, gen_cfg: WorldGenConfig,
                   crane_cfg: CraneConfig) -> list[Task]:
    """n_tasks tasks of one world, ids 0..n_tasks-1, sharing one swept-box computation."""
    sweep = world_sweep(world)
    return [sample_task(world, rng, gen_cfg, crane_cfg, t, sweep=sweep) for t in range(n_tasks)]


def world_rngs(seed: int, stream: int, world_id: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent generators for a world's obstacles and its tasks.

    Keyed by (seed, stream, world_id): a world is the same whatever the number of worlds or tasks
    drawn beside it, and the stream (0 = train, 1 = test, 2 = val) keeps each split independent.
    """
    if seed < 0 or stream < 0 or world_id < 0:
        raise CraneError(f"seed, stream and world id must be non-negative (got {seed}, {stream}, {world_id})")
    return (np.random.default_rng([seed, stream, world_id, 0]),
            np.random.default_rng([seed, stream, world_id, 1]))


def generate_set(n_worlds: int, n_tasks: int, seed: int, cfg: WorldGenConfig, crane: CraneConfig,
                 first_world_id: int = 0, *, stream: int = 0,
                 on_world: Callable[[World], None] | None = None) -> tuple[list[World], list[Task]]:
    """Worlds first_world_id.. first_world_id+n_worlds-1 and n_tasks tasks in each.

    `on_world` is called after each world (the command's progress bar).
    """
    if n_worlds < 0 or n_tasks < 0:
        raise CraneError(f"counts of worlds and tasks must be non-negative (got {n_worlds}, {n_tasks})")
    worlds: list[World] = []
    tasks: list[Task] = []
    for wid in range(first_world_id, first_world_id + n_worlds):
        world_rng, task_rng = world_rngs(seed, stream, wid)
        world = generate_world(wid, world_rng, cfg)
        worlds.append(world)
        tasks.extend(generate_tasks(world, n_tasks, task_rng, cfg, crane))
        if on_world is not None:
            on_world(world)
    return worlds, tasks
