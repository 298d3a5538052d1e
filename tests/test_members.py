"""TrainConfig.policy_members: a run's policy as one ensemble of its last epochs' policies."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.config import apply_overrides, profile_config, validate
from cranecli.learn.ensemble import EnsemblePlanner
from cranecli.learn.policy import PolicyFileError, load_agent, load_policy
from cranecli.learn.run_folder import prepare_run
from cranecli.world.env import TowerCraneEnv

runner = CliRunner()


def _train(tiny_set, run: Path, epochs: int, members: int, stop_after: int | None = None, resume: bool = False):
    cfg = replace(profile_config("smoke"), epochs=epochs, policy_members=members)
    tr = prepare_run(cfg, run, tiny_set / "train", tiny_set / "val", resume, False, "test")
    tr.run(**({} if stop_after is None else {"stop_after_episodes": stop_after}))
    tr.close()
    return cfg


@pytest.fixture(scope="module")
def member_run(tiny_set, tmp_path_factory):
    run = tmp_path_factory.mktemp("members") / "run"
    _train(tiny_set, run, epochs=4, members=3)
    return run


def _state(agent):
    return {f"{n}.{k}": v for n, m in agent.policy_modules().items() for k, v in m.state_dict().items()}


def test_the_run_keeps_the_last_n_epochs_and_its_policy_names_them(member_run):
    assert sorted(p.name for p in (member_run / "members").iterdir()) == ["e001", "e002", "e003"]
    meta = json.loads((member_run / "policy.json").read_text())
    assert meta["final"] is True and meta["members"] == ["members/e001", "members/e002", "members/e003"]
    # the last member is the run's own last policy
    last, _ = load_agent(member_run / "members" / "e003")
    own, _ = load_agent(member_run)
    for k, v in _state(own).items():
        torch.testing.assert_close(_state(last)[k], v, rtol=0, atol=0)


def test_load_policy_gives_the_min_ensemble_of_the_member_folders(member_run, tiny_set):
    planner = load_policy(member_run)
    assert isinstance(planner, EnsemblePlanner) and planner.rule == "min" and len(planner.members) == 3
    assert planner.decision.startswith("the best min over 3 members' greedy values")
    for got, folder in zip(planner.members, ("e001", "e002", "e003")):
        want, _ = load_agent(member_run / "members" / folder)
        for k, v in _state(want).items():
            torch.testing.assert_close(_state(got)[k], v, rtol=0, atol=0)
    # its decisions are those of the ensemble built from the member folders by hand
    by_hand = EnsemblePlanner([member_run / "members" / f for f in ("e001", "e002", "e003")], "min")
    env = TowerCraneEnv(str(tiny_set / "val"), config=planner.agent.cfg.env, action_mode="hybrid")
    try:
        obs, _ = env.reset(seed=3)
        planner.reset(env, obs)
        by_hand.reset(env, obs)
        for _ in range(8):
            k, x = planner.act(obs)
            k2, x2 = by_hand.act(obs)
            assert k == k2
            np.testing.assert_array_equal(x, x2)
            obs, _, term, trunc, _ = env.step((k, x))
            if term or trunc:
                break
    finally:
        env.close()


def test_a_resumed_run_keeps_the_same_members(tiny_set, member_run, tmp_path):
    run = tmp_path / "run"
    _train(tiny_set, run, epochs=4, members=3, stop_after=7)  # stopped in epoch 2
    assert sorted(p.name for p in (run / "members").iterdir()) == ["e000", "e001"]
    _train(tiny_set, run, epochs=4, members=3, resume=True)
    assert sorted(p.name for p in (run / "members").iterdir()) == ["e001", "e002", "e003"]
    for folder in ("e001", "e002", "e003"):
        a, _ = load_agent(run / "members" / folder)
        b, _ = load_agent(member_run / "members" / folder)
        for k, v in _state(b).items():
            torch.testing.assert_close(_state(a)[k], v, rtol=0, atol=0, msg=f"{folder} {k}")


def test_one_member_is_the_plain_policy(tiny_set, tmp_path):
    run = tmp_path / "run"
    _train(tiny_set, run, epochs=2, members=1)
    assert not (run / "members").exists()
    assert "members" not in json.loads((run / "policy.json").read_text())
    assert not isinstance(load_policy(run), EnsemblePlanner)


def test_the_default_hybrid_keeps_its_last_nine_epochs_and_nothing_else_does():
    assert profile_config("default").policy_members == 9
    assert profile_config("default").epochs == 44
    for algo in ("td3", "dueling-dqn"):
        cfg = profile_config("default", algo=algo)
        assert cfg.policy_members == 1
        validate(cfg)  # the baselines' default stays valid: no ensemble forced on them
    assert {profile_config(p).policy_members for p in ("smoke", "paper")} == {1}
    # a setting wins over the profile's choice, both ways
    assert profile_config("default", policy_members=1).policy_members == 1
    assert apply_overrides(profile_config("default"), ["policy_members=1"]).policy_members == 1
    assert apply_overrides(profile_config("smoke"), ["policy_members=2"]).policy_members == 2


def test_the_default_hybrid_commits_and_nothing_else_does():
    default = profile_config("default")
    assert (default.commit_moves, default.commit_margin, default.commit_rule) == (3, 1.0, "finish")
    for algo in ("td3", "dueling-dqn"):
        cfg = profile_config("default", algo=algo)
        assert (cfg.commit_moves, cfg.commit_rule) == (0, "vote")
        validate(cfg)
    others = {(profile_config(p).commit_moves, profile_config(p).commit_rule) for p in ("smoke", "paper")}
    assert others == {(0, "vote")}
    assert profile_config("default", commit_rule="vote").commit_rule == "vote"
    assert profile_config("default", commit_moves=0).commit_moves == 0
    assert apply_overrides(profile_config("default"), ["commit_moves=0"]).commit_moves == 0
    assert apply_overrides(profile_config("smoke"), ["commit_moves=2"]).commit_moves == 2


def test_members_are_refused_for_agents_without_twin_critics():
    with pytest.raises(ValueError, match="policy_members above 1 .* is for hybrid-td3"):
        validate(replace(profile_config("smoke", algo="td3"), policy_members=3))


@pytest.mark.parametrize("members, words", [
    (["members/e001"], "expected two or more folders under its members/"),
    (["members/e001", "../../elsewhere"], "expected two or more folders under its members/"),
    ("members/e001", "expected two or more folders under its members/"),
    (["members/e001", "members/e009"], "no policy at"),
])
def test_a_policy_naming_bad_members_is_one_sentence(member_run, tiny_set, tmp_path, members, words):
    run = tmp_path / "copy"
    shutil.copytree(member_run, run)
    meta = json.loads((run / "policy.json").read_text())
    (run / "policy.json").write_text(json.dumps({**meta, "members": members}))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(PolicyFileError, match=words):
        load_policy(run)
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "1"])
    assert res.exit_code != 0 and "Traceback" not in res.output and words in " ".join(res.output.split())
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


# --------------------------------------------------------------------------- commitment

SLEW, TROLLEY, HOIST = 0, 1, 2


def _stub(planner, values, speeds=None, proposals=None):
    """Make planner.member_values give member j value values[k][j] for operation k at every tier-0
    proposal (plus proposals[k][p] at proposal p where given), and -9 for the other operations and tier 1.
    Each tier-0 proposal's speed of joint k is speeds[k] (default: trolley +1, toward the wall of
    test_shield.wall_scene; hoist +1, rising), its slew speed its own unless given."""
    m = len(planner.members)
    xs = np.ones((2 * m, 3), np.float32)
    xs[:, SLEW] = np.arange(1, 2 * m + 1) / (2 * m)  # each proposal's own slew speed: the pick can be told
    for k, speed in (speeds or {}).items():
        xs[:, k] = speed
    xs[m:] *= -1
    actions = [(k, xs[p]) for p in range(2 * m) for k in range(3)]
    table = np.full((m, 2 * m, 3), -9.0)
    for k, v in values.items():
        for p in range(m):
            table[:, p, k] = np.asarray(v) + (0.0 if proposals is None or k not in proposals else proposals[k][p])
    planner.member_values = lambda *_: (actions, table.reshape(m, -1), np.repeat([0, 1], 3 * m))


def _stub_values(planner, trolley, slew, proposals=None, trolley_speed=1.0):
    """_stub with trolley[j] and slew[j] (proposals added to the trolley's)."""
    _stub(planner, {TROLLEY: trolley, SLEW: slew}, {TROLLEY: trolley_speed},
          None if proposals is None else {TROLLEY: proposals})


def _wall_lidar(planner, gap, slew=0.0, height=2.0):
    """(lidar window, joints): the planner's scan of test_shield's wall (8 m high) `gap` m ahead of the
    load, the load `height` m up (the slew turned to `slew` rad: away from the wall, beyond the lidar's
    reach at 1 rad)."""
    from test_shield import wall_scene

    scene, joints = wall_scene(gap)
    joints[0], joints[2] = slew, height
    try:
        return (scene.scan(joints) / planner._max_range).reshape(1, -1), joints
    finally:
        scene.close()


def _decide_after(planner, op, gap, ahead, height=2.0):
    """The decision after a move of operation `op`, the load `gap` m short of test_shield's wall and
    `height` m up, the goal's coordinate of joint `op` `ahead` further (m; the goal's other coordinates
    the load's)."""
    lidar, joints = _wall_lidar(planner, gap, height=height)
    planner._op, planner._visits = op, []  # the previous decision's operation; no position held before
    goal = joints.copy()
    goal[op] += ahead
    return planner.decide(lidar, None, joints[None], goal)


def _decide_after_trolley(planner, gap, goal_ahead=20.0):
    """_decide_after the trolley, the goal's trolley coordinate `goal_ahead` m further out (beyond the wall,
    within the trolley's range, unless said)."""
    return _decide_after(planner, TROLLEY, gap, goal_ahead)


def _committed(member_run, moves=3, landing=None, rule="vote"):
    return EnsemblePlanner([member_run / "members" / f for f in ("e001", "e002", "e003")], "min",
                           commit_moves=moves, commit_margin=1.0, landing=landing, commit_rule=rule)


def _held_trolley_judged_as_executed(member_run, planner, trolley, held=(0.3, 0.9, 1.0, 1.5)):
    """A held trolley move (2 m out, landing cutting it at the goal's coordinate, but not below the speed
    floor's 0.4 m) that does not bring the trolley closer to the goal's coordinate: it switches, whether the
    goal lies behind, level, or within half the floor's move (the move passes it by as much as it is short,
    or more); held toward the goals `held` ahead. The members value the trolley `trolley`, the slew 2."""
    assert planner.landing
    _stub_values(planner, trolley=trolley, slew=[2.0, 2.0, 2.0])
    for goal_ahead in held:  # landed there, or 0.1 m past at the floor
        assert _decide_after_trolley(planner, gap=12.0, goal_ahead=goal_ahead)[0] == TROLLEY
    for goal_ahead in (-4.0, 0.0, 0.1, 0.2):
        assert _decide_after_trolley(planner, gap=12.0, goal_ahead=goal_ahead)[0] == SLEW
    # without landing the whole 2 m move is judged: at or within half of it the goal is passed by as much
    unlanded = _committed(member_run, landing=False, rule=planner.commit_rule)
    _stub_values(unlanded, trolley=trolley, slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(unlanded, gap=12.0, goal_ahead=1.5)[0] == TROLLEY  # 0.5 m past: closer
    for goal_ahead in (0.9, 1.0):
        assert _decide_after_trolley(unlanded, gap=12.0, goal_ahead=goal_ahead)[0] == SLEW
    # the same, the held trolley moving in (away from the wall): held toward a goal further in, not out
    _stub_values(planner, trolley=trolley, slew=[2.0, 2.0, 2.0], trolley_speed=-1.0)
    assert _decide_after_trolley(planner, gap=12.0, goal_ahead=-6.0)[0] == TROLLEY
    assert _decide_after_trolley(planner, gap=12.0, goal_ahead=6.0)[0] == SLEW
    # no commitment, or the episode's first decision: the greedy rule's switch
    plain = _committed(member_run, moves=0)
    _stub_values(plain, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(plain, gap=12.0)[0] == SLEW
    _stub_values(planner, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(planner, gap=12.0)[0] == TROLLEY
    planner.history.reset = lambda obs: None  # a new episode: reset forgets the held operation
    planner.reset(None, None)
    lidar, joints = _wall_lidar(planner, 12.0)
    assert planner.decide(lidar, None, joints[None], joints + np.array([0.0, 20.0, 0.0]))[0] == SLEW


def test_commitment_keeps_the_operation_the_members_disagree_on_leaving(member_run):
    planner = _committed(member_run)
    # the worst member values the slew 2, the trolley 1: the greedy rule switches; member 1 loses by it
    _stub_values(planner, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(planner, gap=12.0)[0] == TROLLEY  # 3 moves of 2 m stay 6 m clear
    # every member gains: it switches
    _stub_values(planner, trolley=[1.0, 1.5, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(planner, gap=12.0)[0] == SLEW
    # the held trolley would come within 1.5 m of the wall in its next 3 moves: it switches
    _stub_values(planner, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(planner, gap=5.0)[0] == SLEW
    # behind a shield asking more clearance than the commitment's, the shield's clearance decides
    shielded = EnsemblePlanner([member_run / "members" / f for f in ("e001", "e002", "e003")], "min",
                               shield_margin=6.0, commit_moves=3, commit_margin=1.0)
    _stub_values(shielded, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(shielded, gap=14.0)[0] == TROLLEY  # 14 - 6 m ahead: clear of 6.5 m
    assert _decide_after_trolley(shielded, gap=10.0)[0] == SLEW  # 10 - 6 m: clear of 1.5 m, not of 6.5 m
    _held_trolley_judged_as_executed(member_run, planner, [1.0, 3.0, 1.0])


def test_commitment_finishes_a_joint_one_move_from_its_goal_whatever_the_members_say(member_run):
    planner = _committed(member_run)
    # every member gains by the switch, but the held trolley move (2 m) reaches the goal's coordinate: held
    _stub_values(planner, trolley=[1.0, 1.5, 1.0], slew=[2.0, 2.0, 2.0])
    for goal_ahead in (0.3, 1.5, 2.0):
        assert _decide_after_trolley(planner, gap=12.0, goal_ahead=goal_ahead)[0] == TROLLEY
    # a goal beyond this move, behind it, or a scan predicting the wall within 1.5 m: the members' switch
    for gap, goal_ahead in ((12.0, 2.5), (12.0, 20.0), (12.0, -1.5), (5.0, 1.5)):
        assert _decide_after_trolley(planner, gap=gap, goal_ahead=goal_ahead)[0] == SLEW
    # moving in, toward a goal 1.5 m in: held; 2.5 m in: the switch
    _stub_values(planner, trolley=[1.0, 1.5, 1.0], slew=[2.0, 2.0, 2.0], trolley_speed=-1.0)
    assert _decide_after_trolley(planner, gap=12.0, goal_ahead=-1.5)[0] == TROLLEY
    assert _decide_after_trolley(planner, gap=12.0, goal_ahead=-2.5)[0] == SLEW


def test_commitment_finishes_a_slew_one_move_from_its_goal(member_run):
    planner = _committed(member_run)
    # every member gains by leaving the slew for the trolley; the slew starts mid-range (1 rad, both
    # goals below inside its range) with the scan clear
    lidar, joints = _wall_lidar(planner, 12.0, slew=1.0)
    assert np.all(lidar == 1.0)
    max_step = planner._env.crane.max_step[SLEW]
    # held at the first of equal values, whose slew speed 1/6 moves the floor's 0.2 of the max step (a goal
    # within half of it is passed by as much as it is short: no closer); and at proposal 2 (speed 1/2), the
    # best: a move above the floor, which landing cuts at a goal down to the floor
    for slew_proposals, move, near in ((None, 0.2 * max_step, 0.6), ([0.0, 0.0, 0.5], 0.5 * max_step, 0.45)):
        _stub(planner, {TROLLEY: [3.0, 3.0, 3.0], SLEW: [2.0, 2.0, 2.0]},
              proposals=None if slew_proposals is None else {SLEW: slew_proposals})
        for ahead, op in ((0.9 * move, SLEW), (near * move, SLEW), (-0.9 * move, TROLLEY), (1.5 * move, TROLLEY)):
            planner._op = SLEW
            goal = joints + np.array([ahead, 0.0, 0.0])
            assert planner.decide(lidar, None, joints[None], goal)[0] == op, (move, ahead)


def test_finish_holds_a_trolley_toward_its_goal_whatever_the_members_say(member_run):
    planner = _committed(member_run, rule="finish")
    # the members split on the switch (the worst member values the slew 2, the trolley 1: the greedy rule
    # switches; member 1 loses by it) or all gain by it: the trolley approaching its goal is held
    for trolley in ([1.0, 3.0, 1.0], [1.0, 1.5, 1.0]):
        _stub_values(planner, trolley=trolley, slew=[2.0, 2.0, 2.0])
        assert _decide_after_trolley(planner, gap=12.0)[0] == TROLLEY  # 3 moves of 2 m stay 6 m clear
        # the held trolley would come within 1.5 m of the wall in its next 3 moves: it switches
        assert _decide_after_trolley(planner, gap=5.0)[0] == SLEW
    # behind a shield asking more clearance than the commitment's, the shield's clearance decides
    shielded = EnsemblePlanner([member_run / "members" / f for f in ("e001", "e002", "e003")], "min",
                               shield_margin=6.0, commit_moves=3, commit_margin=1.0, commit_rule="finish")
    _stub_values(shielded, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(shielded, gap=14.0)[0] == TROLLEY  # 14 - 6 m ahead: clear of 6.5 m
    assert _decide_after_trolley(shielded, gap=10.0)[0] == SLEW  # 10 - 6 m: clear of 1.5 m, not of 6.5 m
    _held_trolley_judged_as_executed(member_run, planner, [1.0, 1.5, 1.0], held=(0.3, 0.9, 1.0, 1.5, 2.5))


def test_both_rules_let_the_members_stop_a_hoist_unless_it_finishes(member_run):
    for rule in ("vote", "finish"):
        _the_members_stop_a_hoist_unless_it_finishes(_committed(member_run, rule=rule))


def _the_members_stop_a_hoist_unless_it_finishes(planner):
    for speed, sign in ((1.0, 1.0), (-1.0, -1.0)):  # rising toward a goal above, lowering toward one below
        # the members split: held
        _stub(planner, {HOIST: [1.0, 3.0, 1.0], SLEW: [2.0, 2.0, 2.0]}, {HOIST: speed})
        assert _decide_after(planner, HOIST, 12.0, sign * 6.0, height=10.0)[0] == HOIST
        # every member gains by the switch: held where this move (2 m) reaches the goal's height, else the
        # switch; a goal behind the move: the switch
        _stub(planner, {HOIST: [1.0, 1.5, 1.0], SLEW: [2.0, 2.0, 2.0]}, {HOIST: speed})
        for ahead in (0.3, 1.5, 2.0):
            assert _decide_after(planner, HOIST, 12.0, sign * ahead, height=10.0)[0] == HOIST
        for ahead in (2.5, 6.0, -1.5):
            assert _decide_after(planner, HOIST, 12.0, sign * ahead, height=10.0)[0] == SLEW


def test_finish_keeps_a_rise_above_the_goal_until_the_way_ahead_is_clear(member_run):
    planner = _committed(member_run, rule="finish")
    # the load rising away from a goal 2 m below; every member gains by turning to the trolley toward the
    # wall; rising keeps 5 m and more from the wall
    _stub(planner, {HOIST: [1.0, 1.0, 1.0], TROLLEY: [3.0, 3.0, 3.0]})
    for gap, op in ((5.0, HOIST), (10.0, HOIST), (14.0, TROLLEY)):  # 6 moves of 2 m: clear of 1.5 m at 14 m only
        assert _decide_after(planner, HOIST, gap, -2.0)[0] == op, gap
    # a rise past the hoist's top (45 m): the switch; lowering away from a goal above: the switch
    assert _decide_after(planner, HOIST, 5.0, -2.0, height=44.0)[0] == TROLLEY
    _stub(planner, {HOIST: [1.0, 1.0, 1.0], TROLLEY: [3.0, 3.0, 3.0]}, {HOIST: -1.0})
    assert _decide_after(planner, HOIST, 5.0, 2.0, height=10.0)[0] == TROLLEY
    # the vote rule, or no commitment: the switch
    for other in (_committed(member_run), _committed(member_run, moves=0)):
        _stub(other, {HOIST: [1.0, 1.0, 1.0], TROLLEY: [3.0, 3.0, 3.0]})
        assert _decide_after(other, HOIST, 5.0, -2.0)[0] == TROLLEY


def test_finish_looks_ahead_only_to_the_goal(member_run):
    planner = _committed(member_run, rule="finish")
    lidar, joints = _wall_lidar(planner, 10.0)
    # rising 2 m above the goal's height; every member gains by the trolley toward the wall 10 m ahead: its
    # six moves of 2 m would come within 1.5 m of the wall, but a goal 4 m out ends them 6 m clear: the switch
    _stub(planner, {HOIST: [1.0, 1.0, 1.0], TROLLEY: [3.0, 3.0, 3.0]})
    for trolley_goal, op in ((4.0, TROLLEY), (8.0, TROLLEY), (9.0, HOIST), (0.0, HOIST)):
        planner._op, planner._visits = HOIST, []
        goal = joints + np.array([0.0, trolley_goal, -2.0])
        assert planner.decide(lidar, None, joints[None], goal)[0] == op, trolley_goal
    # a trolley held toward a goal 2.5 m out, 5 m short of the wall: its three 2 m moves would come within
    # 1.5 m, the goal stops it 2.5 m clear: held whatever the members say; the vote rule looks past the goal
    _stub_values(planner, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(planner, gap=5.0, goal_ahead=2.5)[0] == TROLLEY
    assert _decide_after_trolley(planner, gap=5.0, goal_ahead=4.0)[0] == SLEW  # 1 m clear at the goal
    vote = _committed(member_run)
    _stub_values(vote, trolley=[1.0, 3.0, 1.0], slew=[2.0, 2.0, 2.0])
    assert _decide_after_trolley(vote, gap=5.0, goal_ahead=2.5)[0] == SLEW


def test_finish_leaves_a_loop_by_another_operation_toward_the_goal(member_run):
    planner = _committed(member_run, rule="finish")
    lidar, joints = _wall_lidar(planner, 12.0)
    goal = joints + np.array([0.0, 6.0, 4.0])  # the trolley's goal 6 m out, the hoist's 4 m up
    _stub(planner, {HOIST: [3.0, 3.0, 3.0], TROLLEY: [2.0, 2.0, 2.0], SLEW: [1.0, 1.0, 1.0]})
    above = joints + np.array([0.0, 0.0, 2.0])

    def decide(visits, at=joints, goal=goal, lidar=lidar):
        planner._op, planner._visits = None, [(np.array(j, dtype=np.float64), op) for j, op in visits]
        return planner.decide(lidar, None, at[None], goal)[0]

    # the members' hoist, where the load was two decisions ago and rose from: the trolley toward its goal,
    # and the decision is remembered as the trolley's
    assert decide([(joints, HOIST), (above, HOIST)]) == TROLLEY
    assert planner._visits[-1][1] == TROLLEY and np.array_equal(planner._visits[-1][0], joints)
    # within a quarter of each max step (0.5 m of hoist) is the same place; 0.6 m off is not
    assert decide([(joints + np.array([0.0, 0.0, 0.45]), HOIST), (above, HOIST)]) == TROLLEY
    assert decide([(joints + np.array([0.0, 0.0, 0.6]), HOIST), (above, HOIST)]) == HOIST
    # the previous decision's own position, another operation taken there, or nothing before: the hoist
    assert decide([(above, HOIST), (joints, HOIST)]) == HOIST
    assert decide([(joints, SLEW), (above, HOIST)]) == HOIST
    assert decide([]) == HOIST
    # no other way toward the goal (the trolley's goal behind it, the slew's where it is), or the trolley's
    # way within 1.5 m of the wall: the hoist
    assert decide([(joints, HOIST), (above, HOIST)], goal=joints + np.array([0.0, -6.0, 4.0])) == HOIST
    near, at = _wall_lidar(planner, 4.0)
    assert decide([(at, HOIST), (above, HOIST)], at=at, goal=at + np.array([0.0, 6.0, 4.0]), lidar=near) == HOIST
    # the trolley taken there too: the slew toward a goal 0.2 rad round
    slewed = joints + np.array([0.2, 6.0, 4.0])
    assert decide([(joints, HOIST), (joints, TROLLEY), (above, HOIST)], goal=slewed) == SLEW
    # the vote rule, or a new episode, remembers no position
    vote = _committed(member_run)
    _stub(vote, {HOIST: [3.0, 3.0, 3.0], TROLLEY: [2.0, 2.0, 2.0], SLEW: [1.0, 1.0, 1.0]})
    vote._op, vote._visits = None, [(joints, HOIST), (above, HOIST)]
    assert vote.decide(lidar, None, joints[None], goal)[0] == HOIST
    planner.history.reset = lambda obs: None
    planner.reset(None, None)
    assert planner._visits == []


def test_finish_holds_a_slew_toward_its_goal(member_run):
    planner = _committed(member_run, rule="finish")
    # every member gains by leaving the slew for the trolley; the slew starts mid-range (1 rad, both
    # goals below inside its range) with the scan clear
    lidar, joints = _wall_lidar(planner, 12.0, slew=1.0)
    assert np.all(lidar == 1.0)
    max_step = planner._env.crane.max_step[SLEW]
    # held at the first of equal values, whose slew speed 1/6 moves the floor's 0.2 of the max step (a goal
    # within half of it is passed by as much as it is short: no closer); and at proposal 2 (speed 1/2), the
    # best: a move above the floor, which landing cuts at a goal down to the floor
    floor = ((0.9, SLEW), (0.6, SLEW), (1.5, SLEW), (0.4, TROLLEY), (-0.9, TROLLEY))
    above = ((0.9, SLEW), (0.45, SLEW), (1.5, SLEW), (-0.9, TROLLEY))
    for slew_proposals, move, cases in ((None, 0.2 * max_step, floor), ([0.0, 0.0, 0.5], 0.5 * max_step, above)):
        _stub(planner, {TROLLEY: [3.0, 3.0, 3.0], SLEW: [2.0, 2.0, 2.0]},
              proposals=None if slew_proposals is None else {SLEW: slew_proposals})
        for share, op in cases:
            ahead = share * move
            planner._op, planner._visits = SLEW, []
            goal = joints + np.array([ahead, 0.0, 0.0])
            assert planner.decide(lidar, None, joints[None], goal)[0] == op, (move, ahead)


def test_commitment_holds_at_the_proposal_the_rule_scores_best(member_run):
    planner = _committed(member_run)
    _stub_values(planner, trolley=[1.0, 3.0, 1.0], slew=[2.5, 2.5, 2.5], proposals=[0.0, 0.7, 0.2])
    k, x = _decide_after_trolley(planner, gap=12.0)
    actions, _, _ = planner.member_values()
    assert k == TROLLEY
    np.testing.assert_array_equal(x, actions[3 * 1 + TROLLEY][1])  # proposal 1's speeds, the best worst value
    assert all(not np.array_equal(x, actions[3 * p + TROLLEY][1]) for p in (0, 2))


def test_a_run_with_commitment_evaluates_with_it_and_says_so(member_run, tiny_set, tmp_path):
    run = tmp_path / "committed"
    shutil.copytree(member_run, run)
    meta = json.loads((run / "policy.json").read_text())
    meta["config"] = {**meta["config"], "commit_moves": 3}
    (run / "policy.json").write_text(json.dumps(meta))
    planner = load_policy(run)
    assert planner.commit_moves == 3 and "kept unless every member gains" in planner.decision
    assert load_policy(member_run).commit_moves == 0  # a config without the field: none
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "2",
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert "kept unless every member gains" in summary["policy"]["decision"]


def test_commitment_is_refused_for_agents_without_twin_critics_and_below_zero():
    with pytest.raises(ValueError, match="commit_moves above 0 .* is for hybrid-td3"):
        validate(replace(profile_config("smoke", algo="td3"), commit_moves=3))
    for bad in ("commit_moves=-1", "commit_margin=-0.5"):
        with pytest.raises(ValueError, match=bad.split("=")[0]):
            validate(apply_overrides(profile_config("smoke"), [bad]))


def test_eval_commit_moves_sets_commitment_and_is_part_of_the_identity(member_run, tiny_set, tmp_path):
    run = tmp_path / "copy"
    shutil.copytree(member_run, run)
    args = ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "2", "--workers", "1"]
    res = runner.invoke(app, args + ["--commit-moves", "3"])
    assert res.exit_code == 0, res.output
    summary = (run / "eval" / "summary.json").read_bytes()
    assert "kept unless every member gains" in json.loads(summary)["policy"]["decision"]
    # without it the run decides as trained (no commitment): another evaluation, not replaced silently
    res = runner.invoke(app, args)
    assert res.exit_code != 0 and "other inputs" in res.output and "Traceback" not in res.output
    assert (run / "eval" / "summary.json").read_bytes() == summary
    # the same flag again is the same evaluation
    assert runner.invoke(app, args + ["--commit-moves", "3"]).exit_code == 0


def test_eval_commit_moves_is_refused_for_one_policy_and_for_a_planner(tiny_set, tmp_path):
    run = tmp_path / "one"
    _train(tiny_set, run, epochs=1, members=1)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "1",
                              "--commit-moves", "3"])
    assert res.exit_code != 0 and "Traceback" not in res.output
    assert "is for runs trained with policy_members above 1" in " ".join(res.output.split())
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    res = runner.invoke(app, ["eval", "--planner", "grid", "--worlds", str(tiny_set / "test"), "--trials", "1",
                              "--commit-moves", "3", "--run-name", str(tmp_path / "grid")])
    assert res.exit_code != 0 and "--commit-moves and --commit-rule are for a learned --policy" in res.output
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "1",
                              "--commit-rule", "finish"])
    assert res.exit_code != 0 and "Traceback" not in res.output
    assert "--commit-rule is for runs trained with policy_members above 1" in " ".join(res.output.split())
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_eval_commit_rule_sets_the_rule_and_is_part_of_the_identity(member_run, tiny_set, tmp_path):
    run = tmp_path / "copy"
    shutil.copytree(member_run, run)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    args = ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "2", "--workers", "1"]
    # a rule without commitment (the run commits to no move), or a rule crane does not have: one sentence each
    for extra, words in ((["--commit-rule", "finish"], "commits to no move: give --commit-moves too"),
                         (["--commit-moves", "3", "--commit-rule", "hold"], "--commit-rule must be one of vote, finish")):
        res = runner.invoke(app, args + extra)
        assert res.exit_code != 0 and "Traceback" not in res.output
        assert words in " ".join(res.output.split())
        assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    res = runner.invoke(app, args + ["--commit-moves", "3", "--commit-rule", "finish"])
    assert res.exit_code == 0, res.output
    summary = (run / "eval" / "summary.json").read_bytes()
    decision = json.loads(summary)["policy"]["decision"]
    assert "kept while its move as executed brings its joint closer" in decision and "over 6 moves" in decision
    assert json.loads(summary)["policy"]["config"]["commit_rule"] == "finish"
    # the vote rule is another evaluation, not replaced silently; the same flags again are the same one
    res = runner.invoke(app, args + ["--commit-moves", "3"])
    assert res.exit_code != 0 and "other inputs" in res.output and "Traceback" not in res.output
    assert (run / "eval" / "summary.json").read_bytes() == summary
    assert runner.invoke(app, args + ["--commit-moves", "3", "--commit-rule", "finish"]).exit_code == 0


def test_commit_rule_is_a_rule_of_commitment_and_refused_outside_its_rules():
    cfg = profile_config("default")
    assert validate(apply_overrides(cfg, ["commit_rule=vote"])).commit_rule == "vote"
    # commitment turned off on the default: valid, and its rule then changes nothing
    off = validate(apply_overrides(cfg, ["commit_moves=0"]))
    assert (off.commit_moves, off.commit_rule) == (0, "finish")
    with pytest.raises(ValueError, match="commit_rule"):
        validate(apply_overrides(cfg, ["commit_rule=hold"]))
    with pytest.raises(ValueError, match="commit_rule 'hold' is not one of vote, finish"):
        EnsemblePlanner([], "min", commit_rule="hold")
