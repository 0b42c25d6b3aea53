"""Real RGB-D sequences as the robot's sensors: :class:`RGBDReplaySource`.

Four layouts are read; :func:`open_sequence` tries them in this order, by what the folder holds:

1. **TUM RGB-D** (``rgb.txt`` or ``depth.txt``): ``stamp path`` lines, associated within 20 ms,
   optional ``groundtruth.txt`` (``stamp tx ty tz qx qy qz qw``), depth scale 5000 per metre; the
   intrinsics from ``camera-intrinsics.txt`` if present, else the ROS default (525, 319.5, 239.5).
2. **TUM associations** (``associations.txt``, also ``association.txt`` / ``associate.txt``: what
   TUM's ``associate.py`` writes; ICL-NUIM's TUM-compatible release): ``t_rgb rgb/x.png t_depth
   depth/x.png`` lines, or depth first (the column is told by its path: a ``depth`` folder, an
   ``rgb``/``color``/``image`` folder, a ``.jpg``); poses from ``groundtruth.txt`` or the one
   ``*.gt.freiburg`` (TUM trajectory lines), depth in 1/5000 m, registered, as TUM; but the folder names
   no camera: the intrinsics from ``camera-intrinsics.txt``, a camera file or ``--intrinsics``, never the
   TUM benchmark's defaults.
3. **7-Scenes**: ``frame-NNNNNN.color.(jpg|png)``, ``frame-NNNNNN.depth.png`` (16-bit mm, 0 or
   65535 = no reading), ``frame-NNNNNN.pose.txt`` (camera-to-world 4x4) and
   ``camera-intrinsics.txt`` (3x3, the depth camera's). The colour camera is not registered to
   the depth camera: :class:`Registration` maps a colour pixel to its depth pixel (measured on
   the redkitchen frames, ``shared/data/rgbd/README.md``) and the depth image handed on is
   resampled onto the colour pixels, with the colour camera's intrinsics.
4. **Paired folders**: ``rgb/``, ``color/``, ``colour/`` or ``image/`` beside ``depth/``, frames paired
   by file stem (``000000.jpg`` + ``000000.png``; Redwood's ``image/`` + ``depth/``), optional
   ``pose/STEM.txt`` (camera-to-world 4x4), numbered frames at 30 Hz. The layout does not fix the
   depth unit: a camera file or ``--depth-scale`` must give it, except in a ScanNet export
   (``intrinsic/intrinsic_depth.txt``, ``intrinsic_color.txt``: 4x4 each; millimetres), whose colour
   images, larger than the depth, are resampled onto the depth camera's pixels
   (:class:`ColorToDepth`: a shared optical centre, the two intrinsic matrices); the intrinsics
   from the depth file, else ``camera-intrinsics.txt``, else a camera file or ``--intrinsics``.

A hand-held camera has six degrees of freedom, the agent's pose three: the world frame is
*levelled* (its up axis from the dominant horizontal plane of the first frame, floor or table,
found by RANSAC), the robot's :class:`Pose2D` is the camera's position and heading
in that frame (origin: below the first camera position, on the floor), and the camera-to-base
extrinsics of each frame carry its height, pitch and roll.
Camera poses come from kiss-icp on the depth point clouds (:class:`DepthOdometry`, ``poses="icp"``,
anchored at the dataset's first pose when there is one) or from the dataset (``poses="dataset"``);
``poses="auto"``: the dataset's when the folder has them (``.pose.txt`` files, ``groundtruth.txt``,
``*.gt.freiburg``, ``pose/``), else kiss-icp.

A frame that cannot be read (missing or corrupt file, wrong size, a pose that is not 4x4) is
skipped with a problem naming the file (:attr:`RGBDReplaySource.problems`); the rest plays.
"""
from __future__ import annotations

import functools
import logging
import math
import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from robot_agent.pose_check import PAIRS, SHIFTS, Convention, PoseCheck, check_poses, parse_convention, pick_pairs
from robot_agent.sources import CHECK_FRAMES, RGBDImage, SensorFrame, SourceError
from shared.camera import Intrinsics
from shared.camera_model import (
    KINECT_V1,
    SEVEN_SCENES_REGISTRATION,
    CameraModel,
    CameraModelError,
    CameraSpec,
    Pinhole,
    Registration,
    find_camera_file,
    load_camera_file,
    resolve,
)
from shared.depth_check import check_depth
from shared.geometry import Pose2D, quaternion_matrix, rotation_angle_deg
from shared.messages import DepthSensor
from shared.regions import RegionMap
from shared.room_geometry import IntrinsicsCheck, check_intrinsics, warning_code
from shared.vocabulary import SCENE_LABELS

log = logging.getLogger("cnlu.agent")

TUM_DEFAULT = (525.0, 525.0, 319.5, 239.5)
INVALID_DEPTH = (0, 65535)
ASSOCIATION_FILES = ("associations.txt", "association.txt", "associate.txt")
COLOR_FOLDERS = ("rgb", "color", "colour", "image")
COLOR_SUFFIXES = (".jpg", ".jpeg", ".png")
PAIRED_RATE_HZ = 30.0  # a paired folder's numbered frames: ScanNet, Redwood and most exports record at 30 Hz



class SequenceError(SourceError):
    """A sequence that cannot be played at all (no frames, no intrinsics, unknown layout)."""


INTRINSICS_CHECK_FRAMES = 8  # the focal-length check reads this many frames, spread over the sequence


class DepthCheckFailed(SequenceError):
    """The first frames' depth is not what the camera model says (the message names the likely cause)."""

    def __init__(self, line: str, cause: str):
        super().__init__(line)
        self.cause = cause


class PoseCheckFailed(SequenceError):
    """The dataset's poses do not move as its depth does (the message names the likely convention)."""

    def __init__(self, line: str, cause: str):
        super().__init__(line)
        self.cause = cause


class FrameProblem(ValueError):
    """One frame that cannot be read; the message names the file."""


@dataclass(frozen=True, slots=True)
class FrameRef:
    index: int
    stamp: float
    color: Path
    depth: Path
    pose_file: Path | None = None  # 7-Scenes: read lazily (a bad one only drops its frame)
    pose: np.ndarray | None = None  # TUM: from groundtruth.txt


@dataclass(frozen=True, slots=True)
class ColorToDepth:
    """Colour images taken through other intrinsics than the depth's (a ScanNet export: 1296x968 colour,
    640x480 depth, one optical centre), resampled onto the depth camera's pixels: depth pixel (u, v) shows
    colour pixel (cx_c + fx_c / fx_d (u - cx_d), cy_c + fy_c / fy_d (v - cy_d))."""

    color: Intrinsics
    depth: Intrinsics

    def apply(self, bgr: np.ndarray) -> np.ndarray:
        c, d = self.color, self.depth
        u, v = np.meshgrid(np.arange(d.width, dtype=np.float32), np.arange(d.height, dtype=np.float32))
        mu = (c.cx + c.fx / d.fx * (u - d.cx)).astype(np.float32)
        mv = (c.cy + c.fy / d.fy * (v - d.cy)).astype(np.float32)
        if c.fx / d.fx > 1.5:  # average the colour pixels each depth pixel covers, then sample
            k = int(c.fx / d.fx)
            bgr = cv2.blur(bgr, (k, k))
        return cv2.remap(bgr, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def color_intrinsics(depth: Intrinsics, reg: Registration, du_nominal: float = 8.0) -> Intrinsics:
    """The colour camera's intrinsics implied by ``reg`` (at the nominal horizontal offset)."""
    if reg.identity:
        return depth
    return Intrinsics(depth.width, depth.height, depth.fx / reg.scale, depth.fy / reg.scale,
                      depth.cx - du_nominal / reg.scale, depth.cy - reg.dv / reg.scale)


def register_depth(depth: np.ndarray, intr: Intrinsics, reg: Registration, metres_per_unit: float = 0.001) -> np.ndarray:
    """The depth image resampled onto the colour pixels (nearest neighbour; 0 where none)."""
    if reg.identity:
        return depth
    h, w = depth.shape
    uc, vc = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    ub = intr.cx + reg.scale * (uc - intr.cx)
    vd = np.rint(intr.cy + reg.scale * (vc - intr.cy) + reg.dv).astype(np.int32)
    out = np.zeros_like(depth)
    d0 = None
    for _ in range(2):  # the offset depends on the depth it lands on: sample, then re-sample at that depth
        du = (np.full_like(ub, (reg.du_min + reg.du_max) / 2) if d0 is None
              else np.clip(reg.du0 + reg.du_per_m * d0, reg.du_min, reg.du_max))
        ud = np.rint(ub + du).astype(np.int32)
        ok = (ud >= 0) & (ud < w) & (vd >= 0) & (vd < h)
        out = np.zeros_like(depth)
        out[ok] = depth[vd[ok], ud[ok]]
        d0 = np.where(out > 0, out.astype(np.float32) * metres_per_unit, 1.5)
    return out


def _read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    try:
        m = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as e:
        raise FrameProblem(f"{path}: cannot read a {shape[0]}x{shape[1]} matrix ({e})") from None
    if m.shape != shape or not np.isfinite(m).all():
        raise FrameProblem(f"{path}: expected a {shape[0]}x{shape[1]} matrix of numbers, got shape {m.shape}")
    return m


def _tum_list(path: Path) -> list[tuple[float, list[str]]]:
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            rows.append((float(parts[0]), parts[1:]))
        except ValueError:
            raise SequenceError(f"{path}:{n}: not a 'timestamp ...' line: {line[:60]!r}") from None
    return rows


def _quat_matrix(t: list[float]) -> np.ndarray:
    tx, ty, tz, qx, qy, qz, qw = t
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(qx, qy, qz, qw)
    m[:3, 3] = tx, ty, tz
    return m


class CameraSequence:
    """What the camera model of a sequence says of the frames it hands on, the same for a sequence on
    disk (:class:`RGBDSequence`) and one in a ROS bag (:class:`robot_agent.ros.bag.BagSequence`); each
    has its ``camera`` (:class:`CameraModel`) and its ``depth_intrinsics``."""

    @property
    def depth_scale(self) -> float:
        """Metres per unit of the depth handed on (after the camera model's bit shift; a bag's depth:
        millimetres, 16UC1 as is, 32FC1 converted)."""
        return self.camera.metres_per_unit

    @property
    def registration(self) -> Registration:
        return self.camera.registration

    @property
    def intrinsics(self) -> Intrinsics:
        """The intrinsics of the colour image (and of the registered depth image handed on)."""
        return color_intrinsics(self.depth_intrinsics, self.registration)


@dataclass
class RGBDSequence(CameraSequence):
    """The frames of a sequence on disk (nothing decoded until :meth:`read`) and its camera model."""

    root: Path
    layout: str  # "7scenes" | "tum" | "tum-associations" | "paired" | "scannet"
    camera: CameraModel
    size: tuple[int, int]  # width, height of the frames
    frames: list[FrameRef]
    rate_hz: float = 30.0
    problems: list[str] = field(default_factory=list)
    color_to_depth: ColorToDepth | None = None  # colour resampled onto the depth pixels (ScanNet)
    pose_convention: Convention | None = None  # how the pose files were written, when not camera-to-world OpenCV

    @property
    def depth_intrinsics(self) -> Intrinsics:
        return self.camera.depth_intrinsics(*self.size)

    def pose(self, ref: FrameRef) -> np.ndarray | None:
        """The frame's camera-to-world (OpenCV camera axes) from the dataset, read in :attr:`pose_convention`."""
        m = self._stored_pose(ref)
        return m if m is None or self.pose_convention is None else self.pose_convention.to_camera_to_world(m)

    def _stored_pose(self, ref: FrameRef) -> np.ndarray | None:
        if ref.pose is not None:
            return ref.pose
        if ref.pose_file is None:
            return None
        if not ref.pose_file.exists():
            raise FrameProblem(f"{ref.pose_file}: pose file missing")
        m = _read_matrix(ref.pose_file, (4, 4))
        r = m[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise FrameProblem(f"{ref.pose_file}: not a rigid 4x4 transform (rotation not orthonormal or last row not 0 0 0 1)")
        return m

    def read_raw(self, ref: FrameRef) -> tuple[np.ndarray, np.ndarray]:
        """(colour BGR uint8, depth uint16 as stored) of one frame; :class:`FrameProblem` naming the file."""
        for p in (ref.color, ref.depth):
            if not p.exists():
                raise FrameProblem(f"{p}: file missing")
        bgr = cv2.imread(str(ref.color), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FrameProblem(f"{ref.color}: not a readable colour image (corrupt or not an image)")
        depth = cv2.imread(str(ref.depth), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise FrameProblem(f"{ref.depth}: not a readable depth image (corrupt or not an image)")
        if self.color_to_depth is not None:
            c = self.color_to_depth.color
            if bgr.shape[:2] != (c.height, c.width):
                raise FrameProblem(f"{ref.color}: {bgr.shape[1]}x{bgr.shape[0]}, not the {c.width}x{c.height} of the "
                                   f"colour intrinsics")
            bgr = self.color_to_depth.apply(bgr)
        if depth.ndim != 2 or depth.dtype != np.uint16:
            raise FrameProblem(f"{ref.depth}: expected a single-channel 16-bit depth PNG, got {depth.dtype} "
                               f"with shape {depth.shape}")
        want = (self.size[1], self.size[0])
        if depth.shape != want or bgr.shape[:2] != want:
            raise FrameProblem(f"{ref.color.name} / {ref.depth.name}: image sizes {bgr.shape[1]}x{bgr.shape[0]} / "
                               f"{depth.shape[1]}x{depth.shape[0]} do not match the intrinsics' {want[1]}x{want[0]}")
        return bgr, depth

    def read(self, ref: FrameRef) -> tuple[np.ndarray, np.ndarray]:
        """(colour RGB uint8, depth uint16 in the camera model's units, shifted back, no reading = 0) of one frame."""
        bgr, depth = self.read_raw(ref)
        depth = depth.copy()
        depth[depth == 65535] = 0  # some 7-Scenes frames mark no reading with 65535
        if self.camera.depth_shift:
            depth >>= self.camera.depth_shift
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth

    def check(self, n: int = CHECK_FRAMES) -> None:
        """The plausibility check of the first ``n`` readable frames' depth (:mod:`shared.depth_check`);
        :class:`DepthCheckFailed` with one line naming the likely cause."""
        raw = []
        for ref in self.frames:
            if len(raw) >= n:
                break
            try:
                raw.append(self.read_raw(ref)[1])
            except FrameProblem:
                continue
        if not raw:
            raise SequenceError(f"{self.root}: none of the frames can be read (first: {self.frames[0].depth})")
        res = check_depth(raw, self.camera.depth_scale, self.camera.depth_shift)
        if not res.ok:
            raise DepthCheckFailed(f"{self.root.name}: {res.line}", res.cause)

    def check_intrinsics(self, n: int = INTRINSICS_CHECK_FRAMES) -> IntrinsicsCheck:
        """The focal-length check (:mod:`shared.room_geometry`: the room's right angles) on ``n`` frames spread
        over the sequence (more views than the first few); :class:`DepthCheckFailed` when the planes say the
        intrinsics are wrong, else the result (a warning to say when it is suspect or cannot tell)."""
        picks = sorted({int(i) for i in np.linspace(0, len(self.frames) - 1, n).round()}) if self.frames else []
        depths = []
        for i in picks:
            try:
                depths.append(self.read(self.frames[i])[1])
            except FrameProblem:
                continue
        res = check_intrinsics(depths, self.depth_intrinsics, self.camera.metres_per_unit,
                               max_range=min(self.camera.depth_range.max, 8.0))
        if not res.ok:
            raise DepthCheckFailed(f"{self.root.name}: {res.line}", res.cause)
        return res

    def check_poses(self, n: int = PAIRS) -> PoseCheck:
        """Do the dataset's poses move as the depth does? :mod:`robot_agent.pose_check` on ``n`` frame pairs of the
        first seconds; :class:`PoseCheckFailed` naming the likely convention when they clearly disagree, else the
        result (a ``poses_unverified`` warning when the depth cannot tell)."""
        @functools.cache
        def pose_of(k: int) -> np.ndarray | None:  # read when the pairs ask (the first seconds), not every pose file
            ref = self.frames[k]
            try:
                return self.pose(ref) if (ref.pose is not None or ref.pose_file is not None) else None
            except FrameProblem:
                return None

        poses = _OnDemand(pose_of, len(self.frames))
        intr, scale = self.depth_intrinsics, self.depth_scale
        step = max(1, round(math.sqrt(intr.width * intr.height / 20000)))  # about 20 000 points a frame
        far = min(self.camera.depth_range.max, 5.0)
        pairs, shifted = [], []
        for i, j in pick_pairs([r.stamp for r in self.frames], poses, n):
            try:
                pi, pj = (depth_points(self.read(self.frames[k])[1], intr, scale, step, far) for k in (i, j))
            except FrameProblem:
                continue
            pairs.append((i, j, pi, pj, poses[i], poses[j]))
            shifted.append({k: (poses[i + k], poses[j + k]) for s in SHIFTS for k in (s, -s)
                            if 0 <= i + k and j + k < len(poses) and poses[i + k] is not None and poses[j + k] is not None})
        res = check_poses(pairs, quaternions=self.layout in ("tum", "tum-associations"), name=self.root.name,
                          shifted=shifted)
        if not res.ok:
            raise PoseCheckFailed(res.line, res.cause)
        return res


class _OnDemand(Sequence):
    """A read-only sequence of ``n`` items, each made by ``get(k)`` when indexed."""

    def __init__(self, get: Callable[[int], object], n: int):
        self._get, self._n = get, n

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k: int):
        if not 0 <= k < self._n:
            raise IndexError(k)
        return self._get(k)


def _intrinsics_file(path: Path, shape: tuple[int, int] = (3, 3)) -> Pinhole:
    """A camera matrix file: a 3x3 (7-Scenes, TUM folders), or ScanNet's ``intrinsic_*.txt``, a 4x4 whose upper
    3x3 is the camera matrix (``shape`` (4, 4))."""
    try:
        k = _read_matrix(path, shape)
    except FrameProblem as e:
        raise SequenceError(f"intrinsics: {e}") from None
    return Pinhole(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]))


def _first_size(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SequenceError(f"{path}: cannot read the first depth image to learn the frame size")
    return img.shape[1], img.shape[0]


def open_sequence(root: str | Path, rate_hz: float | None = None, camera_file: str | Path | None = None,
                  options: CameraSpec | None = None) -> RGBDSequence:
    """The sequence in ``root`` (any layout of the module docstring) with its camera model: ``options`` over the camera
    file (``camera_file``, else the folder's ``camera.yaml``/``camera.json``) over the layout's facts
    (:func:`shared.camera_model.resolve`); :class:`SequenceError` when it cannot be played."""
    root = Path(root)
    if not root.is_dir():
        raise SequenceError(f"{root} is not a directory")
    cam_path = Path(camera_file) if camera_file is not None else find_camera_file(root)
    try:
        spec = load_camera_file(cam_path) if cam_path is not None else None
    except CameraModelError as e:
        raise SequenceError(str(e)) from None
    # the order of the module's docstring: the TUM lists, an associations file, 7-Scenes frames, paired folders
    if (root / "rgb.txt").exists() or (root / "depth.txt").exists():
        return _open_tum(root, rate_hz, spec, options, cam_path)
    assoc = next((root / n for n in ASSOCIATION_FILES if (root / n).is_file()), None)
    if assoc is not None:
        return _open_associations(root, assoc, rate_hz, spec, options, cam_path)
    stems = sorted({p.name.split(".")[0] for p in root.glob("frame-*.depth.png")}
                   | {p.name.split(".")[0] for p in root.glob("frame-*.color.*")})
    if stems:
        return _open_7scenes(root, stems, rate_hz, spec, options, cam_path)
    color_dir = next((root / n for n in COLOR_FOLDERS if (root / n).is_dir()), None)
    if color_dir is not None and (root / "depth").is_dir():
        return _open_paired(root, color_dir, rate_hz, spec, options, cam_path)
    raise SequenceError(f"{root}: neither the 7-Scenes layout (frame-NNNNNN.color.jpg/.depth.png/.pose.txt, "
                        f"camera-intrinsics.txt) nor the TUM layout (rgb.txt, depth.txt, groundtruth.txt), "
                        f"a TUM associations.txt, or paired folders ({'|'.join(COLOR_FOLDERS)}/ beside depth/)")


def _camera(format_facts: CameraSpec, camera_facts: CameraSpec, spec: CameraSpec | None, options: CameraSpec | None,
            cam_path: Path | None, size: tuple[int, int]) -> CameraModel:
    try:
        model = resolve(format_facts, camera_facts, spec, options,
                        file_name=cam_path.name if cam_path is not None else "camera file")
        model.depth_intrinsics(*size)
    except CameraModelError as e:
        raise SequenceError(str(e)) from None
    return model


def _open_7scenes(root: Path, stems: list[str], rate_hz: float | None, spec: CameraSpec | None,
                  options: CameraSpec | None, cam_path: Path | None) -> RGBDSequence:
    kfile = root / "camera-intrinsics.txt"
    depths = [root / f"{st}.depth.png" for st in stems if (root / f"{st}.depth.png").exists()]
    if not depths:
        raise SequenceError(f"{root}: no frame-NNNNNN.depth.png files")
    size = _first_size(depths[0])
    # the format: 16-bit millimetres, the depth camera's intrinsics in camera-intrinsics.txt;
    # the dataset's camera (Kinect v1): its measured colour-to-depth registration and range
    fmt = CameraSpec(depth_scale=1000.0, intrinsics=_intrinsics_file(kfile) if kfile.exists() else None)
    cam = CameraSpec(name=KINECT_V1.name, registration=SEVEN_SCENES_REGISTRATION,
                     depth_range={"min": KINECT_V1.min_range, "max": KINECT_V1.max_range})
    if fmt.intrinsics is None and (spec is None or spec.intrinsics is None) and (options is None or options.intrinsics is None):
        raise SequenceError(f"{root}: no intrinsics (camera-intrinsics.txt, a 3x3 matrix) in the 7-Scenes layout; "
                            f"or give --intrinsics fx,fy,cx,cy / a camera file")
    camera = _camera(fmt, cam, spec, options, cam_path, size)
    frames, problems = [], []
    numbers = []
    for stem in stems:
        m = re.fullmatch(r"frame-(\d+)", stem)
        if m is None:
            continue
        n = int(m.group(1))
        color = next((root / f"{stem}.color.{e}" for e in ("jpg", "png") if (root / f"{stem}.color.{e}").exists()),
                     root / f"{stem}.color.jpg")
        numbers.append(n)
        frames.append((n, color, root / f"{stem}.depth.png", root / f"{stem}.pose.txt"))
    # 7-Scenes records at 30 Hz; a subsampled copy keeps the frame numbers (every k-th frame)
    step = int(np.median(np.diff(numbers))) if len(numbers) > 1 else 1
    rate = rate_hz or 30.0 / max(step, 1)
    refs = [FrameRef(i, n / 30.0, c, d, pose_file=p) for i, (n, c, d, p) in enumerate(frames)]
    return RGBDSequence(root, "7scenes", camera, size, refs, rate, problems)


def _trajectory(path: Path | None) -> tuple[np.ndarray, list[tuple[float, list[str]]]]:
    """(stamps, rows) of a TUM trajectory file (``stamp tx ty tz qx qy qz qw`` lines), none when ``path`` is None."""
    rows = _tum_list(path) if path is not None else []
    return np.array([t for t, _ in rows]), rows


def _pose_at(traj: tuple[np.ndarray, list], t: float, name: str, problems: list[str]) -> np.ndarray | None:
    """The camera-to-world 4x4 of the trajectory's line within 20 ms of ``t`` (None when none is)."""
    stamps, rows = traj
    if not len(stamps):
        return None
    j = int(np.argmin(np.abs(stamps - t)))
    if abs(stamps[j] - t) > 0.02:
        return None
    vals = rows[j][1]
    if len(vals) != 7:
        problems.append(f"{name}: the line at {stamps[j]:.3f} has {len(vals)} values, not 'tx ty tz qx qy qz qw'")
        return None
    return _quat_matrix([float(v) for v in vals])


def _open_tum(root: Path, rate_hz: float | None, spec: CameraSpec | None, options: CameraSpec | None,
              cam_path: Path | None) -> RGBDSequence:
    for name in ("rgb.txt", "depth.txt"):
        if not (root / name).exists():
            raise SequenceError(f"{root}: TUM layout without {name}")
    rgb, depth = _tum_list(root / "rgb.txt"), _tum_list(root / "depth.txt")
    if not rgb or not depth:
        raise SequenceError(f"{root}: rgb.txt or depth.txt lists no frames")
    gt = _trajectory(root / "groundtruth.txt" if (root / "groundtruth.txt").exists() else None)
    problems = []
    rgb_t = np.array([t for t, _ in rgb])
    refs = []
    for t, parts in depth:  # associate each depth frame with the nearest colour frame (and pose) within 20 ms
        i = int(np.argmin(np.abs(rgb_t - t)))
        if abs(rgb_t[i] - t) > 0.02:
            problems.append(f"depth.txt: {parts[0]} at {t:.3f} has no colour frame within 20 ms")
            continue
        pose = _pose_at(gt, t, "groundtruth.txt", problems)
        refs.append(FrameRef(len(refs), t, root / rgb[i][1][0], root / parts[0], pose=pose))
    if not refs:
        raise SequenceError(f"{root}: no depth frame has a colour frame within 20 ms")
    return _tum_sequence(root, "tum", refs, problems, rate_hz, spec, options, cam_path, tum_camera=True)


def _tum_sequence(root: Path, layout: str, refs: list[FrameRef], problems: list[str], rate_hz: float | None,
                  spec: CameraSpec | None, options: CameraSpec | None, cam_path: Path | None,
                  tum_camera: bool) -> RGBDSequence:
    """A sequence in the TUM format (its lists or an associations file): its camera model and rate. The TUM
    benchmark's camera facts only with ``tum_camera`` (its own lists): an associations file alone is as often
    another dataset's (ICL-NUIM) or camera's, and names no camera."""
    size = _first_size(refs[0].depth)
    kfile = root / "camera-intrinsics.txt"
    # the format: depth 5000 units per metre, registered to colour; the TUM benchmark's camera: the ROS
    # default intrinsics (640x480 only) and a Kinect v1's range
    fmt = CameraSpec(depth_scale=5000.0, registration="registered",
                     intrinsics=_intrinsics_file(kfile) if kfile.exists() else None)
    cam = CameraSpec(name=KINECT_V1.name, intrinsics=Pinhole(fx=TUM_DEFAULT[0], fy=TUM_DEFAULT[1], cx=TUM_DEFAULT[2],
                                                          cy=TUM_DEFAULT[3], width=640, height=480),
                     depth_range={"min": KINECT_V1.min_range, "max": KINECT_V1.max_range})
    own = (spec is not None and spec.intrinsics is not None) or (options is not None and options.intrinsics is not None)
    if fmt.intrinsics is None and not own and not tum_camera:
        raise SequenceError(f"{root}: no intrinsics (camera-intrinsics.txt, a camera file or --intrinsics): a folder with "
                            f"only an associations file does not say which camera it is")
    if fmt.intrinsics is None and not own and size != (640, 480):
        raise SequenceError(f"{root}: no intrinsics (camera-intrinsics.txt, a camera file or --intrinsics), and the "
                            f"frames are {size[0]}x{size[1]}, not the 640x480 of the TUM default (525, 525, 319.5, 239.5)")
    camera = _camera(fmt, cam if tum_camera else CameraSpec(), spec, options, cam_path, size)
    span = refs[-1].stamp - refs[0].stamp
    rate = rate_hz or ((len(refs) - 1) / span if span > 0 else 30.0)
    return RGBDSequence(root, layout, camera, size, refs, rate, problems)


def _depth_column(first: str, second: str) -> int | None:
    """Which of an association line's two paths is the depth image's (0 or 1), told by its folder (``depth/``;
    ``rgb/``, ``color/``, ``image/``) or, failing that, a JPEG (colour); None when neither tells."""
    def kind(path: str) -> str | None:
        top = Path(path).parts[0].lower() if len(Path(path).parts) > 1 else ""
        if "depth" in top:
            return "depth"
        if any(c in top for c in COLOR_FOLDERS):
            return "color"
        return "color" if Path(path).suffix.lower() in (".jpg", ".jpeg") else None

    a, b = kind(first), kind(second)
    if a == "depth" or b == "color":
        return 0
    if b == "depth" or a == "color":
        return 1
    return None


def _open_associations(root: Path, assoc: Path, rate_hz: float | None, spec: CameraSpec | None,
                       options: CameraSpec | None, cam_path: Path | None) -> RGBDSequence:
    rows = _tum_list(assoc)
    if not rows:
        raise SequenceError(f"{assoc}: lists no frames")
    gts = [root / "groundtruth.txt"] if (root / "groundtruth.txt").exists() else sorted(root.glob("*.gt.freiburg"))
    if len(gts) > 1:
        raise SequenceError(f"{root}: {len(gts)} trajectories ({', '.join(p.name for p in gts)}): keep one, or name it "
                            f"groundtruth.txt")
    gt_path = gts[0] if gts else None
    gt = _trajectory(gt_path)
    problems: list[str] = []
    column = None
    refs = []
    for n, (t0, parts) in enumerate(rows, 1):
        if len(parts) != 3:
            raise SequenceError(f"{assoc}:{n}: expected 'stamp path stamp path', got {1 + len(parts)} fields")
        if column is None:
            column = _depth_column(parts[0], parts[2])
            if column is None:
                raise SequenceError(f"{assoc}:{n}: cannot tell the depth image from the colour image by their paths "
                                    f"({parts[0]}, {parts[2]}): expected a depth/ folder, or rgb/ color/ image/")
        if column == 0:
            t, depth, color = t0, parts[0], parts[2]
        else:
            t, depth, color = float(parts[1]), parts[2], parts[0]
        pose = _pose_at(gt, t, gt_path.name, problems) if gt_path is not None else None
        refs.append(FrameRef(len(refs), t, root / color, root / depth, pose=pose))
    return _tum_sequence(root, "tum-associations", refs, problems, rate_hz, spec, options, cam_path, tum_camera=False)


def _frame_number(stem: str) -> int | None:
    m = re.match(r"\d+", stem)
    return int(m.group()) if m else None


def _open_paired(root: Path, color_dir: Path, rate_hz: float | None, spec: CameraSpec | None,
                 options: CameraSpec | None, cam_path: Path | None) -> RGBDSequence:
    colors = {p.stem: p for p in sorted(color_dir.iterdir()) if p.suffix.lower() in COLOR_SUFFIXES}
    depths = {p.stem: p for p in sorted((root / "depth").glob("*.png"))}
    both = set(colors) & set(depths)
    if not both:
        raise SequenceError(f"{root}: {color_dir.name}/ ({len(colors)} images) and depth/ ({len(depths)} PNGs) share no "
                            f"file stem (frames are paired by name; a TUM folder pairs by time: rgb.txt, depth.txt)")
    numbers = {st: _frame_number(st) for st in both}
    numbered = all(v is not None for v in numbers.values())
    stems = sorted(both, key=lambda st: (numbers[st], st) if numbered else (0, st))
    problems = [f"{color_dir.name}/{colors[st].name} has no depth/{st}.png" for st in sorted(set(colors) - both)]
    problems += [f"depth/{depths[st].name} has no {color_dir.name}/{st}.* image" for st in sorted(set(depths) - both)]
    size = _first_size(depths[stems[0]])
    intr_dir, kfile = root / "intrinsic", root / "camera-intrinsics.txt"
    scannet = (intr_dir / "intrinsic_depth.txt").is_file()
    color_to_depth = None
    if scannet:
        # the export's format: millimetres, the depth camera's intrinsics; colour through its own intrinsics
        k_depth = _intrinsics_file(intr_dir / "intrinsic_depth.txt", (4, 4))
        fmt = CameraSpec(depth_scale=1000.0, registration="registered", intrinsics=k_depth)
        color_to_depth = _scannet_color(intr_dir, colors[stems[0]], k_depth, size)
    else:
        fmt = CameraSpec(intrinsics=_intrinsics_file(kfile) if kfile.exists() else None)
        csize = _first_size(colors[stems[0]])
        if csize != size:
            raise SequenceError(f"{root}: colour {csize[0]}x{csize[1]} and depth {size[0]}x{size[1]} images differ in size, "
                                f"and the folder has no intrinsic/intrinsic_color.txt + intrinsic_depth.txt to register "
                                f"them")
    if fmt.depth_scale is None and not any(s is not None and s.depth_scale is not None for s in (spec, options)):
        raise SequenceError(f"{root}: paired {color_dir.name}/ + depth/ folders do not say the depth unit: pass "
                            f"--depth-scale (1000 for millimetres, 5000 for TUM's 1/5000 m) or give depth_scale in a "
                            f"camera file")
    camera = _camera(fmt, CameraSpec(), spec, options, cam_path, size)
    pose_dir = root / "pose"
    refs = []
    for i, st in enumerate(stems):
        n = numbers[st] if numbered else i
        pose_file = pose_dir / f"{st}.txt" if pose_dir.is_dir() else None
        refs.append(FrameRef(i, n / PAIRED_RATE_HZ, colors[st], depths[st], pose_file=pose_file))
    # numbered frames keep their numbers when a copy is subsampled (every k-th): the rate falls by k
    step = int(np.median(np.diff([numbers[st] for st in stems]))) if numbered and len(stems) > 1 else 1
    rate = rate_hz or PAIRED_RATE_HZ / max(step, 1)
    return RGBDSequence(root, "scannet" if scannet else "paired", camera, size, refs, rate, problems, color_to_depth)


def _scannet_color(intr_dir: Path, first_color: Path, k_depth: Pinhole, size: tuple[int, int]) -> ColorToDepth | None:
    """How a ScanNet export's colour images map onto its depth pixels (None when they are the same camera)."""
    if not (intr_dir / "intrinsic_color.txt").is_file():
        raise SequenceError(f"{intr_dir}: intrinsic_depth.txt without intrinsic_color.txt: the colour images cannot "
                            f"be registered to the depth")
    ext = [intr_dir / f"extrinsic_{n}.txt" for n in ("color", "depth")]
    if all(p.is_file() for p in ext):  # the export's two cameras must share their pose (else colour and depth disagree)
        try:
            rel = np.linalg.inv(_read_matrix(ext[0], (4, 4))) @ _read_matrix(ext[1], (4, 4))
        except FrameProblem as e:
            raise SequenceError(f"extrinsics: {e}") from None
        angle = rotation_angle_deg(rel)
        if np.linalg.norm(rel[:3, 3]) > 0.01 or angle > 0.5:
            raise SequenceError(f"{intr_dir}: the colour and depth cameras are {np.linalg.norm(rel[:3, 3]):.3f} m and "
                                f"{angle:.1f}° apart (extrinsic_color.txt, extrinsic_depth.txt): only co-located cameras "
                                f"are registered")
    k_color = _intrinsics_file(intr_dir / "intrinsic_color.txt", (4, 4))
    cw, ch = _first_size(first_color)
    try:
        color, depth = k_color.at(cw, ch), k_depth.at(*size)
    except CameraModelError as e:
        raise SequenceError(f"{intr_dir}: {e}") from None
    if (cw, ch) == size and np.allclose([color.fx, color.fy, color.cx, color.cy], [depth.fx, depth.fy, depth.cx, depth.cy]):
        return None
    return ColorToDepth(color, depth)


# -- geometry --------------------------------------------------------------------------------

def depth_points(depth: np.ndarray, intr: Intrinsics, scale: float, step: int = 4, max_range: float = 4.0) -> np.ndarray:
    """Nx3 points in the camera's optical frame of every ``step``-th pixel with 0 < d <= ``max_range``."""
    d = depth[::step, ::step].astype(np.float64) * scale
    v, u = np.mgrid[0:depth.shape[0]:step, 0:depth.shape[1]:step]
    ok = (d > 0) & (d <= max_range)
    z = d[ok]
    return np.stack([(u[ok] - intr.cx) * z / intr.fx, (v[ok] - intr.cy) * z / intr.fy, z], axis=1)


def horizontal_plane(points: np.ndarray, up_hint: np.ndarray, max_angle_deg: float = 35.0,
                     tries: int = 4, iterations: int = 300, tolerance: float = 0.02) -> np.ndarray | None:
    """Unit normal (pointing like ``up_hint``) of the largest plane in ``points`` within ``max_angle_deg``
    of ``up_hint`` (floor or table): RANSAC (seeded, so the level frame is the same on every run), the
    winner refined by least squares on its inliers; a plane too steep is removed and the search
    repeated (``tries`` times). None when there is none."""
    rng = np.random.default_rng(0)
    pts = np.asarray(points, np.float64)
    up = np.asarray(up_hint, float) / np.linalg.norm(up_hint)
    for _ in range(tries):
        if len(pts) < 200:
            return None
        score_pts = pts[rng.choice(len(pts), min(len(pts), 3000), replace=False)]
        tri = pts[rng.integers(0, len(pts), (iterations, 3))]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-9
        n, p0 = n[ok] / norm[ok, None], tri[ok, 0]
        counts = (np.abs(n @ score_pts.T - np.sum(n * p0, axis=1)[:, None]) < tolerance).sum(axis=1)
        k = int(np.argmax(counts))
        inliers = np.abs((pts - p0[k]) @ n[k]) < tolerance
        centre = pts[inliers].mean(axis=0)
        normal = np.linalg.svd(pts[inliers] - centre, full_matrices=False)[2][2]
        normal = normal if normal @ up >= 0 else -normal
        if math.degrees(math.acos(min(1.0, float(normal @ up)))) <= max_angle_deg and inliers.sum() >= 200:
            return normal
        pts = pts[~inliers]
    return None


def level_rotation(up: np.ndarray) -> np.ndarray:
    """The 4x4 rotation that turns ``up`` into +z (smallest rotation)."""
    up = up / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(up, z), float(up @ z)
    m = np.eye(4)
    if np.linalg.norm(v) < 1e-9:
        m[:3, :3] = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        return m
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    m[:3, :3] = np.eye(3) + vx + vx @ vx / (1 + c)
    return m


ASSUMED_CAMERA_HEIGHT = 1.5  # metres: a handheld camera, used (with the warning below) when nothing else tells
FLOOR_NOT_FOUND = "floor_not_found"  # the code of the warning when the height above the floor is assumed


def floor_below(heights: np.ndarray, min_drop: float = 0.1, slab: float = 0.03, support: float = 0.03) -> float | None:
    """The camera's height above the floor (m) from the level-frame heights of one frame's points
    (camera at 0): the lowest ``slab``-thick layer at least ``min_drop`` below the camera holding
    ``support`` of the points (and 200 at least) and three times the median layer's (a plane, not a
    wall's even spread), its median; None when no layer does."""
    z = np.asarray(heights, float)
    need = max(200, support * len(z))
    z = z[z <= -min_drop]
    if len(z) < need:
        return None
    counts, edges = np.histogram(z, bins=np.arange(z.min(), -min_drop + slab, slab))
    full = np.nonzero((counts >= need) & (counts >= 3 * np.median(counts)))[0]
    if not len(full):
        return None
    lo = edges[full[0]]
    return -float(np.median(z[(z >= lo) & (z < lo + slab)]))


def levelling(cam_to_world: np.ndarray, depth: np.ndarray, intr: Intrinsics, scale: float, max_range: float = 4.0,
              level_up: bool = True, camera_height: float | None = None) -> tuple[np.ndarray, str]:
    """World -> level frame from one frame (the first): up = the normal of its largest near-horizontal
    plane (else the camera's up axis), z = 0 on the floor — ``camera_height`` below the camera when
    given, else the lowest well-supported horizontal layer of the depth (:func:`floor_below`), else
    :data:`ASSUMED_CAMERA_HEIGHT` with a warning. Also says where the floor came from
    ("given" | "depth" | "assumed")."""
    up_cam = np.array([0.0, -1.0, 0.0])  # a camera held upright: image up
    pts = depth_points(depth, intr, scale, 4, max_range)
    if level_up:
        n = horizontal_plane(pts, up_cam)
        if n is None:
            log.warning("rgbd replay: no horizontal plane in the first frame; levelling by the camera's up axis")
        else:
            up_cam = n
    lev = level_rotation(cam_to_world[:3, :3] @ up_cam)
    # the perception stages drop points near z = 0 of the base frame
    z = (pts @ (lev[:3, :3] @ cam_to_world[:3, :3]).T)[:, 2] if len(pts) else np.zeros(0)
    found = floor_below(z) if camera_height is None else None
    if camera_height is not None:
        below, source = camera_height, "given"
    elif found is not None:
        below, source = found, "depth"
    else:
        below, source = ASSUMED_CAMERA_HEIGHT, "assumed"
        log.warning("%s", floor_warning())
    lev[:3, 3] = -(lev[:3, :3] @ cam_to_world[:3, 3]) + [0.0, 0.0, below]
    return lev, source


def floor_warning() -> str:
    """The line said when the first frame shows no floor and no camera height was given."""
    return (f"[{FLOOR_NOT_FOUND}] the first frame shows no floor and no --camera-height was given: heights "
            f"assume the camera {ASSUMED_CAMERA_HEIGHT} m above the floor and may be off by that much")


def base_and_extrinsics(cam_to_level: np.ndarray) -> tuple[Pose2D, np.ndarray]:
    """The robot pose (camera position and heading on the level plane) and the camera-to-base 4x4."""
    fwd = cam_to_level[:3, 2]  # optical axis
    yaw = math.atan2(fwd[1], fwd[0]) if math.hypot(fwd[0], fwd[1]) > 1e-6 else 0.0
    base = Pose2D(float(cam_to_level[0, 3]), float(cam_to_level[1, 3]), yaw)
    return base, np.linalg.inv(base.matrix4()) @ cam_to_level


def ate(estimated: np.ndarray, reference: np.ndarray, align: bool = True) -> float:
    """RMS position error of ``estimated`` (Nx3) against ``reference`` (Nx3), after the best rigid
    alignment (Horn/Umeyama, no scale) when ``align``."""
    e, r = np.asarray(estimated, float), np.asarray(reference, float)
    if len(e) == 0:
        return float("nan")
    if align and len(e) >= 3:
        me, mr = e.mean(0), r.mean(0)
        u, _s, vt = np.linalg.svd((r - mr).T @ (e - me))
        d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
        rot = u @ d @ vt
        e = (e - me) @ rot.T + mr
    return float(np.sqrt(np.mean(np.sum((e - r) ** 2, axis=1))))


class DepthOdometry:
    """kiss-icp on the depth point clouds (3D): camera-to-first-frame poses."""

    def __init__(self, voxel_size: float = 0.05, max_range: float = 4.0, step: int = 4, threads: int = 1):
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        kc = KISSConfig()
        kc.data.deskew = False
        kc.data.max_range = max_range
        kc.data.min_range = 0.0
        kc.mapping.voxel_size = voxel_size
        kc.registration.max_num_threads = threads
        self._icp = KissICP(kc)
        self.max_range, self.step = max_range, step
        self.seconds = 0.0
        self.frames = 0

    def register(self, depth: np.ndarray, intr: Intrinsics, scale: float) -> np.ndarray:
        t = time.perf_counter()
        pts = depth_points(depth, intr, scale, self.step, self.max_range)
        self._icp.register_frame(pts, np.zeros(len(pts)))
        self.seconds += time.perf_counter() - t
        self.frames += 1
        return np.array(self._icp.last_pose, dtype=np.float64)


# -- scene labels ----------------------------------------------------------------------------

def parse_scenes(spec: str | None) -> list[tuple[float, float, str]]:
    """``"kitchen"`` or ``"kitchen@0-20,hallway@20-35"`` (seconds from the start) -> [(t0, t1, label)]."""
    if not spec:
        return []
    out = []
    for part in spec.split(","):
        label, _, span = part.strip().partition("@")
        if label not in SCENE_LABELS:
            raise SequenceError(f"--scene: unknown scene label {label!r} (known: {', '.join(SCENE_LABELS)})")
        if not span:
            out.append((-math.inf, math.inf, label))
            continue
        m = re.fullmatch(r"\s*([0-9.]+)\s*-\s*([0-9.]*)\s*", span)
        if m is None:
            raise SequenceError(f"--scene: {part!r} is not LABEL or LABEL@T0-T1 (seconds)")
        out.append((float(m.group(1)), float(m.group(2)) if m.group(2) else math.inf, label))
    return out


def scene_at(scenes: list[tuple[float, float, str]], t: float) -> str | None:
    for t0, t1, label in scenes:
        if t0 <= t < t1:
            return label
    return None


# -- the source ------------------------------------------------------------------------------

class RGBDReplaySource:
    """A real RGB-D sequence as sensor frames: one frame per image pair, camera always captured,
    pose given (kiss-icp or the dataset's), scene given when labelled (else the labeller decides)."""

    def __init__(self, root: str | Path, poses: str = "auto", scenes: str | None = None, rate_hz: float | None = None,
                 voxel_size: float = 0.05, max_frames: int | None = None, epoch: float = 0.0, level: bool = True,
                 camera_height: float | None = None, depth_sensor: DepthSensor | None | str = "camera",
                 camera_file: str | Path | None = None, camera: CameraSpec | None = None, check: bool = True,
                 regions: RegionMap | None = None, intrinsics_check: bool = True, pose_check: bool = True,
                 pose_convention: str | None = None):
        if poses not in ("auto", "icp", "dataset"):
            raise SequenceError(f"--poses must be 'auto', 'icp' or 'dataset', not {poses!r}")
        # a folder, or a sequence already opened (a bag's camera: robot_agent.ros.bag.BagSequence)
        self.seq = open_sequence(root, rate_hz, camera_file, camera) if isinstance(root, (str, Path)) else root
        if pose_convention is not None:
            self._set_convention(pose_convention)
        if check:
            self.seq.check()
        # coded warnings to say at start ((code, line)): the intrinsics suspect, or not checkable from the frames
        self.warnings: list[tuple[str, str]] = []
        self.intrinsics_check: IntrinsicsCheck | None = None
        if check and intrinsics_check and isinstance(self.seq, RGBDSequence):
            self.intrinsics_check = self.seq.check_intrinsics()
            code = warning_code(self.intrinsics_check)
            if code:
                self.warnings.append((code, self.intrinsics_check.line))
                log.warning("rgbd replay: %s", self.intrinsics_check.line)
        has_poses = any(r.pose is not None or r.pose_file is not None for r in self.seq.frames)
        self.poses = poses if poses != "auto" else ("dataset" if has_poses else "icp")
        self.scenes = parse_scenes(scenes)
        self.rate_hz = self.seq.rate_hz
        self.voxel_size = voxel_size
        self.max_frames = max_frames
        self.epoch = epoch
        self.problems = list(self.seq.problems)
        if regions is not None and self.scenes:
            raise SequenceError("--scene and --regions both give the frames' places: give one")
        self.regions = regions  # an operator's named polygons in the map frame: each frame's place
        self.labels = sorted({s for _, _, s in self.scenes}) or (regions.labels + ["unknown"] if regions else None)
        self.level_up = level
        self.camera_height = camera_height  # metres above the floor, given (else from the first frame's depth)
        # sent with every frame: the camera model's range ("camera"), or None (the stages treat the depth as exact)
        self.depth_sensor = self.seq.camera.sensor if depth_sensor == "camera" else depth_sensor
        self.floor_from = ""
        self._level: np.ndarray | None = None
        self.trajectory: list[tuple[int, np.ndarray, np.ndarray | None]] = []  # (index, estimate, dataset) cam-to-world
        self.odometry: DepthOdometry | None = None
        if self.poses == "dataset" and not has_poses:
            raise SequenceError(f"{self.seq.root}: --poses dataset, but the sequence has no poses "
                                f"(no .pose.txt files / groundtruth.txt / *.gt.freiburg / pose/)")
        self.pose_check: PoseCheck | None = None
        if check and pose_check and self.poses == "dataset" and isinstance(self.seq, RGBDSequence):
            self.pose_check = self.seq.check_poses()
            if self.pose_check.code:
                self.warnings.append((self.pose_check.code, self.pose_check.line))
                log.warning("rgbd replay: %s", self.pose_check.line)
        self.start_pose = Pose2D(0.0, 0.0, 0.0)

    def _set_convention(self, spec: str) -> None:
        try:
            conv = parse_convention(spec)
        except ValueError as e:
            raise SequenceError(str(e)) from None
        if conv is None:
            return
        if not isinstance(self.seq, RGBDSequence):
            raise SequenceError("--pose-convention applies to a sequence folder's pose files")
        if conv.quaternions and self.seq.layout not in ("tum", "tum-associations"):
            raise SequenceError(f"--pose-convention {spec}: wxyz is a quaternion order, and {self.seq.root.name}'s "
                                f"poses are 4x4 matrices ({self.seq.layout} layout)")
        self.seq.pose_convention = conv

    def __len__(self) -> int:
        n = len(self.seq.frames)
        return n if self.max_frames is None else min(n, self.max_frames)

    def _problem(self, msg: str) -> None:
        self.problems.append(msg)
        log.warning("rgbd replay: %s; frame skipped", msg)

    def _levelling(self, cam_to_world: np.ndarray, depth: np.ndarray) -> np.ndarray:
        lev, self.floor_from = levelling(cam_to_world, depth, self.seq.intrinsics, self.seq.depth_scale,
                                         self.seq.camera.depth_range.max, self.level_up, self.camera_height)
        return lev

    def frames(self) -> Iterator[tuple[FrameRef, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]:
        """(ref, colour, registered depth, camera-to-world estimate, dataset camera-to-world) per readable frame."""
        seq = self.seq
        first_dataset = None
        for ref in seq.frames[: len(self)]:
            try:
                color, depth_raw = seq.read(ref)
                dataset = seq.pose(ref) if (ref.pose is not None or ref.pose_file is not None) else None
            except FrameProblem as e:
                self._problem(str(e))
                continue
            if self.poses == "dataset" and dataset is None:
                self._problem(f"frame {ref.index}: no dataset pose")
                continue
            depth = register_depth(depth_raw, seq.depth_intrinsics, seq.registration, seq.depth_scale)
            if self.poses == "icp":
                if self.odometry is None:
                    self.odometry = DepthOdometry(self.voxel_size, max_range=seq.camera.depth_range.max)
                    first_dataset = dataset if dataset is not None else np.eye(4)
                rel = self.odometry.register(depth_raw, seq.depth_intrinsics, seq.depth_scale)
                estimate = first_dataset @ rel
            else:
                estimate = dataset
            yield ref, color, depth, estimate, dataset

    def __iter__(self) -> Iterator[SensorFrame]:
        intr = self.seq.intrinsics.as_list()
        for ref, color, depth, estimate, dataset in self.frames():
            if self._level is None:
                self._level = self._levelling(estimate, depth)
            cam = self._level @ estimate
            base, extr = base_and_extrinsics(cam)
            truth = base_and_extrinsics(self._level @ dataset)[0] if dataset is not None else None
            self.trajectory.append((ref.index, cam, None if dataset is None else self._level @ dataset))
            if not self.trajectory[:-1]:
                self.start_pose = base
            t = ref.stamp - self.seq.frames[0].stamp
            img = RGBDImage(color, depth, intr, extr, self.seq.depth_scale, sensor=self.depth_sensor)
            yield SensorFrame(stamp=self.epoch + t, odom=base, pose=base, scene=self.place(base, t),
                              true_pose=truth if self.poses == "icp" else None, _image=img)

    def place(self, base: Pose2D, t: float) -> str | None:
        """The frame's place: the region holding the robot (``unknown`` outside every one), the scene
        given for its time, or None (the labeller decides)."""
        if self.regions is not None:
            return self.regions.label_at(base.x, base.y) or "unknown"
        return scene_at(self.scenes, t)

    def ate(self) -> float:
        """Depth-odometry ATE (m, 3D, rigidly aligned) against the dataset's poses over the frames played."""
        pairs = [(e[:3, 3], d[:3, 3]) for _, e, d in self.trajectory if d is not None]
        if not pairs or self.poses != "icp":
            return float("nan")
        return ate(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))


# -- the robot over a real sequence ----------------------------------------------------------

def real_runtime(settings, source, store, labeller, class_detector=None):
    """:class:`robot_agent.runtime.RobotRuntime` whose frames' class labels (``RGBD.shows``, what OF+AP
    filters by) come from ``class_detector`` (a real-image detector, e.g. ``nanodet``) instead of the
    detector trained on simulator renders, which finds nothing real."""
    from robot_agent.class_labels import SHOWS_THRESHOLD, ClassLabeller
    from robot_agent.runtime import RobotRuntime

    class RealRobotRuntime(RobotRuntime):
        def _new_agent(self, publisher):
            agent = super()._new_agent(publisher)
            if class_detector is not None and agent.classes is not None:
                agent.classes = ClassLabeller(class_detector, SHOWS_THRESHOLD)
            return agent

    return RealRobotRuntime(settings, source, store, labeller)
