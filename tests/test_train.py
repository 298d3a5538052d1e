"""`crane train`: smoke runs, artifacts that load back, exact resume, NaN stop, bad inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.config import profile_config
from cranecli.learn.policy import load_agent, load_policy
from cranecli.learn.run_folder import prepare_run
from cranecli.learn.trainer import TrainingDiverged

runner = CliRunner()


def smoke(tiny_set, run: Path, *extra: str):
    return runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                               "--eval-worlds", str(tiny_set / "val"), "--run", str(run), *extra])


def test_smoke_run_writes_artifacts_that_load_back(tiny_set, tmp_path):
    run = tmp_path / "run"
    res = smoke(tiny_set, run)
    assert res.exit_code == 0, res.output
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["profile"] == "smoke" and cfg["seed"] == 0
    assert cfg["train_worlds"]["digest"]
    m = pq.read_table(run / "metrics.parquet").to_pandas()
    assert len(m) == 6 and {"epoch", "episode", "world_id", "task_id", "return", "success", "outcome",
                            "steps", "switches", "critic_loss", "actor_loss", "wall_s"} <= set(m.columns)
    ev = pq.read_table(run / "evals.parquet").to_pandas()
    assert list(ev["epoch"]) == [0, 1] and "eval_success" in ev
    planner = load_policy(run)
    assert planner.name == "hybrid-td3" and planner.action_mode == "hybrid"
    meta = load_file(str(run / "policy.safetensors"))
    assert all(isinstance(v, torch.Tensor) for v in meta.values())
    assert (run / "checkpoints" / "last" / "state.json").exists()


def _weights(agent):
    return {f"{n}.{k}": v.clone() for n, m in agent.modules().items() for k, v in m.state_dict().items()}


def test_resume_after_a_kill_gives_the_same_final_weights(tiny_set, tmp_path):
    cfg = profile_config("smoke")
    full = prepare_run(cfg, tmp_path / "a", tiny_set / "train", tiny_set / "val", False, False, "test")
    full.run()
    want = _weights(full.agent)
    full.close()

    part = prepare_run(cfg, tmp_path / "b", tiny_set / "train", tiny_set / "val", False, False, "test")
    part.run(stop_after_episodes=4)  # "killed" mid-epoch 1: the checkpoint is from episode 3
    part.close()
    resumed = prepare_run(cfg, tmp_path / "b", tiny_set / "train", tiny_set / "val", True, False, "test")
    assert resumed.state.episode == 3 and resumed.epsilon() == full.cfg.epsilon_start + \
        (3 / cfg.epsilon_decay_episodes) * (cfg.epsilon_end - cfg.epsilon_start)
    resumed.run()
    got = _weights(resumed.agent)
    resumed.close()
    assert want.keys() == got.keys()
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=0, atol=0, msg=k)
    a = pq.read_table(tmp_path / "a" / "metrics.parquet").to_pandas().drop(columns=["wall_s", "collect_s", "update_s"])
    b = pq.read_table(tmp_path / "b" / "metrics.parquet").to_pandas().drop(columns=["wall_s", "collect_s", "update_s"])
    assert a.equals(b)


def test_nan_loss_stops_with_a_clear_message_and_keeps_the_last_checkpoint(tiny_set, tmp_path):
    cfg = profile_config("smoke")
    tr = prepare_run(cfg, tmp_path / "r", tiny_set / "train", tiny_set / "val", False, False, "test")
    tr.run(stop_after_episodes=3)  # epoch 0 done: checkpoint at episode 3
    before = (tmp_path / "r" / "checkpoints" / "last" / "state.json").read_text()
    with torch.no_grad():
        for p in tr.agent.q1.parameters():
            p.fill_(float("nan"))
    with pytest.raises(TrainingDiverged, match="diverged"):
        tr.run()
    assert (tmp_path / "r" / "checkpoints" / "last" / "state.json").read_text() == before
    tr.close()


@pytest.mark.parametrize("args, message", [
    (["--algo", "ppo"], "unknown algorithm"),
    (["--her", "sometimes"], "unknown HER strategy"),
    (["--profile", "huge"], "unknown profile"),
    (["--set", "env.reward.nonsense=1"], "unknown setting 'env.reward.nonsense'"),
    (["--set", "epochs=many"], "expected int"),
    (["--set", "env.reward"], "KEY=VALUE"),
    (["--set", "env=1"], "is a group"),
    (["--set", "net.lidar_sectors=16"], "removed"),
    (["--set", "gamma=1.5"], "gamma must lie"),
    (["--device", "tpu"], "device must be"),
])
def test_bad_options_give_one_clear_error(tiny_set, tmp_path, args, message):
    run = tmp_path / "bad"
    res = smoke(tiny_set, run, *args)
    assert res.exit_code != 0
    assert message in res.output and "Traceback" not in res.output
    assert not run.exists()


def test_missing_worlds_and_existing_run_are_clear_errors(tiny_set, tmp_path):
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tmp_path / "nowhere"),
                              "--run", str(tmp_path / "r")])
    assert res.exit_code != 0 and "crane gen-worlds" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "r").exists()
    run = tmp_path / "r2"
    assert smoke(tiny_set, run).exit_code == 0
    res = smoke(tiny_set, run)
    assert res.exit_code != 0 and "--resume" in res.output
    res = smoke(tiny_set, tmp_path / "r3", "--resume")
    assert res.exit_code != 0 and "nothing to resume" in res.output


def test_saved_policy_reproduces_actions(tiny_set, tmp_path):
    run = tmp_path / "run"
    assert smoke(tiny_set, run).exit_code == 0
    a1, _ = load_agent(run)
    a2, _ = load_agent(run)
    rng = np.random.default_rng(0)
    H = a1.cfg.net.history
    win = (rng.random((H, 2048)).astype(np.float32), rng.random((H, 6)).astype(np.float32),
           np.tile([1.0, 20.0, 5.0], (H, 1)).astype(np.float32), np.array([2.0, 30.0, 3.0], np.float32))
    x1, s1 = a1.act(*win, explore=False, rng=rng)
    x2, s2 = a2.act(*win, explore=False, rng=rng)
    np.testing.assert_array_equal(s1, s2)


def test_set_overrides_reach_the_run_config(tiny_set, tmp_path):
    run = tmp_path / "set"
    res = smoke(tiny_set, run, "--set", "env.reward.stall_penalty=0.3", "--set", "her.near_window=5")
    assert res.exit_code == 0, res.output
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert cfg["env"]["reward"]["stall_penalty"] == 0.3 and cfg["her"]["near_window"] == 5
    before = {f: f.read_bytes() for f in run.rglob("*") if f.is_file()}
    res = smoke(tiny_set, run, "--resume", "--set", "her.near_window=6")
    assert res.exit_code != 0 and "her.near_window (6, the run has 5)" in res.output, res.output
    assert "Traceback" not in res.output
    assert {f: f.read_bytes() for f in run.rglob("*") if f.is_file()} == before
    # The command that started the run resumes it: the same --set values are checks, not changes.
    res = smoke(tiny_set, run, "--resume", "--epochs", "3", "--set", "env.reward.stall_penalty=0.3",
                "--set", "her.near_window=5")
    assert res.exit_code == 0, res.output
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert cfg["epochs"] == 3 and cfg["her"]["near_window"] == 5


def test_a_resume_grows_the_budget_only_when_epochs_is_named(tiny_set, tmp_path):
    """A run started with a smaller budget than its profile's (as a run of an older, smaller default is)
    resumes to its own budget under the command that started it; --epochs extends it."""
    run = tmp_path / "short"
    assert smoke(tiny_set, run, "--epochs", "1").exit_code == 0
    res = smoke(tiny_set, run, "--resume")  # the smoke profile has 2 epochs
    assert res.exit_code == 0, res.output
    assert json.loads((run / "config.json").read_text())["config"]["epochs"] == 1
    assert len(pq.read_table(run / "evals.parquet")) == 1
    res = smoke(tiny_set, run, "--resume", "--epochs", "2")
    assert res.exit_code == 0, res.output
    assert json.loads((run / "config.json").read_text())["config"]["epochs"] == 2
    assert len(pq.read_table(run / "evals.parquet")) == 2


@pytest.mark.parametrize("which", ["target", "online"])
def test_policy_file_holds_the_chosen_weights(tiny_set, tmp_path, which):
    """Profiles write the target (Polyak-averaged) networks as the policy; `online` the stepped ones.
    The per-epoch evaluation and best/ hold the same weights as the policy file."""
    run = tmp_path / which
    extra = () if which == "target" else ("--set", "policy_weights=online")
    assert smoke(tiny_set, run, *extra).exit_code == 0
    meta = json.loads((run / "policy.json").read_text())
    assert meta["weights"] == which and meta["config"]["policy_weights"] == which
    saved = load_file(str(run / "policy.safetensors"))
    ckpt = torch.load(run / "checkpoints" / "last" / "agent.pt", weights_only=True)
    for name in ("encoder", "q1", "q2", "actor"):  # the smoke profile's hybrid: its greedy choice reads Q2
        for key in ckpt[f"module.{name}"]:
            want = ckpt[f"module.{name}_t" if which == "target" else f"module.{name}"][key]
            other = ckpt[f"module.{name}" if which == "target" else f"module.{name}_t"][key]
            assert torch.equal(saved[f"{name}.{key}"], want)
            if key.endswith("weight"):
                assert not torch.equal(want, other)  # the two really differ after training
    assert set(load_file(str(run / "best" / "policy.safetensors"))) == set(saved)


def test_a_bfloat16_run_says_so_records_it_and_resumes_only_with_it(tiny_set, tmp_path):
    run = tmp_path / "run"
    res = smoke(tiny_set, run, "--set", "update_precision=bfloat16")
    assert res.exit_code == 0, res.output
    assert "training updates in bfloat16" in res.output
    assert json.loads((run / "config.json").read_text())["config"]["update_precision"] == "bfloat16"
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    res = smoke(tiny_set, run, "--resume", "--epochs", "3", "--set", "update_precision=float32")
    assert res.exit_code != 0 and "update_precision" in res.output and "Traceback" not in res.output
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    plain = smoke(tiny_set, tmp_path / "plain")
    assert plain.exit_code == 0 and "training updates in" not in plain.output


def test_old_configs_read_as_online_weights_and_bad_values_are_refused():
    from cranecli.learn.config import TrainConfig, apply_overrides, validate
    old = profile_config("default").to_dict()
    del old["policy_weights"]  # a config written before the setting existed
    assert TrainConfig.from_dict(old).policy_weights == "online"
    assert {profile_config(p).policy_weights for p in ("smoke", "default", "paper")} == {"target"}
    with pytest.raises(ValueError, match="policy_weights must be one of online, target"):
        validate(apply_overrides(profile_config("default"), ["policy_weights=ema"]))


def test_export_policy_writes_the_checkpoint_weights(tiny_set, tmp_path):
    """scripts/export_policy.py: target weights equal the run's own policy file; online weights
    equal the checkpoint's stepped networks; an existing folder is refused."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "export_policy", Path(__file__).resolve().parents[1] / "scripts" / "export_policy.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    run = tmp_path / "run"
    assert smoke(tiny_set, run).exit_code == 0
    mod.export(run, "target", tmp_path / "t")
    mod.export(run, "online", tmp_path / "o")
    own, target = load_file(str(run / "policy.safetensors")), load_file(str(tmp_path / "t" / "policy.safetensors"))
    assert set(own) == set(target) and all(torch.equal(own[k], target[k]) for k in own)
    online = load_file(str(tmp_path / "o" / "policy.safetensors"))
    ckpt = torch.load(run / "checkpoints" / "last" / "agent.pt", weights_only=True)
    for key, value in online.items():
        name, _, param = key.partition(".")
        assert torch.equal(value, ckpt[f"module.{name}"][param])
    meta = json.loads((tmp_path / "o" / "policy.json").read_text())
    assert meta["weights"] == "online" and meta["config"]["policy_weights"] == "online"
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["config.json", "policy.json", "policy.safetensors"]
    a, _ = load_agent(tmp_path / "o")  # crane's own loader takes it
    with pytest.raises(FileExistsError):
        mod.export(run, "online", tmp_path / "o")


def test_resume_starts_again_a_run_stopped_before_its_first_checkpoint(tiny_set, tmp_path):
    """A run killed in its first epoch holds only config.json: --resume (alone or with --seeds)
    starts it again, where it used to refuse both with and without --resume."""
    first = tmp_path / "first"
    assert smoke(tiny_set, first).exit_code == 0
    for name in ("one", "many-s0"):
        (tmp_path / name).mkdir()
        shutil.copy(first / "config.json", tmp_path / name / "config.json")
    res = smoke(tiny_set, tmp_path / "one", "--resume")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "one" / "checkpoints" / "last" / "state.json").is_file()
    res = smoke(tiny_set, tmp_path / "many", "--seeds", "0", "--resume")
    assert res.exit_code == 0, res.output
    assert "seed 0: resuming" in res.output
    assert (tmp_path / "many-s0" / "policy.safetensors").is_file()
