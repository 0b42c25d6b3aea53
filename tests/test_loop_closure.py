"""Loop closure and the pose graph: a ring-shaped synthetic world driven twice, the graph's
robust kernel and its refusal to accept a failed solve, and the scan matcher's information."""
import math
from itertools import pairwise

import numpy as np
import pytest

from robot_agent.localization.loop_closure import LoopCloser, LoopConfig, Submap, correlative_search, point_to_line_icp
from robot_agent.localization.odometry import LocalizerConfig, PlanarLocalizer, absolute_trajectory_error
from robot_agent.localization.pose_graph import Edge, PoseGraph
from shared.geometry import Pose2D

# a 16 m x 11 m hall around an inner block, with a few features on the walls (a ring to drive around)
RING = np.array([
    [0, 0, 16, 0], [16, 0, 16, 11], [16, 11, 0, 11], [0, 11, 0, 0],
    [3, 3, 13, 3], [13, 3, 13, 8], [13, 8, 3, 8], [3, 8, 3, 3],
    [5, 0, 5, 0.8], [10, 11, 10, 10.2], [16, 5, 15.3, 5], [0, 7, 0.6, 7.5], [8, 3, 8, 3.5], [6, 8, 6.5, 7.4],
], float)


def cast(pose: Pose2D, segments=RING, n=240, fov=2 * math.pi, max_range=12.0, noise=0.01, rng=None, angles=None):
    """Ranges of ``n`` beams over ``fov`` (or at ``angles`` = (first, increment)) from ``pose``."""
    a0, inc = angles if angles is not None else (-fov / 2, fov / n)
    ang = a0 + np.arange(n) * inc
    d = np.stack([np.cos(ang + pose.yaw), np.sin(ang + pose.yaw)], 1)
    p = np.array([pose.x, pose.y])
    a, b = segments[:, :2], segments[:, 2:]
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
    r[r > max_range] = np.inf
    return r.astype(np.float32), a0, inc


def ring_route(laps=2, step=0.2):
    wps = [(1.5, 1.5), (14.5, 1.5), (14.5, 9.5), (1.5, 9.5)] * laps + [(1.5, 1.5)]
    out = []
    for (x0, y0), (x1, y1) in pairwise(wps):
        yaw = math.atan2(y1 - y0, x1 - x0)
        n = int(math.hypot(x1 - x0, y1 - y0) / step)
        out += [Pose2D(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, yaw) for k in range(n)]
    return out


def drifting_odometry(truth, rng, trans_noise=0.02, rot_noise=0.01, bias=0.004):
    odo = [truth[0]]
    for a, b in pairwise(truth):
        d = a.between(b)
        step = math.hypot(d.x, d.y)
        odo.append(odo[-1].compose(Pose2D(d.x * (1 + rng.normal(0, trans_noise)), d.y + rng.normal(0, trans_noise * step),
                                          d.yaw + rng.normal(0, rot_noise) + bias * step)))
    return odo


def run(truth, odo, rng, loops):
    cfg = LocalizerConfig(max_range=12.0, voxel_size=0.1, fixed_threshold=0.3, loops=loops)
    loc = PlanarLocalizer(cfg, truth[0])
    raw = []
    for t, o in zip(truth, odo):
        raw.append(loc.update(*cast(t, rng=rng), o).odometry_pose)
    if loc.loops is None:
        return raw, loc
    loc.loops.finish()
    return loc.loops.trajectory(list(enumerate(raw))), loc


@pytest.fixture(scope="module")
def two_laps():
    rng = np.random.default_rng(11)
    truth = ring_route()
    odo = drifting_odometry(truth, rng, bias=0.02)  # strong yaw bias: kiss-icp drifts by decimetres per lap
    est, loc = run(truth, odo, rng, LoopConfig())
    return truth, est, loc


def test_two_laps_closures_are_true_and_lower_the_error(two_laps):
    truth, est, loc = two_laps
    lc = loc.loops
    g = np.array([p.as_tuple() for p in truth])
    e = np.array([p.as_tuple() for p in est])
    # kiss-icp alone: the same run's poses before correction
    kf_idx = [kf.index for kf in lc.keyframes]
    before = np.array([kf.odom.as_tuple() for kf in lc.keyframes])
    ate_loops = absolute_trajectory_error(e, g)
    ate_before = absolute_trajectory_error(before, g[kf_idx])
    assert lc.stats.accepted >= 3, lc.summary()
    assert ate_loops < 0.05, (ate_loops, ate_before)
    assert ate_loops < 0.7 * ate_before, (ate_loops, ate_before)
    # every accepted closure agrees with the truth within a few centimetres
    for c in lc.closures:
        if c.accepted:
            ref = truth[lc.keyframes[c.i].index].between(truth[lc.keyframes[c.j].index])
            err = ref.between(c.z)
            assert math.hypot(err.x, err.y) < 0.1 and abs(math.degrees(err.yaw)) < 2.0, (c, ref)
    s = lc.summary()
    assert s["candidates"] == s["accepted"] + s["rejected_total"]
    assert s["solves"] >= 1 and s["solver_failures"] == 0


def test_corrected_pose_is_the_step_pose(two_laps):
    _, _, loc = two_laps
    corr = loc.loops.correction()
    assert loc.pose == pytest.approx(corr.compose(loc.odometry_pose))


def chain(n=40, bias_deg=1.0):
    """A square loop of n steps of 1 m (truth) and odometry with a constant yaw bias."""
    truth = [Pose2D(0, 0, 0)]
    for k in range(1, n):
        turn = math.pi / 2 if k % (n // 4) == 0 else 0.0
        truth.append(truth[-1].compose(Pose2D(1.0, 0.0, turn)))
    odo = [truth[0]]
    for a, b in pairwise(truth):
        odo.append(odo[-1].compose(a.between(b).compose(Pose2D(0, 0, math.radians(bias_deg)))))
    return truth, odo


def test_pose_graph_closes_a_drifted_square_and_its_kernel_rejects_a_false_closure():
    truth, odo = chain(bias_deg=0.5)  # 20° of heading drift around the square
    g = PoseGraph()
    for p in odo:
        g.add_node(p)
    info = np.diag([400.0, 400.0, 3000.0])
    g.add_loop(0, len(truth) - 1, truth[0].between(truth[-1]), info)  # true
    g.add_loop(5, 25, truth[5].between(truth[25]).compose(Pose2D(2.5, -1.5, 0.4)), info)  # false
    before = np.array([p.as_tuple() for p in g.poses])
    assert g.optimize()
    after = np.array([p.as_tuple() for p in g.poses])
    gt = np.array([p.as_tuple() for p in truth])
    assert absolute_trajectory_error(after, gt) < 0.15 * absolute_trajectory_error(before, gt)
    w = g.loop_weights()
    assert w[0] > 0.5 and w[1] < 0.05, w


def test_pose_graph_keeps_the_estimate_when_the_solver_fails(caplog):
    truth, odo = chain(12)
    g = PoseGraph()
    for p in odo:
        g.add_node(p)
    g.add_loop(0, 11, truth[0].between(truth[11]), np.eye(3) * 100)
    # a chain link carrying no information leaves a node unconstrained: the linear system is singular
    e = g.edges[6]
    g.edges[6] = Edge(e.i, e.j, e.z, np.zeros((3, 3)), False)
    g.edges.append(Edge(3, 7, Pose2D(float("nan"), 0.0, 0.0), np.eye(3), True))
    before = list(g.poses)
    assert not g.optimize()
    assert g.poses == before and g.failures == 1
    assert "keeping the previous estimate" in caplog.text
    with pytest.raises(ValueError, match="finite 3x3"):
        g.add_loop(0, 3, Pose2D(0, 0, 0), np.full((3, 3), np.inf))


def corridor_points(length=14.0, width=2.0, step=0.03):
    x = np.arange(-length / 2, length / 2, step)
    return np.concatenate([np.stack([x, np.full_like(x, -width / 2)], 1), np.stack([x, np.full_like(x, width / 2)], 1)])


def test_a_corridor_closure_is_weighted_by_its_information_not_trusted_along_it():
    cfg = LoopConfig()
    sub = Submap(corridor_points(), cfg, cfg.search_xy + 0.5)
    truth = Pose2D(0.3, 0.05, math.radians(2.0))
    scan = truth.inverse().transform_points(corridor_points(8.0, step=0.05))
    found = correlative_search(sub, scan, Pose2D(0, 0, 0), cfg)
    pose, score = found.pose, found.score
    assert score > cfg.min_score
    assert abs(pose.y - truth.y) < 0.05 and abs(math.degrees(pose.yaw - truth.yaw)) < 1.5
    fit, info, inl = point_to_line_icp(sub, scan, pose, cfg)
    assert inl > 0.9
    w, v = np.linalg.eigh(info[:2, :2])
    assert w[0] < 1e-3 * w[1]  # nothing along the corridor ...
    assert abs(v[0, 0]) > 0.99  # ... which runs along x
    assert abs(fit.y - truth.y) < 0.02


def test_closure_candidates_reach_the_first_visit_not_only_the_latest():
    """Three passes by one place: the third pass must try the first visit (oldest first)."""
    lc = LoopCloser(LoopConfig(max_candidates=1, min_path_gap=5.0))
    pts = corridor_points(6.0)
    path = [Pose2D(x, 0.0, 0.0) for x in np.arange(0, 3, 0.5)] + [Pose2D(3.0, y, 0.0) for y in np.arange(0.5, 6, 0.5)]
    seen = []
    for lap in range(3):
        for p in path:
            lc.add(len(seen), p, pts)
            seen.append(p)
    tried = {c.i for c in lc.closures}
    assert any(i < 6 for i in tried), tried


def test_candidates_follow_a_solve_that_moves_the_keyframes():
    """The candidate search keeps the keyframes' positions between solves; a solve replaces them, and the
    search must see the new ones: here it moves the first keyframes next to the latest one."""
    lc = LoopCloser(LoopConfig(min_path_gap=5.0))
    pts = corridor_points(6.0)
    for k, x in enumerate(np.arange(0.0, 20.0, 0.5)):
        lc.add(k, Pose2D(float(x), 0.0, 0.0), pts)
    last = len(lc.keyframes) - 1
    assert lc._visits(last) == []  # nothing near the end of a straight drive
    here = lc.graph.poses[last]
    lc.graph.poses = [Pose2D(here.x + 0.2 * i, here.y + 0.5, 0.0) if i < 3 else p
                      for i, p in enumerate(lc.graph.poses)]  # what a solve does: a new list
    assert lc._visits(last) == [[0, 1, 2]]


def test_poses_between_keyframes_take_the_correction_in_steps_not_at_the_next_keyframe():
    """The graph moves the second keyframe 0.2 m sideways: the scans between the two keyframes take
    that correction a share at a time (and the keyframes keep their graph poses exactly); without
    interpolation the whole 0.2 m comes at the second keyframe."""
    from types import SimpleNamespace

    from robot_agent.localization.loop_closure import corrected_poses

    def loops(interpolate):
        return SimpleNamespace(keyframes=[SimpleNamespace(index=0, odom=Pose2D(0, 0, 0)),
                                          SimpleNamespace(index=10, odom=Pose2D(1.0, 0, 0))],
                               graph=SimpleNamespace(poses=[Pose2D(0, 0, 0), Pose2D(1.0, 0.2, 0.1)]),
                               config=LoopConfig(interpolate_corrections=interpolate))

    frames = np.arange(11)
    odometry = np.column_stack([frames / 10, np.zeros(11), np.zeros(11)])
    smooth, stepped = corrected_poses(loops(True), frames, odometry), corrected_poses(loops(False), frames, odometry)
    assert smooth[-1] == pytest.approx([1.0, 0.2, 0.1]) and smooth[0] == pytest.approx([0, 0, 0])
    assert stepped[-1] == pytest.approx([1.0, 0.2, 0.1])
    steps = np.hypot(*np.diff(smooth[:, :2], axis=0).T)
    assert steps.max() < 0.11, steps  # 0.1 m of motion a frame plus a tenth of the correction
    assert np.hypot(*np.diff(stepped[:, :2], axis=0).T).max() > 0.2
    assert 0.05 < smooth[5, 1] < 0.15 and stepped[5, 1] == pytest.approx(0.0)  # halfway: part of the 0.2 m, or none
