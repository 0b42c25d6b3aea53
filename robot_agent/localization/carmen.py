"""CARMEN log reader (``*.clf`` or ``*.clf.bz2``): ODOM, FLASER, RLASER and ROBOTLASER1 lines.

Line formats (from the log headers)::

    ODOM   x y theta tv rv accel                                    ipc_timestamp ipc_hostname logger_timestamp
    FLASER n r1 .. rn  x y theta  odom_x odom_y odom_theta          ipc_timestamp ipc_hostname logger_timestamp
    RLASER (same as FLASER, rear laser)
    ROBOTLASER1 laser_type start_angle field_of_view angular_resolution maximum_range accuracy remission_mode
           n r1 .. rn  [num_remissions m1 .. mk]  laser_x laser_y laser_theta  robot_x robot_y robot_theta
           tv rv forward_safety_dist side_safety_dist turn_axis   ipc_timestamp ipc_hostname logger_timestamp

    RAWLASER1 laser_type start_angle field_of_view angular_resolution maximum_range accuracy remission_mode
           n r1 .. rn  num_remissions m1 .. mk                      ipc_timestamp ipc_hostname logger_timestamp

RAWLASER1 carries no pose: it is read only from a log without posed laser lines, each scan posed by
the odometry interpolated at its stamp (the mount's heading from ``PARAM robot_frontlaser_angular_offset``).
ROBOTLASER1 (the SLAM benchmark's logs) gives its beam angles itself; its robot pose is the
odometry and the laser's heading relative to it is the mount; older writers leave the
remissions out, which the field count tells apart.

Other message types (SYNC, TRUEPOS, ...) and ``#`` comments are skipped. FLASER and RLASER
lines do not say which angles their beams cover. The log's ``PARAM laser_front_laser_fov`` /
``laser_rear_laser_fov`` (degrees, centred on the laser's heading) does, and so does the
caller (:class:`LaserFov`, ``robot-agent localize --laser-fov``); without either, a 180/181-beam
line is CARMEN's 180° at 1°, a 360/361-beam line 180° at 0.5°, and any other count is refused:
a 270° laser read as a 180° one would bend every wall, and nothing downstream could tell.
Timestamps are kept both as floats and as the text written in the log, so a pose file can
echo them exactly.
"""
from __future__ import annotations

import bz2
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from shared.geometry import Pose2D


class CarmenError(ValueError):
    """A CARMEN log is missing or has a malformed line."""


@dataclass(frozen=True, slots=True)
class OdomRecord:
    pose: Pose2D
    tv: float
    rv: float
    ipc_timestamp: float
    stamp_text: str


@dataclass(frozen=True, slots=True)
class LaserRecord:
    kind: str  # "FLASER" | "RLASER" | "ROBOTLASER1" | "RAWLASER1" (posed by ODOM)
    ranges: np.ndarray  # float32, metres
    angle_min: float
    angle_increment: float
    laser_pose: Pose2D  # pose of the laser as logged (often = odometry)
    odom: Pose2D  # wheel-odometry pose of the robot at the scan
    ipc_timestamp: float
    stamp_text: str

    @property
    def mount_yaw(self) -> float:
        if self.kind in ("ROBOTLASER1", "RAWLASER1"):
            return math.remainder(self.laser_pose.yaw - self.odom.yaw, 2 * math.pi)
        return math.pi if self.kind == "RLASER" else 0.0


STANDARD_BEAMS = (180, 181, 360, 361)  # counts that CARMEN's 180° lasers write (1° or 0.5°)
FOV_PARAMS = {"FLASER": "laser_front_laser_fov", "RLASER": "laser_rear_laser_fov"}


@dataclass(frozen=True, slots=True)
class LaserFov:
    """The angles a FLASER/RLASER laser's beams cover, which those lines do not carry: ``fov_deg``
    centred on the laser's heading, the beams evenly spaced with one at each end."""
    fov_deg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fov_deg) and 0 < self.fov_deg <= 360):
            raise CarmenError(f"a laser's field of view must be in (0, 360] degrees, got {self.fov_deg}")

    def angles(self, n: int) -> tuple[float, float]:
        fov = math.radians(self.fov_deg)
        return (-fov / 2, fov / (n - 1) if n > 1 else 0.0)


def beam_angles(n: int) -> tuple[float, float]:
    """(angle_min, angle_increment) of an ``n``-beam 180° CARMEN laser."""
    if n <= 1:
        return (-math.pi / 2, 0.0)
    inc = math.pi / (n - 1) if n % 2 == 1 else math.pi / n
    return (-math.pi / 2, inc)


def flaser_angles(kind: str, n: int, fov: LaserFov | None, lineno: int) -> tuple[float, float]:
    """The beam angles of an ``n``-beam FLASER/RLASER line: from ``fov`` when known, else CARMEN's
    180° for the counts it writes; any other count is refused (its field of view is a guess)."""
    if fov is not None:
        return fov.angles(n)
    if n in STANDARD_BEAMS:
        return beam_angles(n)
    raise CarmenError(f"line {lineno}: {kind} with {n} beams, and the log does not say the laser's field of view "
                      f"(no PARAM {FOV_PARAMS[kind]}); {n} beams is not one of CARMEN's 180° scans "
                      f"({'/'.join(map(str, STANDARD_BEAMS))}): pass --laser-fov DEGREES")


def open_log(path: str | Path):
    """Open a CARMEN log as text, bz2-compressed or plain (decided by the file's magic)."""
    p = Path(path)
    if not p.is_file():
        raise CarmenError(f"CARMEN log {p} does not exist")
    with open(p, "rb") as f:
        magic = f.read(3)
    if magic == b"BZh":
        return bz2.open(p, "rt", encoding="ascii", errors="replace")
    return open(p, "rt", encoding="ascii", errors="replace")


def _floats(tokens: list[str], what: str, lineno: int) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise CarmenError(f"line {lineno}: {what} has a non-numeric field") from None


def _finite(values: list[float], what: str, lineno: int) -> None:
    if not all(math.isfinite(v) for v in values):
        raise CarmenError(f"line {lineno}: {what} has a non-finite field (nan/inf)")


def parse_line(line: str, lineno: int = 0, fov: dict[str, LaserFov] | None = None) -> OdomRecord | LaserRecord | None:
    """Parse one log line; ``None`` for comments and message types this reader skips. ``fov``:
    the field of view of the FLASER / RLASER laser, by line kind, where known."""
    tok = line.split()
    if not tok or tok[0].startswith("#"):
        return None
    kind = tok[0]
    if kind == "ODOM":
        if len(tok) < 10:
            raise CarmenError(f"line {lineno}: ODOM needs 9 fields, got {len(tok) - 1}")
        x, y, th, tv, rv, _acc = _floats(tok[1:7], "ODOM", lineno)
        _finite([x, y, th], "ODOM pose", lineno)
        ts = tok[7]
        return OdomRecord(Pose2D(x, y, th), tv, rv, _floats([ts], "ODOM timestamp", lineno)[0], ts)
    if kind in ("FLASER", "RLASER"):
        n = _beam_count(tok, 1, kind, lineno)
        if n < 0 or len(tok) < 2 + n + 9:
            raise CarmenError(f"line {lineno}: {kind} with {n} beams needs {n + 10} fields, got {len(tok)}")
        ranges = np.asarray(_floats(tok[2:2 + n], kind, lineno), dtype=np.float32)
        rec = _laser(kind, ranges, 0.0, 0.0, tok[2 + n:8 + n], kind, tok[8 + n], lineno)  # (a bad field first)
        a0, inc = flaser_angles(kind, n, (fov or {}).get(kind), lineno)
        return replace(rec, angle_min=a0, angle_increment=inc)
    if kind == "ROBOTLASER1":
        return _robotlaser(tok, lineno)
    return None


def _beam_count(tok: list[str], at: int, kind: str, lineno: int) -> int:
    try:
        return int(tok[at])
    except (IndexError, ValueError):
        raise CarmenError(f"line {lineno}: {kind} has no beam count") from None


def _laser(kind: str, ranges: np.ndarray, a0: float, inc: float, poses: list[str], poses_what: str,
           ts: str, lineno: int) -> LaserRecord:
    """A scan record from its ranges, beam angles, the six laser + odometry pose fields and the
    timestamp field; the poses must be finite (ranges may be NaN/inf: dropped as no-returns)."""
    lx, ly, lth, ox, oy, oth = _floats(poses, poses_what, lineno)
    _finite([lx, ly, lth, ox, oy, oth], f"{kind} pose", lineno)
    return LaserRecord(kind, ranges, a0, inc, Pose2D(lx, ly, lth), Pose2D(ox, oy, oth),
                       _floats([ts], f"{kind} timestamp", lineno)[0], ts)


def _robotlaser(tok: list[str], lineno: int) -> LaserRecord:
    n = _beam_count(tok, 8, "ROBOTLASER1", lineno)
    if n < 0 or len(tok) < 9 + n + 14:
        raise CarmenError(f"line {lineno}: ROBOTLASER1 with {n} beams needs at least {n + 22} fields, got {len(tok) - 1}")
    a0, fov, inc, _max_range = _floats(tok[2:6], "ROBOTLASER1", lineno)
    _finite([a0, fov, inc], "ROBOTLASER1 beam angles", lineno)
    ranges = np.asarray(_floats(tok[9:9 + n], "ROBOTLASER1", lineno), dtype=np.float32)
    at = 9 + n  # remissions (count, values) when the field count says so
    m = int(tok[at]) if tok[at].isdigit() else -1
    if m >= 0 and len(tok) >= at + 1 + m + 14:
        at += 1 + m
    elif len(tok) > 9 + n + 14:
        raise CarmenError(f"line {lineno}: ROBOTLASER1 with {n} beams has {len(tok) - 1} fields: "
                          "neither with nor without remissions")
    return _laser("ROBOTLASER1", ranges, a0, inc, tok[at:at + 6], "ROBOTLASER1 pose", tok[at + 11], lineno)


def _param_fov(tok: list[str], lineno: int) -> tuple[str, LaserFov] | None:
    """(line kind, field of view) of a ``PARAM laser_front_laser_fov 270 …`` line, else None."""
    kind = {v: k for k, v in FOV_PARAMS.items()}.get(tok[1] if len(tok) > 2 else "")
    if kind is None:
        return None
    return kind, LaserFov(_floats(tok[2:3], f"PARAM {tok[1]}", lineno)[0])


def read_log(path: str | Path, fov: LaserFov | None = None) -> Iterator[OdomRecord | LaserRecord]:
    """Every ODOM / FLASER / RLASER / ROBOTLASER1 record of a log, in file order. ``fov``: the
    front laser's field of view (over the log's own PARAM); the rear laser's comes from its PARAM."""
    fovs: dict[str, LaserFov] = {}
    with open_log(path) as f:
        for lineno, line in enumerate(f, 1):
            if line.startswith("PARAM "):
                found = _param_fov(line.split(), lineno)
                if found is not None:
                    fovs[found[0]] = found[1]
                continue
            rec = parse_line(line, lineno, fovs | ({"FLASER": fov} if fov is not None else {}))
            if rec is not None:
                yield rec


@dataclass(frozen=True, slots=True)
class RawLaser:
    """A RAWLASER1 line: the front laser's beams with their angles, but no pose (the ODOM lines give it)."""
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    ipc_timestamp: float
    stamp_text: str


def parse_rawlaser(line: str, lineno: int = 0) -> RawLaser | None:
    """``RAWLASER1 laser_type start_angle fov resolution max_range accuracy remission_mode n r1..rn
    num_remissions m1..mk ipc_timestamp ipc_hostname logger_timestamp``; None for other lines."""
    tok = line.split()
    if not tok or tok[0] != "RAWLASER1":
        return None
    n = _beam_count(tok, 8, "RAWLASER1", lineno)
    if n < 0 or len(tok) < 9 + n + 4:
        raise CarmenError(f"line {lineno}: RAWLASER1 with {n} beams needs at least {n + 12} fields, got {len(tok) - 1}")
    a0, _fov, inc = _floats(tok[2:5], "RAWLASER1", lineno)
    _finite([a0, inc], "RAWLASER1 beam angles", lineno)
    ranges = np.asarray(_floats(tok[9:9 + n], "RAWLASER1", lineno), dtype=np.float32)
    m = int(tok[9 + n]) if tok[9 + n].isdigit() else -1
    if m < 0 or len(tok) != 9 + n + 1 + m + 3:
        raise CarmenError(f"line {lineno}: RAWLASER1 with {n} beams has {len(tok) - 1} fields")
    ts = tok[-3]
    return RawLaser(ranges, a0, inc, _floats([ts], "RAWLASER1 timestamp", lineno)[0], ts)


def _posed(raw: list[RawLaser], odom: list[OdomRecord], mount_yaw: float, path) -> list[LaserRecord]:
    """RAWLASER1 scans posed by the odometry at their stamps (linear between the two ODOM lines around
    each; a scan outside the odometry's time span has no pose and is left out)."""
    if len(odom) < 2:
        raise CarmenError(f"{path}: RAWLASER1 lines need ODOM lines around them for their poses; the log has "
                          f"{len(odom)}")
    t = np.array([o.ipc_timestamp for o in odom])
    order = np.argsort(t, kind="stable")
    t, odom = t[order], [odom[i] for i in order]
    out = []
    for r in raw:
        k = int(np.searchsorted(t, r.ipc_timestamp))
        if k == 0 or k >= len(t):
            continue
        a, b = odom[k - 1].pose, odom[k].pose
        f = (r.ipc_timestamp - t[k - 1]) / max(t[k] - t[k - 1], 1e-9)
        pose = a.compose(Pose2D(*(f * v for v in a.between(b).as_tuple())))
        laser = pose.compose(Pose2D(0.0, 0.0, mount_yaw))
        out.append(LaserRecord("RAWLASER1", r.ranges, r.angle_min, r.angle_increment, laser, pose,
                               r.ipc_timestamp, r.stamp_text))
    return out


def _raw_scans(path) -> list[LaserRecord]:
    """The RAWLASER1 scans of a log that has no posed laser lines, posed by its ODOM lines."""
    raw, odom, mount = [], [], 0.0
    with open_log(path) as f:
        for lineno, line in enumerate(f, 1):
            if line.startswith("RAWLASER1 "):
                raw.append(parse_rawlaser(line, lineno))
            elif line.startswith("ODOM "):
                odom.append(parse_line(line, lineno))
            elif line.startswith("PARAM robot_frontlaser_angular_offset "):
                mount = _floats(line.split()[2:3], "PARAM robot_frontlaser_angular_offset", lineno)[0]
    return _posed(raw, odom, mount, path) if raw else []


def read_scans(path: str | Path, fov: LaserFov | None = None) -> list[LaserRecord]:
    """The log's laser scans (FLASER, RLASER and ROBOTLASER1, else RAWLASER1 posed by ODOM), in file order."""
    scans = [r for r in read_log(path, fov) if isinstance(r, LaserRecord)] or _raw_scans(path)
    if not scans:
        with open_log(path) as f:
            kinds = sorted({t[0] for t in (line.split() for line in f) if t and not t[0].startswith("#")})
        raise CarmenError(f"{path}: no FLASER/RLASER/ROBOTLASER1 lines found (the log has "
                          f"{', '.join(kinds) if kinds else 'no messages'}; of the laser lines without poses "
                          f"only RAWLASER1, with ODOM lines, is read)")
    if {"FLASER", "ROBOTLASER1"} <= {r.kind for r in scans}:  # the front laser written in both formats: once
        scans = [r for r in scans if r.kind != "FLASER"]
    return scans
