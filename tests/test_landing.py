"""TrainConfig.landing: the greedy decision's move toward the goal ends at the goal's coordinate."""

from __future__ import annotations

import copy
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.config import TrainConfig, profile_config, validate
from cranecli.learn.history import History
from cranecli.learn.policy import load_policy
from cranecli.learn.run_folder import prepare_run
from cranecli.learn.trainer import ActingAgent
from cranecli.world.actions import command, land
from cranecli.world.config import EnvConfig
from cranecli.world.env import TowerCraneEnv

CFG = EnvConfig()
MAX_STEP = np.asarray(CFG.crane.max_step)
runner = CliRunner()

speeds = st.floats(-1.0, 1.0, allow_nan=False)
joint = st.tuples(st.floats(0.0, math.pi), st.floats(0.0, 40.0), st.floats(0.0, 45.0))


@settings(max_examples=300, deadline=None)
@given(k=st.integers(0, 2), x=st.tuples(speeds, speeds, speeds), joints=joint, goal=joint)
def test_a_hybrid_move_toward_the_goal_stops_at_its_coordinate(k, x, joints, goal):
    joints, goal, x = np.array(joints), np.array(goal), np.array(x, dtype=np.float32)
    k2, y = land("hybrid", (k, x), joints, goal, CFG)
    assert k2 == k
    np.testing.assert_array_equal(np.delete(y, k), np.delete(x, k))  # the other speeds are untouched
    before, after = command("hybrid", (k, x), CFG).delta[k], command("hybrid", (k, y), CFG).delta[k]
    left = goal[k] - joints[k]
    assert np.sign(after) == np.sign(before) and abs(after) <= abs(before) + 1e-12  # never longer, same way
    if before * left > 0 and abs(before) > abs(left):  # it would have passed the goal's coordinate
        floor = CFG.speed_floor * MAX_STEP[k]
        assert abs(after) == pytest.approx(max(abs(left), floor), rel=1e-5, abs=1e-7)
    else:
        assert y[k] == x[k]


@settings(max_examples=200, deadline=None)
@given(x=st.tuples(speeds, speeds, speeds), joints=joint, goal=joint)
def test_a_continuous_move_lands_each_axis(x, joints, goal):
    joints, goal, x = np.array(joints), np.array(goal), np.array(x, dtype=np.float32)
    y = land("continuous", x, joints, goal, CFG)
    left = goal - joints
    for i in range(3):
        if x[i] * left[i] > 0 and abs(x[i]) * MAX_STEP[i] > abs(left[i]):
            assert y[i] * MAX_STEP[i] == pytest.approx(left[i], rel=1e-5, abs=1e-6)
        else:
            assert y[i] == x[i]


def test_the_exact_cut_and_what_it_leaves_alone():
    joints, goal = np.array([1.0, 20.0, 5.0]), np.array([1.0, 21.2, 5.0])
    k, y = land("hybrid", (1, np.array([0.3, 1.0, -1.0], np.float32)), joints, goal, CFG)
    assert k == 1 and y[1] == pytest.approx(0.6) and y[0] == pytest.approx(0.3) and y[2] == -1.0
    # away from the goal, or short of it: unchanged
    assert land("hybrid", (1, np.array([0, -1.0, 0], np.float32)), joints, goal, CFG)[1][1] == -1.0
    assert land("hybrid", (1, np.array([0, 0.5, 0], np.float32)), joints, goal, CFG)[1][1] == 0.5
    # the discrete actions are Guo et al.'s fixed steps
    assert land("discrete", 3, joints, goal, CFG) == 3


def test_the_profiles_land_the_hybrid_and_an_old_config_does_not():
    assert all(profile_config(p).landing for p in ("smoke", "default", "paper"))
    assert not profile_config("default", algo="td3").landing and not profile_config("default", algo="dueling-dqn").landing
    with pytest.raises(ValueError, match="landing .* is for hybrid-td3"):
        validate(replace(profile_config("smoke", algo="td3"), landing=True))
    old = profile_config("smoke").to_dict()
    del old["landing"]
    assert TrainConfig.from_dict(old).landing is False


@pytest.fixture(scope="module")
def landing_run(tiny_set, tmp_path_factory):
    run = tmp_path_factory.mktemp("landing") / "run"
    cfg = replace(profile_config("smoke"), epochs=2)
    tr = prepare_run(cfg, run, tiny_set / "train", tiny_set / "val", False, False, "test")
    tr.run()
    tr.close()
    return run


def _episode(planner, tiny_set, steps=30):
    env = TowerCraneEnv(str(tiny_set / "val"), config=planner.agent.cfg.env, action_mode="hybrid")
    out = []
    try:
        obs, _ = env.reset(seed=5)
        planner.reset(env, obs)
        for _ in range(steps):
            action = planner.act(obs)
            out.append((obs, action))
            obs, _, term, trunc, _ = env.step(action)
            if term or trunc:
                break
    finally:
        env.close()
    return out


def test_the_planner_lands_the_greedy_action_and_the_override_does_not(landing_run, tiny_set):
    landed, plain = load_policy(landing_run), load_policy(landing_run, landing=False)
    assert landed.landing and not plain.landing
    assert landed.decision.endswith("the move toward the goal cut at the goal's coordinate")
    assert landed.config["landing"] is True and plain.config["landing"] is False  # the override is recorded
    steps = _episode(landed, tiny_set)
    plain.reset(None, steps[0][0])
    for obs, action in steps:  # each landed action is the plain planner's on the same history, landed
        raw = plain.act(obs)
        want = land("hybrid", raw, obs["achieved_goal"], obs["desired_goal"], plain.agent.cfg.env)
        assert action[0] == want[0]
        np.testing.assert_array_equal(action[1], want[1])
    assert len(steps) > 1


def test_validation_lands_as_the_planner_does(landing_run, tiny_set):
    planner = load_policy(landing_run)
    agent = planner.agent
    driver = ActingAgent(agent, History(agent.cfg.net.history, planner.history.n_lidar),
                         np.random.default_rng(0), explore=False)
    env = TowerCraneEnv(str(tiny_set / "val"), config=agent.cfg.env, action_mode="hybrid")
    try:
        obs, _ = env.reset(seed=7)
        driver.reset(env, obs)
        planner.reset(env, obs)
        for _ in range(20):
            a, b = driver.act(obs), planner.act(obs)
            assert a[0] == b[0]
            np.testing.assert_array_equal(a[1], b[1])
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
    finally:
        env.close()


@pytest.mark.parametrize("landing_explore", [False, True])
def test_exploration_lands_and_stores_the_cut_move_only_with_landing_explore(landing_run, tiny_set, landing_explore):
    planner = load_policy(landing_run)
    agent = planner.agent
    agent.cfg = replace(agent.cfg, landing_explore=landing_explore)
    history = History(agent.cfg.net.history, planner.history.n_lidar)
    driver = ActingAgent(agent, history, np.random.default_rng(3), explore=True)
    twin = ActingAgent(agent, History(agent.cfg.net.history, planner.history.n_lidar),
                       np.random.default_rng(3), explore=True)
    twin.agent = copy.copy(agent)  # the same networks, a config that does not land
    twin.agent.cfg = replace(agent.cfg, landing=False, landing_explore=False)
    env = TowerCraneEnv(str(tiny_set / "val"), config=agent.cfg.env, action_mode="hybrid")
    cut = 0
    try:
        obs, _ = env.reset(seed=11)
        for step in range(40):
            # a goal a fraction of a step away on every joint, on either side: about half the moves pass it
            near = np.where(np.arange(3) == step % 3, 0.3, -0.3) * MAX_STEP
            obs = {**obs, "desired_goal": (obs["achieved_goal"] + near).astype(np.float32)}
            driver.reset(env, obs)  # the history holds an episode's goal from its reset
            twin.reset(env, obs)
            a, raw = driver.act(obs), twin.act(obs)  # the same noise draws: the same raw decision
            want = land("hybrid", raw, obs["achieved_goal"], obs["desired_goal"], agent.cfg.env) if landing_explore else raw
            assert a[0] == want[0]
            np.testing.assert_array_equal(a[1], want[1])
            np.testing.assert_array_equal(driver.stored[-1], np.array([a[0], *a[1]], dtype=np.float32))
            cut += int(not np.array_equal(a[1], raw[1]))
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
    finally:
        env.close()
    assert cut > 0 if landing_explore else cut == 0
    with pytest.raises(ValueError, match="landing_explore .* needs landing"):
        validate(replace(profile_config("smoke"), landing=False, landing_explore=True))


def test_eval_records_the_choice_and_refuses_to_replace_it_silently(landing_run, tiny_set, tmp_path):
    run = tmp_path / "copy"
    run.mkdir()
    for f in ("policy.safetensors", "policy.json", "config.json"):
        (run / f).write_bytes((landing_run / f).read_bytes())
    base = ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "2", "--workers", "1"]
    res = runner.invoke(app, base + ["--no-landing"])
    assert res.exit_code == 0, res.output
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert "cut at the goal's coordinate" not in summary["policy"]["decision"]
    before = {p: p.read_bytes() for p in Path(run).rglob("*") if p.is_file()}
    res = runner.invoke(app, base)  # the policy's own (landing): other inputs
    assert res.exit_code != 0 and "other inputs" in res.output
    assert {p: p.read_bytes() for p in Path(run).rglob("*") if p.is_file()} == before
    res = runner.invoke(app, base + ["--force"])
    assert res.exit_code == 0, res.output
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert summary["policy"]["decision"].endswith("cut at the goal's coordinate")


def test_landing_is_refused_for_a_reference_planner(tiny_set, tmp_path):
    res = runner.invoke(app, ["eval", "--planner", "grid", "--worlds", str(tiny_set / "test"), "--trials", "1",
                              "--run-name", str(tmp_path / "g"), "--landing"])
    assert res.exit_code != 0 and "--landing / --no-landing are for a learned --policy" in res.output
    assert not (tmp_path / "g").exists()
