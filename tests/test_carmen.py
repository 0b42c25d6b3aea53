import bz2
import math

import numpy as np
import pytest

from robot_agent.localization.carmen import (
    CarmenError,
    LaserFov,
    LaserRecord,
    OdomRecord,
    beam_angles,
    parse_line,
    read_log,
    read_scans,
)

FLASER = "FLASER 5 1.00 2.00 81.91 3.50 0.40 1.0 2.0 0.5 1.0 2.0 0.5 976052857.337530 nohost 0.000246"
RLASER = "RLASER 3 1.0 1.0 1.0 0 0 0 0.1 0.2 0.3 12.5 host 0.1"
ODOM = "ODOM 0.100000 -0.200000 -0.002458 0.3 0.0 0.0 976052857.337284 nohost 0.000000"


TOY_FOV = {"FLASER": LaserFov(180), "RLASER": LaserFov(180)}  # the toy lines' 5 and 3 beams say no field of view


def test_parse_laser_line():
    r = parse_line(FLASER, fov=TOY_FOV)
    assert isinstance(r, LaserRecord) and r.kind == "FLASER"
    np.testing.assert_allclose(r.ranges, [1.0, 2.0, 81.91, 3.5, 0.4], rtol=1e-6)
    assert r.ranges.dtype == np.float32
    assert (r.odom.x, r.odom.y, r.odom.yaw) == (1.0, 2.0, 0.5)
    assert r.stamp_text == "976052857.337530"  # kept as written
    assert r.ipc_timestamp == pytest.approx(976052857.33753)
    assert r.angle_min == pytest.approx(-math.pi / 2)
    assert r.mount_yaw == 0.0


def test_parse_rear_laser_and_odom():
    r = parse_line(RLASER, fov=TOY_FOV)
    assert r.kind == "RLASER" and r.mount_yaw == pytest.approx(math.pi)
    assert (r.odom.x, r.odom.y, r.odom.yaw) == (0.1, 0.2, 0.3)
    o = parse_line(ODOM)
    assert isinstance(o, OdomRecord) and o.pose.x == 0.1 and o.pose.y == -0.2 and o.tv == 0.3
    assert o.stamp_text == "976052857.337284"


def test_skips_comments_and_other_messages():
    assert parse_line("# a comment") is None
    assert parse_line("PARAM robot_frontlaser_offset 0.0 nohost 0") is None
    assert parse_line("") is None


@pytest.mark.parametrize("n,inc_deg", [(180, 1.0), (181, 1.0), (361, 0.5), (360, 0.5)])
def test_beam_angles(n, inc_deg):
    a0, inc = beam_angles(n)
    assert a0 == pytest.approx(-math.pi / 2)
    assert math.degrees(inc) == pytest.approx(inc_deg)


@pytest.mark.parametrize("line,msg", [
    ("FLASER 5 1 2 3", "needs 15 fields"),
    ("FLASER x 1 2", "no beam count"),
    ("FLASER 1 1.0 a 0 0 0 0 0 12.0 h 0", "non-numeric"),
    ("ODOM 1 2", "ODOM needs"),
])
def test_malformed_lines_name_the_problem(line, msg):
    with pytest.raises(CarmenError, match=msg):
        parse_line(line, 7)


def test_reads_plain_and_bz2(tmp_path):
    text = "\n".join(["# header", "PARAM x 1 nohost 0", "PARAM laser_front_laser_fov 180 nohost 0",
                      "PARAM laser_rear_laser_fov 180 nohost 0", ODOM, FLASER, RLASER]) + "\n"
    plain = tmp_path / "log.clf"
    plain.write_text(text)
    packed = tmp_path / "log.clf.bz2"
    packed.write_bytes(bz2.compress(text.encode()))
    for p in (plain, packed):
        recs = list(read_log(p))
        assert [type(r).__name__ for r in recs] == ["OdomRecord", "LaserRecord", "LaserRecord"]
        assert len(read_scans(p)) == 2


def test_missing_and_empty_logs(tmp_path):
    with pytest.raises(CarmenError, match="does not exist"):
        list(read_log(tmp_path / "nope.clf"))
    (tmp_path / "e.clf").write_text("# nothing\n")
    with pytest.raises(CarmenError, match="no FLASER"):
        read_scans(tmp_path / "e.clf")


def test_malformed_line_reports_line_number(tmp_path):
    p = tmp_path / "bad.clf"
    p.write_text(ODOM + "\nFLASER 3 1 2\n")
    with pytest.raises(CarmenError, match="line 2"):
        list(read_log(p))


# --- a FLASER line does not say its field of view: the log's PARAM, the caller, or refused ----------
def flaser_line(n: int) -> str:
    return f"FLASER {n} {' '.join(['2.0'] * n)} 0 0 0 0 0 0 12.5 host 0.1"


@pytest.mark.parametrize("n", [541, 682, 1081, 5])
def test_a_beam_count_no_180_degree_laser_writes_is_refused_without_a_field_of_view(n):
    with pytest.raises(CarmenError, match=rf"{n} beams.*--laser-fov"):
        parse_line(flaser_line(n), 3)


def test_the_field_of_view_comes_from_the_logs_param_or_the_caller(tmp_path):
    p = tmp_path / "hokuyo.clf"
    p.write_text("PARAM laser_front_laser_fov 270 nohost 0\n" + flaser_line(1081) + "\n")
    (r,) = read_scans(p)
    assert math.degrees(r.angle_min) == pytest.approx(-135)
    assert math.degrees(r.angle_min + 1080 * r.angle_increment) == pytest.approx(135)  # the last beam at +135°
    (r2,) = read_scans(p, LaserFov(240))  # the caller's word over the log's
    assert math.degrees(r2.angle_min) == pytest.approx(-120)
    q = tmp_path / "no_param.clf"
    q.write_text(flaser_line(1081) + "\n")
    with pytest.raises(CarmenError, match="PARAM laser_front_laser_fov"):
        read_scans(q)
    (r3,) = read_scans(q, LaserFov(270))
    assert math.degrees(r3.angle_increment) == pytest.approx(0.25)


def test_a_180_degree_count_keeps_carmens_angles_and_a_bad_field_of_view_is_refused():
    r = parse_line(flaser_line(361))
    assert math.degrees(r.angle_min) == pytest.approx(-90) and math.degrees(r.angle_increment) == pytest.approx(0.5)
    for bad in (0, -10, 400, float("nan")):
        with pytest.raises(CarmenError, match="field of view"):
            LaserFov(bad)


def rawlaser_line(n: int, stamp: float) -> str:
    inc = math.radians(270) / (n - 1)
    return (f"RAWLASER1 0 {-math.radians(135):.6f} {math.radians(270):.6f} {inc:.8f} 30 0.01 0 {n} "
            f"{' '.join(['3.0'] * n)} 0 {stamp:.6f} host 0.1")


def test_rawlaser_scans_are_posed_by_the_odometry_at_their_stamps(tmp_path):
    p = tmp_path / "raw.clf"
    lines = ["PARAM robot_frontlaser_angular_offset 0.1 nohost 0"]
    for k in range(5):  # the robot drives 0.1 m per 0.1 s along x, turning 0.05 rad per step
        lines.append(f"ODOM {0.1 * k:.3f} 0 {0.05 * k:.3f} 1.0 0 0 {100 + 0.1 * k:.6f} host 0")
        lines.append(rawlaser_line(1081, 100.05 + 0.1 * k))  # halfway to the next ODOM (the last: past it)
    p.write_text("\n".join(lines) + "\n")
    scans = read_scans(p)
    assert [s.kind for s in scans] == ["RAWLASER1"] * 4  # the last scan is past the odometry: no pose
    s = scans[1]
    assert s.odom.x == pytest.approx(0.15, abs=1e-3) and s.odom.yaw == pytest.approx(0.075, abs=1e-3)
    assert s.mount_yaw == pytest.approx(0.1) and math.degrees(s.angle_min) == pytest.approx(-135, abs=1e-3)
    assert len(s.ranges) == 1081 and s.stamp_text == "100.150000"


def test_a_log_with_laser_lines_it_cannot_pose_says_what_it_has(tmp_path):
    p = tmp_path / "raw.clf"
    p.write_text(ODOM + "\n" + rawlaser_line(5, 12.0) + "\n")
    with pytest.raises(CarmenError, match="RAWLASER1 lines need ODOM"):
        read_scans(p)
    q = tmp_path / "other.clf"
    q.write_text(ODOM + "\nRAWLASER3 0 -1.57 3.14 0.0175 50 0.01 0 3 1 2 3 0 12.0 host 0.1\n")
    with pytest.raises(CarmenError, match="RAWLASER3"):
        read_scans(q)


def test_localize_refuses_a_log_whose_field_of_view_it_cannot_tell_and_takes_the_option(tmp_path):
    from typer.testing import CliRunner

    from robot_agent.cli import app

    p = tmp_path / "wide.clf"
    p.write_text("\n".join(f"ODOM 0 0 0 0 0 0 {k}.0 host 0\n" + flaser_line(541).replace("12.5", f"{k}.5")
                           for k in range(3)) + "\n")
    r = CliRunner().invoke(app, ["map", str(p), "--out", str(tmp_path / "m.png")])
    assert r.exit_code == 2 and "541 beams" in r.output and "--laser-fov" in r.output
    r = CliRunner().invoke(app, ["map", str(p), "--out", str(tmp_path / "m.png"), "--laser-fov", "270"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "m.png").stat().st_size > 0
