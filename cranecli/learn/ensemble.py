"""A planner on several trained hybrid policies of one observation and network shape: every member
proposes each operation at its actor's speeds, and every member's critic scores every proposal (with
the values its own greedy choice reads, HybridTD3.decision_q); the decision is the proposal with the
best mean score, or the best worst score (`min`).

Two uses: the seeds of one configuration (examples/ensemble_planner.py, which measures whether their
failures are their own or shared), and the last epochs' policies of one run
(`TrainConfig.policy_members`, which `load_policy` reads from the run's policy.json).

Commitment (`commit_moves` > 0, TrainConfig.commit_moves): a decision that would switch from the
operation of the previous one keeps that operation, at its best proposal's speed, while its move (as
executed: landing cuts it at the goal's coordinate) brings its joint closer to the goal's coordinate of
that joint and the held operation, kept at that speed for the next `commit_moves` moves, stays beyond
the safety distance plus `commit_margin` of what the current scan sees (the lidar shield's geometry,
world/safety.py), unless the members' vote lets it go: with `commit_rule` "vote", a switch every
member's critic gains by (its best value of the new operation above its best value of the held one) is
made unless the held move reaches the goal's coordinate of its joint; with "finish" (the default
profile's) the vote decides only for the hoist, a slew or trolley held being finished whatever the
members say, a hoist rising at or above the goal's height is kept while the move the members turn to
is predicted within that clearance over the next RISE_MOVES moves (the load rises until its way is
clear; the rise itself clear and below the hoist's top), a move toward the goal is looked at only up to
the goal's coordinate, and at a position the load held before an operation taken there gives way to
another toward the goal (a loop left). A switch the members disagree on is one the
critic does not need to steer; a joint left short of its goal's coordinate is one the members come back
to later (a return). Holding a move away from the goal for no reason (or past it) is what ran lifts out
of time: the scan clear ahead, the members never all agreeing to leave (docs/experiments.md,
"Commitment").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..world.actions import command
from ..world.safety import LidarShield
from .config import COMMIT_RULES, TrainConfig
from .policy import LearnedPlanner, load_agent

RULES = ("mean", "min")
HOIST = 2  # the hoist's operation and joint index
# How far ahead a rise held to clear the way looks along the move the members turn to: 12 m of trolley or
# hoist at full speed, 18 degrees of slew (three times the commitment's own look-ahead).
RISE_MOVES = 6
# A position the load held before, within this share of each joint's max step (0.5 m of trolley or hoist,
# 0.75 degrees of slew): a return to it is a loop ("finish"'s revisit rule).
REVISIT_TOLERANCE = 0.25


class EnsemblePlanner(LearnedPlanner):
    def __init__(self, runs: list[str | Path], rule: str, shield_margin: float | None = None,
                 meta: dict[str, Any] | None = None, device: str = "cpu", landing: bool | None = None,
                 commit_moves: int = 0, commit_margin: float = 1.0, commit_rule: str = "vote"):
        """`runs`: the members' policy folders; `meta`: the policy metadata the planner reports (default:
        the first member's, with the member list and the rule added to its config); `commit_moves` and
        `commit_margin`, `commit_rule`: commitment (module docstring; 0 moves: none)."""
        if rule not in RULES:
            raise ValueError(f"rule {rule!r} is not one of {', '.join(RULES)}")
        if commit_rule not in COMMIT_RULES:
            raise ValueError(f"commit_rule {commit_rule!r} is not one of {', '.join(COMMIT_RULES)}")
        if commit_moves < 0 or commit_margin < 0:
            raise ValueError(f"commitment needs moves >= 0 and a margin >= 0, got {commit_moves} and {commit_margin}")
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
        # a commitment asked for against the policy's own is part of the evaluation's identity
        for key, value in (("commit_moves", int(commit_moves)), ("commit_margin", float(commit_margin)),
                           ("commit_rule", commit_rule)):
            if value != config.get(key, TrainConfig.__dataclass_fields__[key].default):
                config[key] = value
        super().__init__(agents[0], {**meta, "config": config}, shield, landing)
        self.name = f"{agents[0].name}+ensemble{len(agents)}-{rule}" + ("+shield" if shield else "")
        self.commit_moves, self.commit_rule = int(commit_moves), commit_rule
        # Behind a lidar shield that asks more clearance, a held move (which skips the shield) keeps the shield's.
        margin = commit_margin if shield_margin is None else max(commit_margin, shield_margin)
        self._commit = LidarShield(agents[0].cfg.env, margin) if self.commit_moves else None
        self._op: int | None = None  # the operation of the previous decision in this episode
        # where this episode's decisions were made, and the operation each took ("finish"'s loop rule)
        self._visits: list[tuple[np.ndarray, int]] = []
        # Recorded with every evaluation (summary.json's policy.decision): not the first member's rule.
        decision = (f"the best {rule} over {len(agents)} members' greedy values ({agents[0].decision}) of "
                    "each member's proposals")
        if self.commit_moves and commit_rule == "vote":
            decision += (", the previous decision's operation kept unless every member gains by the switch "
                         "and the held move does not reach the goal's coordinate, the held move as executed does "
                         "not bring its joint closer to the goal's coordinate, or "
                         f"the scan predicts it within {self._commit.required:g} m of an obstacle over the next "
                         f"{self.commit_moves} moves")
        elif self.commit_moves:
            decision += (", the previous decision's operation kept while its move as executed brings its joint "
                         "closer to the goal's coordinate (a hoist's unless every member gains by the switch and "
                         "the move does not reach the goal's height) and the scan predicts it beyond "
                         f"{self._commit.required:g} m of every obstacle over the next {self.commit_moves} moves, "
                         "and a hoist rising at or above the goal's height kept while the switch's move is "
                         f"predicted within that over {RISE_MOVES} moves (a move toward the goal looked at up to "
                         "the goal's coordinate); at a position held before, an operation taken there gives way "
                         "to the best proposal of another that brings its joint closer to the goal's coordinate "
                         "and is predicted clear")
        self.decision = decision  # the getter adds the landing

    def reset(self, env: Any, obs: dict) -> None:
        super().reset(env, obs)
        self._op = None
        self._visits = []

    @torch.inference_mode()
    def member_values(self, lidar, state, achieved, goal):
        """(actions, values, tiers): values[j, i] is member j's greedy value (decision_q) of action i.

        Action i = 3 p + k is operation k at proposal p's speeds: proposals 0..M-1 are the members'
        actors' speed vectors (tier 0), M..2M-1 the same reversed (tier 1)."""
        feats, speeds = [], []
        for a in self.members:
            lid, vec = a.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
            h = a.encoder(lid, vec)
            feats.append(h)
            speeds.append(a.speed_map(a.actor(h)))
        x = torch.cat(speeds)  # (M proposals, 3 speeds)
        both = torch.cat([x, -x])  # tier 0, then tier 1
        n = both.shape[0]
        values = torch.stack([a.decision_q(h.expand(n, -1), both) for a, h in zip(self.members, feats)])
        xs = both.cpu().numpy().astype(np.float32)
        actions = [(k, xs[p]) for p in range(n) for k in range(3)]
        tiers = np.repeat([0, 1], 3 * len(self.members))
        return actions, values.reshape(len(self.members), -1).cpu().numpy(), tiers

    def candidates(self, lidar, state, achieved, goal):
        """(actions, scores, tiers) as an agent's `candidates` (what the lidar shield chooses among):
        member_values' actions, each scored by the rule over the members' values. The greedy decision
        is the best of tier 0."""
        actions, values, tiers = self.member_values(lidar, state, achieved, goal)
        return actions, self._scores(values), tiers

    def _scores(self, values: np.ndarray) -> np.ndarray:
        """The rule over the members' values (reduced by torch, as the scores always were)."""
        v = torch.from_numpy(values)
        return (v.mean(0) if self.rule == "mean" else v.min(0).values).numpy()

    def decide(self, lidar, state, achieved, goal):
        actions, values, tiers = self.member_values(lidar, state, achieved, goal)
        scores = self._scores(values)
        greedy = int(np.argmax(np.where(tiers == 0, scores, -np.inf)))
        held = self._held(lidar, achieved, goal, actions, values, scores, greedy)
        if held is not None:
            pick = held
        elif self.shield is not None:
            pick = self.shielded_pick(lidar, achieved, actions, scores, tiers)
        else:
            pick = greedy
        if self._commit is not None and self.commit_rule == "finish":
            pick = self._unlooped(lidar, achieved, goal, actions, scores, tiers, pick)
            self._visits.append((np.array(achieved[-1], dtype=np.float64), int(actions[pick][0])))
        self._op = actions[pick][0]
        return actions[pick]

    def _unlooped(self, lidar, achieved, goal, actions, scores, tiers, pick: int) -> int:
        """`pick`, unless the load is back at a position it held two or more decisions ago (within
        REVISIT_TOLERANCE of each joint's max step) and `pick`'s operation is one taken there: then the
        best-scoring tier-0 proposal of another operation whose move, as executed, brings its joint closer to
        the goal's coordinate and is predicted clear over `commit_moves` (up to that coordinate). A planner
        whose members prefer one move here and its reverse one move on (the critic's values in a loop) runs
        out of time in place; it leaves the loop by the best way toward the goal it has not tried here.
        None such: `pick`."""
        here = np.asarray(achieved[-1], dtype=np.float64)
        tol = REVISIT_TOLERANCE * np.asarray(self._env.crane.max_step)
        taken = {op for pos, op in self._visits[:-1] if np.all(np.abs(pos - here) <= tol)}
        if int(actions[pick][0]) not in taken:
            return pick
        scan = self.scan(lidar)
        for i in np.argsort(-np.where(tiers == 0, scores, -np.inf), kind="stable"):
            k = int(actions[i][0])
            if tiers[i] != 0 or k in taken:
                continue
            if not self._approaches(actions[i], here, goal):
                continue
            if self._clear_to_goal(scan, here, goal, actions[i], self.commit_moves):
                return int(i)
        return pick

    def _approaches(self, action, joints, goal) -> bool:
        """Whether `action`'s move brings its joint closer to the goal's coordinate of that joint, judged as act()
        executes it: with landing, a move toward the goal is cut at the goal's coordinate (but not below the speed
        floor, which can pass a goal closer than that). A move passing the goal by exactly as much as it is short
        is no closer (the 1e-9 keeps rounding from calling it so)."""
        k = int(action[0])
        left = goal[k] - joints[k]
        move = command(self.action_mode, self.executed(action, joints, goal), self._env).delta[k]
        return abs(left - move) < abs(left) - 1e-9

    def _clear_to_goal(self, scan, joints, goal, action, moves: int) -> bool:
        """Whether `action` repeated for `moves` moves is predicted beyond the required clearance, a move toward
        its joint's goal coordinate looked at only until it gets there (landing stops it at that coordinate:
        what lies past it is not on its way; an obstacle beyond the goal is no reason to hold or to leave)."""
        k = int(action[0])
        full = command(self.action_mode, action, self._env).delta[k]
        left = goal[k] - joints[k]
        if self.landing and full * left > 0 and abs(left) < moves * abs(full):
            # the same line, from here to the goal's coordinate: n equal moves that end there
            moves = max(1, math.ceil(abs(left) / abs(full) - 1e-9))
            speeds = np.array(action[1], dtype=np.float64)
            speeds[k] = left / (moves * self._env.crane.max_step[k])
            action = (k, speeds)
        return self._commit.clearance_ahead(scan, joints, self.action_mode, action, moves) >= self._commit.required

    def _held(self, lidar, achieved, goal, actions, values, scores, greedy: int) -> int | None:
        """The tier-0 action keeping the previous operation where commitment holds it, else None."""
        op, new = self._op, greedy % 3  # action 3 p + k is operation k
        if self._commit is None or op is None or new == op:
            return None
        m = len(self.members)
        keep = 3 * int(np.argmax(scores[: 3 * m].reshape(m, 3)[:, op])) + op
        left = goal[op] - achieved[-1][op]  # to the goal's coordinate of the held joint
        full = command(self.action_mode, actions[keep], self._env).delta[op]
        finish = self.commit_rule == "finish"
        if not self._approaches(actions[keep], achieved[-1], goal):
            # Away from the goal's coordinate only "finish" holds a hoist, rising, and only while it clears the way.
            rising = finish and op == HOIST and full > 0
            return self._rise_held(lidar, achieved, goal, actions, keep, greedy, full) if rising else None
        # A joint this move reaches the goal's coordinate of (landing stops it there; without landing it may
        # pass by up to half a move) is finished before the switch, whatever the members say: left one move
        # short, the members come back to it later (a return). "finish" holds a slew or trolley approaching
        # its goal's coordinate to the end, and lets the vote decide only for the hoist.
        finishes = full * left > 0 and abs(left) <= abs(full) + 1e-9
        best = values[:, : 3 * m].reshape(m, m, 3).max(axis=1)  # tier 0: (members, operations)
        voted = not finishes and np.all(best[:, new] > best[:, op])
        if voted and (not finish or op == HOIST):
            return None
        if finish:
            return keep if self._clear_to_goal(self.scan(lidar), achieved[-1], goal, actions[keep],
                                               self.commit_moves) else None
        clear = self._commit.clearance_ahead(self.scan(lidar), achieved[-1], self.action_mode, actions[keep],
                                             self.commit_moves)
        return keep if clear >= self._commit.required else None

    def _rise_held(self, lidar, achieved, goal, actions, keep: int, greedy: int, rise: float) -> int | None:
        """The rising hoist `keep` (a move of `rise` m), at or above the goal's height, where the move the members
        turn to (`greedy`) is predicted within the required clearance of what the scan sees over the next
        RISE_MOVES moves (up to the goal's coordinate of its joint), the rise itself clear over `commit_moves`
        and below the hoist's top: the load keeps rising until its way is clear. What lies past the goal's
        coordinate is not on that move's way: an obstacle beyond the goal would keep the load rising, and the
        next decision lower it back to the goal's height, in a loop."""
        if achieved[-1][HOIST] + rise > self._env.crane.hoist_range[1] + 1e-9:
            return None
        scan = self.scan(lidar)
        held = self._commit.clearance_ahead(scan, achieved[-1], self.action_mode, actions[keep], self.commit_moves)
        if held < self._commit.required:
            return None
        return None if self._clear_to_goal(scan, achieved[-1], goal, actions[greedy], RISE_MOVES) else keep
