"""TrainConfig.policy_members: a run's policy as one ensemble of its last epochs' policies."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.config import apply_overrides, profile_config, validate
from cranecli.learn.ensemble import EnsemblePlanner
from cranecli.learn.policy import PolicyFileError, load_agent, load_policy
from cranecli.learn.run_folder import prepare_run
from cranecli.world.env import TowerCraneEnv

runner = CliRunner()


def _train(tiny_set, run: Path, epochs: int, members: int, stop_after: int | None = None, resume: bool = False):
    cfg = replace(profile_config("smoke"), epochs=epochs, policy_members=members)
    tr = prepare_run(cfg, run, tiny_set / "train", tiny_set / "val", resume, False, "test")
    tr.run(**({} if stop_after is None else {"stop_after_episodes": stop_after}))
    tr.close()
    return cfg


@pytest.fixture(scope="module")
def member_run(tiny_set, tmp_path_factory):
    run = tmp_path_factory.mktemp("members") / "run"
    _train(tiny_set, run, epochs=4, members=3)
    return run


def _state(agent):
    return {f"{n}.{k}": v for n, m in agent.policy_modules().items() for k, v in m.state_dict().items()}


def test_the_run_keeps_the_last_n_epochs_and_its_policy_names_them(member_run):
    assert sorted(p.name for p in (member_run / "members").iterdir()) == ["e001", "e002", "e003"]
    meta = json.loads((member_run / "policy.json").read_text())
    assert meta["final"] is True and meta["members"] == ["members/e001", "members/e002", "members/e003"]
    # the last member is the run's own last policy
    last, _ = load_agent(member_run / "members" / "e003")
    own, _ = load_agent(member_run)
    for k, v in _state(own).items():
        torch.testing.assert_close(_state(last)[k], v, rtol=0, atol=0)


def test_load_policy_gives_the_min_ensemble_of_the_member_folders(member_run, tiny_set):
    planner = load_policy(member_run)
    assert isinstance(planner, EnsemblePlanner) and planner.rule == "min" and len(planner.members) == 3
    assert planner.decision.startswith("the best min over 3 members' greedy values")
    for got, folder in zip(planner.members, ("e001", "e002", "e003")):
        want, _ = load_agent(member_run / "members" / folder)
        for k, v in _state(want).items():
            torch.testing.assert_close(_state(got)[k], v, rtol=0, atol=0)
    # its decisions are those of the ensemble built from the member folders by hand
    by_hand = EnsemblePlanner([member_run / "members" / f for f in ("e001", "e002", "e003")], "min")
    env = TowerCraneEnv(str(tiny_set / "val"), config=planner.agent.cfg.env, action_mode="hybrid")
    try:
        obs, _ = env.reset(seed=3)
        planner.reset(env, obs)
        by_hand.reset(env, obs)
        for _ in range(8):
            k, x = planner.act(obs)
            k2, x2 = by_hand.act(obs)
            assert k == k2
            np.testing.assert_array_equal(x, x2)
            obs, _, term, trunc, _ = env.step((k, x))
            if term or trunc:
                break
    finally:
        env.close()


def test_a_resumed_run_keeps_the_same_members(tiny_set, member_run, tmp_path):
    run = tmp_path / "run"
    _train(tiny_set, run, epochs=4, members=3, stop_after=7)  # stopped in epoch 2
    assert sorted(p.name for p in (run / "members").iterdir()) == ["e000", "e001"]
    _train(tiny_set, run, epochs=4, members=3, resume=True)
    assert sorted(p.name for p in (run / "members").iterdir()) == ["e001", "e002", "e003"]
    for folder in ("e001", "e002", "e003"):
        a, _ = load_agent(run / "members" / folder)
        b, _ = load_agent(member_run / "members" / folder)
        for k, v in _state(b).items():
            torch.testing.assert_close(_state(a)[k], v, rtol=0, atol=0, msg=f"{folder} {k}")


def test_one_member_is_the_plain_policy(tiny_set, tmp_path):
    run = tmp_path / "run"
    _train(tiny_set, run, epochs=2, members=1)
    assert not (run / "members").exists()
    assert "members" not in json.loads((run / "policy.json").read_text())
    assert not isinstance(load_policy(run), EnsemblePlanner)


def test_the_default_hybrid_keeps_its_last_nine_epochs_and_nothing_else_does():
    assert profile_config("default").policy_members == 9
    assert profile_config("default").epochs == 44
    for algo in ("td3", "dueling-dqn"):
        cfg = profile_config("default", algo=algo)
        assert cfg.policy_members == 1
        validate(cfg)  # the baselines' default stays valid: no ensemble forced on them
    assert {profile_config(p).policy_members for p in ("smoke", "paper")} == {1}
    # a setting wins over the profile's choice, both ways
    assert profile_config("default", policy_members=1).policy_members == 1
    assert apply_overrides(profile_config("default"), ["policy_members=1"]).policy_members == 1
    assert apply_overrides(profile_config("smoke"), ["policy_members=2"]).policy_members == 2


def test_members_are_refused_for_agents_without_twin_critics():
    with pytest.raises(ValueError, match="policy_members above 1 .* is for hybrid-td3"):
        validate(replace(profile_config("smoke", algo="td3"), policy_members=3))


@pytest.mark.parametrize("members, words", [
    (["members/e001"], "expected two or more folders under its members/"),
    (["members/e001", "../../elsewhere"], "expected two or more folders under its members/"),
    ("members/e001", "expected two or more folders under its members/"),
    (["members/e001", "members/e009"], "no policy at"),
])
def test_a_policy_naming_bad_members_is_one_sentence(member_run, tiny_set, tmp_path, members, words):
    run = tmp_path / "copy"
    shutil.copytree(member_run, run)
    meta = json.loads((run / "policy.json").read_text())
    (run / "policy.json").write_text(json.dumps({**meta, "members": members}))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(PolicyFileError, match=words):
        load_policy(run)
    res = runner.invoke(app, ["eval", "--policy", str(run), "--worlds", str(tiny_set / "test"), "--trials", "1"])
    assert res.exit_code != 0 and "Traceback" not in res.output and words in " ".join(res.output.split())
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
