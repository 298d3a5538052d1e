"""`crane eval --planner module:factory`: any planner meeting the Planner protocol, on the same
protocol, into a run folder compare takes; one sentence for anything else."""

from __future__ import annotations

import textwrap

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cranecli.cli import app

runner = CliRunner()

MODULE = textwrap.dedent('''
    import numpy as np

    class Greedy:
        name = "my-greedy"
        action_mode = "hybrid"
        config = {"kind": "greedy"}

        def reset(self, env, obs):
            self.max_step = np.asarray(env.crane.max_step)

        def act(self, obs):
            rem = (obs["desired_goal"].astype(np.float64) - obs["achieved_goal"]) / self.max_step
            k = int(np.argmax(np.abs(rem)))
            x = np.zeros(3, dtype=np.float32)
            x[k] = np.clip(rem[k], -1.0, 1.0)
            return k, x

    def make():
        return Greedy()

    class NoAct:
        name, action_mode = "half", "hybrid"
        def reset(self, env, obs): pass

    def bad_mode():
        g = Greedy(); g.action_mode = "teleport"; return g

    def broken():
        raise RuntimeError("no model here")

    not_callable = 3
''')


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    (tmp_path / "myplanners.py").write_text(MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_user_planner_is_evaluated_like_any_run(plugin_dir, tiny_set):
    res = runner.invoke(app, ["eval", "--planner", "myplanners:make", "--worlds", str(tiny_set / "test"),
                              "--trials", "4", "--workers", "2"])
    assert res.exit_code == 0, res.output
    trials = pd.read_parquet(plugin_dir / "runs" / "make" / "eval" / "trials.parquet")
    assert len(trials) == 4 and trials["success"].any()
    res = runner.invoke(app, ["compare", str(plugin_dir / "runs" / "make"), "--out", str(plugin_dir / "rep")])
    assert res.exit_code == 0, res.output
    assert "my-greedy" in (plugin_dir / "rep" / "table.md").read_text()


@pytest.mark.parametrize("spec, words", [
    ("myplanners:NoAct", "lacks act"),
    ("myplanners:bad_mode", "action_mode 'teleport'"),
    ("myplanners:broken", "no model here"),
    ("myplanners:not_callable", "no callable"),
    ("myplanners:missing", "no callable"),
    ("nosuchmodule:make", "cannot import"),
    ("myplanners:", "module:factory"),
    ("astar", "unknown planner"),
])
def test_bad_planners_get_one_sentence(plugin_dir, tiny_set, spec, words):
    res = runner.invoke(app, ["eval", "--planner", spec, "--worlds", str(tiny_set / "test"), "--trials", "2"])
    assert res.exit_code == 1 and words in res.output and "Traceback" not in res.output
    assert not (plugin_dir / "runs").exists()


def test_the_hold_example_is_the_plain_policy_at_margin_zero_and_holds_at_a_large_one():
    """examples/hold_planner.py on the committed hybrid reference, a real lift of the test worlds."""
    from cranecli.learn.policy import load_policy
    from cranecli.world.env import TowerCraneEnv
    from examples.hold_planner import HoldPlanner

    run = "runs/reference/hybrid-td3-s0"
    env = TowerCraneEnv("data/worlds/test", action_mode="hybrid")  # the set's stored lifts
    try:
        ops = {}
        for name, planner in (("plain", load_policy(run)), ("zero", HoldPlanner(run, 0.0)),
                              ("large", HoldPlanner(run, 1e9))):
            obs, _ = env.reset(seed=3, options={"world_id": 20, "task_id": 0})
            planner.reset(env, obs)
            ops[name] = []
            for _ in range(12):
                k, x = planner.act(obs)
                ops[name].append((int(k), np.asarray(x).round(6).tolist()))
                obs, _, term, trunc, _ = env.step((k, x))
                if term or trunc:
                    break
        assert ops["zero"] == ops["plain"]
        assert len({k for k, _ in ops["large"]}) == 1
    finally:
        env.close()


@pytest.mark.parametrize("factory, variable", [("examples.hold_planner", "CRANE_HOLD_LANDING"),
                                               ("examples.ensemble_planner", "CRANE_ENSEMBLE_LANDING")])
def test_the_examples_refuse_an_on_off_variable_that_is_neither(monkeypatch, factory, variable):
    import importlib

    monkeypatch.setenv("CRANE_HOLD_POLICY", "runs/reference/hybrid-td3-s0")
    monkeypatch.setenv("CRANE_ENSEMBLE_POLICIES", "runs/reference/hybrid-td3-s0,runs/reference/hybrid-td3-s1")
    monkeypatch.setenv(variable, "yes")
    with pytest.raises(RuntimeError, match=f"{variable} is 'yes': set it to 1 or 0"):
        importlib.import_module(factory).planner()


def _lift_decisions(planner, env, lift=(20, 0), steps=12):
    obs, _ = env.reset(seed=3, options={"world_id": lift[0], "task_id": lift[1]})
    planner.reset(env, obs)
    out = []
    for _ in range(steps):
        k, x = planner.act(obs)
        out.append((int(k), np.asarray(x).round(6).tolist()))
        obs, _, term, trunc, _ = env.step((k, x))
        if term or trunc:
            break
    return out


def test_the_ensemble_example_of_one_policy_twice_is_that_policy():
    """examples/ensemble_planner.py: a policy with itself scores every proposal as the policy does,
    plain and behind the shield."""
    from cranecli.learn.policy import load_policy
    from cranecli.world.env import TowerCraneEnv
    from examples.ensemble_planner import EnsemblePlanner

    run = "runs/reference/hybrid-td3-s0"
    env = TowerCraneEnv("data/worlds/test", action_mode="hybrid")
    try:
        plain = _lift_decisions(load_policy(run), env)
        # a lift on which the shield overrules the policy twice within its first 20 steps
        shield = load_policy(run, shield_margin=0.5)
        shielded = _lift_decisions(shield, env, lift=(20, 2), steps=20)
        assert shield.interventions == 2
        for rule in ("mean", "min"):
            ens = EnsemblePlanner([run, run], rule)
            assert _lift_decisions(ens, env) == plain
            assert ens.decision == (
                f"the best {rule} over 2 members' greedy values (argmax_k min(Q1_k, Q2_k) at the actor's "
                "speeds) of each member's proposals")
            ens = EnsemblePlanner([run, run], rule, shield_margin=0.5)
            assert _lift_decisions(ens, env, lift=(20, 2), steps=20) == shielded and ens.interventions == 2
    finally:
        env.close()


def test_the_ensemble_picks_the_best_worst_score_over_members_and_proposals():
    """Against a direct computation: every member's greedy value on every member's speeds, min over members."""
    import torch

    from cranecli.world.env import TowerCraneEnv
    from examples.ensemble_planner import EnsemblePlanner

    runs = [f"runs/reference/hybrid-td3-s{s}" for s in (0, 1, 2)]
    planner = EnsemblePlanner(runs, "min")
    env = TowerCraneEnv("data/worlds/test", action_mode="hybrid")
    try:
        obs, _ = env.reset(seed=5, options={"world_id": 21, "task_id": 1})
        planner.reset(env, obs)
        for _ in range(6):
            k, x = planner.act(obs)
            window = planner.history.window()
            with torch.inference_mode():
                hs, props = [], []
                for a in planner.members:
                    h = a.encoder(*a.inputs.tensors(*(w[None] for w in window)))
                    hs.append(h)
                    props.append(a.speed_map(a.actor(h))[0])
                best = None
                for p, xp in enumerate(props):
                    for op in range(3):
                        worst = min(float(a.decision_q(h, xp[None])[0, op]) for a, h in zip(planner.members, hs))
                        if best is None or worst > best[0]:
                            best = (worst, op, p)
            assert k == best[1]
            np.testing.assert_allclose(x, props[best[2]].numpy(), atol=1e-6)
            obs, _, term, trunc, _ = env.step((k, x))
            if term or trunc:
                break
    finally:
        env.close()


@pytest.mark.parametrize("runs, rule, words", [
    (["runs/reference/hybrid-td3-s0"], "min", "at least two"),
    (["runs/reference/hybrid-td3-s0", "runs/reference/td3-s0"], "min", "for hybrid ones"),
    (["runs/reference/hybrid-td3-s0", "runs/reference/hybrid-td3-s1"], "max", "not one of"),
])
def test_the_ensemble_refuses_what_it_cannot_combine(runs, rule, words):
    from examples.ensemble_planner import EnsemblePlanner

    with pytest.raises(ValueError, match=words):
        EnsemblePlanner(runs, rule)
