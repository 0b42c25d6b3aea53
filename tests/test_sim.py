"""The simulator: rendering geometry, the depth model, LIDAR against analytic walls, wheel-odometry
drift statistics, ground truth per frame, and object meshes of recognisable shape."""
import math

import numpy as np
import open3d as o3d
import pytest
from matplotlib.path import Path as MplPath

from simulator.driver import DriveConfig, RouteDriver
from simulator.lidar import Lidar, LidarConfig
from simulator.odometry import WheelOdometry
from simulator.rgbd import CameraConfig, RGBDCamera
from simulator.world import SimWorld
from shared.camera import D435
from shared.geometry import Pose2D
from shared.site import Site, load_site, site_path

WALL_T = 0.1


def box_site(length: float = 10.0, width: float = 6.0, objects=(), furniture=()) -> Site:
    """A closed rectangular room [0, length] x [0, width] with walls of thickness ``WALL_T``."""
    c = [[0, 0], [length, 0], [length, width], [0, width]]
    return Site.model_validate({
        "name": "box", "bounds": [0, 0, length, width],
        "walls": [{"a": c[i], "b": c[(i + 1) % 4], "thickness": WALL_T} for i in range(4)],
        "regions": [{"name": "room", "label": "office", "polygon": c}],
        "objects": list(objects), "furniture": list(furniture),
        "route": {"waypoints": [[1, 1], [2, 1]]}, "start_pose": [1, 1, 0]})


@pytest.fixture(scope="module")
def site1_world():
    return SimWorld.from_site(load_site(site_path("site1")))


# --- rendering geometry -----------------------------------------------------------------
def back_project(depth_mm: np.ndarray, cam: RGBDCamera, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) of the valid depth pixels and their flat pixel indices."""
    k = cam.intrinsics
    v, u = np.nonzero(depth_mm)
    z = depth_mm[v, u].astype(np.float64) / 1000.0
    pc = np.column_stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z, np.ones_like(z)])
    pw = (cam.world_from_camera(pose) @ pc.T).T[:, :3]
    return pw, v * k.width + u


def test_back_projected_depth_lands_on_the_surface_it_hit(site1_world):
    cam = RGBDCamera(D435, config=CameraConfig.ideal())
    site = site1_world.site
    poses = [site.start, Pose2D(*site.route.waypoints[5], 1.0), Pose2D(*site.route.waypoints[12], -2.0)]
    on_objects = 0
    for pose in poses:
        frame, truth = cam.render(site1_world, pose, color=False)
        pw, flat = back_project(frame.depth, cam, pose)
        assert len(pw) > 0.5 * frame.depth.size
        dist = site1_world.scene.scene.compute_distance(o3d.core.Tensor(pw.astype(np.float32))).numpy()
        assert np.quantile(dist, 0.999) < 0.01 and dist.max() < 0.02, f"max {dist.max():.4f} m off the surface"
        # a pixel of an object lands inside that object's box (1 cm tolerance)
        ids = truth.ids.reshape(-1)[flat]
        for i in np.unique(ids[ids >= 0]):
            o = site.objects[i]
            p = pw[ids == i]
            c, s = math.cos(o.pose[2]), math.sin(o.pose[2])
            d = p[:, :2] - o.pose[:2]
            local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
            assert np.all(np.abs(local) <= np.asarray(o.size[:2]) / 2 + 0.01), o.id
            assert np.all((p[:, 2] >= o.z - 0.01) & (p[:, 2] <= o.z + o.size[2] + 0.01)), o.id
            on_objects += len(p)
    assert on_objects > 1000
    # open3d's own back-projection (pixel-centre convention) gives the same points
    pcd = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(frame.depth), o3d.camera.PinholeCameraIntrinsic(
            D435.width, D435.height, D435.fx, D435.fy, D435.cx, D435.cy),
        np.linalg.inv(cam.world_from_camera(poses[-1])), depth_scale=1000.0, depth_trunc=100.0)
    assert np.allclose(np.asarray(pcd.points), pw, atol=1e-5)


def test_depth_is_z_depth_of_an_analytic_wall_and_floor():
    site = box_site()
    world = SimWorld.from_site(site)
    cam = RGBDCamera(D435, config=CameraConfig.ideal())
    pose = Pose2D(3.0, 3.0, 0.0)
    frame, truth = cam.render(world, pose, color=False)
    cam_x = pose.x + cam.extrinsics[0, 3]
    wall_z = length_face = 10.0 - WALL_T / 2 - cam_x  # the far wall is a plane at constant z-depth
    k = D435
    centre = frame.depth[int(k.cy) - 20:int(k.cy) + 20, int(k.cx) - 20:int(k.cx) + 20]
    assert np.all(np.abs(centre / 1000.0 - wall_z) <= 0.0006), length_face
    # bottom row: the floor at camera height h lies at z = h * fy / (v - cy)
    h = cam.extrinsics[2, 3]
    v = k.height - 1
    z_floor = h * k.fy / (v + 0.0 - k.cy)
    assert abs(frame.depth[v, k.width // 2] / 1000.0 - z_floor) <= 0.0006


def test_depth_format_range_and_dropouts():
    # a 14 m room: the far wall is beyond 10 m; a thin post 13.5 cm in front of the lens is too near
    cab = {"kind": "post", "pose": [1.36, 2.98, 0.0], "size": [0.05, 0.02, 1.2]}
    world = SimWorld.from_site(box_site(14.0, 6.0, furniture=[cab]))
    cam = RGBDCamera(D435)  # the default, noisy sensor
    pose = Pose2D(1.0, 3.0, 0.0)
    frame, truth = cam.render(world, pose, np.random.default_rng(5))
    d, z = frame.depth, truth.depth
    assert d.dtype == np.uint16 and d.shape == (480, 640) and frame.depth_scale == 0.001
    assert frame.color.dtype == np.uint8 and frame.color.shape == (480, 640, 3)
    nz = d[d > 0]
    assert nz.min() >= 200 and nz.max() <= 10_000
    far, near = z > 10.0, z < 0.2
    assert far.sum() > 1000 and near.sum() > 1000
    assert np.all(d[far] == 0) and np.all(d[near] == 0)
    ok = (z >= 0.25) & (z <= 9.5)
    dropped = np.mean(d[ok] == 0)
    assert 0.002 < dropped < 0.3, dropped
    # noise grows with the square of the distance: std ~ 0.0025 z^2
    err = d.astype(np.float64) / 1000.0 - z
    for z0 in (2.0, 6.0):
        sel = ok & (np.abs(z - z0) < 0.3) & (d > 0)
        std = err[sel].std()
        assert 0.6 * 0.0025 * z0 ** 2 < std < 1.6 * 0.0025 * z0 ** 2, (z0, std)
    # the ideal camera drops nothing inside the range
    f2, _ = RGBDCamera(D435, config=CameraConfig.ideal()).render(world, pose, color=False)
    assert np.all(f2.depth[ok] > 0)


# --- LIDAR ---------------------------------------------------------------------------------
def analytic_ranges(x, y, angles, length, width):
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (length - WALL_T / 2 - x) / c, np.where(c < 0, (WALL_T / 2 - x) / c, np.inf))
        ty = np.where(s > 0, (width - WALL_T / 2 - y) / s, np.where(s < 0, (WALL_T / 2 - y) / s, np.inf))
    return np.minimum(tx, ty)


def test_lidar_ranges_match_analytic_walls():
    length, width = 10.0, 6.0
    world = SimWorld.from_site(box_site(length, width))
    lidar = Lidar(LidarConfig(mount_x=0.1))
    pose = Pose2D(3.0, 2.0, 0.7)
    sx, sy = pose.x + 0.1 * math.cos(pose.yaw), pose.y + 0.1 * math.sin(pose.yaw)
    a = lidar.angle_min + lidar.angle_increment * np.arange(720)
    expect = analytic_ranges(sx, sy, pose.yaw + a, length, width)
    clean = lidar.scan(world, pose, rng=None)
    assert len(clean.ranges) == 720 and np.all(np.isfinite(clean.ranges))
    assert np.abs(clean.ranges - expect).max() < 2e-3
    # end points in the sensor frame, mapped to the world, lie on the walls
    pts = Pose2D(sx, sy, pose.yaw).transform_points(clean.points())
    on_wall = np.minimum.reduce([np.abs(pts[:, 0] - 0.05), np.abs(pts[:, 0] - 9.95),
                                 np.abs(pts[:, 1] - 0.05), np.abs(pts[:, 1] - 5.95)])
    assert on_wall.max() < 2e-3
    # noisy scans: range noise ~ 1 cm, a few no-returns
    rng = np.random.default_rng(1)
    res, drops = [], 0
    for _ in range(20):
        r = lidar.scan(world, pose, rng).ranges
        drops += np.sum(~np.isfinite(r))
        res.append((r - expect)[np.isfinite(r)])
    std = np.concatenate(res).std()
    assert 0.008 < std < 0.012, std
    assert 0 < drops < 0.01 * 20 * 720
    # beyond range_max: no return
    short = Lidar(LidarConfig(range_max=4.0)).scan(world, pose, rng=None).ranges
    e0 = analytic_ranges(pose.x, pose.y, pose.yaw + a, length, width)
    assert np.all(np.isinf(short[e0 > 4.01])) and np.all(np.isfinite(short[e0 < 3.99]))


# --- wheel odometry -------------------------------------------------------------------------
def drive_straight(seed: int, distance: float, step: float) -> Pose2D:
    odo = WheelOdometry(seed=seed)
    n = int(round(distance / step))
    for _ in range(n):
        pose = odo.update(Pose2D(step, 0.0, 0.0))
    return pose


def test_odometry_drift_statistics():
    odo = WheelOdometry(seed=0)
    c = odo.config
    D, seeds = 10.0, range(300)
    fine = [drive_straight(s, D, 0.05) for s in seeds]
    ex = np.array([p.x - D for p in fine])
    eth = np.array([p.yaw for p in fine])
    var_x = c.k_dd * D + (c.scale_std * D) ** 2
    var_th = c.k_thetad * D + (c.yaw_bias_std * D) ** 2
    assert abs(ex.mean()) < 3 * math.sqrt(var_x / len(ex))
    assert 0.75 < ex.var() / var_x < 1.33, ex.var() / var_x
    assert 0.75 < eth.var() / var_th < 1.33, eth.var() / var_th
    # the drift is real (not zero) and bends the path sideways
    assert np.abs(np.array([p.y for p in fine])).mean() > 0.01
    # independent of the step rate
    coarse = np.array([drive_straight(s, D, 0.2).x - D for s in seeds])
    assert 0.75 < coarse.var() / ex.var() < 1.33
    # error grows with distance
    far = np.array([drive_straight(s, 2 * D, 0.2).x - 2 * D for s in range(150)])
    assert far.var() > 2 * ex.var()
    # turning in place: heading variance k_θθ per radian
    turns = []
    for s in seeds:
        o = WheelOdometry(seed=s)
        for _ in range(63):
            p = o.update(Pose2D(0.0, 0.0, 0.1))
        turns.append(p.yaw - 6.3 + 2 * math.pi)
    assert 0.75 < np.var(turns) / (c.k_thetatheta * 6.3) < 1.33
    # deterministic for a seed
    assert drive_straight(7, 3.0, 0.1) == drive_straight(7, 3.0, 0.1)


# --- ground truth ---------------------------------------------------------------------------
def test_ground_truth_region_per_frame():
    site = load_site(site_path("site1"))
    world = SimWorld.from_site(site)
    cam = RGBDCamera(D435.scaled(0.1), config=CameraConfig.ideal())
    drv = RouteDriver(world, camera=cam, config=DriveConfig(rate_hz=2.0, camera_every=3, render_color=False))
    paths = [(r.label, MplPath(np.asarray(r.polygon, float))) for r in site.regions]
    labels, frames = set(), 0
    for step in drv:
        xy = (step.pose.x, step.pose.y)
        inside = [lab for lab, p in paths if p.contains_point(xy, radius=1e-6) or p.contains_point(xy, radius=-1e-6)]
        want = next((lab for lab, p in paths if p.contains_point(xy)), None)
        if len(inside) > 1:  # exactly on the border between two regions (a door): either label
            assert step.label in inside
            want = step.label
        assert step.label == want
        if step.frame is not None:
            frames += 1
            assert step.truth.label == want and step.truth.pose == step.pose
            assert not hasattr(step.frame, "ids") and not hasattr(step.frame, "label")  # truth is kept apart
            labels.add(want)
        # map-frame ground truth: the site pose seen from the start pose
        assert np.allclose(site.start.compose(step.pose_map).as_tuple()[:2], (step.pose.x, step.pose.y), atol=1e-9)
    assert labels == set(site.labels)
    assert frames == math.ceil(len(drv) / 3)


# --- meshes -----------------------------------------------------------------------------------
def silhouette(cls: str, size, distance: float = 0.6, yaw: float = 0.0) -> np.ndarray:
    """The object's mask seen side-on by the camera (its base raised to the lens height)."""
    cam = RGBDCamera(D435, config=CameraConfig.ideal())
    h = cam.extrinsics[2, 3]
    obj = {"id": "o", "cls": cls, "color": "red", "pose": [3.0 + distance, 3.0, yaw], "z": h - size[2] / 2,
           "size": list(size)}
    world = SimWorld.from_site(box_site(objects=[obj]))
    _, truth = cam.render(world, Pose2D(3.0 - cam.extrinsics[0, 3], 3.0, 0.0), color=False)
    return truth.ids == 0


def _fill(mask: np.ndarray) -> float:
    ys, xs = np.nonzero(mask)
    return mask.sum() / ((np.ptp(ys) + 1) * (np.ptp(xs) + 1))


def test_meshes_are_not_boxes():
    # a ball's silhouette is a disc: it fills pi/4 of its box
    assert abs(_fill(silhouette("ball", (0.22, 0.22, 0.22))) - math.pi / 4) < 0.03
    # a cup: tapered body, and a handle with a hole in it (a row runs body - gap - handle)
    # (the handle sticks out along the cup's x axis, the long side of its size: seen side-on at yaw 90 deg)
    cup = silhouette("cup", (0.12, 0.09, 0.10), distance=0.45, yaw=math.pi / 2)
    ys, xs = np.nonzero(cup)
    assert cup.sum() > 2000 and _fill(cup) < 0.85
    rows = [cup[y, xs.min():xs.max() + 1] for y in range(ys.min(), ys.max() + 1)]
    runs = [np.count_nonzero(np.diff(r.astype(np.int8)) == 1) + int(r[0]) for r in rows]
    assert max(runs) >= 2, "no hole between the cup's body and its handle"
    body = cup[:, xs.min():xs.min() + (np.ptp(xs) // 2)]  # the half without the handle
    widths = body[ys.min():ys.max() + 1].sum(axis=1)
    assert widths[2] > widths[-3]  # wider at the rim than at the foot
    # a box-shaped class for contrast fills nearly all of its box
    assert _fill(silhouette("microwave", (0.38, 0.50, 0.30), distance=1.2)) > 0.9
    # a cone narrows to a tip
    cone = silhouette("cone", (0.36, 0.36, 0.70), distance=1.5)
    cy, _ = np.nonzero(cone)
    assert cone[cy.min() + 5].sum() < 0.3 * cone[cy.max() - 15].sum()


# --- contact sheet ------------------------------------------------------------------------------
def test_contact_sheet(tmp_path, monkeypatch):
    from robot_agent.scene_classifier import SceneClassifier, SceneModel
    from experiments import contact_sheet as cs
    from shared.detection import Detection

    site = load_site(site_path("site2"))
    sheet = cs.make_contact_sheet(site, tmp_path / "a.png", frames=4, classifier=False, scale=0.2, progress=False)
    assert sheet.path.stat().st_size > 20_000 and sheet.classifier is None
    assert len(sheet.frames) == 4 and [f.index for f in sheet.frames] == sorted(f.index for f in sheet.frames)
    assert {f.true_label for f in sheet.frames} == set(site.labels)  # every label of the route is shown
    for f in sheet.frames:
        assert f.true_label == site.label_at((f.pose.x, f.pose.y)) and f.depth.dtype == np.uint16

    # the classifier's label is drawn when one is available (here: a stand-in detector that
    # always sees a car, and a model in which a car means parking lot)
    class CarDetector:
        def detect(self, image, classes=None):
            return [Detection("car", 0.9, (0.0, 0.0, 10.0, 10.0))]

    site = box_site(objects=[{"id": "c", "cls": "car", "color": "red", "pose": [6, 3, 0], "size": [4.3, 1.8, 1.45]}])
    site.route.waypoints = [[1.0, 1.0], [4.0, 1.0], [4.0, 4.0]]
    labels = ["office", "parking_lot"]
    theta = np.array([[0.9 if lab == "parking_lot" else 0.05] for lab in labels])
    model = SceneModel(labels=labels, classes=["car"], theta=theta, prior=np.full(len(labels), 1 / len(labels)))
    monkeypatch.setattr(cs, "load_scene_classifier", lambda s: (SceneClassifier(model, CarDetector()), "stand-in"))
    sheet = cs.make_contact_sheet(site, tmp_path / "b.png", frames=2, warmup=3, scale=0.2, progress=False)
    assert sheet.classifier == "stand-in" and all(f.predicted_label == "parking_lot" for f in sheet.frames)
    assert all(f.true_label == "office" for f in sheet.frames) and sheet.agreement == 0.0
    assert sheet.path.exists()
