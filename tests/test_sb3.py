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


def test_crane_features_see_what_crane_agents_see(tiny_set):
    """The extractor's goal and state features equal crane's own (parts.Inputs) on real observations,
    with the goals normalised by the wrapper; the lidar part is crane's conv trunk on the scan."""
    import torch

    from cranecli.learn.config import NetConfig
    from cranecli.learn.parts import Inputs
    from cranecli.learn.sb3 import CraneFeatures, extractor_kwargs
    from cranecli.world.wrappers import NormalisedGoals

    env = NormalisedGoals(TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), action_mode="continuous"))
    base = env.unwrapped
    feats = CraneFeatures(env.observation_space, **extractor_kwargs(env))
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(env.action_space.sample())
    batch = {k: torch.as_tensor(v)[None] for k, v in obs.items()}
    with torch.no_grad():
        out = feats(batch)[0]
    n = base.cfg.lidar.rows * base.cfg.lidar.columns
    lidar, state = obs["observation"][:n], obs["observation"][n:]
    inputs = Inputs(base.cfg, torch.device("cpu"), NetConfig().goal_scales)
    _, vec = inputs.tensors(lidar[None, None], state[None, None], base.joints[None, None].astype(np.float32),
                            base.goal[None].astype(np.float32))
    d = feats.trunk.out_dim
    assert out.shape == (d + vec.shape[-1],)
    assert torch.allclose(out[d:], vec[0, 0], atol=1e-5)  # state, then the goal features
    with torch.no_grad():
        assert torch.equal(out[:d], feats.trunk(torch.as_tensor(lidar)[None])[0])
    env.close()


def test_sb3_recipe_trains_saves_and_acts_the_same_after_load(tiny_set, tmp_path):
    """TD3 + HER with the extractor and the small last layer: learns a few hundred steps, and the policy
    file alone reproduces the trained policy's actions."""
    from stable_baselines3.td3.policies import MultiInputPolicy

    from cranecli.learn.sb3 import CraneFeatures, extractor_kwargs, small_last_layer
    from cranecli.world.wrappers import NormalisedGoals

    env = NormalisedGoals(TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), action_mode="continuous"))
    model = TD3("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True),
                learning_starts=100, batch_size=16, buffer_size=2000, train_freq=1, gradient_steps=1,
                policy_kwargs=dict(net_arch=[32, 32], features_extractor_class=CraneFeatures,
                                   features_extractor_kwargs=extractor_kwargs(env)), seed=0, device="cpu")
    small_last_layer(model.actor)
    model.actor_target.load_state_dict(model.actor.state_dict())
    model.learn(total_timesteps=200)
    assert model.num_timesteps == 200
    model.policy.save(tmp_path / "p.zip")
    loaded = MultiInputPolicy.load(str(tmp_path / "p.zip"), device="cpu")
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        a, _ = model.predict(obs, deterministic=True)
        b, _ = loaded.predict(obs, deterministic=True)
        assert np.array_equal(a, b) and env.action_space.contains(a.astype(np.float32))
    env.close()


def test_crane_features_refuse_an_observation_of_another_shape(tiny_set):
    from cranecli.learn.sb3 import CraneFeatures, extractor_kwargs
    from cranecli.world.wrappers import NormalisedGoals

    env = NormalisedGoals(TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), action_mode="continuous"))
    kwargs = {**extractor_kwargs(env), "rows": 8}
    with pytest.raises(ValueError, match="not the 8 x 128 lidar"):
        CraneFeatures(env.observation_space, **kwargs)
    env.close()
