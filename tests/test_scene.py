"""The pybullet lidar and clearance against closed-form ray-box / box-box geometry (the oracle)."""

from __future__ import annotations


import numpy as np
from hypothesis import given, settings, strategies as st

from cranecli.world.config import EnvConfig, LidarConfig
from cranecli.world.geometry import box_box_distance, ray_box_distance
from cranecli.world.kinematics import lidar_origin, load_centre
from cranecli.world.lidar import ray_directions
from cranecli.world.scene import Scene

from conftest import make_world

CFG = EnvConfig()


def random_scene(seed: int, n: int = 10):
    rng = np.random.default_rng(seed)
    h = np.c_[rng.uniform(0.5, 5, n), rng.uniform(0.5, 5, n), rng.uniform(1, 12, n)]
    c = np.c_[rng.uniform(-25, 25, n), rng.uniform(0, 40, n), h[:, 2]]
    dyn = rng.random(n) < 0.4
    ang = rng.uniform(0, 2 * np.pi, n)
    world = make_world(c, h, dyn, np.c_[np.cos(ang), np.sin(ang)], np.where(dyn, rng.uniform(5, 20, n), 0),
                       np.where(dyn, rng.uniform(0.3, 1.0, n), 0), rng.random(n))
    joints = np.array([rng.uniform(0, np.pi), rng.uniform(2, 40), rng.uniform(0, 20)])
    return world, joints, int(rng.integers(0, 60))


def oracle_scan(world, joints, step, cfg=CFG, inflate=0.0):
    o = lidar_origin(joints, cfg.crane, cfg.lidar.mount_height)
    dirs = ray_directions(cfg.lidar)
    start = o + dirs * cfg.lidar.min_range
    t = ray_box_distance(start, dirs, world.centres_at(step), world.half_extents + inflate) + cfg.lidar.min_range
    return np.minimum(t, cfg.lidar.max_range).reshape(cfg.lidar.rows, cfg.lidar.columns)


def test_ray_fan_geometry():
    d = ray_directions(LidarConfig())
    assert d.shape == (128 * 16, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    el = np.arcsin(d[:, 2])
    np.testing.assert_allclose([el.min(), el.max()], [-0.8, 0.0])  # the default fan looks down


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_lidar_matches_analytic_ray_box(seed):
    world, joints, step = random_scene(seed)
    scene = Scene(world, CFG)
    try:
        scene.set_step(step)
        scene.set_load(joints)
        got = scene.scan(joints)
    finally:
        scene.close()
    # Bullet's mesh test has ~0.1 mm of edge tolerance: a ray grazing an edge may hit or miss.
    # Boxes shrunk and grown by 1 mm bracket every exact answer, so the scan must lie between them.
    long_ = oracle_scan(world, joints, step, CFG, inflate=-1e-3)
    short = oracle_scan(world, joints, step, CFG, inflate=1e-3)
    # A ray that starts inside a box (origin within min_range of it): Bullet reports the exit face,
    # the oracle 0. The env never gets there (the load keeps 0.5 m clearance); skip those scenes.
    o = lidar_origin(joints, CFG.crane, CFG.lidar.mount_height)
    near = box_box_distance(o, np.zeros(3), world.centres_at(step), world.half_extents).min()
    if near > CFG.lidar.min_range + 1e-3:
        assert np.all(got >= short - 2e-3) and np.all(got <= long_ + 2e-3)
        exact = oracle_scan(world, joints, step, CFG)
        assert np.mean(np.abs(got - exact) < 2e-3) > 0.995


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_culled_scan_equals_full_scan(seed):
    world, joints, step = random_scene(seed, n=14)
    scene = Scene(world, CFG)
    try:
        scene.set_step(step)
        culled = scene.scan(joints)
        full = scene.lidar.scan(lidar_origin(joints, CFG.crane, CFG.lidar.mount_height))
    finally:
        scene.close()
    # Identical, except on rays that graze a box edge within Bullet's ~0.1 mm mesh tolerance: there
    # the cull follows the exact geometry (the oracle) and Bullet may report a hit.
    differ = culled != full
    grazing = np.abs(full - oracle_scan(world, joints, step, CFG)) > 2e-3
    assert np.all(grazing[differ]) and differ.mean() < 0.005


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_clearance_matches_analytic_box_distance(seed):
    world, joints, step = random_scene(seed)
    scene = Scene(world, CFG)
    try:
        scene.set_step(step)
        scene.set_load(joints)
        got = scene.clearance()
    finally:
        scene.close()
    d = box_box_distance(load_centre(joints, CFG.crane), np.asarray(CFG.crane.load_half_extents),
                         world.centres_at(step), world.half_extents).min()
    want = min(d, CFG.clearance_horizon)
    if want > 1e-3:  # penetration depth is not compared: any overlap is a collision either way
        assert abs(got - want) < 5e-3


def test_rays_do_not_see_the_load_itself():
    world = make_world([[100.0, 100.0, 1.0]], [[1.0, 1.0, 1.0]])
    scene = Scene(world, CFG)
    joints = np.array([1.0, 20.0, 5.0])
    scene.set_load(joints)
    scan = scene.scan(joints)
    scene.close()
    assert np.all(scan == CFG.lidar.max_range)


def test_dynamic_obstacle_moves_on_its_line(wall_world):
    scene = Scene(wall_world, CFG)
    a = scene.world.centres_at(0)[1]
    b = scene.world.centres_at(10)[1]
    scene.close()
    np.testing.assert_allclose(a, [10.0, 0.0, 1.75])  # phase 0 = one end of the 20 m line
    np.testing.assert_allclose(b, [10.0, 10.0, 1.75])  # 10 steps at 1 m/step: the other end


def test_noise_is_seeded():
    world, joints, _ = random_scene(1)
    cfg = EnvConfig(lidar=LidarConfig(noise_std=0.05))
    scene = Scene(world, cfg)
    a = scene.scan(joints, np.random.default_rng(5))
    b = scene.scan(joints, np.random.default_rng(5))
    c = scene.scan(joints, np.random.default_rng(6))
    scene.close()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
