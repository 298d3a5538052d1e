"""The shield as a teacher in training (TeacherConfig): refused actions stored with their episode
as collisions, sampled with the rest, gone with their episode; the teacher refuses a move into a
wall and lets a clear one pass; a training run with it refuses actions and resumes exactly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cranecli.learn.config import TeacherConfig, profile_config
from cranecli.learn.history import History
from cranecli.learn.agents import make_agent
from cranecli.learn.teacher import ShieldTeacher
from cranecli.learn.trainer import Trainer
from cranecli.world.config import EnvConfig
from toy import make_toy_env, toy_config

from test_replay import RCFG, assert_round_trip, frame_of, make_replay, straight_episode
from test_shield import wall_scene

REFUSED = np.array([2, 9, -1, 0.5], np.float32)  # a marker no episode step holds


def with_refused(ep, steps):
    ep.refused_step = np.asarray(steps, np.int64)
    ep.refused_action = np.tile(REFUSED, (len(steps), 1))
    return ep


def test_refused_actions_are_terminal_collisions_at_their_step():
    rb = make_replay("future", n_step=3)
    rb.add(with_refused(straight_episode(T=20), [4, 11]))
    assert rb.n_refused == 2
    b = rb.sample(4000)
    is_ref = (b["action"] == REFUSED).all(axis=1)
    # uniform over the 20 steps and the 2 refused actions
    assert abs(is_ref.mean() - 2 / 22) < 0.02
    frames, _ = frame_of(b["obs_lidar"])
    assert set(np.unique(frames[is_ref, -1])) == {4, 11}
    np.testing.assert_array_equal(frames[is_ref], np.maximum(frames[is_ref, -1:] + [-2, -1, 0], 0))
    np.testing.assert_allclose(b["reward"][is_ref], -RCFG.collision_penalty)  # whatever the goal
    np.testing.assert_allclose(b["discount"][is_ref], 0.0)
    assert b["relabelled"][is_ref].any() and not b["relabelled"][is_ref].all()
    # the episode's own steps are untouched: no step is a collision there
    assert (b["reward"][~is_ref] > -RCFG.collision_penalty).all()


def test_refused_actions_leave_with_their_episode_and_survive_a_round_trip(tmp_path):
    rb = make_replay("none", cap=50)
    for tag in range(5):  # 21 slots each: only the last two fit
        rb.add(with_refused(straight_episode(T=20, tag=tag), [tag]))
    assert rb.n_episodes == 2 and rb.n_refused == 2
    b = rb.sample(500)
    is_ref = (b["action"] == REFUSED).all(axis=1)
    frames, tags = frame_of(b["obs_lidar"][:, -1])
    assert set(zip(tags[is_ref], frames[is_ref])) == {(3, 3), (4, 4)}
    assert_round_trip(rb, make_replay("none", cap=50), tmp_path)


def test_a_refused_step_outside_its_episode_is_an_error():
    rb = make_replay("none")
    with pytest.raises(ValueError, match="outside its episode"):
        rb.add(with_refused(straight_episode(T=5), [5]))


class Fixed:
    """An agent stand-in: its candidates are the three trolley/slew/hoist moves, fixed scores."""

    action_mode = "hybrid"

    def candidates(self, lidar, state, achieved, goal):
        toward = (1, np.array([0.0, 1.0, 0.0], np.float32))
        slew = (0, np.array([1.0, 1.0, 0.0], np.float32))
        return [toward, slew], np.array([2.0, 1.0]), np.zeros(2, int)


@pytest.mark.parametrize("gap, refused", [(8.0, False), (1.5, True)])
def test_the_teacher_refuses_a_move_into_the_wall_only(gap, refused):
    env = EnvConfig()
    scene, joints = wall_scene(gap)
    scan = scene.scan(joints)
    scene.close()
    window = ((scan.ravel() / env.lidar.max_range)[None].astype(np.float32), np.zeros((1, 6), np.float32),
              joints[None].astype(np.float32), joints.astype(np.float32))
    toward = (1, np.array([0.0, 1.0, 0.0], np.float32))
    instead = ShieldTeacher(env, 0.5).check(Fixed(), window, toward)
    if refused:
        assert instead is not None and instead[0] == 0  # the slew, which stays clear
    else:
        assert instead is None


def _toy_trainer(tmp_path, name, teacher=True):
    cfg = profile_config("smoke", algo="hybrid-td3", env=toy_config(30), torch_threads=1, epochs=2,
                         episodes_per_epoch=3, warmup_episodes=1)
    cfg = replace(cfg, teacher=TeacherConfig(enabled=teacher, margin=10.0))
    env = make_toy_env("hybrid", max_steps=30)
    (tmp_path / name).mkdir(exist_ok=True)
    return Trainer(cfg, tmp_path / name, env=env)


def test_training_with_the_teacher_refuses_actions_and_resumes_exactly(tmp_path):
    full = _toy_trainer(tmp_path, "full")
    full.run()
    refused = [m["refused"] for m in full.state.metrics]
    assert sum(refused) > 0 and full.replay.n_refused == sum(refused)
    part = _toy_trainer(tmp_path, "part")
    part.run(stop_after_episodes=3)  # one epoch: checkpointed
    resumed = _toy_trainer(tmp_path, "part")
    resumed.load_checkpoint()
    resumed.run()
    assert [m["refused"] for m in resumed.state.metrics] == refused
    for name, m in full.agent.modules().items():
        for (k, a), b in zip(m.state_dict().items(), resumed.agent.modules()[name].state_dict().values()):
            np.testing.assert_array_equal(a.numpy(), b.numpy(), err_msg=f"{name}.{k}")
