"""A planner built on a trained hybrid policy: keep the previous operation unless another one's
critic value beats it by more than a margin (hysteresis on the operation choice).

A user planner for `crane eval --planner module:factory` (examples/README.md); the policy folder and
the margin come from the environment, as the factory takes no arguments:

    CRANE_HOLD_POLICY=runs/NAME CRANE_HOLD_MARGIN=0.3 PYTHONPATH=. \
        crane eval --planner examples.hold_planner:planner --worlds data/worlds/val --trials 60 \
        --run-name runs/NAME-hold0.3

Measured on the validation worlds (docs/experiments.md): the margin cut switches but cost success.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from cranecli.learn.history import History
from cranecli.learn.policy import load_agent


class HoldPlanner:
    action_mode = "hybrid"

    def __init__(self, run: str, margin: float):
        self.agent, meta = load_agent(run)
        if self.agent.action_mode != "hybrid":
            raise ValueError(f"{run} holds a {self.agent.action_mode} policy; the hold rule is for hybrid ones")
        self.margin = float(margin)
        self.name = f"{self.agent.name}+hold{self.margin:g}"
        self.config = {**meta["config"], "hold_margin": self.margin, "policy": run}
        lidar = self.agent.cfg.env.lidar
        self.history = History(self.agent.cfg.net.history, lidar.rows * lidar.columns)

    def reset(self, env: Any, obs: dict) -> None:
        self.history.reset(obs)
        self.started, self.prev = False, None

    def act(self, obs: dict):
        if self.started:
            self.history.push(obs)
        self.started = True
        # tier 0 of the candidates: each operation at the actor's speeds, scored by Q1_k
        actions, scores, tiers = self.agent.candidates(*self.history.window())
        q = np.array(scores[:3], dtype=np.float64)
        if self.prev is not None:
            q[self.prev] += self.margin
        self.prev = int(np.argmax(q))
        return actions[self.prev]


def planner() -> HoldPlanner:
    run, margin = os.environ.get("CRANE_HOLD_POLICY"), os.environ.get("CRANE_HOLD_MARGIN", "0")
    if not run:
        raise RuntimeError("set CRANE_HOLD_POLICY to a trained hybrid run folder (and CRANE_HOLD_MARGIN)")
    return HoldPlanner(run, float(margin))
