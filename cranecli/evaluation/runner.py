"""Run the protocol's trials with a planner: the episode loop, its metrics, workers and backends.

The core takes a planner *factory* (a picklable callable returning a Planner) rather than a planner,
so every worker process builds its own planner next to its own env (one pybullet client per
process) and nothing stateful crosses a process boundary. A trial's outcome depends only on the
trial (protocol.py) and the planner, so results are put back in protocol order and the artifacts
are the same whatever the worker count or backend; only the timing columns differ.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import math
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..artifacts import atomic_dir, json_object_or_none, recover_dir, sha256_file
from ..errors import CraneError
from ..world.actions import ACTION_MODES
from ..world.config import EnvConfig, from_dict, to_dict
from ..world.episode import play
from ..world.scene import quiet_stdout
from .metrics import METRICS, SUMMARISED, Trace, measure
from .planner import Planner
from .stats import agreement, bootstrap_interval, lift_matrix
from .protocol import REPEATS, Trial

PlannerFactory = Callable[[], Planner]
# Bounds of what one evaluation can finish (a protocol is built in memory before any trial runs).
MAX_REPEATS, MAX_TRIALS, MAX_WORKERS_PER_CORE = 1000, 1_000_000, 4
BACKENDS = ("local", "ray")
# Wall-clock columns: the only ones that differ between two evaluations of the same protocol.
TIMING_COLUMNS = ("decision_ms_mean", "decision_ms_p99", "planning_ms", "decision_ms")
TRIALS_FILE, PATHS_FILE, SUMMARY_FILE = "trials.parquet", "paths.parquet", "summary.json"
POLICY_FILE = "policy.safetensors"
POLICY_INPUTS = (POLICY_FILE, "policy.json", "config.json")  # recorded by sha256 when present
OUTCOMES = ("reached", "collision", "timeout")

_KEY_FIELDS = [("trial", pa.int32()), ("world_id", pa.int32()), ("task_id", pa.int32()),
               ("repeat", pa.int32())]
TRIALS_SCHEMA = pa.schema(_KEY_FIELDS + [
    ("env_seed", pa.int64()), ("outcome", pa.string()), ("success", pa.bool_()),
    *((m.name, pa.int32() if m.integer else pa.float64()) for m in METRICS),
])
# Only for a planner behind the lidar shield: decisions where the shield overrode its choice.
SHIELD_FIELD = pa.field("shield_interventions", pa.int32())
PATHS_SCHEMA = pa.schema(_KEY_FIELDS + [
    ("step", pa.int32()), ("theta", pa.float64()), ("r", pa.float64()), ("h", pa.float64()),
    ("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64()), ("operation", pa.int32()),
    ("speed_slew", pa.float64()), ("speed_trolley", pa.float64()), ("speed_hoist", pa.float64()),
    ("clearance", pa.float64()), ("decision_ms", pa.float64()),
])
SPEED_COLUMNS = ("speed_slew", "speed_trolley", "speed_hoist")


# --------------------------------------------------------------------------- planners


def load_learned_policy(run_dir: str | Path, shield_margin: float | None = None,
                        landing: bool | None = None, commit_moves: int | None = None,
                        commit_rule: str | None = None) -> Planner:
    """The trained policy of a run, via `cranecli.learn.policy.load_policy`, or a CraneError.

    `shield_margin`: put the lidar shield (world/safety.py) in front of it, keeping this many
    metres beyond the safety distance. `landing`: cut moves toward the goal at its coordinate or not,
    against the policy's own setting (None: as trained). `commit_moves`, `commit_rule`: the ensemble's
    commitment (TrainConfig.commit_moves, commit_rule) against the policy's own (None: as trained)."""
    run_dir = Path(run_dir)
    try:  # import_module honours sys.modules, so a test (or plugin) may stand in for the learner
        policy_files = importlib.import_module("cranecli.learn.policy")
    except ImportError as e:
        policy_files = None
        missing_learner = e
    # A run trained with an option crane no longer has is refused by that option's name, whether
    # or not its policy file was kept.
    getattr(policy_files, "check_run_options", lambda _: None)(run_dir)
    if not run_dir.is_dir() or not (run_dir / POLICY_FILE).is_file():
        raise CraneError(f"no policy at {run_dir}: run `crane train --run {run_dir}` first")
    if policy_files is None:
        raise CraneError(f"cannot load the policy at {run_dir}: this crane has no learner "
                         f"(cranecli.learn.policy: {missing_learner}); reinstall crane with "
                         "`pip install -e .`")
    file_error = getattr(policy_files, "PolicyFileError", CraneError)
    # the plain call passes no options: a stand-in learner need not know the shield or the landing
    options = {k: v for k, v in (("shield_margin", shield_margin), ("landing", landing),
                                 ("commit_moves", commit_moves), ("commit_rule", commit_rule)) if v is not None}
    try:
        return policy_files.load_policy(run_dir, **options)
    except CraneError:
        raise
    except file_error as e:
        raise CraneError(f"{e}: retrain it with `crane train --run {run_dir}`") from None


@dataclass(frozen=True)
class PolicyFactory:
    """Picklable factory of a run's learned policy: each worker loads its own copy."""

    run_dir: str
    shield_margin: float | None = None
    landing: bool | None = None
    commit_moves: int | None = None
    commit_rule: str | None = None

    def __call__(self) -> Planner:
        return load_learned_policy(self.run_dir, self.shield_margin, self.landing, self.commit_moves,
                                   self.commit_rule)


REFERENCE_PLANNERS = ("grid",)


@dataclass(frozen=True)
class ImportedFactory:
    """A user's planner factory named `module:attribute`; picklable by name, so every worker
    imports it itself (the module must be importable there: on sys.path or in the current folder)."""

    spec: str

    def __call__(self) -> Planner:
        factory = resolve_factory(self.spec)
        try:
            planner = factory()
        except Exception as e:  # the user's code may raise anything
            raise CraneError(f"the planner factory {self.spec} failed ({type(e).__name__}: {e})") from None
        return check_planner(planner, self.spec)


def resolve_factory(spec: str) -> Callable[[], Planner]:
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise CraneError(f"--planner {spec!r}: give a built-in planner ({', '.join(REFERENCE_PLANNERS)}) "
                         "or your own as module:factory (a callable that returns a planner)")
    if os.getcwd() not in sys.path:  # like `python -m`: a module in the current folder imports
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # the user's module may raise anything on import
        raise CraneError(f"cannot import {module_name!r} for --planner {spec} ({type(e).__name__}: {e})") from None
    factory = module
    for part in attr.split("."):
        factory = getattr(factory, part, None)
    if not callable(factory):
        raise CraneError(f"{module_name} has no callable {attr!r} for --planner {spec}")
    return factory


def check_planner(planner: Any, spec: str) -> Planner:
    """One sentence for a planner that does not meet the Planner protocol (evaluation/planner.py)."""
    missing = [a for a in ("name", "action_mode", "reset", "act") if not hasattr(planner, a)]
    if missing:
        raise CraneError(f"the planner from {spec} lacks {', '.join(missing)}: a planner has `name`, "
                         "`action_mode`, `reset(env, obs)` and `act(obs)` (cranecli/evaluation/planner.py)")
    if planner.action_mode not in ACTION_MODES:
        raise CraneError(f"the planner from {spec} has action_mode {planner.action_mode!r}: use one of "
                         f"{', '.join(ACTION_MODES)}")
    if not callable(planner.reset) or not callable(planner.act):
        raise CraneError(f"the planner from {spec}: `reset` and `act` must be methods")
    return planner


def reference_planner_factory(name: str) -> PlannerFactory:
    """The factory of a built-in planner, or of a user's planner named module:factory."""
    if name == "grid":
        from .grid_planner import GridPlanner
        return GridPlanner
    if ":" in name:
        resolve_factory(name)  # fail now, in one sentence, not in a worker
        return ImportedFactory(name)
    raise CraneError(f"unknown planner {name!r}: the built-in planners are {', '.join(REFERENCE_PLANNERS)}, "
                     "or give your own as module:factory")


def config_digest(config: Any) -> str:
    """Short sha256 of a planner's config as canonical JSON: two evals of one policy share it."""
    text = json.dumps(config, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def eval_env_config(planner: Planner, lidar_noise: float) -> EnvConfig:
    """The env the planner is evaluated in: the one it was trained for, under the protocol's rules.

    A planner may carry `env_config` (an EnvConfig or its `to_dict` form) or a `config["env"]`
    section (a learned policy's TrainConfig has one); else the default EnvConfig is used. What
    the planner perceives and how it moves (lidar geometry, step sizes, speed floor) stay its own;
    what decides a trial stays the protocol's, so every compared method is judged alike: the
    step limit (paper: 150), the safety distance, the goal tolerance and the lidar noise.
    """
    cfg, rules = _planner_env_config(planner), EnvConfig()
    return replace(cfg, max_steps=rules.max_steps, safety_distance=rules.safety_distance,
                   lidar=replace(cfg.lidar, noise_std=float(lidar_noise)),
                   reward=replace(cfg.reward, goal_tolerance=rules.reward.goal_tolerance))


def _planner_env_config(planner: Planner) -> EnvConfig:
    cand = getattr(planner, "env_config", None)
    if cand is None:
        conf = getattr(planner, "config", None)
        cand = conf.get("env") if isinstance(conf, dict) else None
    if isinstance(cand, EnvConfig):
        return cand
    if isinstance(cand, dict):
        try:
            return from_dict(EnvConfig, cand)
        except (TypeError, ValueError) as e:
            raise CraneError(f"the env settings of planner {planner.name!r} are not readable ({e}): "
                             "retrain it with this crane version") from None
    return EnvConfig()


# --------------------------------------------------------------------------- one episode


@dataclass
class TrialResult:
    """One trial's row of trials.parquet and its steps for paths.parquet."""

    trial: Trial
    row: dict[str, Any]
    path: dict[str, np.ndarray] = field(repr=False)


def run_episode(env: Any, planner: Planner, trial: Trial) -> TrialResult:
    """Reset the env into the trial's situation, let the planner drive it to the end, score it."""
    overrides0 = getattr(planner, "interventions", 0)
    joints, clear, ops, switched, energy = [], [], [], [], []

    def watch(obs: dict, info: dict, action: Any, reward: float) -> None:
        joints.append(env.joints.copy())
        clear.append(float(info["clearance"]))
        if action is None:  # the reset
            ops.append(-1)
            return
        ops.append(int(info["operation"]))
        switched.append(bool(info["switched"]))
        energy.append(float(info["energy"]))

    played = play(env, planner, trial.env_seed, trial.reset_options(), watch)
    trace = Trace(np.array(joints), np.array(clear), np.array(switched, dtype=bool),
                  np.array(energy, dtype=np.float64), played.decide_ms, played.reset_ms,
                  np.asarray(env.goal, dtype=np.float64), np.asarray(env.crane.max_step))
    result = _score(trial, trace, played.outcome, np.array(ops))
    if getattr(planner, "shield", None) is not None:
        result.row[SHIELD_FIELD.name] = int(planner.interventions - overrides0)
    return result


def _score(trial: Trial, trace: Trace, outcome: str, ops: np.ndarray) -> TrialResult:
    row = {"trial": trial.index, "world_id": trial.world_id, "task_id": trial.task_id,
           "repeat": trial.repeat, "env_seed": trial.env_seed,
           "outcome": outcome, "success": outcome == "reached", **measure(trace)}
    joints, xyz = trace.joints, trace.xyz
    speeds = np.zeros_like(joints)
    speeds[1:] = np.diff(joints, axis=0) / trace.max_step
    path = {"step": np.arange(trace.steps + 1), "theta": joints[:, 0], "r": joints[:, 1],
            "h": joints[:, 2], "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "operation": ops,
            "clearance": trace.clearance, "decision_ms": np.concatenate([[math.nan], trace.decide_ms])}
    path.update({name: speeds[:, i] for i, name in enumerate(SPEED_COLUMNS)})
    return TrialResult(trial, row, path)


# --------------------------------------------------------------------------- workers


@dataclass(frozen=True)
class EvalJob:
    """Everything a worker needs to run trials: picklable, small, and the same for every worker."""

    factory: PlannerFactory
    worlds: str  # path of the world set
    lidar_noise: float = 0.0


class TrialRunner:
    """One planner and one env (one pybullet client): what each worker process holds."""

    def __init__(self, job: EvalJob, planner: Planner | None = None):
        from ..world.env import TowerCraneEnv
        from ..world.storage import load_set
        from ..world.tasks import StoredTasks

        self.planner = planner if planner is not None else job.factory()
        cfg = eval_env_config(self.planner, job.lidar_noise)
        self.env = TowerCraneEnv(StoredTasks.of_set(load_set(job.worlds)), action_mode=self.planner.action_mode,
                                 config=cfg)

        self._warm = False

    def warm_up(self) -> None:
        """One untimed decision first, so lazy initialisation (torch kernels, caches) is not
        charged to the first trial's decision time. Each trial resets env and planner, so this
        changes no result."""
        obs, _ = self.env.reset(seed=0)
        self.planner.reset(self.env, obs)
        self.planner.act(obs)
        self._warm = True

    def run(self, trial: Trial) -> TrialResult:
        if not self._warm:
            self.warm_up()
        return run_episode(self.env, self.planner, trial)

    def close(self) -> None:
        self.env.close()


def _limit_threads() -> None:
    """One core per worker: parallelism is across episodes, and torch's pool would oversubscribe."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


@contextmanager
def _single_threaded() -> Iterator[None]:
    """In-process runs use one torch thread too, so results do not depend on the worker count."""
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    if torch is not None:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if torch is not None and before is not None:
            torch.set_num_threads(before)


_WORKER: TrialRunner | None = None


def _worker_runner(job: EvalJob) -> TrialRunner:
    _limit_threads()
    with quiet_stdout():
        import pybullet  # noqa: F401  (its banner goes to /dev/null)
    runner = TrialRunner(job)
    _limit_threads()  # the planner may have imported torch
    return runner


def _die_with_parent(parent: int) -> None:
    """A worker must not outlive a parent that was killed (SIGKILL runs no cleanup in the parent).

    Linux: the kernel sends SIGKILL when the parent dies (PR_SET_PDEATHSIG); elsewhere, and as a
    check that the parent had not already died before that, a thread watches the parent's PID."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _init_worker(job: EvalJob, parent: int) -> None:
    global _WORKER
    # Ctrl-C reaches the whole process group: the parent stops the pool, a worker just stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)
    _WORKER = _worker_runner(job)


def _run_in_worker(trial: Trial) -> TrialResult:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.run(trial)


OnResult = Callable[[TrialResult], None]


def run_trials(job: EvalJob, trials: Sequence[Trial], workers: int = 1, backend: str = "local",
               address: str | None = None, on_result: OnResult | None = None,
               planner: Planner | None = None) -> list[TrialResult]:
    """Run trials and return their results in the order given, whatever finishes first.

    workers=1 on the local backend runs in this process (reusing `planner` if given); more workers
    are spawned processes; the Ray backend runs one actor per worker.
    """
    if backend not in BACKENDS:
        raise CraneError(f"--backend must be one of {', '.join(BACKENDS)} (got {backend!r})")
    if workers < 1:
        raise CraneError(f"--workers must be at least 1 (got {workers})")
    on_result = on_result or (lambda _r: None)
    if not trials:
        return []
    if backend == "ray":
        results = _run_ray(job, trials, workers, address, on_result)
    elif workers == 1:
        results = _run_inline(job, trials, on_result, planner)
    else:
        results = _run_pool(job, trials, min(workers, len(trials)), on_result)
    order = {t.index: i for i, t in enumerate(trials)}
    return sorted(results, key=lambda r: order[r.trial.index])


def _run_inline(job: EvalJob, trials: Sequence[Trial], on_result: OnResult,
                planner: Planner | None) -> list[TrialResult]:
    with _single_threaded():
        runner = TrialRunner(job, planner)
        try:
            out = []
            for t in trials:
                out.append(runner.run(t))
                on_result(out[-1])
            return out
        finally:
            runner.close()


def _run_pool(job: EvalJob, trials: Sequence[Trial], workers: int,
              on_result: OnResult) -> list[TrialResult]:
    """A spawned process pool: spawn, not fork, because a forked torch or pybullet is not safe."""
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(job, os.getpid()))
    out: list[TrialResult] = []
    try:
        pending = {pool.submit(_run_in_worker, t) for t in trials}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                out.append(fut.result())
                on_result(out[-1])
    except BrokenProcessPool as e:
        raise CraneError(f"an evaluation worker died ({e}): rerun with --workers 1 to see why") from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return out


class _RayWorker:
    """A Ray actor body: a TrialRunner that lives as long as the evaluation."""

    def __init__(self, job: EvalJob):
        self.runner = _worker_runner(job)

    def run(self, trial: Trial) -> TrialResult:
        return self.runner.run(trial)


def _run_ray(job: EvalJob, trials: Sequence[Trial], workers: int, address: str | None,
             on_result: OnResult) -> list[TrialResult]:
    """The same trials as Ray actor calls: on a cluster at `address`, or a local Ray of `workers` CPUs."""
    try:
        import ray
    except ImportError:
        raise CraneError("the Ray backend needs Ray: install it with `pip install ray` (crane's `ray` extra) "
                         "or use --backend local") from None
    started = not ray.is_initialized()
    if started:
        try:
            if address:
                ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
            else:  # workers import what this process imports (a planner of the user's own script)
                path = os.pathsep.join(p for p in sys.path if p)
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         logging_level=logging.WARNING, runtime_env={"env_vars": {"PYTHONPATH": path}})
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = f"the Ray cluster at {address}" if address else "a local Ray"
            raise CraneError(f"cannot start {where} ({e}): check --address or use --backend local") from None
    try:
        actor_cls = ray.remote(num_cpus=1)(_RayWorker)
        actors = [actor_cls.remote(job) for _ in range(min(workers, len(trials)))]
        return _drain_ray(ray, actors, trials, on_result)
    finally:
        if started:
            ray.shutdown()


def _drain_ray(ray: Any, actors: list, trials: Sequence[Trial], on_result: OnResult) -> list[TrialResult]:
    """Keep two calls in flight per actor; collect results as they come."""
    queue = list(reversed(trials))
    inflight: dict[Any, Any] = {}

    def submit(actor: Any) -> None:
        if queue:
            inflight[actor.run.remote(queue.pop())] = actor

    for actor in actors:
        submit(actor)
        submit(actor)
    out: list[TrialResult] = []
    while inflight:
        done, _ = ray.wait(list(inflight), num_returns=1)
        actor = inflight.pop(done[0])
        try:
            out.append(ray.get(done[0]))
        except ray.exceptions.RayTaskError as e:
            cause = e.as_instanceof_cause()
            if isinstance(cause, CraneError):
                raise CraneError(str(cause).splitlines()[-1]) from None
            raise
        except ray.exceptions.RayActorError as e:
            raise CraneError(f"a Ray evaluation worker died ({e}): rerun with --backend local "
                             "--workers 1 to see why") from None
        on_result(out[-1])
        submit(actor)
    return out


# --------------------------------------------------------------------------- artifacts


def results_tables(results: Sequence[TrialResult]) -> tuple[pa.Table, pa.Table]:
    """trials.parquet and paths.parquet as arrow tables, in the order of `results`."""
    schema = TRIALS_SCHEMA
    if results and all(SHIELD_FIELD.name in r.row for r in results):
        schema = schema.append(SHIELD_FIELD)
    rows = {f.name: [r.row[f.name] for r in results] for f in schema}
    trials = pa.Table.from_pydict(rows, schema=schema)
    cols: dict[str, list[np.ndarray]] = {f.name: [] for f in PATHS_SCHEMA}
    for r in results:
        n = len(r.path["step"])
        for key in ("trial", "world_id", "task_id", "repeat"):
            cols[key].append(np.full(n, r.row[key]))
        for key, values in r.path.items():
            cols[key].append(np.asarray(values))
    arrays = [pa.array(np.concatenate(cols[f.name]) if cols[f.name] else [], type=f.type)
              for f in PATHS_SCHEMA]
    return trials, pa.Table.from_arrays(arrays, schema=PATHS_SCHEMA)


def summarise(trials: pa.Table, paths: pa.Table | None = None) -> dict[str, Any]:
    """Success rate, outcome counts and means: what `crane eval` prints and summary.json records.

    The decision-time p99 is over every decision of every trial (from paths) when given.
    """
    df = trials.to_pandas()
    if paths is not None and paths.num_rows:
        decisions = paths.column("decision_ms").to_numpy(zero_copy_only=False)
        decisions = decisions[~np.isnan(decisions)]
    else:
        decisions = np.array([])
    p99 = float(np.percentile(decisions, 99)) if decisions.size else float(df["decision_ms_p99"].max())
    mean = float(decisions.mean()) if decisions.size else float(df["decision_ms_mean"].mean())
    ok = df[df["success"]]

    def means(frame) -> dict[str, float | None]:
        return {m.name: (float(frame[m.name].mean()) if len(frame) else None) for m in SUMMARISED}

    one_set = df.assign(world_set="")
    lifts = lift_matrix([one_set]) if len(df) else None
    return {
        "trials": int(len(df)),
        "lifts": int(lifts.rates.shape[1]) if lifts is not None else 0,
        # The interval to quote: bootstrap over lifts, the independent unit (evaluation/stats.py).
        "lift_ci95": list(bootstrap_interval(lifts)) if lifts is not None else [0.0, 1.0],
        "lifts_all_alike": agreement(one_set) if len(df) else None,
        "successes": int(df["success"].sum()),
        "success_rate": float(df["success"].mean()) if len(df) else 0.0,
        "outcomes": {o: int((df["outcome"] == o).sum()) for o in OUTCOMES},
        "mean_over_successes": means(ok),
        "mean_over_all": means(df),
        "decision_ms_mean": mean,  # over every decision, like the p99
        "decision_ms_p99": p99,
        "planning_ms_mean": float(df["planning_ms"].mean()),
        **({"shield_interventions_mean": float(df[SHIELD_FIELD.name].mean())}
           if SHIELD_FIELD.name in df else {}),
        "success_by_world": {str(int(w)): float(g["success"].mean())
                             for w, g in df.groupby("world_id")},
    }


def write_eval(out_dir: str | Path, results: Sequence[TrialResult],
               summary: dict[str, Any]) -> dict[str, Any]:
    """Write trials.parquet, paths.parquet and summary.json into out_dir, all or nothing."""
    trials, paths = results_tables(results)
    summary = dict(summary)
    summary["results"] = summarise(trials, paths)
    with atomic_dir(out_dir) as tmp:
        pq.write_table(trials, tmp / TRIALS_FILE, compression="zstd")
        pq.write_table(paths, tmp / PATHS_FILE, compression="zstd")
        summary["files"] = {name: sha256_file(tmp / name) for name in (TRIALS_FILE, PATHS_FILE)}
        (tmp / SUMMARY_FILE).write_text(json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n")
    return summary


# --------------------------------------------------------------------------- the whole stage


@dataclass(frozen=True)
class EvalRequest:
    """One `crane eval`: which planner, on which worlds, how many trials, run where."""

    factory: PlannerFactory
    worlds: Path
    out_dir: Path  # runs/NAME/eval
    run_dir: Path  # runs/NAME
    seed: int = 0
    trials: int | None = None  # None: the whole protocol
    repeats: int = REPEATS  # protocol repeats per lift
    workers: int = 1
    backend: str = "local"
    address: str | None = None
    lidar_noise: float = 0.0
    command: str = ""


@dataclass
class EvalPlan:
    """What an EvalRequest resolves to before any trial runs (the command shows it)."""

    request: EvalRequest
    trials: list[Trial]
    protocol_size: int
    per_repeat: int
    planner: Planner
    env_config: EnvConfig
    world_digest: str


def natural_key(path: Path) -> list:
    """Sort key that orders seed-2 before seed-10."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def find_world_sets(root: str | Path) -> list[Path]:
    """The world sets (folders holding a manifest.json) under a suite folder, sorted by path."""
    from ..world.storage import MANIFEST_FILE

    root = Path(root)
    if not root.is_dir():
        raise CraneError(f"no suite at {root}: give a folder of world sets written by `crane gen-worlds`")
    sets = sorted((p.parent for p in root.rglob(MANIFEST_FILE)), key=natural_key)
    if not sets:
        raise CraneError(f"{root} holds no world set (no manifest.json under it): write them with "
                         "`crane gen-worlds --splits test --seed S --out ROOT/seed-S`")
    return sets


def _identity(plan: "EvalPlan") -> dict[str, Any]:
    """What makes two evaluations the same one: the same inputs give the same trials."""
    req = plan.request
    inputs = {name: sha256_file(req.run_dir / name)
              for name in POLICY_INPUTS if (req.run_dir / name).is_file()}
    return {"policy": plan.planner.name, "inputs": inputs,
            "config_digest": config_digest(getattr(plan.planner, "config", {}) or {}),
            "worlds": plan.world_digest,
            "trials": len(plan.trials), "seed": req.seed, "repeats": req.repeats,
            "lidar_noise": req.lidar_noise,
            "shield_margin": getattr(getattr(plan.planner, "shield", None), "margin", None)}


def _identity_of_summary(summary: dict[str, Any]) -> dict[str, Any]:
    proto, pol = summary.get("protocol") or {}, summary.get("policy") or {}
    return {"policy": pol.get("name"), "inputs": pol.get("inputs") or {},
            "config_digest": pol.get("config_digest"),
            "worlds": (proto.get("worlds") or {}).get("digest"), "trials": proto.get("trials"),
            "seed": proto.get("seed"), "repeats": proto.get("repeats"),
            "lidar_noise": proto.get("lidar_noise"), "shield_margin": pol.get("shield_margin")}


def check_replace(plan: "EvalPlan", force: bool) -> None:
    """Refuse to replace an evaluation made from other inputs unless --force: it may be the only
    record of a policy that is gone, and compare reads it."""
    out = plan.request.out_dir
    recover_dir(out)
    if force or not out.exists():
        return
    old = json_object_or_none(out / SUMMARY_FILE)
    if old is None:
        raise CraneError(f"{out} exists but holds no readable evaluation: move it away or pass --force")
    new, was = _identity(plan), _identity_of_summary(old)
    diff = [k for k in new if new[k] != was.get(k)]
    if diff:
        raise CraneError(f"{out} holds an evaluation made from other inputs ({', '.join(diff)} differ): "
                         "pass --force to replace it, or copy the run folder and evaluate the copy")


def prepare(request: EvalRequest) -> EvalPlan:
    """Check every input and build the trial list, so a bad option fails before any work."""
    from ..world.storage import load_set
    from .protocol import build_protocol, select_trials, trials_per_repeat

    if request.backend not in BACKENDS:
        raise CraneError(f"--backend must be one of {', '.join(BACKENDS)} (got {request.backend!r})")
    if request.workers < 1:
        raise CraneError(f"--workers must be at least 1 (got {request.workers})")
    cores = os.cpu_count() or 1
    if request.backend == "local" and request.workers > MAX_WORKERS_PER_CORE * cores:
        raise CraneError(f"--workers {request.workers} is more than {MAX_WORKERS_PER_CORE} per CPU core of "
                         f"this machine ({cores} cores): pass --workers {cores}")
    if request.repeats > MAX_REPEATS:
        raise CraneError(f"--repeats {request.repeats} is more than the {MAX_REPEATS} a protocol may have")
    if not math.isfinite(request.lidar_noise) or request.lidar_noise < 0:
        raise CraneError(f"--lidar-noise must be a non-negative standard deviation in metres "
                         f"(got {request.lidar_noise})")
    ws = load_set(request.worlds)
    if len(ws.tasks) * request.repeats > MAX_TRIALS:
        raise CraneError(f"{len(ws.tasks)} lifts x --repeats {request.repeats} is more than the {MAX_TRIALS} "
                         "trials an evaluation may hold: lower --repeats")
    protocol = build_protocol(ws, request.seed, request.repeats)
    trials = select_trials(protocol, request.trials)
    planner = request.factory()
    return EvalPlan(request, trials, len(protocol), trials_per_repeat(protocol), planner,
                    eval_env_config(planner, request.lidar_noise), ws.digest)


def execute(plan: EvalPlan, on_result: OnResult | None = None) -> dict[str, Any]:
    """Run the plan's trials and write runs/NAME/eval; returns summary.json's content."""
    req = plan.request
    job = EvalJob(req.factory, str(req.worlds), req.lidar_noise)
    t0 = time.perf_counter()
    results = run_trials(job, plan.trials, req.workers, req.backend, req.address, on_result,
                         planner=plan.planner)
    wall = time.perf_counter() - t0
    return write_eval(req.out_dir, results, _summary_header(plan, wall))


def _summary_header(plan: EvalPlan, wall_s: float) -> dict[str, Any]:
    req, planner, cfg = plan.request, plan.planner, plan.env_config
    conf = getattr(planner, "config", {}) or {}
    inputs = {name: sha256_file(req.run_dir / name)
              for name in POLICY_INPUTS if (req.run_dir / name).is_file()}
    return {
        "created_by": req.command,
        "package_version": __version__,
        "protocol": {
            "trials": len(plan.trials),
            "protocol_trials": plan.protocol_size,
            "trials_per_repeat": plan.per_repeat,
            "repeats": req.repeats,
            "order": "repeat-major",
            "seed": req.seed,
            "lidar_noise": req.lidar_noise,
            "max_steps": cfg.max_steps,
            "safety_distance": cfg.safety_distance,
            "goal_tolerance": cfg.reward.goal_tolerance,
            "worlds": {"path": str(req.worlds), "digest": plan.world_digest},
        },
        "policy": {
            "name": planner.name,
            "action_mode": planner.action_mode,
            "run": str(req.run_dir),
            "config_digest": config_digest(conf),
            "shield_margin": getattr(getattr(planner, "shield", None), "margin", None),
            # How a learned planner picks its action (LearnedPlanner.decision); None where a planner
            # does not say.
            "decision": getattr(planner, "decision", None),
            "config": conf,
            "inputs": inputs,
        },
        "env": to_dict(cfg),
        "execution": {"backend": req.backend, "workers": req.workers, "wall_s": round(wall_s, 3)},
    }
