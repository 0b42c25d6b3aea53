"""The camera's compiled kernels against the numpy reference model (simulator.kernels)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from simulator.driver import route_trajectory
from simulator.rays import camera_rays
from simulator.rgbd import CameraConfig, RGBDCamera
from simulator.shading import Lighting, shade, shade_image, to_uint8
from simulator.world import SimWorld
from shared.camera import D435
from shared.site import load_site, site_path


@pytest.fixture(scope="module")
def site1():
    site = load_site(site_path("site1"))
    route = route_trajectory(site, 2.0)
    return SimWorld.from_site(site), [route[i] for i in np.linspace(0, len(route) - 1, 6).astype(int)]


def _rays(cam: RGBDCamera, pose):
    return camera_rays(cam.intrinsics, cam.world_from_camera(pose))


def test_coarse_to_fine_cast_equals_casting_every_pixel(site1):
    world, poses = site1
    cam = RGBDCamera(D435.scaled(0.5))
    h, w = cam.intrinsics.height, cam.intrinsics.width
    for pose in poses:
        rays = _rays(cam, pose)
        full, c2f = world.scene.cast(rays), world.scene.cast_image(rays, h, w)
        assert np.array_equal(full.hit, c2f.hit)
        same = full.hit & (full.tri == c2f.tri)
        assert same.sum() >= 0.998 * full.hit.sum()        # only sub-sample detail may differ
        np.testing.assert_allclose(c2f.t[same], full.t[same], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(c2f.uv[same], full.uv[same], atol=2e-3)
        assert np.array_equal(c2f.geometry[same], full.geometry[same])


def test_shading_kernel_matches_the_numpy_model(site1):
    world, poses = site1
    cam = RGBDCamera(D435.scaled(0.5))
    h, w = cam.intrinsics.height, cam.intrinsics.width
    for k, pose in enumerate(poses):
        light = replace(Lighting.random(np.random.default_rng(k)) if k % 2 else Lighting(), noise=0.0)
        rays = _rays(cam, pose)
        hits = world.scene.cast(rays)
        ref = to_uint8(shade(world.scene, hits, rays[:, :3], rays[:, 3:], light, None), h, w).astype(int)
        got = shade_image(world.scene, hits, rays[:, :3], rays[:, 3:], light, None, h, w).astype(int)
        d = np.abs(ref - got)
        # float32 (numpy) vs float64 (kernel) texture coordinates: a few pixels on tile, plank and
        # noise-cell boundaries fall on the other side
        assert d.mean() < 0.05 and (d > 2).mean() < 0.006, (k, d.mean(), (d > 2).mean())


def test_colour_noise_has_the_configured_spread_and_follows_the_seed(site1):
    world, poses = site1
    cam = RGBDCamera(D435.scaled(0.5))
    h, w = cam.intrinsics.height, cam.intrinsics.width
    rays = _rays(cam, poses[1])
    hits = world.scene.cast(rays)
    clean = shade_image(world.scene, hits, rays[:, :3], rays[:, 3:], replace(Lighting(), noise=0.0), None, h, w)
    light = replace(Lighting(), noise=0.02)
    a = shade_image(world.scene, hits, rays[:, :3], rays[:, 3:], light, np.random.default_rng(3), h, w)
    b = shade_image(world.scene, hits, rays[:, :3], rays[:, 3:], light, np.random.default_rng(3), h, w)
    c = shade_image(world.scene, hits, rays[:, :3], rays[:, 3:], light, np.random.default_rng(4), h, w)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    mid = (clean > 30) & (clean < 225)                      # away from clipping
    spread = (a.astype(float) - clean)[mid].std() / 255
    assert 0.017 < spread < 0.023
    assert abs(np.corrcoef((a.astype(float) - clean)[mid], (c.astype(float) - clean)[mid])[0, 1]) < 0.05


def test_depth_kernel_matches_the_numpy_model_where_it_is_deterministic(site1):
    world, poses = site1
    for cfg in (CameraConfig.ideal(), CameraConfig(depth_noise=0, edge_dropout=1.0, dark_dropout=1.0,
                                                   speckle_dropout=0)):
        cam = RGBDCamera(D435.scaled(0.5), config=cfg)
        h, w = cam.intrinsics.height, cam.intrinsics.width
        for pose in poses[:3]:
            hits = world.scene.cast(_rays(cam, pose))
            z = hits.t.reshape(h, w)
            rng = np.random.default_rng(0)
            assert np.array_equal(cam._depth(z, world, hits, rng), cam._depth_reference(z, world, hits, rng))


def test_depth_noise_and_speckle_have_the_configured_rates(site1):
    world, poses = site1
    cfg = CameraConfig(depth_noise=0.01, edge_dropout=0, dark_dropout=0, speckle_dropout=0.1)
    cam = RGBDCamera(D435.scaled(0.5), config=cfg)
    h, w = cam.intrinsics.height, cam.intrinsics.width
    hits = world.scene.cast(_rays(cam, poses[2]))
    z = hits.t.reshape(h, w)
    depth = cam._depth(z, world, hits, np.random.default_rng(1)) / 1000.0
    valid = np.isfinite(z) & (z > 0.5) & (z < 6)
    kept = valid & (depth > 0)
    assert 0.09 < 1 - kept.sum() / valid.sum() < 0.11
    err = (depth[kept] - z[kept]) / (z[kept] ** 2)
    assert abs(err.std() - 0.01) < 0.001 and abs(err.mean()) < 0.0005


def test_a_render_is_reproducible_and_the_exact_cast_is_available(site1):
    world, poses = site1
    fast, exact = RGBDCamera(D435.scaled(0.5)), RGBDCamera(D435.scaled(0.5), config=CameraConfig(coarse_to_fine=False))
    f1, g1 = fast.render(world, poses[3], np.random.default_rng(9))
    f2, _ = fast.render(world, poses[3], np.random.default_rng(9))
    e, ge = exact.render(world, poses[3], np.random.default_rng(9))
    assert np.array_equal(f1.color, f2.color) and np.array_equal(f1.depth, f2.depth)
    assert (g1.ids != ge.ids).mean() < 0.002
    assert np.abs(f1.color.astype(int) - e.color.astype(int)).mean() < 1.0
