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

    run = "runs/reference/hybrid-td3"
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
