"""One trainer for every agent: collect an episode, store it, optimise, evaluate each epoch, checkpoint.

The loop reads top to bottom (`Trainer.run`). Everything that makes a run continue exactly where it
stopped lives in the checkpoint written atomically at each epoch end: networks, target networks,
optimisers, the replay buffer, the counters that drive the exploration schedules, and every RNG
state (trainer, replay, torch). A resumed run therefore draws the same episodes and batches as an
uninterrupted one and ends with the same weights.

The run folder describes itself (rl-baselines3-zoo style):
  config.json         the TrainConfig, command, seed, package version, world sets read (sha256)
  metrics.parquet     one row per training episode
  evals.parquet       one row per epoch: the deterministic policy on held-out tasks
  policy.safetensors  + policy.json: the last policy, the target networks by default (TrainConfig.policy_weights;
                      reloaded and checked as soon as it is written)
  best/               the policy of the best epoch evaluation
  members/eNNN/       with policy_members N > 1: the last N epochs' policies, which policy.json names
                      as its members (one ensemble, cranecli/learn/ensemble.py)
  attempts/seed-S/    with the restart rule (TrainConfig.restart_below): an attempt that started over,
                      its tables, policies and attempt.json (seed, window, validation mean)
  checkpoints/last/   what --resume needs
"""

from __future__ import annotations

import json
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from .. import __version__
from ..artifacts import EVAL_NAMES, atomic_dir, atomic_path, read_json_object, write_json
from ..world.actions import land
from ..world.env import TowerCraneEnv
from ..world.episode import play
from ..world.reward import is_success, reward as reward_fn
from ..world.tasks import GeneratedTasks, StoredTasks
from .agents import make_agent
from .parts import linear_schedule, update_precision
from .config import TrainConfig, restart_seed
from .history import History
from .policy import load_agent, policy_weights, save_policy
from .replay import Episode, EpisodeReplay

CHECKPOINT_VERSION = 1


class TrainingDiverged(Exception):
    """A NaN or inf loss: the run stops, its last checkpoint is the last good state."""


@dataclass
class EpisodeResult:
    episode: Episode
    ret: float
    success: bool
    outcome: str
    steps: int
    switches: int
    world_id: int
    task_id: int


class ActingAgent:
    """An agent as the episode loop's driver: acts on its scan history (exploring, or uniformly at
    random in warm-up) and keeps each step's stored action for the replay."""

    def __init__(self, agent, history: History, rng: np.random.Generator, explore: bool,
                 random_actions: bool = False, epsilon: float = 0.0):
        self.agent, self.history, self.rng = agent, history, rng
        self.explore, self.random_actions, self.epsilon = explore, random_actions, epsilon
        self.stored: list[np.ndarray] = []

    def reset(self, env: TowerCraneEnv, obs: dict) -> None:
        self.history.reset(obs)
        self.stored = []

    def act(self, obs: dict):
        if self.stored:  # the reset's observation is in the history already
            self.history.push(obs)
        if self.random_actions:
            action, stored = self.agent.random_action(self.rng)
        else:
            lidar, state, achieved, goal = self.history.window()
            action, stored = self.agent.act(lidar, state, achieved, goal, explore=self.explore, rng=self.rng,
                                            epsilon=self.epsilon)
            cfg = self.agent.cfg
            if cfg.lands(self.explore):
                action = land(self.agent.action_mode, action, achieved[-1], goal, cfg.env)
                stored = self.agent.stored_action(action)  # the replay learns the move made
        self.stored.append(stored)
        return action


def run_episode(env: TowerCraneEnv, agent, history: History, rng: np.random.Generator, *,
                seed: int, explore: bool, random_actions: bool = False, epsilon: float = 0.0,
                options: dict | None = None) -> EpisodeResult:
    """Play one episode; return it in replay form with its statistics."""
    driver = ActingAgent(agent, history, rng, explore, random_actions, epsilon)
    n_lid = history.n_lidar
    lidar, state, ach, colls, costs, switched = [], [], [], [], [], []

    def watch(obs: dict, info: dict, action, reward: float) -> None:
        lidar.append(obs["observation"][:n_lid])
        state.append(obs["observation"][n_lid:])
        ach.append(obs["achieved_goal"])
        if action is not None:
            colls.append(info["collision"])
            costs.append(info["shaping_cost"])
            switched.append(int(info["switched"]))

    played = play(env, driver, seed, options, watch)
    ep = Episode(np.asarray(lidar), np.asarray(state), np.asarray(ach), env.goal.astype(np.float32),
                 np.asarray(driver.stored), np.asarray(colls, dtype=bool), np.asarray(costs, dtype=np.float32))
    return EpisodeResult(ep, played.ret, played.outcome == "reached", played.outcome, len(colls),
                         sum(switched), env.world.world_id, env.task.task_id)


@dataclass
class TrainState:
    """Counters that must survive a resume (schedules read them)."""

    episode: int = 0
    epoch: int = 0
    wall: float = 0.0
    best_eval: float = -1.0
    metrics: list[dict[str, Any]] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)
    attempt: int = 0  # restarts so far (restart rule); the learner's seed is restart_seed(seed, attempt)
    restarts: list[dict[str, Any]] = field(default_factory=list)  # one attempt.json record per restart


class Trainer:
    def __init__(self, cfg: TrainConfig, run_dir: str | Path, train_worlds: Any = None,
                 eval_worlds: Any | None = None, device: str = "cpu",
                 extra_meta: dict[str, Any] | None = None,
                 on_episode: Callable[[dict[str, Any]], None] | None = None,
                 env: TowerCraneEnv | None = None, eval_env: TowerCraneEnv | None = None,
                 on_restart: Callable[[dict[str, Any]], None] | None = None):
        """Train on `train_worlds` (a world set path or WorldSet), or on a ready `env` (any
        TowerCraneEnv, e.g. the toy one of the tests); held-out evaluation on `eval_worlds` / `eval_env`.
        `on_restart` receives the attempt.json record when the restart rule starts the run over."""
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.device = torch.device(device)
        torch.set_num_threads(cfg.torch_threads)
        self._build_learner(cfg.seed)
        mode = self.agent.action_mode
        self.env = env or TowerCraneEnv(GeneratedTasks.over(train_worlds), action_mode=mode, config=cfg.env)
        if eval_env is None and eval_worlds is not None:
            eval_env = TowerCraneEnv(StoredTasks.of_set(eval_worlds), action_mode=mode, config=cfg.env)
        self.eval_env = eval_env
        self.state = TrainState()
        self.extra_meta = extra_meta or {}
        self.on_episode = on_episode
        self.on_restart = on_restart
        self.eval_plan = self._eval_plan()
        self.last_update_s = 0.0

    def _build_learner(self, seed: int) -> None:
        """Everything a seed decides: the RNGs, the agent (and its policy copy), the replay, the history."""
        cfg = self.cfg
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.agent = make_agent(cfg, self.device)
        # With cfg.policy_weights == "target" the policy (file and held-out evaluation) is a second
        # agent holding the target networks' weights; built under a forked RNG so that the
        # training draws stay those of a run without it.
        self.policy_agent = self.agent
        if cfg.policy_weights != "online":
            with torch.random.fork_rng(devices=[]):
                self.policy_agent = make_agent(cfg, self.device)
        n_lid = cfg.env.lidar.rows * cfg.env.lidar.columns
        self.history = History(cfg.net.history, n_lid)
        rcfg, crane = cfg.env.reward, cfg.env.crane
        self.replay = EpisodeReplay(
            cfg.buffer_steps, n_lid, cfg.env.state_dim, self.agent.action_dim, cfg.net.history, cfg.her, cfg.gamma,
            cfg.n_step,
            reward_fn=lambda a, g, p, c, cost: reward_fn(a, g, p, c, cost, rcfg, crane),
            success_fn=lambda a, g: is_success(a, g, rcfg), seed=seed + 1)

    # ------------------------------------------------------------------ the loop
    def run(self, stop_after_episodes: int | None = None) -> TrainState:
        """Train until the profile's episodes are done (or `stop_after_episodes` more, for tests)."""
        cfg = self.cfg
        done_here = 0
        while self.state.episode < cfg.total_episodes:
            st = self.state  # a restart (at an epoch end) replaces it
            t0 = time.perf_counter()
            res = self._collect()
            collect_s = time.perf_counter() - t0
            self.replay.add(res.episode)
            losses = self._optimise()
            st.wall += time.perf_counter() - t0
            row = {"epoch": st.episode // cfg.episodes_per_epoch, "episode": st.episode,
                   "world_id": res.world_id, "task_id": res.task_id, "return": res.ret,
                   "success": res.success, "outcome": res.outcome, "steps": res.steps,
                   "switches": res.switches, "critic_loss": losses.get("critic_loss", np.nan),
                   "actor_loss": losses.get("actor_loss", np.nan), "epsilon": self.epsilon(),
                   "collect_s": collect_s, "update_s": self.last_update_s if losses else 0.0,
                   "wall_s": st.wall}
            st.metrics.append(row)
            st.episode += 1
            done_here += 1
            if st.episode % cfg.episodes_per_epoch == 0:
                self._end_epoch()
            if self.on_episode:
                self.on_episode(row)
            if stop_after_episodes is not None and done_here >= stop_after_episodes:
                break
        if self.state.episode >= cfg.total_episodes:
            self._finish()
        return self.state

    def epsilon(self) -> float:
        c = self.cfg
        return linear_schedule(c.epsilon_start, c.epsilon_end, c.epsilon_decay_episodes, self.state.episode)

    def _collect(self) -> EpisodeResult:
        # Acting is batch 1: one thread is fastest, and extra threads spin against the env.
        torch.set_num_threads(1)
        seed = int(self.rng.integers(2**31 - 1))
        warm = self.state.episode < self.cfg.warmup_episodes
        return run_episode(self.env, self.agent, self.history, self.rng, seed=seed, explore=True,
                           random_actions=warm, epsilon=self.epsilon())

    def _optimise(self) -> dict[str, float]:
        if self.replay.n_transitions < self.cfg.batch_size:
            return {}
        self.replay.epoch = self.state.episode // self.cfg.episodes_per_epoch
        torch.set_num_threads(self.cfg.torch_threads)
        sums: dict[str, list[float]] = {}
        t0 = time.perf_counter()
        for _ in range(self.cfg.updates_per_episode):
            try:
                with update_precision(self.cfg):
                    out = self.agent.update(self.replay.sample(self.cfg.batch_size))
            except FloatingPointError as e:
                raise TrainingDiverged(self._diverged_message(e)) from None
            for k, v in out.items():
                sums.setdefault(k, []).append(v)
        self.last_update_s = time.perf_counter() - t0
        return {k: float(np.mean(v)) for k, v in sums.items()}

    def _diverged_message(self, e: Exception) -> str:
        ckpt = self.run_dir / "checkpoints" / "last"
        if (ckpt / "state.json").is_file():
            return (f"training diverged at episode {self.state.episode} ({e}); the last good checkpoint "
                    f"is kept in {ckpt}: lower lr or grad_clip with --set and start over with --force")
        return (f"training diverged at episode {self.state.episode} ({e}), before the first checkpoint "
                "(written at the end of epoch 0): lower lr or grad_clip with --set and start over with --force")

    # ------------------------------------------------------------------ evaluation
    def _eval_plan(self) -> list[dict[str, Any]]:
        """Fixed held-out (world, task, seed) triples: the same every epoch and for every method."""
        if self.eval_env is None:
            return []
        pairs = [(t.world_id, t.task_id) for t in self.eval_env.tasks.tasks]
        # Round-robin over worlds so a prefix covers every world.
        by_world: dict[int, list] = {}
        for w, t in pairs:
            by_world.setdefault(w, []).append(t)
        order = []
        for i in range(max(len(v) for v in by_world.values())):
            for w in sorted(by_world):
                if i < len(by_world[w]):
                    order.append((w, by_world[w][i]))
        plan = []
        for i in range(self.cfg.eval_tasks):
            w, t = order[i % len(order)]
            plan.append({"world_id": w, "task_id": t, "seed": 10_000 + i})
        return plan

    def _sync_policy_agent(self):
        """The agent that acts as the run's policy, holding the weights the policy file gets."""
        if self.policy_agent is not self.agent:
            source = policy_weights(self.agent, self.cfg.policy_weights)
            for name, module in self.policy_agent.policy_modules().items():
                module.load_state_dict(source[name].state_dict())
        return self.policy_agent

    def evaluate(self) -> dict[str, float]:
        if not self.eval_plan:
            return {}
        agent = self._sync_policy_agent()
        torch.set_num_threads(1)
        outcomes, rets, steps = [], [], []
        rng = np.random.default_rng(0)  # not used by a deterministic policy
        for p in self.eval_plan:
            lift = {"world_id": p["world_id"], "task_id": p["task_id"]}
            res = run_episode(self.eval_env, agent, self.history, rng, seed=p["seed"], explore=False,
                              options=lift)
            outcomes.append(res.outcome)
            rets.append(res.ret)
            steps.append(res.steps)
        o = np.asarray(outcomes)
        return {"eval_success": float(np.mean(o == "reached")), "eval_collision": float(np.mean(o == "collision")),
                "eval_timeout": float(np.mean(o == "timeout")), "eval_return": float(np.mean(rets)),
                "eval_steps": float(np.mean(steps)), "eval_trials": float(len(o))}

    def _end_epoch(self) -> None:
        st = self.state
        t0 = time.perf_counter()
        ev = self.evaluate()
        st.wall += time.perf_counter() - t0
        epoch = st.episode // self.cfg.episodes_per_epoch - 1
        recent = st.metrics[-self.cfg.episodes_per_epoch:]
        row = {"epoch": epoch, "episodes": st.episode, "train_success": float(np.mean([m["success"] for m in recent])),
               "train_return": float(np.mean([m["return"] for m in recent])), "wall_s": st.wall, **ev}
        st.evals.append(row)
        st.epoch = epoch + 1
        if ev and ev["eval_success"] > st.best_eval:
            st.best_eval = ev["eval_success"]
            save_policy(self.agent, self.run_dir / "best", {"epoch": epoch, **ev, **self._attempt_meta()},
                        self.cfg.policy_weights)
        self._write_metrics()
        if self._restart_due(epoch):
            self._restart(epoch)
            return
        members = self._save_member(epoch)
        # The current policy too, so a run stopped early still has an evaluable last policy.
        save_policy(self.agent, self.run_dir, {"episodes": st.episode, "epoch": epoch, "final": False, **members,
                                               **self._attempt_meta()}, self.cfg.policy_weights)
        self.save_checkpoint()

    # ------------------------------------------------------------------ the restart rule
    def _window_mean(self) -> float:
        first, last = self.cfg.restart_epochs
        vals = [r["eval_success"] for r in self.state.evals if first <= r["epoch"] <= last]
        return float(np.mean(vals)) if vals else float("nan")

    def _restart_due(self, epoch: int) -> bool:
        """At the window's last epoch, with restarts left and epochs after it: is validation below the bar?"""
        cfg = self.cfg
        last = cfg.restart_epochs[1]
        if cfg.restart_below <= 0 or epoch != last or last >= cfg.epochs - 1 or not self.eval_plan:
            return False
        return self.state.attempt < cfg.max_restarts and self._window_mean() < cfg.restart_below

    def _restart(self, epoch: int) -> None:
        """Start the run over as the next attempt's seed. The abandoned attempt is copied whole to
        attempts/seed-S/ first, then the new attempt's checkpoint is written, then the copied originals
        go: a crash at any point leaves a resumable run and no attempt lost."""
        st, cfg = self.state, self.cfg
        seed = restart_seed(cfg.seed, st.attempt)
        record = {"attempt": st.attempt, "seed": seed, "epochs": epoch + 1, "window": list(cfg.restart_epochs),
                  "validation_mean": self._window_mean(), "restart_below": cfg.restart_below, "wall_s": st.wall,
                  "next_seed": restart_seed(cfg.seed, st.attempt + 1)}
        moved = [n for n in ATTEMPT_ARTIFACTS if (self.run_dir / n).exists()]
        with atomic_dir(attempt_dir(self.run_dir, seed)) as tmp:
            for name in moved:
                src = self.run_dir / name
                (shutil.copytree if src.is_dir() else shutil.copy2)(src, tmp / name)
            write_json(tmp / "attempt.json", record)
        self._build_learner(record["next_seed"])
        self.state = TrainState(wall=st.wall, attempt=st.attempt + 1, restarts=[*st.restarts, record])
        self.save_checkpoint()
        for name in moved:
            path = self.run_dir / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        if self.on_restart:
            self.on_restart(record)

    def _attempt_meta(self) -> dict[str, Any]:
        """What a policy file says of the restarts behind it (nothing without one)."""
        st = self.state
        if not st.attempt:
            return {}
        return {"trained_seed": restart_seed(self.cfg.seed, st.attempt), "restarts": st.restarts}

    def _save_member(self, epoch: int) -> dict[str, Any]:
        """With policy_members N > 1: this epoch's policy into members/, the members of epochs before
        the last N removed (the trainer wrote them); policy.json's `members` once there are two."""
        n = self.cfg.policy_members
        if n == 1:
            return {}
        root = self.run_dir / "members"
        save_policy(self.agent, root / f"e{epoch:03d}", {"epoch": epoch}, self.cfg.policy_weights)
        for old in root.iterdir():
            if re.fullmatch(r"e\d{3,}", old.name) and int(old.name[1:]) <= epoch - n:
                shutil.rmtree(old)
        return self._members(epoch)

    def _members(self, epoch: int) -> dict[str, Any]:
        """policy.json's `members` after `epoch`: the policies of the last policy_members epochs."""
        n = self.cfg.policy_members
        kept = [f"members/e{e:03d}" for e in range(max(0, epoch - n + 1), epoch + 1)
                if (self.run_dir / "members" / f"e{e:03d}" / "policy.json").is_file()]
        return {"members": kept} if n > 1 and len(kept) >= 2 else {}

    # ------------------------------------------------------------------ artifacts
    def write_config(self, command: str) -> None:
        meta = {"config": self.cfg.to_dict(), "command": command, "seed": self.cfg.seed,
                "package_version": __version__, "algo": self.cfg.algo, **self.extra_meta}
        write_json(self.run_dir / "config.json", meta)

    def _write_metrics(self) -> None:
        for name, rows in (("metrics.parquet", self.state.metrics), ("evals.parquet", self.state.evals)):
            if rows:
                with atomic_path(self.run_dir / name) as tmp:
                    pq.write_table(pa.Table.from_pylist(rows), tmp)

    def _finish(self) -> None:
        """Write the last policy and prove it loads: reload it and compare actions on real inputs."""
        members = self._members(self.state.epoch - 1)
        save_policy(self.agent, self.run_dir, {"episodes": self.state.episode, "best_eval": self.state.best_eval,
                                               "final": True, **members, **self._attempt_meta()},
                    self.cfg.policy_weights)
        reloaded, _ = load_agent(self.run_dir, str(self.device))
        obs, _ = self.env.reset(seed=12345)
        self.history.reset(obs)
        win = self.history.window()
        a1, _ = self._sync_policy_agent().act(*win, explore=False, rng=self.rng)
        a2, _ = reloaded.act(*win, explore=False, rng=self.rng)
        if not np.allclose(np.hstack([np.ravel(x) for x in _flat(a1)]),
                           np.hstack([np.ravel(x) for x in _flat(a2)]), atol=1e-5):
            raise RuntimeError("the saved policy does not reproduce the trained agent's actions")

    # ------------------------------------------------------------------ checkpoint / resume
    def save_checkpoint(self) -> Path:
        target = self.run_dir / "checkpoints" / "last"
        with atomic_dir(target) as tmp:
            nets = {f"module.{k}": m.state_dict() for k, m in self.agent.modules().items()}
            opts = {f"optim.{k}": o.state_dict() for k, o in self.agent.optimizers().items()}
            torch.save({**nets, **opts, "torch_rng": torch.get_rng_state()}, tmp / "agent.pt")
            np.savez(tmp / "replay.npz", **self.replay.state_dict())
            st = self.state
            meta = {"version": CHECKPOINT_VERSION, "episode": st.episode, "epoch": st.epoch, "wall": st.wall,
                    "best_eval": st.best_eval, "agent_updates": self.agent.updates,
                    "attempt": st.attempt, "restarts": st.restarts,
                    "rng": self.rng.bit_generator.state, "replay_rng": self.replay.rng.bit_generator.state,
                    "config": self.cfg.to_dict()}
            (tmp / "state.json").write_text(json.dumps(meta, default=_json_int))
        return target

    def load_checkpoint(self) -> None:
        src = self.run_dir / "checkpoints" / "last"
        meta = read_checkpoint_state(src / "state.json")
        blob = load_modules(self.agent, src / "agent.pt", self.device)
        for k, o in self.agent.optimizers().items():
            o.load_state_dict(blob[f"optim.{k}"])
        torch.set_rng_state(blob["torch_rng"])
        with np.load(src / "replay.npz", allow_pickle=False) as z:
            self.replay.load_state_dict({k: z[k] for k in z.files})
        self.rng.bit_generator.state = meta["rng"]
        self.replay.rng.bit_generator.state = meta["replay_rng"]
        self.agent.updates = int(meta["agent_updates"])
        st = self.state
        st.episode, st.epoch, st.wall, st.best_eval = meta["episode"], meta["epoch"], meta["wall"], meta["best_eval"]
        # Checkpoints written before the restart rule hold neither: attempt 0, no restarts.
        st.attempt, st.restarts = meta.get("attempt", 0), meta.get("restarts", [])
        # Both tables are written just before the checkpoint; keep only what it covers.
        st.metrics = [r for r in self._read_rows("metrics.parquet") if r["episode"] < st.episode]
        st.evals = [r for r in self._read_rows("evals.parquet") if r["episodes"] <= st.episode]

    def _read_rows(self, name: str) -> list[dict[str, Any]]:
        path = self.run_dir / name
        return pq.read_table(path).to_pylist() if path.exists() else []

    def close(self) -> None:
        self.env.close()
        if self.eval_env is not None:
            self.eval_env.close()


def _flat(action):
    if isinstance(action, tuple):
        return [np.asarray(action[0], dtype=np.float64), np.asarray(action[1], dtype=np.float64)]
    return [np.asarray(action, dtype=np.float64)]


def _json_int(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    raise TypeError(type(o))


# What `crane train` and `crane eval` write into a run folder: --force removes these, and only these.
RUN_FOLDERS = ("checkpoints", "best", "members", "attempts", *EVAL_NAMES)
RUN_FILES = ("metrics.parquet", "evals.parquet", "policy.safetensors", "policy.json", "config.json")
# What one attempt of a run trained (a restart moves it to attempt_dir): all but the run's own config.
ATTEMPT_ARTIFACTS = (*(n for n in RUN_FILES if n != "config.json"), "best", "members")


def attempt_dir(run_dir: Path, seed: int) -> Path:
    """Where the restart rule keeps the attempt that trained with `seed`."""
    return Path(run_dir) / "attempts" / f"seed-{seed}"


def is_training_folder(run_dir: Path) -> bool:
    """A folder a training wrote (its config, checkpoints or policy): the only kind `crane train
    --force` clears to start over."""
    return any((run_dir / name).exists() for name in ("config.json", "checkpoints", "policy.json"))


def clear_run(run_dir: Path) -> None:
    """Remove everything a previous run and its evaluations wrote (a fresh run into its folder),
    temp leftovers included; files crane did not write stay."""
    for entry in run_dir.iterdir():
        base = entry.name.lstrip(".").split(".", 1)[0] if entry.name.startswith(".") else None
        if entry.name in RUN_FOLDERS or (base in RUN_FOLDERS and entry.is_dir()):
            shutil.rmtree(entry)
        elif entry.name in RUN_FILES or (entry.name.startswith(".") and any(
                entry.name.startswith(f".{name}.") for name in RUN_FILES)):
            entry.unlink()


STATE_FIELDS = {"episode": int, "epoch": int, "wall": (int, float), "best_eval": (int, float),
                "agent_updates": int, "rng": dict, "replay_rng": dict, "config": dict}


def load_modules(agent, path: Path, device: str = "cpu") -> dict[str, Any]:
    """Load a checkpoint's network weights (online and target) into `agent`; returns the whole blob."""
    blob = torch.load(path, map_location=device, weights_only=True)
    for name, module in agent.modules().items():
        module.load_state_dict(blob[f"module.{name}"])
    return blob


def read_checkpoint_state(path: Path) -> dict[str, Any]:
    """checkpoints/last/state.json checked field by field, or ValueError saying which is wrong."""
    try:
        meta = read_json_object(path)
    except ValueError as e:
        raise ValueError(f"{path.parent}: {e}") from None
    if meta.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path} has checkpoint version {meta.get('version')!r}, not {CHECKPOINT_VERSION}")
    for name, kind in STATE_FIELDS.items():
        value = meta.get(name)
        if not isinstance(value, kind) or isinstance(value, bool) or (
                isinstance(value, (int, float)) and not (np.isfinite(value) and (value >= 0 or name == "best_eval"))):
            raise ValueError(f"{path} has no valid {name} ({value!r})")
    attempt, restarts = meta.get("attempt", 0), meta.get("restarts", [])
    if not isinstance(attempt, int) or isinstance(attempt, bool) or attempt < 0 or not isinstance(restarts, list) \
            or len(restarts) != attempt or not all(isinstance(r, dict) for r in restarts):
        raise ValueError(f"{path} has no valid attempt and restarts ({attempt!r}, {restarts!r})")
    return meta
