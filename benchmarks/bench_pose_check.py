"""The pose plausibility check (``robot_agent/pose_check.py``): false stops with the right poses, stops (and the
convention named) with wrong ones, and its cost.

    .venv/bin/python benchmarks/bench_pose_check.py [--window 30] [--walks 4] [--skip-kitchen] [--skip-walks]

- The real 7-Scenes redkitchen (``../shared/data/rgbd/7scenes-redkitchen``, read in place; skipped when absent):
  windows of ``--window`` stored frames (3 Hz) starting every 10 frames, each checked as a sequence of its own
  with its poses as given, in each wrong convention (for w-first quaternions the folder is treated as a
  quaternion layout), shifted by 1 or 3 stored frames (0.33 s, 1 s: a time offset) and reversed in time.
- Simulator walks (``tests/test_pose_check.py``'s hand-held camera, 320x240, 10 Hz) from ``--walks`` starting views
  of site 1, at three speeds (4 cm + 2.5°, 1.5 cm + 1°, 0.5 cm + 0.3° a frame), written as TUM folders in a
  temporary directory.
Prints, per input and convention, how many checks passed / warned poses_unverified / stopped (and with which
cause), and the check's seconds (median, max).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robot_agent.pose_check import FLIP_Y, OPENGL
from robot_agent.rgbd_replay import PoseCheckFailed, open_sequence

SEQ = ROOT.parent / "shared" / "data" / "rgbd" / "7scenes-redkitchen"


def w_first(m: np.ndarray) -> np.ndarray:
    """The pose read as qx qy qz qw from a file that wrote qw qx qy qz."""
    x, y, z, w = Rotation.from_matrix(m[:3, :3]).as_quat()
    out = m.copy()
    out[:3, :3] = Rotation.from_quat([w, x, y, z]).as_matrix()
    return out


CONVERT = {"right": lambda m: m, "world-to-camera": np.linalg.inv, "opengl": lambda m: m @ OPENGL,
           "flip-y": lambda m: FLIP_Y @ m @ FLIP_Y, "wxyz": w_first}


def verdict(seq) -> tuple[str, float]:
    t = time.perf_counter()
    try:
        res = seq.check_poses()
        out = "pass" if res.ok and res.code is None else "unverified"
    except PoseCheckFailed as e:
        out = f"stop:{e.cause}"
    return out, time.perf_counter() - t


def with_poses(seq, name: str, whole=None):
    """``seq`` with its poses in convention ``name``, or (``whole``: the full sequence) shifted by a number of frames
    ("shifted +1 frame": each frame gets the pose of the frame after it) or reversed in time ("reversed")."""
    s = dataclasses.replace(seq, layout="tum" if name == "wxyz" else seq.layout)
    as_read = seq.pose
    if name in CONVERT:
        s.pose = lambda ref: CONVERT[name](as_read(ref))
    else:
        frames = whole.frames
        n = len(frames)
        k = int(name.split()[1]) if name != "reversed" else None
        s.pose = lambda ref: as_read(frames[n - 1 - ref.index] if k is None else frames[min(max(ref.index + k, 0), n - 1)])
    return s


def report(title: str, rows: dict[str, list[tuple[str, float]]]) -> None:
    print(f"\n{title}")
    print(f"{'poses':<18} {'checks':>6}  {'verdicts':<58} {'s median':>8} {'s max':>6}")
    for name, res in rows.items():
        counts = Counter(v for v, _ in res)
        secs = [s for _, s in res]
        says = ", ".join(f"{k} {n}" for k, n in counts.most_common())
        print(f"{name:<18} {len(res):>6}  {says:<58} {np.median(secs):>8.2f} {max(secs):>6.2f}")


def kitchen(window: int) -> None:
    if not SEQ.is_dir():
        print(f"redkitchen: skipped ({SEQ} absent)")
        return
    seq = open_sequence(SEQ)
    names = [*CONVERT, "shifted +1 frame", "shifted +3 frames", "shifted -3 frames", "reversed"]
    rows: dict[str, list] = {name: [] for name in names}
    for start in range(0, len(seq.frames) - window + 1, 10):
        part = dataclasses.replace(seq, frames=seq.frames[start:start + window])
        for name in names:
            rows[name].append(verdict(with_poses(part, name, seq)))
    report(f"redkitchen: {len(rows['right'])} windows of {window} stored frames (3 Hz), every 10 frames", rows)


def walks(n: int) -> None:
    from tests.other_cameras import object_views, world
    from tests.test_pose_check import hand_held, render, write_tum

    starts = object_views(world(), k=n)
    speeds = {"4 cm + 2.5°": (0.04, 2.5), "1.5 cm + 1°": (0.015, 1.0), "0.5 cm + 0.3°": (0.005, 0.3)}
    with tempfile.TemporaryDirectory() as tmp:
        for label, (step, turn) in speeds.items():
            rows: dict[str, list] = {name: [] for name in CONVERT}
            for k, start in enumerate(starts):
                frames = render(hand_held(start, step_m=step, turn_deg=turn))
                seq = open_sequence(write_tum(Path(tmp) / f"{label[:3]}-{k}", frames))
                for name in CONVERT:
                    rows[name].append(verdict(with_poses(seq, name)))
            report(f"simulator walks, {label} a frame at 10 Hz: {len(starts)} starts", rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--window", type=int, default=30)
    ap.add_argument("--walks", type=int, default=4)
    ap.add_argument("--skip-kitchen", action="store_true")
    ap.add_argument("--skip-walks", action="store_true")
    a = ap.parse_args()
    import open3d  # noqa: F401  (imported once here, so the timings are the check's)
    if not a.skip_kitchen:
        kitchen(a.window)
    if not a.skip_walks:
        walks(a.walks)


if __name__ == "__main__":
    main()
