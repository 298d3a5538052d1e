"""A planner built on a trained hybrid policy: keep the previous operation unless another one's
critic value beats it by more than a margin (hysteresis on the operation choice).

A user planner for `crane eval --planner module:factory` (examples/README.md); the policy folder and
the margin come from the environment, as the factory takes no arguments (CRANE_HOLD_LANDING=1 or 0
lands the decided move at the goal's coordinate or not, against the policy's own TrainConfig.landing):

    CRANE_HOLD_POLICY=runs/NAME CRANE_HOLD_MARGIN=0.3 PYTHONPATH=. \\
        crane eval --planner examples.hold_planner:planner --worlds data/worlds/val --trials 60 \\
        --run-name runs/NAME-hold0.3

It is crane's LearnedPlanner (scan history, Planner protocol) with its decision replaced.
Measured on the validation worlds (docs/experiments.md): the margin cut switches but cost success.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from cranecli.learn.policy import LearnedPlanner, load_agent
from examples.ensemble_planner import switch_from_env


class HoldPlanner(LearnedPlanner):
    def __init__(self, run: str, margin: float, landing: bool | None = None):
        agent, meta = load_agent(run)
        if agent.action_mode != "hybrid":
            raise ValueError(f"{run} holds a {agent.action_mode} policy; the hold rule is for hybrid ones")
        self.margin = float(margin)
        super().__init__(agent, {**meta, "config": {**meta["config"], "hold_margin": self.margin, "policy": run}},
                         landing=landing)
        self.name = f"{agent.name}+hold{self.margin:g}"
        self.decision = f"{agent.decision}, the previous operation's value raised by {self.margin:g}"

    def reset(self, env: Any, obs: dict) -> None:
        super().reset(env, obs)
        self.prev = None

    def decide(self, lidar, state, achieved, goal):
        # tier 0 of the candidates: each operation at the actor's speeds, scored by the greedy rule (agent.decision)
        actions, scores, _ = self.agent.candidates(lidar, state, achieved, goal)
        q = np.array(scores[:3], dtype=np.float64)
        if self.prev is not None:
            q[self.prev] += self.margin
        self.prev = int(np.argmax(q))
        return actions[self.prev]


def planner() -> HoldPlanner:
    run, margin = os.environ.get("CRANE_HOLD_POLICY"), os.environ.get("CRANE_HOLD_MARGIN", "0")
    if not run:
        raise RuntimeError("set CRANE_HOLD_POLICY to a trained hybrid run folder (and CRANE_HOLD_MARGIN)")
    return HoldPlanner(run, float(margin), switch_from_env("CRANE_HOLD_LANDING"))
