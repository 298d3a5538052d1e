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
    from cranecli.world.storage import load_set
    conf = json.loads((out / "config.json").read_text())  # what crane compare pools seeds by
    assert conf["config"]["algo"] == f"sb3-{algo}" and conf["config"]["seed"] == 0
    assert conf["train_worlds"]["digest"] == load_set(tiny_set / "train").digest
    monkeypatch.setenv(MODEL_ENV, str(out))
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # examples/ imports from the project root
    res = CliRunner().invoke(app, ["eval", "--planner", "examples.sb3_td3:planner", "--run-name", str(out),
                                   "--worlds", str(tiny_set / "test"), "--trials", "4", "--workers", "2"])
    assert res.exit_code == 0, res.output
    trials = pd.read_parquet(out / "eval" / "trials.parquet")
    assert len(trials) == 4 and set(trials["outcome"]) <= {"reached", "collision", "timeout"}
    assert json.loads((out / "eval" / "summary.json").read_text())["policy"]["name"] == f"sb3-{algo}"


def test_the_recipe_config_of_two_seeds_differs_in_the_seed_alone():
    """crane compare pools runs whose config.json `config` differs only in the seed."""
    from examples.sb3_td3 import recipe_settings, run_config

    a, b = (run_config("td3", s, 600, "data/worlds/train", recipe_settings(s)) for s in (0, 1))
    assert a["config"].pop("seed") == 0 and b["config"].pop("seed") == 1
    assert a == b
    assert a["config"]["recipe"]["learning_rate"] == 3e-4 and "seed" not in a["config"]["recipe"]


def test_crane_inputs_feed_proximity_lidar_and_the_relative_goal(tiny_set):
    """examples/sb3_td3.py's features extractor: the env's scan as 1 - range (empty rays exactly 0),
    the state unchanged, both goals and sign / difference / 5 x difference of goal minus load."""
    import torch
    from stable_baselines3.common.preprocessing import preprocess_obs

    from examples.sb3_td3 import crane_inputs, make_env

    env = make_env(str(tiny_set / "train"))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.array([0.5, -0.5, 0.5], dtype=np.float32))
    ext = crane_inputs()(env.observation_space)
    n = env.unwrapped.n_lidar
    assert ext.n_lidar == n and ext.features_dim == n + env.unwrapped.cfg.state_dim + 6 + 9
    batch = preprocess_obs({k: torch.as_tensor(v)[None] for k, v in obs.items()}, env.observation_space)
    f = ext(batch)[0].numpy()
    ag, g = obs["achieved_goal"], obs["desired_goal"]
    np.testing.assert_allclose(f[:3], ag)
    np.testing.assert_allclose(f[3:6], g)
    lidar = f[6:6 + n]
    np.testing.assert_allclose(lidar, 1.0 - obs["observation"][:n], atol=1e-6)
    assert np.all(lidar[obs["observation"][:n] >= 1.0] == 0.0)  # nothing in range: an exact zero
    np.testing.assert_allclose(f[6 + n:6 + n + 6], obs["observation"][n:])
    d = g - ag
    np.testing.assert_allclose(f[-9:], np.concatenate([np.sign(d), d, np.clip(5 * d, -1, 1)]), atol=1e-6)
    env.close()


def test_a_policy_saved_by_the_script_loads_where_crane_eval_imports_the_recipe(tiny_set, tmp_path):
    """`python examples/sb3_td3.py` runs the file as __main__; its saved policy must still name
    examples.sb3_td3.CraneInputs, which the planner (another process) can import."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "run"
    subprocess.run([sys.executable, str(root / "examples" / "sb3_td3.py"), "--episodes", "2",
                    "--worlds", str(tiny_set / "train"), "--out", str(out)], check=True, cwd=tmp_path)
    code = ("from examples.sb3_td3 import SB3Planner; p = SB3Planner(%r); "
            "print(type(p.model.actor.features_extractor).__module__)" % str(out))
    res = subprocess.run([sys.executable, "-c", code], check=True, cwd=root, capture_output=True, text=True)
    assert res.stdout.strip() == "examples.sb3_td3"
