"""Policy files: `policy.safetensors` (weights of what acting needs) + `policy.json` (the full config).

Loading runs no pickle: safetensors holds only tensors, the JSON only the TrainConfig, from which the
agent is rebuilt and the weights loaded strictly. `load_policy` returns a Planner for `crane eval`.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from .. import __version__
from ..artifacts import atomic_path, json_object_or_none, read_json_object, write_json
from ..errors import CraneError
from ..world.config import RetiredSetting, without_retired
from ..world.actions import land
from ..world.safety import LidarShield
from .agents import make_agent
from .config import ALGOS, POLICY_WEIGHTS, TrainConfig, load_config
from .history import History

FORMAT_VERSION = 1


class PolicyFileError(Exception):
    """A policy file that is missing, corrupt or of another format."""


def policy_weights(agent, which: str = "online") -> dict[str, Any]:
    """The acting modules under their acting names: the online networks, or their target copies
    (every agent keeps a Polyak-averaged `<name>_t` of each acting module)."""
    if which == "online":
        return agent.policy_modules()
    if which != "target":
        raise ValueError(f"policy weights must be online or target, got {which!r}")
    every = agent.modules()
    return {name: every[name + "_t"] for name in agent.policy_modules()}


def save_policy(agent, directory: str | Path, extra: dict[str, Any] | None = None,
                weights: str = "online") -> Path:
    """Write the acting modules' weights (`weights`: online or target, see policy_weights)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {f"{name}.{k}": v.detach().cpu().contiguous()
               for name, m in policy_weights(agent, weights).items() for k, v in m.state_dict().items()}
    # One metadata key: safetensors writes the metadata map in hash order, so two keys could swap
    # between runs and the same weights would not give the same bytes.
    header = json.dumps({"algo": agent.name, "format_version": FORMAT_VERSION}, sort_keys=True)
    with atomic_path(directory / "policy.safetensors") as tmp:
        save_file(tensors, str(tmp), metadata={"crane": header})
    write_json(directory / "policy.json", {"format_version": FORMAT_VERSION, "algo": agent.name,
                                            "package_version": __version__, "config": agent.cfg.to_dict(),
                                            "weights": weights, **(extra or {})})
    return directory / "policy.safetensors"


def check_run_options(run_dir: str | Path) -> None:
    """RetiredSetting (one sentence) when the run folder's config.json trained with an option crane
    no longer has; any other trouble with config.json is left to the policy file's own checks."""
    path = Path(run_dir) / "config.json"
    data = (json_object_or_none(path) or {}).get("config")
    if isinstance(data, dict):
        try:
            without_retired(TrainConfig, data)
        except RetiredSetting as e:
            raise e.at(str(path)) from None


def load_agent(directory: str | Path, device: str = "cpu",
               read: tuple[dict[str, Any], TrainConfig] | None = None):
    """Rebuild the agent of a policy folder (weights of the acting modules loaded strictly).

    `read`: the folder's (meta, config) as read_policy_meta gave them, when the caller has read them."""
    directory = Path(directory)
    meta_path, weights = directory / "policy.json", directory / "policy.safetensors"
    if not meta_path.exists() or not weights.exists():
        raise PolicyFileError(f"no policy at {directory}")
    meta, cfg = read_policy_meta(directory) if read is None else read
    try:
        tensors = load_file(str(weights), device=device)
    except Exception as e:  # safetensors raises several types for damaged files
        raise PolicyFileError(f"policy at {directory} is unreadable ({type(e).__name__}: {e})") from None
    try:
        agent = make_agent(cfg, device)
    except (RuntimeError, ValueError, TypeError) as e:
        raise PolicyFileError(f"policy at {directory} has a config its networks cannot be built from ({e})") from None
    for name, module in agent.policy_modules().items():
        prefix = name + "."
        sd = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        if not sd and name in getattr(agent, "optional_policy_modules", ()):
            agent.drop_policy_module(name)  # e.g. a hybrid policy from before its greedy choice read Q2
            continue
        try:
            module.load_state_dict(sd, strict=True)
        except RuntimeError as e:
            raise PolicyFileError(f"policy at {directory} does not match its config: {e}") from None
    return agent, meta


def read_policy_meta(directory: Path) -> tuple[dict[str, Any], TrainConfig]:
    """policy.json checked field by field: format, algo, weights and a config that validates."""
    where = directory / "policy.json"
    try:
        meta = read_json_object(where)
    except ValueError as e:
        raise PolicyFileError(f"policy at {directory} is unreadable ({e})") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyFileError(f"policy at {directory} has format {meta.get('format_version')!r}, "
                              f"this crane reads {FORMAT_VERSION}")
    try:
        cfg = load_config(meta.get("config"), f"{where}")
    except ValueError as e:
        raise PolicyFileError(f"policy at {directory} is unreadable: {e}") from None
    if meta.get("algo") not in ALGOS or meta.get("algo") != cfg.algo:
        raise PolicyFileError(f"policy at {directory} names algo {meta.get('algo')!r} and its config "
                              f"{cfg.algo!r}: this crane reads {', '.join(ALGOS)}, one and the same")
    if meta.get("weights", "online") not in POLICY_WEIGHTS:
        raise PolicyFileError(f"policy at {directory} names weights {meta.get('weights')!r}, not one of "
                              f"{', '.join(POLICY_WEIGHTS)}")
    return meta, cfg


class LearnedPlanner:
    """A trained agent behind the Planner protocol: deterministic, with its own scan history.

    With a `shield` (world/safety.py, beyond the paper) each decision is the best of the agent's
    candidate actions (`agent.candidates`: its greedy action and a few alternatives, each with a
    score) that the current scan predicts stays clear; `interventions` counts the decisions where
    that differed from the greedy one. With `landing` the action decided (the shield's pick too) is
    then cut at the goal's coordinate: a shorter move the same way as the one the shield judged.
    """

    def __init__(self, agent, meta: dict[str, Any], shield: LidarShield | None = None,
                 landing: bool | None = None):
        """`landing`: cut each move toward the goal at the goal's coordinate (world/actions.py land);
        None: as the policy's config says (TrainConfig.landing)."""
        self.agent, self.meta, self.shield = agent, meta, shield
        self.name = agent.name + ("+shield" if shield is not None else "")
        self.action_mode = agent.action_mode
        self.landing = bool(agent.cfg.landing if landing is None else landing)
        # The greedy rule in words (the shield, where there is one, picks among candidates scored by
        # it); a subclass that decides otherwise says so here.
        self.decision = agent.decision
        self.config = meta["config"]
        if self.landing != agent.cfg.landing:  # asked for against the training's own: part of the identity
            self.config = {**self.config, "landing": self.landing}
        env = agent.cfg.env
        self._env = env
        self._scan_shape = (env.lidar.rows, env.lidar.columns)
        self._max_range = env.lidar.max_range
        self.history = History(agent.cfg.net.history, env.lidar.rows * env.lidar.columns)
        self._rng = np.random.default_rng(0)  # unused by a deterministic policy; the API wants one
        self.interventions = 0

    @property
    def decision(self) -> str:
        """How the planner picks its action, recorded with every evaluation (summary.json's policy)."""
        return self._decision + (", the move toward the goal cut at the goal's coordinate" if self.landing else "")

    @decision.setter
    def decision(self, rule: str) -> None:
        self._decision = rule

    def reset(self, env: Any, obs: dict) -> None:
        self.history.reset(obs)
        self._started = False

    def act(self, obs: dict) -> Any:
        if self._started:
            self.history.push(obs)
        self._started = True
        lidar, state, achieved, goal = self.history.window()
        return self.executed(self.decide(lidar, state, achieved, goal), achieved[-1], goal)

    def executed(self, action: Any, joints: np.ndarray, goal: np.ndarray) -> Any:
        """The action as act() hands it to the env: landed at the goal's coordinates where the planner lands."""
        return land(self.action_mode, action, joints, goal, self._env) if self.landing else action

    def decide(self, lidar, state, achieved, goal) -> Any:
        """The action for this history window: the greedy one, or the shield's pick among the
        candidates. A planner built on a trained agent overrides this alone (examples/hold_planner.py)."""
        if self.shield is None:
            action, _ = self.agent.act(lidar, state, achieved, goal, explore=False, rng=self._rng)
            return action
        actions, scores, tiers = self.candidates(lidar, state, achieved, goal)
        return actions[self.shielded_pick(lidar, achieved, actions, scores, tiers)]

    def shielded_pick(self, lidar, achieved, actions, scores, tiers) -> int:
        """The index of the shield's pick among the candidates (counted in `interventions` where it
        is not the greedy one)."""
        greedy = int(np.flatnonzero(tiers == 0)[np.argmax(scores[tiers == 0])])
        pick, _ = self.shield.choose(self.scan(lidar), achieved[-1], self.action_mode, actions, scores, tiers)
        self.interventions += int(pick != greedy)
        return pick

    def scan(self, lidar) -> np.ndarray:
        """The newest scan of a history window, in metres, as the lidar's rows x columns."""
        return lidar[-1].reshape(self._scan_shape) * self._max_range

    def candidates(self, lidar, state, achieved, goal):
        """What the shield chooses among: the agent's candidates (a planner on several agents overrides this)."""
        return self.agent.candidates(lidar, state, achieved, goal)


def load_policy(run_dir: str | Path, device: str = "cpu", shield_margin: float | None = None,
                landing: bool | None = None, commit_moves: int | None = None,
                commit_rule: str | None = None) -> LearnedPlanner:
    """The Planner of a run folder (or of a folder holding policy.safetensors + policy.json).

    `shield_margin` (metres beyond the safety distance) puts the lidar shield in front of it. A
    policy.json that names `members` (a run trained with policy_members > 1) gives their ensemble;
    `commit_moves` and `commit_rule` set its commitment against the run's own (TrainConfig.commit_moves,
    commit_rule; None: as trained), and are refused (CraneError, one sentence) for a policy of one member,
    a rule for a run without commitment.
    """
    torch.set_grad_enabled(True)
    run_dir = Path(run_dir)
    if not (run_dir / "policy.json").exists():
        raise PolicyFileError(f"no policy at {run_dir}")
    meta, cfg = read_policy_meta(run_dir)
    if commit_moves is not None:
        if "members" not in meta:
            raise CraneError(f"--commit-moves is for runs trained with policy_members above 1, and the policy at "
                             f"{run_dir} is one policy")
        cfg = replace(cfg, commit_moves=commit_moves)
    if commit_rule is not None:
        if "members" not in meta:
            raise CraneError(f"--commit-rule is for runs trained with policy_members above 1, and the policy at "
                             f"{run_dir} is one policy")
        if cfg.commit_moves == 0:
            raise CraneError(f"--commit-rule is a rule of commitment, and the policy at {run_dir} commits to no "
                             "move: give --commit-moves too")
        cfg = replace(cfg, commit_rule=commit_rule)
    if "members" in meta:  # the newest member is the run's own policy file: each member loads once
        return _member_ensemble(run_dir, meta, cfg, shield_margin, device, landing)
    agent, meta = load_agent(run_dir, device, (meta, cfg))
    shield = None if shield_margin is None else LidarShield(agent.cfg.env, shield_margin)
    return LearnedPlanner(agent, meta, shield, landing)


def _member_ensemble(run_dir: Path, meta: dict[str, Any], cfg: TrainConfig, shield_margin: float | None,
                     device: str, landing: bool | None) -> LearnedPlanner:
    """The ensemble a policy.json names in `members` (TrainConfig.policy_members): folders inside it."""
    from .ensemble import EnsemblePlanner  # it builds on LearnedPlanner

    members = meta["members"]
    if not (isinstance(members, list) and len(members) >= 2
            and all(isinstance(m, str) and Path(m).parts[:1] == ("members",) and ".." not in Path(m).parts
                    for m in members)):
        raise PolicyFileError(f"policy at {run_dir} names members {members!r}: expected two or more "
                              "folders under its members/")
    try:
        return EnsemblePlanner([run_dir / m for m in members], "min", shield_margin, meta=meta, device=device,
                               landing=landing, commit_moves=cfg.commit_moves, commit_margin=cfg.commit_margin,
                               commit_rule=cfg.commit_rule)
    except ValueError as e:
        raise PolicyFileError(f"policy at {run_dir} has members that do not form one ensemble: {e}") from None
