"""A planner built on a trained hybrid policy: a move toward the goal along the chosen operation stops
at the goal's coordinate of that operation instead of stepping past it (no overshoot).

A user planner for `crane eval --planner module:factory` (examples/README.md); the policy folder
comes from the environment, as the factory takes no arguments:

    CRANE_LANDING_POLICY=runs/NAME PYTHONPATH=. \\
        crane eval --planner examples.landing_planner:planner --worlds data/worlds/val --trials 60 \\
        --run-name runs/NAME-landing

The policy's actor is bang-bang (86-94% of its speeds at +-1, docs/experiments.md): a full 2 m step
across a goal that must be met within 1 m repeats into a limit cycle, which is where more than half of
its timeouts end. The speed floor (EnvConfig.speed_floor) still applies, so a move never gets
shorter than the floor's fraction of the max step.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from cranecli.learn.policy import LearnedPlanner, load_agent


class LandingPlanner(LearnedPlanner):
    def __init__(self, run: str, before: bool = False):
        agent, meta = load_agent(run)
        if agent.action_mode not in ("hybrid", "continuous"):
            raise ValueError(f"{run} holds a {agent.action_mode} policy; the landing rule is for speed actions")
        super().__init__(agent, {**meta, "config": {**meta["config"], "landing": True, "policy": run}})
        self.name = f"{agent.name}+landing"
        self.decision = f"{agent.decision}, a move toward the goal stopped at the goal's coordinate"
        self._max_step = np.asarray(agent.cfg.env.crane.max_step, dtype=np.float64)
        self.before = before
        if before:
            self.name += "-before"
            self.decision = ("argmax_k min(Q1_k, Q2_k) at the actor's speeds, each stopped at the goal's "
                             "coordinate first")

    def _land(self, x: np.ndarray, left: np.ndarray) -> np.ndarray:
        reach = np.abs(x) * self._max_step
        over = (left * x > 0) & (reach > np.abs(left))
        return np.where(over, np.sign(x) * np.abs(left) / self._max_step, x).astype(np.float32)

    @torch.inference_mode()
    def _decide_before(self, lidar, state, achieved, goal):
        a = self.agent
        lid, vec = a.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        h = a.encoder(lid, vec)
        x = a.speed_map(a.actor(h))[0].cpu().numpy()
        x = self._land(x, goal.astype(np.float64) - achieved[-1].astype(np.float64))
        k = int(a.decision_q(h, torch.as_tensor(x[None])).argmax(dim=1).item())
        return (k, x)

    def decide(self, lidar, state, achieved, goal):
        if self.before:
            return self._decide_before(lidar, state, achieved, goal)
        left_all = goal.astype(np.float64) - achieved[-1].astype(np.float64)
        if self.action_mode == "continuous":
            return self._land(np.asarray(super().decide(lidar, state, achieved, goal), np.float64), left_all)
        k, x = super().decide(lidar, state, achieved, goal)
        k, x = int(k), np.array(x, dtype=np.float32)
        left = float(goal[k]) - float(achieved[-1][k])  # joints: the goal's coordinate minus the load's
        reach = abs(float(x[k])) * self._max_step[k]
        if left * float(x[k]) > 0 and reach > abs(left):
            x[k] = np.float32(np.sign(x[k]) * abs(left) / self._max_step[k])
        return (k, x)


def planner() -> LandingPlanner:
    run = os.environ.get("CRANE_LANDING_POLICY")
    if not run:
        raise RuntimeError("set CRANE_LANDING_POLICY to a trained hybrid run folder")
    return LandingPlanner(run, os.environ.get("CRANE_LANDING_MODE", "after") == "before")
