"""`crane eval`: protocol order and seeds, determinism across runs, workers and backends, the grid
reference planner, and clean failures. Scripted planners stand in for learned policies."""

from __future__ import annotations

import json
import sys
import types
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.errors import CraneError
from cranecli.evaluation.grid_planner import GridPlanner, build_lattice, free_mask, obstacle_boxes
from cranecli.evaluation.planner import Planner
from cranecli.evaluation.protocol import (REPEATS, Trial, build_protocol, select_trials,
                                          trial_randomness, trials_per_repeat)
from cranecli.evaluation.runner import (TIMING_COLUMNS, EvalJob, EvalRequest, PolicyFactory,
                                        execute, prepare, results_tables, run_episode, run_trials)
from cranecli.world.config import EnvConfig
from cranecli.world.env import TowerCraneEnv
from cranecli.world.tasks import StoredTasks
from cranecli.world.geometry import box_box_distance
from cranecli.world.kinematics import load_centre
from cranecli.world.model import Task, World
from cranecli.world.storage import load_set

from planners import GreedyPlanner


runner = CliRunner()


# --------------------------------------------------------------------------- scripted planners


class RandomPlanner:
    """Random hybrid actions, reseeded from the start state so an episode is reproducible."""

    name = "random"
    action_mode = "hybrid"
    config = {"kind": "random"}

    def reset(self, env, obs) -> None:
        self.rng = np.random.default_rng(zlib.crc32(obs["achieved_goal"].tobytes()))

    def act(self, obs):
        return int(self.rng.integers(3)), self.rng.uniform(-1, 1, 3).astype(np.float32)


class Recorder:
    """Wraps a planner and records what each episode looked like before the planner acted."""

    def __init__(self, inner):
        self.inner, self.name, self.action_mode = inner, inner.name, inner.action_mode
        self.config = {}
        self.seen = []

    def reset(self, env, obs) -> None:
        self.seen.append((env.world.world_id, env.task.task_id, env.world.phases.copy(),
                          obs["observation"].copy()))
        self.inner.reset(env, obs)

    def act(self, obs):
        return self.inner.act(obs)


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def worlds(tmp_path_factory) -> Path:
    """The tiny test set: 2 worlds x 3 tasks, so the protocol has 60 trials."""
    out = tmp_path_factory.mktemp("evalworlds")
    res = runner.invoke(app, ["gen-worlds", "--out", str(out), "--seed", "3", "--train", "1",
                              "--test", "2", "--tasks", "3"])
    assert res.exit_code == 0, res.output
    return out / "test"


def keyed(table) -> pd.DataFrame:
    return table.to_pandas().drop(columns=[c for c in TIMING_COLUMNS if c in table.column_names])


def run_greedy(worlds: Path, n: int, **kw) -> list:
    trials = select_trials(build_protocol(load_set(worlds)), n)
    return run_trials(EvalJob(GreedyPlanner, str(worlds)), trials, **kw)


# --------------------------------------------------------------------------- protocol


def test_protocol_is_repeat_major_and_prefixes_are_stable(worlds):
    ws = load_set(worlds)
    proto = build_protocol(ws)
    assert len(proto) == 2 * 3 * REPEATS and trials_per_repeat(proto) == 6
    assert [t.index for t in proto] == list(range(60))
    first = proto[:6]
    assert {t.repeat for t in first} == {0}
    assert [(t.world_id, t.task_id) for t in first] == [(w, k) for w in ws.world_ids for k in range(3)]
    assert [t.repeat for t in proto] == sorted(t.repeat for t in proto)
    assert len({(t.world_id, t.task_id, t.repeat) for t in proto}) == 60
    assert select_trials(proto, 13) == proto[:13]
    assert select_trials(proto, None) == proto
    assert build_protocol(ws) == proto  # deterministic


def test_trial_seeds_depend_only_on_the_trial_key(worlds):
    ws = load_set(worlds)
    proto = build_protocol(ws, seed=5)
    t = proto[17]
    n = ws.world(t.world_id).n_obstacles
    assert trial_randomness(5, t.world_id, t.task_id, t.repeat, n) == (t.env_seed, t.phases)
    # the repeats of one lift differ in phases and seed; another protocol seed changes everything
    same_lift = [u for u in proto if (u.world_id, u.task_id) == (t.world_id, t.task_id)]
    assert len({u.env_seed for u in same_lift}) == REPEATS
    assert len({u.phases for u in same_lift}) == REPEATS
    other = build_protocol(ws, seed=6)
    assert all(a.env_seed != b.env_seed for a, b in zip(proto, other))


def test_bad_trial_counts_are_clear_errors(worlds):
    proto = build_protocol(load_set(worlds))
    for bad in (0, -3):
        with pytest.raises(CraneError, match="positive"):
            select_trials(proto, bad)
    with pytest.raises(CraneError, match="more than the 60 trials"):
        select_trials(proto, 61)


def test_every_method_meets_the_same_situations(worlds):
    """Same phases and the same (noisy) first scan for two different planners: a paired design."""
    noisy = str(worlds)
    trials = select_trials(build_protocol(load_set(worlds)), 8)
    recs = [Recorder(GreedyPlanner()), Recorder(RandomPlanner())]
    for rec in recs:
        run_trials(EvalJob(lambda: rec, noisy, lidar_noise=0.05), trials, planner=rec)
    seen = [r.seen[1:] for r in recs]  # the first reset is the runner's untimed warm-up
    assert [(w, k) for w, k, _, _ in seen[0]] == [(t.world_id, t.task_id) for t in trials]
    for a, b in zip(*seen):
        assert a[:2] == b[:2]
        np.testing.assert_array_equal(a[2], b[2])
        np.testing.assert_array_equal(a[3], b[3])
    # ...and the noise really differs between repeats of one lift
    rep = {(w, k): obs for w, k, _, obs in seen[0][:6]}
    assert all(not np.array_equal(rep[(w, k)], obs) for w, k, _, obs in seen[0][6:8])


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_trials_and_worker_counts_agree(worlds):
    one = results_tables(run_greedy(worlds, 10, workers=1))
    again = results_tables(run_greedy(worlds, 10, workers=1))
    two = results_tables(run_greedy(worlds, 10, workers=2))
    pd.testing.assert_frame_equal(keyed(one[0]), keyed(again[0]))
    pd.testing.assert_frame_equal(keyed(one[0]), keyed(two[0]))
    pd.testing.assert_frame_equal(keyed(one[1]), keyed(two[1]))  # every step of every path
    assert one[0].column("trial").to_pylist() == list(range(10))


def test_local_and_ray_backends_agree(worlds):
    pytest.importorskip("ray")
    local = results_tables(run_greedy(worlds, 6, workers=1))
    ray_ = results_tables(run_greedy(worlds, 6, workers=2, backend="ray"))
    pd.testing.assert_frame_equal(keyed(local[0]), keyed(ray_[0]))
    pd.testing.assert_frame_equal(keyed(local[1]), keyed(ray_[1]))
    assert untimed_parquet(local[0]) == untimed_parquet(ray_[0])  # byte-identical files


def untimed_parquet(table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table.drop_columns([c for c in TIMING_COLUMNS if c in table.column_names]), sink)
    return sink.getvalue().to_pybytes()


# --------------------------------------------------------------------------- the grid planner


def test_grid_free_space_matches_the_analytic_box_distance(worlds):
    ws = load_set(worlds)
    world, task = ws.worlds[0], ws.tasks[0]
    crane = EnvConfig().crane
    lat = build_lattice(task.start, task.goal, crane, 0.5, 0.2)
    c, h = obstacle_boxes(world, 0.25)
    free = free_mask(lat, crane, c, h, clearance=0.7)
    rng = np.random.default_rng(0)
    idx = tuple(rng.integers(0, n, 3000) for n in lat.shape)
    joints = np.stack([lat.coords[a][idx[a]] for a in range(3)], axis=-1)
    d = box_box_distance(load_centre(joints, crane)[:, None], np.asarray(crane.load_half_extents),
                         c[None], h[None]).min(axis=1)
    np.testing.assert_array_equal(free[idx], d >= 0.7)
    assert 0.3 < free.mean() < 1.0


def test_grid_planner_solves_an_easy_lift_over_a_wall(wall_world):
    # The wall stands across x = 19..21 (6 m high); the truck's corridor ends at x = 11.25.
    task = Task(0, 0, np.array([0.0, 14.0, 1.0]), np.array([0.0, 28.0, 1.0]))
    env = TowerCraneEnv(StoredTasks([wall_world], [task]))
    trial = Trial(0, 0, 0, 0, env_seed=1, phases=(0.0, 0.3))
    planner = GridPlanner()
    res = run_episode(env, planner, trial)
    assert res.row["outcome"] == "reached"
    assert planner.last.status == "swept" and planner.last.planning_ms < 3000
    assert res.row["min_clearance"] >= 0.5 + 0.1 - 1e-6
    assert res.row["path_length"] < 14 + 2 * 6 + 3  # over the 6 m wall and down again
    assert res.row["switches"] <= 3
    assert res.path["h"].max() > 6.0 + 0.5
    space = env.action_space
    assert all(space.contains(a) for a in planner.last.actions)
    speeds = np.array([abs(x[k]) for k, x in planner.last.actions])
    assert (speeds >= env.cfg.speed_floor).all() and (speeds <= 1.0).all()
    env.close()


def test_grid_planner_never_collides_on_static_worlds(worlds):
    ws = load_set(worlds)
    static = [_static_only(w) for w in ws.worlds]
    env = TowerCraneEnv(StoredTasks(static, ws.tasks))
    planner = GridPlanner()
    for trial in build_protocol(ws)[:6]:
        res = run_episode(env, planner, trial)
        assert res.row["outcome"] == "reached", (trial, planner.last.status)
        assert res.row["min_clearance"] >= 0.5
    env.close()


def _static_only(w: World) -> World:
    """The world with its trucks parked at the middle of their lines."""
    z = np.zeros(w.n_obstacles)
    return World(w.world_id, w.centres, w.half_extents, np.zeros(w.n_obstacles, bool),
                 np.zeros_like(w.directions), z, z.copy(), z.copy())


# --------------------------------------------------------------------------- the command


def test_grid_eval_command_writes_the_artifacts(worlds, tmp_path):
    run = tmp_path / "runs" / "grid"
    res = runner.invoke(app, ["eval", "--planner", "grid", "--worlds", str(worlds), "--trials", "6",
                              "--workers", "1", "--run-name", str(run)])
    assert res.exit_code == 0, res.output
    trials = pq.read_table(run / "eval" / "trials.parquet").to_pandas()
    assert len(trials) == 6 and set(trials["outcome"]) <= {"reached", "collision", "timeout"}
    assert (trials["outcome"] != "collision").all()  # corridors of the moving obstacles avoided
    assert trials["planning_ms"].notna().all()
    paths = pq.read_table(run / "eval" / "paths.parquet").to_pandas()
    assert len(paths) == int(trials["steps"].sum()) + 6
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert summary["protocol"]["trials"] == 6 and summary["protocol"]["seed"] == 0
    assert summary["protocol"]["worlds"]["digest"] == load_set(worlds).digest
    assert summary["policy"]["name"] == "grid" and summary["policy"]["config_digest"]
    assert summary["results"]["successes"] == int(trials["success"].sum())
    assert not [p for p in (run / "eval").iterdir() if p.name.startswith(".")]


def test_policy_eval_goes_through_load_policy(worlds, tmp_path, monkeypatch):
    run = tmp_path / "runs" / "greedy"
    run.mkdir(parents=True)
    (run / "policy.safetensors").write_bytes(b"weights")
    (run / "config.json").write_text("{}")
    fake = types.ModuleType("cranecli.learn.policy")
    fake.load_policy = lambda run_dir: GreedyPlanner()
    monkeypatch.setitem(sys.modules, "cranecli.learn.policy", fake)
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(worlds), "--trials", "3",
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert summary["policy"]["name"] == "greedy"
    assert set(summary["policy"]["inputs"]) == {"policy.safetensors", "config.json"}


def test_policy_env_is_kept_but_the_protocol_rules_win():
    from dataclasses import replace

    from cranecli.evaluation.runner import eval_env_config
    from cranecli.world.config import to_dict

    trained = replace(EnvConfig(), max_steps=30, speed_floor=0.3, safety_distance=0.1)
    planner = GreedyPlanner()
    planner.config = {"env": to_dict(trained)}
    cfg = eval_env_config(planner, lidar_noise=0.02)
    assert cfg.speed_floor == 0.3  # how the policy moves: its own
    assert (cfg.max_steps, cfg.safety_distance, cfg.lidar.noise_std) == (150, 0.5, 0.02)


def test_a_corrupt_policy_file_is_one_sentence(worlds, tmp_path, monkeypatch):
    run = tmp_path / "runs" / "bad"
    run.mkdir(parents=True)
    (run / "policy.safetensors").write_bytes(b"junk")

    class PolicyFileError(Exception):
        pass

    def load_policy(run_dir):
        raise PolicyFileError(f"policy at {run_dir} is unreadable")

    fake = types.ModuleType("cranecli.learn.policy")
    fake.load_policy, fake.PolicyFileError = load_policy, PolicyFileError
    monkeypatch.setitem(sys.modules, "cranecli.learn.policy", fake)
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(worlds)])
    assert res.exit_code == 1 and "is unreadable" in res.output and "crane train --run" in res.output


@pytest.mark.parametrize("args, message", [
    (["--planner", "grid", "--trials", "0"], "--trials must be a positive"),
    (["--planner", "grid", "--trials", "-5"], "--trials must be a positive"),
    (["--planner", "grid", "--trials", "61"], "more than the 60 trials"),
    (["--planner", "grid", "--workers", "0"], "--workers must be at least 1"),
    (["--planner", "grid", "--backend", "slurm"], "--backend must be one of"),
    (["--planner", "astar"], "unknown planner"),
    ([], "give either --policy"),
])
def test_bad_options_are_one_sentence(worlds, tmp_path, args, message):
    res = runner.invoke(app, ["eval", "--worlds", str(worlds), "--run-name", str(tmp_path / "r"), *args])
    assert res.exit_code == 1
    assert message in res.output and "Traceback" not in res.output


def test_missing_policy_names_the_fix(worlds, tmp_path):
    for run in (tmp_path / "runs" / "nothing", tmp_path):
        res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(worlds)])
        assert res.exit_code == 1
        assert f"no policy at {run}: run `crane train --run {run}` first" in " ".join(res.output.split())
    with pytest.raises(CraneError, match="no policy at"):
        PolicyFactory(str(tmp_path / "x"))()


def test_missing_worlds_names_the_fix(tmp_path):
    res = runner.invoke(app, ["eval", "--planner", "grid", "--worlds", str(tmp_path / "none")])
    assert res.exit_code == 1 and "run `crane gen-worlds` first" in res.output


def test_execute_records_the_protocol(worlds, tmp_path):
    req = EvalRequest(GreedyPlanner, worlds, tmp_path / "eval", tmp_path, seed=4, trials=2)
    summary = execute(prepare(req))
    assert summary["protocol"]["seed"] == 4 and summary["protocol"]["protocol_trials"] == 60
    assert summary["env"]["lidar"]["noise_std"] == 0.0
    assert isinstance(GreedyPlanner(), Planner)
