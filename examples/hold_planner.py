"""A planner built on a trained hybrid policy: keep the previous operation unless another one's
critic value beats it by more than a margin (hysteresis on the operation choice).

A user planner for `crane eval --planner module:factory` (examples/README.md); the policy folder and
the margin come from the environment, as the factory takes no arguments (CRANE_HOLD_LANDING=1 or 0
lands the decided move at the goal's coordinate or not, against the policy's own TrainConfig.landing):

    CRANE_HOLD_POLICY=runs/NAME CRANE_HOLD_MARGIN=0.3 PYTHONPATH=. \\
        crane eval --planner examples.hold_planner:planner --worlds data/worlds/val --trials 60 \\
        --run-name runs/NAME-hold0.3

`CRANE_HOLD_RULE=returns` lowers instead the value of the operation held before the current one, so
only a switch back (A B A) needs the margin. It is crane's LearnedPlanner (scan history, Planner
protocol) with its decision replaced.
Measured on the validation worlds (docs/experiments.md): the margin cut switches but cost success.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from cranecli.learn.policy import LearnedPlanner, load_agent
from examples.ensemble_planner import switch_from_env


RULES = ("hold", "returns")


class HoldPlanner(LearnedPlanner):
    """`rule` hold: the previous operation's value raised by `margin`; returns: the value of the
    operation held before the current one lowered by `margin` (a switch back to it, A B A, needs a
    margin; a switch to the third operation does not)."""

    def __init__(self, run: str, margin: float, landing: bool | None = None, rule: str = "hold"):
        if rule not in RULES:
            raise ValueError(f"hold rule {rule!r}: choose one of {', '.join(RULES)}")
        agent, meta = load_agent(run)
        if agent.action_mode != "hybrid":
            raise ValueError(f"{run} holds a {agent.action_mode} policy; the hold rule is for hybrid ones")
        self.margin, self.rule = float(margin), rule
        extra = {"hold_margin": self.margin, "policy": run, **({"hold_rule": rule} if rule != "hold" else {})}
        super().__init__(agent, {**meta, "config": {**meta["config"], **extra}}, landing=landing)
        self.name = f"{agent.name}+{rule}{self.margin:g}"
        self.decision = (f"{agent.decision}, the previous operation's value raised by {self.margin:g}" if rule == "hold"
                         else f"{agent.decision}, the operation held before the current one lowered by {self.margin:g}")

    def reset(self, env: Any, obs: dict) -> None:
        super().reset(env, obs)
        self.prev = self.before = None

    def decide(self, lidar, state, achieved, goal):
        # tier 0 of the candidates: each operation at the actor's speeds, scored by the greedy rule (agent.decision)
        actions, scores, _ = self.agent.candidates(lidar, state, achieved, goal)
        q = np.array(scores[:3], dtype=np.float64)
        if self.rule == "hold" and self.prev is not None:
            q[self.prev] += self.margin
        elif self.rule == "returns" and self.before is not None:
            q[self.before] -= self.margin
        k = int(np.argmax(q))
        if self.prev is not None and k != self.prev:
            self.before = self.prev
        self.prev = k
        return actions[k]


def planner() -> HoldPlanner:
    run, margin = os.environ.get("CRANE_HOLD_POLICY"), os.environ.get("CRANE_HOLD_MARGIN", "0")
    if not run:
        raise RuntimeError("set CRANE_HOLD_POLICY to a trained hybrid run folder (and CRANE_HOLD_MARGIN)")
    return HoldPlanner(run, float(margin), switch_from_env("CRANE_HOLD_LANDING"), os.environ.get("CRANE_HOLD_RULE", "hold"))
