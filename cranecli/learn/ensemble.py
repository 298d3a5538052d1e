"""A planner on several trained hybrid policies of one observation and network shape: every member
proposes each operation at its actor's speeds, and every member's critic scores every proposal (with
the values its own greedy choice reads, HybridTD3.decision_q); the decision is the proposal with the
best mean score, or the best worst score (`min`).

Two uses: the seeds of one configuration (examples/ensemble_planner.py, which measures whether their
failures are their own or shared), and the last epochs' policies of one run
(`TrainConfig.policy_members`, which `load_policy` reads from the run's policy.json).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..world.safety import LidarShield
from .policy import LearnedPlanner, load_agent

RULES = ("mean", "min")


class EnsemblePlanner(LearnedPlanner):
    def __init__(self, runs: list[str | Path], rule: str, shield_margin: float | None = None,
                 meta: dict[str, Any] | None = None, device: str = "cpu", landing: bool | None = None):
        """`runs`: the members' policy folders; `meta`: the policy metadata the planner reports (default:
        the first member's, with the member list and the rule added to its config)."""
        if rule not in RULES:
            raise ValueError(f"rule {rule!r} is not one of {', '.join(RULES)}")
        if len(runs) < 2:
            raise ValueError("an ensemble needs at least two policy folders")
        loaded = [load_agent(r, device) for r in runs]
        agents = [a for a, _ in loaded]
        for run, a in zip(runs, agents):
            if a.action_mode != "hybrid":
                raise ValueError(f"{run} holds a {a.action_mode} policy; the ensemble is for hybrid ones")
            if (a.cfg.env, a.cfg.net) != (agents[0].cfg.env, agents[0].cfg.net):
                raise ValueError(f"{run} reads another observation or has other networks than {runs[0]}")
        self.members, self.rule = agents, rule
        meta = meta if meta is not None else loaded[0][1]
        shield = None if shield_margin is None else LidarShield(agents[0].cfg.env, shield_margin)
        config = {**meta["config"], "ensemble": [str(r) for r in runs], "ensemble_rule": rule,
                  "shield_margin": shield_margin}
        super().__init__(agents[0], {**meta, "config": config}, shield, landing)
        self.name = f"{agents[0].name}+ensemble{len(agents)}-{rule}" + ("+shield" if shield else "")
        # Recorded with every evaluation (summary.json's policy.decision): not the first member's rule.
        self.decision = (f"the best {rule} over {len(agents)} members' greedy values ({agents[0].decision}) of "
                         "each member's proposals")

    @torch.inference_mode()
    def candidates(self, lidar, state, achieved, goal):
        """(actions, scores, tiers) as an agent's `candidates` (what the lidar shield chooses among).

        Tier 0: operation k at proposal p's speeds (each member's actor proposes one speed vector),
        scored by the rule over the members' greedy values (each member's decision_q); tier 1: the
        same reversed. The greedy decision is the best of tier 0.
        """
        feats, speeds = [], []
        for a in self.members:
            lid, vec = a.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
            h = a.encoder(lid, vec)
            feats.append(h)
            speeds.append(a.speed_map(a.actor(h)))
        x = torch.cat(speeds)  # (M proposals, 3 speeds)
        both = torch.cat([x, -x])  # tier 0, then tier 1
        n = both.shape[0]
        # scores[j, p, k]: member j's greedy value (decision_q) of operation k at proposal p's speed x_pk
        scores = torch.stack([a.decision_q(h.expand(n, -1), both) for a, h in zip(self.members, feats)])
        agg = scores.mean(0) if self.rule == "mean" else scores.min(0).values  # (2M, 3)
        xs = both.cpu().numpy().astype(np.float32)
        actions = [(k, xs[p]) for p in range(n) for k in range(3)]
        tiers = np.repeat([0, 1], 3 * len(self.members))
        return actions, agg.cpu().numpy().reshape(-1), tiers

    def decide(self, lidar, state, achieved, goal):
        if self.shield is not None:  # LearnedPlanner's shielded decision, over these candidates
            return super().decide(lidar, state, achieved, goal)
        actions, scores, tiers = self.candidates(lidar, state, achieved, goal)
        return actions[int(np.argmax(np.where(tiers == 0, scores, -np.inf)))]
