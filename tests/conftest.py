"""Shared fixtures: small hand-made worlds (no generator needed) and a tiny generated set."""

from __future__ import annotations

import numpy as np
import pytest

from cranecli.world.model import World


def make_world(centres, half_extents, dynamic=None, directions=None, lengths=None, speeds=None,
               phases=None, world_id=0) -> World:
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    n = len(c)
    z = np.zeros(n)
    dyn = np.zeros(n, bool) if dynamic is None else np.asarray(dynamic, bool)
    d = np.zeros((n, 2)) if directions is None else np.asarray(directions, float)
    return World(world_id, c, np.asarray(half_extents, float).reshape(-1, 3), dyn, d,
                 z.copy() if lengths is None else np.asarray(lengths, float),
                 z.copy() if speeds is None else np.asarray(speeds, float),
                 z.copy() if phases is None else np.asarray(phases, float))


@pytest.fixture
def wall_world():
    """One wall across the +x axis at x = 20 (6 m high) and one truck driving along y at x = 10."""
    w = make_world(
        centres=[[20.0, 0.0, 3.0], [10.0, 10.0, 1.75]],
        half_extents=[[1.0, 8.0, 3.0], [1.25, 4.0, 1.75]],
        dynamic=[False, True], directions=[[0, 0], [0, 1]], lengths=[0, 20.0], speeds=[0, 1.0],
        phases=[0, 0.0],
    )
    return w


@pytest.fixture(scope="session")
def tiny_set(tmp_path_factory):
    """A small world set written by the real generator: 3 training and 2 test worlds."""
    from typer.testing import CliRunner

    from cranecli.cli import app

    out = tmp_path_factory.mktemp("worlds")
    res = CliRunner().invoke(app, ["gen-worlds", "--out", str(out), "--seed", "3", "--train", "3",
                                   "--test", "2", "--val", "2", "--tasks", "4"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """Tests are small: one thread is fastest and keeps a 2-core CI machine responsive."""
    import torch

    torch.set_num_threads(1)
    yield
