"""Other RL libraries train on the env unmodified: Stable-Baselines3 TD3 + HER and DQN."""

from __future__ import annotations

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3 import DQN, TD3, HerReplayBuffer  # noqa: E402

from cranecli.world.env import TowerCraneEnv  # noqa: E402
from cranecli.world.tasks import GeneratedTasks  # noqa: E402


def test_sb3_td3_with_her_on_continuous(tiny_set):
    env = TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), action_mode="continuous")
    model = TD3("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future",
                                          copy_info_dict=True),  # the relabelled rewards need the infos
                learning_starts=100, batch_size=32, buffer_size=2000, train_freq=1, gradient_steps=1,
                policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
    env.close()


def test_sb3_dqn_on_discrete(tiny_set):
    env = TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), action_mode="discrete")
    model = DQN("MultiInputPolicy", env, learning_starts=100, batch_size=32, buffer_size=2000,
                policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    env.close()


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_the_sb3_recipe_trains_saves_and_is_evaluated_by_crane_eval(tiny_set, tmp_path, monkeypatch, algo):
    """examples/sb3_td3.py end to end at a tiny budget: train (its goal-ending HER buffer and
    NormalisedGoals), save, then `crane eval --planner examples.sb3_td3:planner` in two workers."""
    import json
    from pathlib import Path

    import pandas as pd
    from typer.testing import CliRunner

    from cranecli.cli import app
    from examples.sb3_td3 import MODEL_ENV, train

    out = tmp_path / "sb3"
    meta = train(0, 3, out, str(tiny_set / "train"), algo)
    assert meta["episodes"] == 3 and meta["algo"] == algo and (out / "sb3_policy.zip").is_file()
    assert json.loads((out / "sb3.json").read_text())["timesteps"] == meta["timesteps"]
    monkeypatch.setenv(MODEL_ENV, str(out))
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # examples/ imports from the project root
    res = CliRunner().invoke(app, ["eval", "--planner", "examples.sb3_td3:planner", "--run-name", str(out),
                                   "--worlds", str(tiny_set / "test"), "--trials", "4", "--workers", "2"])
    assert res.exit_code == 0, res.output
    trials = pd.read_parquet(out / "eval" / "trials.parquet")
    assert len(trials) == 4 and set(trials["outcome"]) <= {"reached", "collision", "timeout"}
    assert json.loads((out / "eval" / "summary.json").read_text())["policy"]["name"] == f"sb3-{algo}"
