"""What `crane eval` drives: anything that turns observations into env actions.

A learned policy (`cranecli.learn.policy.load_policy(run_dir)`) and the classical reference planner
both satisfy this protocol, so they are evaluated by the same loop and scored by the same metrics.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Planner(Protocol):
    #: "hybrid", "continuous" or "discrete": the env action mode the planner's actions are for.
    action_mode: str
    #: Short method name for tables ("hybrid-td3", "td3", "dueling-dqn", "grid").
    name: str

    def reset(self, env: Any, obs: dict) -> None:
        """Start an episode. `env` is the TowerCraneEnv (full-knowledge planners may read its world)."""

    def act(self, obs: dict) -> Any:
        """The deterministic action for this step (a valid element of the env's action space)."""
