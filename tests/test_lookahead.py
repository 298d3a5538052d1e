"""The look-ahead features (EnvConfig.clearance_ahead): analytic oracles for safety.free_steps, the
observation they extend, and a real training run and evaluation with them on."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.world.config import EnvConfig
from cranecli.world.env import TowerCraneEnv
from cranecli.world.kinematics import clip_joints, lidar_origin, load_centre
from cranecli.world.lidar import ray_directions, scan_points
from cranecli.world.safety import DIRECTIONS, box_clearance, free_steps
from cranecli.world.tasks import GeneratedTasks

CFG = EnvConfig()  # load half extents (1, 1, 0.5), max step (3 deg, 2 m, 2 m)
JOINTS = np.array([0.5, 20.0, 10.0])  # slew 0.5 rad, trolley 20 m, hoist 10 m
K = 8


def centre(joints) -> np.ndarray:
    th, r, h = joints
    return np.array([r * np.cos(th), r * np.sin(th), h + 0.5])


def brute_force(points, joints, cfg, steps, required) -> np.ndarray:
    """Step by step with the shield's box_clearance over every point: the count free_steps must give."""
    out = []
    for d in DIRECTIONS:
        count = 0
        for s in range(1, steps + 1):
            c = load_centre(clip_joints(joints + s * d * np.asarray(cfg.crane.max_step), cfg.crane), cfg.crane)
            if box_clearance(points, c[None], np.asarray(cfg.crane.load_half_extents))[0] < required:
                break
            count += 1
        out.append(count / steps)
    return np.array(out)


def test_free_steps_equals_the_step_by_step_count_on_random_clouds():
    rng = np.random.default_rng(7)
    for _ in range(60):
        joints = np.array([rng.uniform(0, np.pi), rng.uniform(0, 40), rng.uniform(0, 45)])
        around = load_centre(joints, CFG.crane)
        points = around + rng.uniform(-14, 14, (int(rng.integers(0, 400)), 3))
        steps, required = int(rng.integers(1, 12)), float(rng.uniform(0.2, 3.0))
        np.testing.assert_array_equal(free_steps(points, joints, CFG, steps, required),
                                      brute_force(points, joints, CFG, steps, required))


def test_nothing_seen_is_all_clear():
    np.testing.assert_array_equal(free_steps(np.zeros((0, 3)), JOINTS, CFG, K, 1.0), np.ones(6))


@pytest.mark.parametrize("gap, clear", [(0.5, 0), (2.0, 0), (3.0, 1), (7.9, 3), (9.0, 4), (40.0, K)])
def test_a_point_straight_out_along_the_trolley_blocks_after_the_steps_it_allows(gap, clear):
    """At slew 0 the trolley moves the load along +x. A point on that line `gap` metres beyond the
    load's outer face: step s brings the face 2 s metres closer, clear (>= 1 m) while gap - 2 s >= 1."""
    j = np.array([0.0, 20.0, 10.0])
    point = centre(j) + np.array([1.0 + gap, 0.0, 0.0])
    got = free_steps(point[None], j, CFG, K, 1.0)
    assert min(K, max(0, int(np.floor((gap - 1.0) / 2.0 + 1e-9)))) == clear  # the oracle's count
    assert got[2] == pytest.approx(clear / K)  # +trolley
    assert got[3] == 1.0  # -trolley moves away
    assert got[4] == 1.0 and got[5] == 1.0  # hoisting keeps the horizontal gap


@pytest.mark.parametrize("below, clear", [(1.0, 0), (4.2, 1), (20.0, K)])
def test_a_point_below_blocks_lowering_only(below, clear):
    """A point `below` metres under the load's bottom face: lowering s steps closes 2 s metres."""
    point = centre(JOINTS) - np.array([0.0, 0.0, 0.5 + below])
    got = free_steps(point[None], JOINTS, CFG, K, 1.0)
    assert got[5] == pytest.approx(clear / K)  # -hoist
    assert got[4] == 1.0  # +hoist


def test_a_joint_limit_holds_the_load_where_it_is():
    """At the trolley's far limit a +trolley look-ahead does not move: clear while the present is."""
    j = np.array([0.0, 40.0, 10.0])
    point = centre(j) + np.array([1.0 + 1.5, 0.0, 0.0])  # 1.5 m off the face: clear at 1 m
    assert free_steps(point[None], j, CFG, K, 1.0)[2] == 1.0
    assert free_steps(point[None], j, CFG, K, 2.0)[2] == 0.0


def test_slewing_toward_a_point_on_the_arc():
    """A point on the load's slew circle ahead of it: the box's corner reaches it after the steps that
    bring the centre within the required distance (checked against a direct count)."""
    j = np.array([0.5, 20.0, 10.0])
    ahead = np.array([0.5 + 8 * np.radians(3), 20.0, 10.0])
    point = centre(ahead)
    got = free_steps(point[None], j, CFG, K, 1.0)
    he = np.array(CFG.crane.load_half_extents)
    count = 0
    for s in range(1, K + 1):
        c = centre(j + s * DIRECTIONS[0] * np.array(CFG.crane.max_step))
        if np.linalg.norm(np.maximum(np.abs(point - c) - he, 0.0)) < 1.0:
            break
        count += 1
    assert 0 < count < K and got[0] == pytest.approx(count / K)
    assert got[1] == 1.0  # slewing away


def test_the_observation_carries_six_features_only_when_on(tiny_set):
    off = TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"))
    on = TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), config=EnvConfig(clearance_ahead=K))
    n = off.n_lidar
    o_off, _ = off.reset(seed=3)
    o_on, _ = on.reset(seed=3)
    assert o_off["observation"].shape == (n + 6,) and o_on["observation"].shape == (n + 12,)
    assert on.observation_space.contains(o_on)
    np.testing.assert_array_equal(o_on["observation"][: n + 6], o_off["observation"])
    feats = [o_on["observation"][n + 6:]]
    for _ in range(15):
        o_on, _, term, trunc, _ = on.step((2, np.array([0, 0, -1.0], np.float32)))
        feats.append(o_on["observation"][n + 6:])
        if term or trunc:
            break
    feats = np.array(feats)
    assert ((feats >= 0) & (feats <= 1)).all()
    assert np.all(np.isin(np.round(feats * K, 6), np.arange(K + 1)))  # counts of K steps
    off.close()
    on.close()


def test_the_features_are_the_step_by_step_count_on_real_scans(tiny_set):
    """Over real pybullet lifts: each observation's features equal the brute-force count over the
    returns of its own scan at 1 m, and some lift has an obstacle in the way."""
    env = TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), config=EnvConfig(clearance_ahead=K))
    cfg, n, dirs = env.cfg, env.n_lidar, ray_directions(env.cfg.lidar)
    blocked = 0
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        for _ in range(12):
            joints = obs["achieved_goal"].astype(np.float64)
            scan = obs["observation"][:n].astype(np.float64) * cfg.lidar.max_range
            pts = scan_points(scan, lidar_origin(joints, cfg.crane, cfg.lidar.mount_height), cfg.lidar, dirs)
            want = brute_force(pts, joints, cfg, K, 1.0)
            np.testing.assert_allclose(obs["observation"][n + 6:], want, atol=1e-6)
            blocked += int((want < 1).any())
            obs, _, term, trunc, _ = env.step((seed % 3, np.array([1.0, 1.0, -1.0], np.float32)))
            if term or trunc:
                break
    assert blocked > 0
    env.close()


def test_training_and_evaluating_with_the_look_ahead(tiny_set, tmp_path):
    runner = CliRunner()
    run = tmp_path / "run"
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--eval-worlds", str(tiny_set / "val"), "--run", str(run),
                              "--set", "env.clearance_ahead=4"])
    assert res.exit_code == 0, res.output
    assert json.loads((run / "policy.json").read_text())["config"]["env"]["clearance_ahead"] == 4
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"),
                              "--trials", "2", "--workers", "1"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--run", str(tmp_path / "bad"), "--set", "env.clearance_ahead=-1"])
    assert res.exit_code != 0 and "env.clearance_ahead" in res.output and "Traceback" not in res.output
