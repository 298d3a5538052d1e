"""A planner built on several trained hybrid policies (e.g. the seeds of one configuration): every
member proposes each operation at its actor's speeds, and every member's critic scores every
proposal (with the values its own greedy choice reads, HybridTD3.decision_q); the decision is the
proposal with the best mean score (or the best worst score).

It measures whether the seeds' failures are their own (variance: an ensemble fixes them) or shared
(bias: it does not). A user planner for `crane eval --planner module:factory` (examples/README.md);
the members and the rule come from the environment, as the factory takes no arguments:

    CRANE_ENSEMBLE_POLICIES=runs/reference/hybrid-td3-s0,runs/reference/hybrid-td3-s1,runs/reference/hybrid-td3-s2 \\
    CRANE_ENSEMBLE_RULE=mean PYTHONPATH=. \\
        crane eval --planner examples.ensemble_planner:planner --worlds data/worlds/val --trials 60 \\
        --run-name runs/ensemble-mean

It is crane's LearnedPlanner (scan history, Planner protocol) on the first member, with its decision
replaced; every member must read the same observation (lidar, history, goal features).
`CRANE_ENSEMBLE_SHIELD=0.5` puts crane's lidar shield (`crane eval --shield`) in front of it;
`CRANE_ENSEMBLE_LANDING=1` (or 0) lands the decided move at the goal's coordinate (`crane eval --landing`)
or not, against the first member's own TrainConfig.landing.
"""

from __future__ import annotations

import os

from cranecli.learn.ensemble import RULES, EnsemblePlanner

__all__ = ["RULES", "EnsemblePlanner", "planner"]


def planner() -> EnsemblePlanner:
    runs = [r for r in os.environ.get("CRANE_ENSEMBLE_POLICIES", "").split(",") if r]
    if not runs:
        raise RuntimeError("set CRANE_ENSEMBLE_POLICIES to comma-separated hybrid run folders (and CRANE_ENSEMBLE_RULE)")
    margin = os.environ.get("CRANE_ENSEMBLE_SHIELD")
    return EnsemblePlanner(runs, os.environ.get("CRANE_ENSEMBLE_RULE", "mean"), None if margin is None else float(margin),
                           landing=switch_from_env("CRANE_ENSEMBLE_LANDING"))


def switch_from_env(name: str) -> bool | None:
    """An on/off variable: 1 or 0, or unset (None: the policy's own setting); anything else is refused."""
    value = os.environ.get(name)
    if value not in (None, "0", "1"):
        raise RuntimeError(f"{name} is {value!r}: set it to 1 or 0, or leave it unset")
    return None if value is None else value == "1"

