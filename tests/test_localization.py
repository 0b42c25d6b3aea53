"""Localiser on a synthetic planar world (ray-cast walls, noisy odometry) and on a real log slice."""
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from robot_agent.localization.carmen import LaserRecord, read_log
from robot_agent.localization.odometry import (
    LocalizerConfig,
    PlanarLocalizer,
    absolute_trajectory_error,
    is_large,
    one_per_cell,
    scan_points,
)
from robot_agent.localization.offline import CARMEN_CONFIG, localize_scans, tum_lines
from shared.geometry import Pose2D, quaternion_to_yaw

RADISH = Path(__file__).resolve().parents[2] / "shared" / "data" / "radish"

# a 12 m x 8 m room with an inner wall stub and two pillars
SEGMENTS = np.array([
    [0, 0, 12, 0], [12, 0, 12, 8], [12, 8, 0, 8], [0, 8, 0, 0],
    [6, 0, 6, 3], [3, 5, 3.6, 5], [3.6, 5, 3.6, 5.6], [3.6, 5.6, 3, 5.6], [3, 5.6, 3, 5],
    [9, 5, 9.4, 5.8], [9.4, 5.8, 8.6, 6.2], [8.6, 6.2, 9, 5],
], float)


def cast(pose: Pose2D, n=360, fov=2 * math.pi, max_range=12.0, noise=0.01, rng=None):
    ang = -fov / 2 + np.arange(n) * fov / n
    d = np.stack([np.cos(ang + pose.yaw), np.sin(ang + pose.yaw)], 1)
    p = np.array([pose.x, pose.y])
    a, b = SEGMENTS[:, :2], SEGMENTS[:, 2:]
    e = b - a
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    ap = a[None] - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[..., 0] * e[None, :, 1] - ap[..., 1] * e[None, :, 0]) / denom
        u = (ap[..., 0] * d[:, None, 1] - ap[..., 1] * d[:, None, 0]) / denom
    t = np.where((t > 0) & (u >= 0) & (u <= 1), t, np.inf)
    r = t.min(1)
    if rng is not None:
        r = r + rng.normal(0, noise, n)
    r[r > max_range] = np.inf  # no return
    return r.astype(np.float32), -fov / 2, fov / n


def route(step=0.1):
    wps = [(1.5, 1.5), (4.5, 1.5), (4.5, 4.0), (10.5, 4.0), (10.5, 7.0), (1.5, 7.0), (1.5, 2.0)]
    out = []
    for (x0, y0), (x1, y1) in itertools.pairwise(wps):
        yaw = math.atan2(y1 - y0, x1 - x0)
        n = int(math.hypot(x1 - x0, y1 - y0) / step)
        out += [Pose2D(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, yaw) for k in range(n)]
    return out


def drive(truth, rng, trans_noise=0.03, rot_noise=0.02, bias=0.01):
    """Noisy wheel odometry: per-step relative motion with noise and a yaw bias."""
    odo = [truth[0]]
    for a, b in itertools.pairwise(truth):
        d = a.between(b)
        step = math.hypot(d.x, d.y)
        noisy = Pose2D(d.x * (1 + rng.normal(0, trans_noise)), d.y + rng.normal(0, trans_noise * step),
                       d.yaw + rng.normal(0, rot_noise) + bias * step)
        odo.append(odo[-1].compose(noisy))
    return odo


def test_scan_points_drop_no_returns_and_apply_mount():
    r = np.array([1.0, np.inf, 0.0, 60.0, 2.0], np.float32)
    pts = scan_points(r, 0.0, math.pi / 2, max_range=50.0, min_range=0.05)
    assert pts.shape == (2, 3) and np.all(pts[:, 2] == 0)
    np.testing.assert_allclose(pts[0], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(pts[1], [2 * math.cos(2 * math.pi), 0, 0], atol=1e-9)
    rear = scan_points(np.array([1.0]), 0.0, 0.1, 50.0, mount=Pose2D(0.5, 0.0, math.pi))
    np.testing.assert_allclose(rear[0], [-0.5, 0, 0], atol=1e-9)


def test_synthetic_route_ate_below_5cm_and_beats_odometry():
    rng = np.random.default_rng(3)
    truth = route()
    odo = drive(truth, rng)
    start = truth[0]
    loc = PlanarLocalizer(LocalizerConfig(max_range=12.0, voxel_size=0.1, fixed_threshold=0.3), start)
    est = []
    for t, o in zip(truth, odo):
        r, a0, inc = cast(t, rng=rng)
        est.append(loc.update(r, a0, inc, o).pose)
    e = np.array([p.as_tuple() for p in est])
    g = np.array([p.as_tuple() for p in truth])
    # odometry expressed in the map frame through the start pose
    o = np.array([start.compose(odo[0].between(p)).as_tuple() for p in odo])
    ate, ate_odo = absolute_trajectory_error(e, g), absolute_trajectory_error(o, g)
    assert ate < 0.05, ate
    assert ate_odo > 4 * ate, (ate, ate_odo)
    yaw_err = np.degrees(np.abs((e[:, 2] - g[:, 2] + np.pi) % (2 * np.pi) - np.pi))
    assert yaw_err.max() < 2.0


def test_one_per_cell_keeps_the_first_point_of_each_cell_in_beam_order():
    # three beams in one 5 cm cell, then two far apart: the first of the three and both others stay
    pts = np.array([[1.001, 0.001, 0], [1.02, 0.01, 0], [1.04, 0.03, 0], [2.0, 0.0, 0], [-1.0, 0.5, 0]])
    kept = one_per_cell(pts, 0.05)
    assert kept.tolist() == pts[[0, 3, 4]].tolist()
    assert len(one_per_cell(pts, 0.01)) == len(pts)


def test_decimated_registration_keeps_the_route_below_5cm():
    # one point per 5 cm cell registered, 3 points per map voxel: the synthetic route stays as accurate
    rng = np.random.default_rng(3)
    truth = route()
    odo = drive(truth, rng)
    loc = PlanarLocalizer(LocalizerConfig(max_range=12.0, voxel_size=0.1, fixed_threshold=0.3, register_raw=True,
                                          max_points_per_voxel=3, register_cell=0.05), truth[0])
    est = [loc.update(*cast(t, n=720, rng=rng), o).pose for t, o in zip(truth, odo)]
    e = np.array([p.as_tuple() for p in est])
    assert absolute_trajectory_error(e, np.array([p.as_tuple() for p in truth])) < 0.05


def test_convergence_reaches_kiss_icp():
    """The robot stands still, its odometry says 12 cm and 2°: ICP to kiss-icp's default criterion takes the estimate
    back; a criterion looser than ICP's first step (5 cm) stops it at once, at the odometry's error."""
    errors = {}
    for conv in (1e-4, 0.05):
        rng = np.random.default_rng(0)
        t = Pose2D(4.0, 4.0, 0.3)
        loc = PlanarLocalizer(LocalizerConfig(max_range=12.0, voxel_size=0.1, fixed_threshold=0.3, register_raw=True,
                                              kernel=0.01, convergence=conv), t)
        loc.update(*cast(t, rng=rng), Pose2D(0.0, 0.0, 0.0))
        p = loc.update(*cast(t, rng=rng), Pose2D(0.12, 0.0, math.radians(2.0))).pose
        errors[conv] = math.hypot(p.x - t.x, p.y - t.y)
    assert errors[1e-4] < 0.02, errors
    assert errors[0.05] > 0.1, errors


def test_register_cell_applies_only_to_lasers_finer_than_its_limit(monkeypatch):
    """CARMEN_CONFIG's per-sensor rule: a 0.5° laser registers one point per 5 cm cell, a 1° one every beam."""
    from robot_agent.localization import odometry

    thinned = []

    def spy(pts, cell):
        thinned.append(len(pts))
        return one_per_cell(pts, cell)

    monkeypatch.setattr(odometry, "one_per_cell", spy)
    rng = np.random.default_rng(0)
    t = Pose2D(4.0, 4.0, 0.3)
    for beams, want in ((180, False), (360, True)):
        thinned.clear()
        loc = PlanarLocalizer(CARMEN_CONFIG.model_copy(update={"max_range": 12.0}), t)
        for _ in range(3):
            loc.update(*cast(t, n=beams, fov=math.pi, rng=rng), Pose2D(0.0, 0.0, 0.0))
        assert bool(thinned) is want, (beams, thinned)


def test_map_frame_is_site_frame_via_start_pose():
    rng = np.random.default_rng(0)
    start = Pose2D(2.0, 3.0, 0.7)
    loc = PlanarLocalizer(LocalizerConfig(max_range=12.0, voxel_size=0.1), start)
    r, a0, inc = cast(start, rng=rng)
    # the robot's odometry frame has its own origin: only increments matter
    p = loc.update(r, a0, inc, Pose2D(-5.0, 1.0, -2.0)).pose
    assert (p.x, p.y, p.yaw) == pytest.approx((2.0, 3.0, 0.7), abs=1e-9)


def odometry_with_false_turn(truth: list[Pose2D], at: int, degrees: float) -> list[Pose2D]:
    """Odometry that follows ``truth`` exactly but adds a turn of ``degrees`` to step ``at``."""
    odo = [truth[0]]
    for k in range(1, len(truth)):
        d = truth[k - 1].between(truth[k])
        if k == at:
            d = d.compose(Pose2D(0, 0, math.radians(degrees)))
        odo.append(odo[-1].compose(d))
    return odo


def test_odometry_glitch_is_recovered():
    """Odometry reports a 15° turn that did not happen: the re-check must reject it."""
    rng = np.random.default_rng(1)
    truth = [Pose2D(1.5 + 0.1 * k, 4.0, 0.0) for k in range(30)]
    odo = odometry_with_false_turn(truth, 15, 15.0)
    loc = PlanarLocalizer(LocalizerConfig(max_range=12.0, voxel_size=0.1), truth[0])
    steps = [loc.update(*cast(t, rng=rng), o) for t, o in zip(truth, odo)]
    assert is_large(steps[15].correction)  # the correction undoes the glitch
    assert abs(math.degrees(steps[-1].pose.yaw)) < 1.0
    assert abs(steps[-1].pose.x - truth[-1].x) < 0.05


def first_scans(path, n):
    return list(itertools.islice((r for r in read_log(path) if isinstance(r, LaserRecord)), n))


@pytest.mark.skipif(not (RADISH / "intel.clf.bz2").exists(), reason="real logs not present")
def test_real_intel_slice_has_no_large_corrections():
    scans = first_scans(RADISH / "intel.clf.bz2", 1500)
    res = localize_scans(scans, CARMEN_CONFIG)
    assert res.large == 0
    # the estimate differs from odometry (ICP is doing something), but only a little per step
    steps = [math.hypot(c.x, c.y) for c in res.corrections[1:]]
    assert 0.001 < float(np.median(steps)) < 0.05
    lines = tum_lines(res)
    assert len(lines) == len(scans)
    f = lines[10].split()
    assert f[0] == scans[10].stamp_text and len(f) == 8
    yaw = quaternion_to_yaw(*map(float, f[4:8]))
    assert yaw == pytest.approx(res.poses[10].yaw, abs=1e-6)


def _laser_log(truth, odo, rng):
    recs = []
    for k, (t, o) in enumerate(zip(truth, odo)):
        r, a0, inc = cast(t, rng=rng)
        recs.append(LaserRecord("FLASER", r.astype(np.float32), a0, inc, o, o, float(k), f"{k}.0"))
    return recs


def test_a_large_correction_of_bad_odometry_is_confirmed_by_scan_matching():
    """Odometry overstates one turn by 25° (as the MIT CSAIL log does): the localiser follows
    the scans, and the independent scan-to-scan check puts the error on the odometry."""
    from robot_agent.localization.offline import confirmed_corrections

    rng = np.random.default_rng(4)
    truth = [Pose2D(2.0 + 0.08 * k, 4.0, math.radians(3.0 * k)) for k in range(25)]
    odo = odometry_with_false_turn(truth, 12, 25.0)
    cfg = LocalizerConfig(max_range=12.0, voxel_size=0.1, odometry_weight=0.5)
    res = localize_scans(_laser_log(truth, odo, rng), cfg)
    assert res.large == 1 and is_large(res.corrections[12])
    assert confirmed_corrections(res) == (1, 1)
    assert abs(math.degrees(res.poses[-1].yaw) - 72.0) < 1.0
    # with the motion prior half the odometry, the prior is off by ~12.5°, still a large correction
    assert is_large(res.prior_corrections[12])


def test_correct_odometry_is_not_confirmed_as_an_error():
    from robot_agent.localization.offline import LogResult, confirmed_corrections

    rng = np.random.default_rng(5)
    truth = [Pose2D(2.0 + 0.1 * k, 4.0, 0.0) for k in range(10)]
    scans = _laser_log(truth, truth, rng)
    wrong = list(truth)
    wrong[5:] = [p.compose(Pose2D(0, 0, math.radians(20))) for p in truth[5:]]  # an estimate that turned for nothing
    corr = [Pose2D(0, 0, 0)] + [a.between(b).between(c.between(d)) for a, b, c, d in zip(truth, truth[1:], wrong, wrong[1:])]
    res = LogResult(scans, wrong, corr, 0.0, CARMEN_CONFIG)
    assert confirmed_corrections(res) == (1, 0)
