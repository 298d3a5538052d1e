"""The lidar shield: scan points on the obstacles, predicted clearance against the real one, the
choice it makes, each agent's candidate actions, and `crane eval --shield` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from hypothesis import given, settings, strategies as st
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.agents import make_agent
from cranecli.learn.config import profile_config
from cranecli.learn.history import History
from cranecli.world.actions import command
from cranecli.world.config import EnvConfig
from cranecli.world.geometry import box_box_distance
from cranecli.world.kinematics import lidar_origin
from cranecli.world.lidar import scan_points
from cranecli.world.safety import LidarShield, box_clearance
from cranecli.world.scene import Scene
from toy import make_toy_env, toy_config

from conftest import make_world
from test_scene import random_scene

CFG = EnvConfig()
runner = CliRunner()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000))
def test_box_clearance_is_the_point_box_distance(seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-10, 10, (50, 3))
    centres, he = rng.uniform(-10, 10, (4, 3)), rng.uniform(0.2, 3, 3)
    # Oracle: the distance to the box's closest point (each coordinate clamped into the box).
    closest = np.clip(pts[None], centres[:, None] - he, centres[:, None] + he)
    want = np.linalg.norm(pts[None] - closest, axis=2).min(axis=1)
    assert np.allclose(box_clearance(pts, centres, he), want)
    assert np.all(np.isinf(box_clearance(np.zeros((0, 3)), centres, he)))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_scan_points_lie_on_the_obstacles(seed):
    world, joints, step = random_scene(seed)
    scene = Scene(world, CFG)
    try:
        scene.set_step(step)
        scan = scene.scan(joints)
    finally:
        scene.close()
    pts = scan_points(scan, lidar_origin(joints, CFG.crane, CFG.lidar.mount_height), CFG.lidar)
    assert len(pts) == int((scan < CFG.lidar.max_range - 1e-3).sum())
    if len(pts):
        d = box_box_distance(pts[:, None], np.zeros(3), world.centres_at(step)[None], world.half_extents[None])
        assert d.min(axis=1).max() < 5e-3  # float32 ranges, as test_scene tolerates


def wall_scene(gap: float):
    """A static wall across +x; the load `gap` metres short of it on the x axis, 2 m up."""
    world = make_world([[20.0, 0.0, 4.0]], [[1.0, 8.0, 4.0]])
    r = 19.0 - CFG.crane.load_half_extents[0] - gap
    return Scene(world, CFG), np.array([0.0, r, 2.0])


@pytest.mark.parametrize("gap", [1.0, 2.5, 4.0, 6.0])
def test_predicted_clearance_matches_the_clearance_after_the_move(gap):
    scene, joints = wall_scene(gap)
    try:
        scan = scene.scan(joints)
        actions = [(1, np.array([0.0, 1.0, 0.0], np.float32)),    # trolley 2 m toward the wall
                   (1, np.array([0.0, -1.0, 0.0], np.float32)),   # trolley 2 m away
                   (0, np.array([1.0, 0.0, 0.0], np.float32))]    # slew 3 deg along it
        shield = LidarShield(CFG)
        predicted = shield.clearances(scan, joints, "hybrid", actions)
        true = []
        for a in actions:  # the shield judges a move by its midpoint and its end
            along = []
            for f in (0.5, 1.0):
                scene.set_load(joints + f * command("hybrid", a, CFG).delta)
                along.append(scene.clearance())
            true.append(min(along))
    finally:
        scene.close()
    # The points sit on the wall, so the prediction never undercuts the truth; the face is densely
    # sampled, so it is close to it. Returns out of reach of every move are not looked at (inf),
    # which never hides a clearance below what the shield asks for.
    true = np.array(true)
    seen = np.isfinite(predicted)
    assert np.all(predicted >= true - 1e-3)
    assert np.allclose(predicted[seen], true[seen], atol=0.3)
    assert np.all(seen | (true > shield.required))
    assert seen.any() == (gap < 4.0)


def test_shield_keeps_a_safe_choice_and_overrides_one_into_the_wall():
    toward = (1, np.array([0.0, 1.0, 0.0], np.float32))
    slew = (0, np.array([1.0, 1.0, 0.0], np.float32))
    hoist = (2, np.array([1.0, 1.0, 1.0], np.float32))
    actions, scores, tiers = [toward, slew, hoist], np.array([3.0, 2.0, 1.0]), np.zeros(3, int)
    shield = LidarShield(CFG, margin=0.5)
    for gap, want in ((8.0, 0), (1.5, 1)):
        scene, joints = wall_scene(gap)
        scan = scene.scan(joints)
        scene.close()
        pick, clear = shield.choose(scan, joints, "hybrid", actions, scores, tiers)
        assert pick == want, (gap, clear)
    # Nothing safe: the candidate that keeps the most clearance.
    scene, joints = wall_scene(0.6)
    scan = scene.scan(joints)
    scene.close()
    pick, clear = shield.choose(scan, joints, "hybrid", [toward, (1, -toward[1])], np.array([5.0, 0.0]),
                                np.zeros(2, int))
    assert pick == 1 and clear[1] > clear[0]
    # A lower tier wins over a higher score.
    pick, _ = LidarShield(CFG, 0.0).choose(scan, joints, "hybrid", [slew, hoist], np.array([9.0, 1.0]),
                                            np.array([1, 0]))
    assert pick == 1


def test_a_negative_margin_is_refused():
    with pytest.raises(ValueError, match="margin must be >= 0"):
        LidarShield(CFG, -0.1)


@pytest.mark.parametrize("algo", ["hybrid-td3", "td3", "dueling-dqn"])
def test_the_greedy_candidate_is_the_agents_own_action(algo):
    torch.manual_seed(0)
    agent = make_agent(profile_config("smoke", algo=algo, env=toy_config(30), torch_threads=1))
    env = make_toy_env(agent.action_mode, max_steps=30)
    hist = History(agent.cfg.net.history, agent.cfg.env.lidar.rows * agent.cfg.env.lidar.columns)
    obs, _ = env.reset(seed=4)
    hist.reset(obs)
    env.close()
    action, _ = agent.act(*hist.window(), explore=False, rng=np.random.default_rng(0))
    actions, scores, tiers = agent.candidates(*hist.window())
    assert len(actions) == len(scores) == len(tiers) and 0 in tiers
    greedy = actions[int(np.flatnonzero(tiers == 0)[np.argmax(scores[tiers == 0])])]
    if agent.action_mode == "hybrid":
        assert greedy[0] == action[0] and np.allclose(greedy[1], action[1])
    else:
        assert np.allclose(greedy, action)


# --------------------------------------------------------------------------- crane eval --shield


@pytest.fixture(scope="module")
def smoke_policy(tiny_set, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("shield") / "smoke"
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--eval-worlds", str(tiny_set / "val"), "--run", str(run)])
    assert res.exit_code == 0, res.output
    return run


def test_eval_with_the_shield_writes_its_own_folder_and_compares(smoke_policy, tiny_set, tmp_path,
                                                                  monkeypatch):
    base = ["eval", "--policy", str(smoke_policy), "--worlds", str(tiny_set / "test"), "--trials", "4",
            "--workers", "1"]
    assert runner.invoke(app, base).exit_code == 0
    res = runner.invoke(app, base + ["--shield", "0.5"])
    assert res.exit_code == 0, res.output
    ev = smoke_policy / "eval-shield"
    summary = json.loads((ev / "summary.json").read_text())
    assert summary["policy"]["name"] == "hybrid-td3+shield" and summary["policy"]["shield_margin"] == 0.5
    # the greedy rule the candidates are scored by, recorded with the evaluation
    assert summary["policy"]["decision"] == ("argmax_k min(Q1_k, Q2_k) at the actor's speeds, the move toward the goal "
                                             "cut at the goal's coordinate")
    trials = pd.read_parquet(ev / "trials.parquet")
    assert len(trials) == 4 and (trials["shield_interventions"] >= 0).all()
    assert "shield_interventions" not in pd.read_parquet(smoke_policy / "eval" / "trials.parquet")
    out = tmp_path / "report"
    res = runner.invoke(app, ["compare", str(smoke_policy), str(ev), "--out", str(out)])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(out / "table.csv")
    assert f"{smoke_policy.name}/eval-shield" in set(table["run"])
    assert table["same_runs"].tolist() == [False, True]  # one policy two ways: its seed drawn once
    monkeypatch.chdir(tmp_path)  # the default report folder is named after the rows, flat
    res = runner.invoke(app, ["compare", str(smoke_policy), str(ev)])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "reports" / f"{smoke_policy.name}-vs-{smoke_policy.name}-eval-shield" / "table.md").is_file()


@pytest.mark.parametrize("args, message", [
    (["--planner", "grid", "--shield", "0.5"], "--shield is for a learned --policy"),
    (["--planner", "grid", "--shield", "-1"], "greater than or equal to 0"),
])
def test_bad_shield_options_are_one_sentence(tiny_set, tmp_path, args, message):
    res = runner.invoke(app, ["eval", "--worlds", str(tiny_set / "test"), "--run-name", str(tmp_path / "r"),
                              *args])
    assert res.exit_code != 0 and message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("gap", [3.0, 7.0, 11.0])
def test_clearance_ahead_is_the_clearance_along_repeated_moves(gap):
    """Oracle: the load moved there in the scene; the scan's wall stands where it was seen."""
    scene, joints = wall_scene(gap)
    toward = (1, np.array([0.0, 1.0, 0.0], np.float32))  # trolley 2 m toward the wall per move
    away = (1, -toward[1])
    shield = LidarShield(CFG, margin=1.0)
    try:
        scan = scene.scan(joints)
        scene.set_load(joints)
        now = scene.clearance()
        for moves in (1, 2, 3):
            true = []
            for f in np.arange(1, 2 * moves + 1) / 2.0:  # each move's midpoint and end
                scene.set_load(joints + f * command("hybrid", toward, CFG).delta)
                true.append(scene.clearance())
            predicted = shield.clearance_ahead(scan, joints, "hybrid", toward, moves)
            if np.isfinite(predicted):
                assert min(true) - 1e-3 <= predicted < min(true) + 0.3, (moves, predicted, true)
            else:  # nothing seen within reach: only where the wall stays beyond the required clearance
                assert min(true) > shield.required
        # one move is judged as the shield judges a candidate
        assert shield.clearance_ahead(scan, joints, "hybrid", toward, 1) == \
            pytest.approx(shield.clearances(scan, joints, "hybrid", [toward])[0])
        # moving away, the clearance never falls below what it is now
        assert shield.clearance_ahead(scan, joints, "hybrid", away, 3) >= now - 1e-3
        with pytest.raises(ValueError, match="at least one move"):
            shield.clearance_ahead(scan, joints, "hybrid", away, 0)
    finally:
        scene.close()
