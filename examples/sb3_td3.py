"""Stable-Baselines3 TD3 (or SAC, `--algo sac`) + HER on crane, trained and then scored by `crane eval`
(examples/README.md).

Train (one seed; the budget is counted in episodes, as `crane train`'s, whose default was 24 x 25 = 600
when the runs in examples/README.md were made and is 32 x 25 = 800 since commit 0a224d8):

    python examples/sb3_td3.py --seed 0 --episodes 600 --out runs/sb3-td3-s0

Evaluate with the paper's protocol and compare like any run:

    CRANE_SB3_RUN=runs/sb3-td3-s0 crane eval --planner examples.sb3_td3:planner \
        --run-name runs/sb3-td3-s0 --trials 600
    crane compare runs/reference/td3-s0 runs/reference/td3-s1 runs/reference/td3-s2 runs/sb3-td3-s0

What it takes for SB3 to get the right rewards and to learn: `copy_info_dict=True` (the relabelled
rewards need each step's info; without it compute_reward raises), `NormalisedGoals` (goals in
[0, 1] beside the lidar's [0, 1], where raw radians and metres saturated the actor), and
`crane_inputs()`, the features extractor that feeds the MLPs the lidar as proximity (0 where nothing is
in range) and the goal relative to the load (examples/README.md says why).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from cranecli.world.config import EnvConfig
from cranecli.world.env import TowerCraneEnv
from cranecli.world.tasks import GeneratedTasks
from cranecli.world.wrappers import NormalisedGoals

MODEL_ENV = "CRANE_SB3_RUN"  # the folder this script wrote, for the planner factory
POLICY_FILE = "sb3_policy.zip"


def goal_ending_her_buffer():
    """SB3's HerReplayBuffer, with a relabelled goal that the transition reaches ending the return.

    SB3 keeps each transition's stored `done` when it relabels the goal (its GoalEnvs go on past the
    goal). A crane episode ends at the goal (`terminated`), and so does its own replay's n-step
    return; without this a transition that reaches its relabelled goal gets the goal bonus and then
    bootstraps past it, a target of 10 + gamma Q(s', g) where the env pays 10 and stops
    (tests/test_her_rewards.py shows SB3's buffer doing so)."""
    import torch
    from stable_baselines3 import HerReplayBuffer

    class GoalEndingHerReplayBuffer(HerReplayBuffer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            # With `future` and `final` goals a stored done (a collision, or the episode's own goal
            # reached) can only sit on a step that also ends the relabelled return; with `episode`
            # goals an earlier goal would inherit it.
            if self.goal_selection_strategy.name not in ("FUTURE", "FINAL"):
                raise ValueError("GoalEndingHerReplayBuffer takes goal_selection_strategy 'future' or 'final'")

        def _get_virtual_samples(self, batch_indices, env_indices, env=None):
            if env is not None:  # VecNormalize: the returned goals would be normalised ones
                raise ValueError("GoalEndingHerReplayBuffer takes no VecNormalize env: wrap the env "
                                 "in cranecli.world.wrappers.NormalisedGoals instead")
            samples = super()._get_virtual_samples(batch_indices, env_indices, env)
            achieved = samples.next_observations["achieved_goal"].cpu().numpy()
            goal = samples.observations["desired_goal"].cpu().numpy()
            # compute_terminated is collision | reached; the stored done holds the collisions.
            reached = self.env.env_method("compute_terminated", achieved, goal,
                                          {"collision": np.zeros(len(achieved), dtype=bool)}, indices=[0])[0]
            reached = torch.as_tensor(np.asarray(reached, dtype=np.float32), device=samples.dones.device)
            return samples._replace(dones=torch.maximum(samples.dones, reached.reshape(-1, 1)))

    return GoalEndingHerReplayBuffer


def crane_inputs():
    """SB3's CombinedExtractor with two changes to what the MLPs see (examples/README.md):

    - the lidar as proximity, 1 - range / max_range: 0 where nothing is within range. The env's
      scan is range / max_range, 1.0 on about 84% of the rays (measured on 1,048 random-action steps
      of data/worlds/train, mean 0.94). 2,048 inputs that sit near 1 act as one bias repeated 2,048
      times: Adam moves every one of their weights by about the learning rate at each step, in the
      same direction, so the first layer's pre-activations jumped by ~0.25 per update from the lidar
      weights against ~0.0004 from the goal weights, and the goal never reached dQ/da. As proximity
      the empty rays are exact zeros and their weights get no gradient.
    - the goal relative to the load, computed in the network from the (relabelled) goals:
      sign(g - a), g - a and clip(5 (g - a), -1, 1) on the [0, 1] goals of NormalisedGoals (crane's
      own networks see the relative goal, cranecli/learn/networks.py::goal_features).

    A function so that SB3 (an optional dependency) is imported only when the recipe is used; the
    class is made once and is the module attribute `examples.sb3_td3.CraneInputs` (module
    `__getattr__`), the name a saved policy gives it."""
    global _CRANE_INPUTS
    if _CRANE_INPUTS is not None:
        return _CRANE_INPUTS
    import torch
    from stable_baselines3.common.torch_layers import CombinedExtractor

    class _CraneInputs(CombinedExtractor):
        def __init__(self, observation_space, n_lidar: int | None = None):
            super().__init__(observation_space)
            state_dim = EnvConfig().state_dim
            width = observation_space["observation"].shape[0]
            self.n_lidar = width - state_dim if n_lidar is None else n_lidar
            if not 0 < self.n_lidar <= width:
                raise ValueError(f"CraneInputs: {self.n_lidar} lidar values in an observation of width {width}")
            self._features_dim += 9

        def forward(self, observations):
            obs = observations["observation"]
            lidar = 1.0 - obs[:, : self.n_lidar]
            ag, g = observations["achieved_goal"], observations["desired_goal"]
            d = g - ag
            return torch.cat([ag, g, lidar, obs[:, self.n_lidar:],
                              torch.sign(d), d, torch.clamp(5.0 * d, -1.0, 1.0)], dim=1)

    _CraneInputs.__name__ = _CraneInputs.__qualname__ = "CraneInputs"
    _CraneInputs.__module__ = __name__
    _CRANE_INPUTS = _CraneInputs
    return _CRANE_INPUTS


_CRANE_INPUTS = None


def __getattr__(name: str):
    if name == "CraneInputs":  # what unpickling a saved policy looks up
        return crane_inputs()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_env(worlds: str) -> NormalisedGoals:
    return NormalisedGoals(TowerCraneEnv(GeneratedTasks.over(worlds), action_mode="continuous"))


ALGOS = ("td3", "sac")


def recipe_settings(seed: int) -> dict:
    """The keyword arguments TD3 and SAC share in this recipe."""
    return dict(replay_buffer_class=goal_ending_her_buffer(),
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future",
                                          copy_info_dict=True),
                # crane train's schedule: 20 updates of 128 after each episode (SB3's default, one
                # update of 256 per step, costs 5-8x the updates for the same episodes)
                train_freq=(1, "episode"), gradient_steps=20,
                learning_starts=1_000, batch_size=128, buffer_size=200_000, gamma=0.98,
                # SAC's default rate. At TD3's default 1e-3 the actor's tanh pre-activations passed
                # 20 within 21 actor updates (its gradient then below Adam's epsilon), before the
                # critic's dQ/da depended on the goal; at 3e-4 it came off the bounds (README)
                learning_rate=3e-4,
                policy_kwargs=dict(net_arch=[256, 256], features_extractor_class=crane_inputs()),
                seed=seed, device="cpu", verbose=0)


def train(seed: int, episodes: int, out: Path, worlds: str, algo: str = "td3") -> dict:
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    class StopAfterEpisodes(BaseCallback):
        def __init__(self, n: int):
            super().__init__()
            self.n, self.done = n, 0

        def _on_step(self) -> bool:
            self.done += int(np.sum(self.locals["dones"]))
            return self.done < self.n

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    env = make_env(worlds)
    shared = recipe_settings(seed)
    if algo == "td3":
        model = TD3("MultiInputPolicy", env, action_noise=NormalActionNoise(np.zeros(3), np.full(3, 0.1)), **shared)
    else:  # SAC's entropy term keeps its squashed Gaussian off the bounds (its default, auto-tuned)
        model = SAC("MultiInputPolicy", env, **shared)
    t0 = time.perf_counter()
    stop = StopAfterEpisodes(episodes)
    model.learn(total_timesteps=episodes * 150, callback=stop)
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.zip")  # the whole model, to train on
    model.policy.save(out / POLICY_FILE)  # the policy alone, to act: loads without the HER buffer's env
    meta = {"algo": algo, "seed": seed, "episodes": stop.done, "timesteps": int(model.num_timesteps),
            "wall_s": round(wall, 1), "worlds": worlds}
    (out / "sb3.json").write_text(json.dumps(meta, indent=2) + "\n")
    (out / "config.json").write_text(json.dumps(run_config(algo, seed, episodes, worlds, shared), indent=2) + "\n")
    env.close()
    return meta


def run_config(algo: str, seed: int, episodes: int, worlds: str, settings: dict) -> dict:
    """The run folder's config.json as crane writes one: `crane compare` pools runs whose `config`
    differs only in the seed and whose training worlds are the same set (by digest) into one row."""
    from cranecli.world.storage import load_set

    # JSON as it is; what JSON cannot hold (classes) by repr, which names them
    recipe = json.loads(json.dumps({k: v for k, v in settings.items() if k != "seed"}, default=repr))
    return {"config": {"algo": f"sb3-{algo}", "seed": seed, "episodes": episodes, "recipe": recipe},
            "train_worlds": {"path": worlds, "digest": load_set(Path(worlds)).digest}}


class SB3Planner:
    """A Planner (cranecli/evaluation/planner.py) around a saved SB3 model."""

    action_mode = "continuous"
    name = "sb3-td3"

    def __init__(self, run: str):
        from stable_baselines3.sac.policies import MultiInputPolicy as SACPolicy
        from stable_baselines3.td3.policies import MultiInputPolicy as TD3Policy

        from cranecli.artifacts import sha256_file

        path = Path(run) / POLICY_FILE
        meta = json.loads((Path(run) / "sb3.json").read_text()) if (Path(run) / "sb3.json").is_file() else {}
        algo = meta.get("algo", "td3")  # written before SAC was offered: TD3
        if algo not in ALGOS:
            raise RuntimeError(f"{run}/sb3.json names algo {algo!r}, not one of {', '.join(ALGOS)}")
        self.name = f"sb3-{algo}"
        self.model = (TD3Policy if algo == "td3" else SACPolicy).load(str(path), device="cpu")
        self.model.set_training_mode(False)
        # What crane eval records of the planner: a retrained policy is another evaluation.
        self.config = {"sb3_policy": str(path), "sha256": sha256_file(path)}
        self.wrapper: NormalisedGoals | None = None

    def reset(self, env, obs) -> None:
        self.wrapper = NormalisedGoals(env)  # the policy saw goals through the same wrapper

    def act(self, obs):
        action, _ = self.model.predict(self.wrapper._obs(obs), deterministic=True)
        return np.asarray(action, dtype=np.float32)


def planner() -> SB3Planner:
    """`crane eval --planner examples.sb3_td3:planner` with CRANE_SB3_RUN=the folder train wrote."""
    run = os.environ.get(MODEL_ENV)
    if not run or not (Path(run) / POLICY_FILE).is_file():
        raise RuntimeError(f"set {MODEL_ENV} to a folder that examples/sb3_td3.py wrote (with {POLICY_FILE})")
    return SB3Planner(run)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", choices=ALGOS, default="td3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=600)
    ap.add_argument("--worlds", default="data/worlds/train")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    print(json.dumps(train(args.seed, args.episodes, args.out, args.worlds, args.algo)))


if __name__ == "__main__":
    # Run as a script, this file is `__main__`; a policy saved from here would name
    # `__main__.CraneInputs`, which `crane eval` cannot import. Train through the module instead.
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from examples.sb3_td3 import main as module_main

    module_main()
