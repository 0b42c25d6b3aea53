"""The focal-length check from the room's right angles (issue 28, ``shared/room_geometry.py``): how often
it stops, warns, passes or cannot tell, with the right intrinsics and with wrong ones.

    .venv/bin/python benchmarks/bench_intrinsics_check.py [--kitchen-sets 20] [--views 12] [--skip-single]

- The real 7-Scenes redkitchen (``../shared/data/rgbd/7scenes-redkitchen``, read in place; skipped when
  absent): its depth intrinsics (585, 585, 320, 240), fx/fy x0.8 and x1.2, the TUM default (525 at
  319.5, 239.5: 0.90x), an Azure-like 910 (1.56x) and a D415's 848x480 intrinsics (principal point).
  Sets of 8 frames as ``RGBDSequence.check_intrinsics`` takes them: the 12 runs of 8 consecutive stored
  frames, and ``--kitchen-sets`` random sets (seeded); then every single frame (what ``deploy.frame`` sees).
- Simulator renders of three cameras the project never saw (``tests/other_cameras.py``: 640x480 fx 525,
  848x480 fx 420, 1280x720 fx 910), ``--views`` views of site 1: each frame alone, and all views as one
  sequence; right, x0.8, x1.2 and a 640x480 camera's intrinsics.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from shared.camera import Intrinsics
from shared.room_geometry import check_intrinsics

SEQ = ROOT.parent / "shared" / "data" / "rgbd" / "7scenes-redkitchen"
KITCHEN = {"right 585": (585, 585, 320, 240), "x0.8": (468, 468, 320, 240), "x1.2": (702, 702, 320, 240),
           "TUM default 525 (0.90x)": (525, 525, 319.5, 239.5), "910 (1.56x)": (910, 910, 319.5, 239.5),
           "D415 848x480's": (420, 420, 423.5, 239.5)}
ORDER = ("focal_scale", "principal_point", "focal_scale_suspect", "cannot_tell", "ok")
SAYS = {"focal_scale": "stop", "principal_point": "stop (pp)", "focal_scale_suspect": "warn", "cannot_tell": "cannot tell",
        "ok": "ok"}


def row(name: str, results: list) -> str:
    c = Counter(r.cause for r in results)
    ks = [r.scale for r in results if np.isfinite(r.scale)]
    k = f"k median {np.median(ks):.2f} ({min(ks):.2f}-{max(ks):.2f})" if ks else "k -"
    return f"  {name:<28} " + ", ".join(f"{SAYS[o]} {c[o]}" for o in ORDER if c[o]) + f" of {len(results)}; {k}"


def kitchen(n_random: int, single: bool) -> None:
    if not SEQ.is_dir():
        print(f"redkitchen absent ({SEQ}): skipped")
        return
    depths = []
    for f in sorted(SEQ.glob("frame-*.depth.png")):
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        d[d == 65535] = 0
        depths.append(d)
    rng = np.random.default_rng(1)
    sets = [list(range(i, i + 8)) for i in range(0, len(depths) - 7, 8)]
    sets += [sorted(rng.choice(len(depths), 8, replace=False)) for _ in range(n_random)]
    print(f"redkitchen ({len(depths)} frames): sets of 8 frames ({len(sets)} sets)")
    for name, k in KITCHEN.items():
        t = time.perf_counter()
        res = [check_intrinsics([depths[i] for i in s], Intrinsics(640, 480, *k), 0.001) for s in sets]
        print(row(name, res) + f"; {1000 * (time.perf_counter() - t) / len(sets):.0f} ms per set", flush=True)
    if single:
        print("redkitchen: single frames")
        for name in ("right 585", "x0.8", "x1.2"):
            res = [check_intrinsics([d], Intrinsics(640, 480, *KITCHEN[name]), 0.001) for d in depths]
            print(row(name, res), flush=True)


def rendered(n_views: int, tmp: Path) -> None:
    from tests.other_cameras import CAMERAS, object_views, world, write_folder

    views = object_views(world(), k=n_views)
    print(f"simulator renders, {len(views)} views of site 1 (level camera 0.45 m up)")
    for cam in CAMERAS:
        f = write_folder(tmp / cam.name, cam, views)
        depths = [cv2.imread(str(d), cv2.IMREAD_UNCHANGED) for _, d, _, _ in f["frames"]]
        k = cam.intrinsics
        other = (525.0, 525.0, 319.5, 239.5) if cam.width != 640 else (420.0, 420.0, 423.5, 239.5)
        for name, (fx, fy, cx, cy) in {"right": (k.fx, k.fy, k.cx, k.cy), "x0.8": (k.fx * .8, k.fy * .8, k.cx, k.cy),
                                       "x1.2": (k.fx * 1.2, k.fy * 1.2, k.cx, k.cy), "another camera's": other}.items():
            intr = Intrinsics(cam.width, cam.height, fx, fy, cx, cy)
            one = [check_intrinsics([d], intr, 1 / cam.depth_scale, max_range=8.0) for d in depths]
            seq = check_intrinsics(depths, intr, 1 / cam.depth_scale, max_range=8.0)
            print(row(f"{cam.name} {name}", one) + f"; all {len(depths)} as one sequence: {SAYS[seq.cause]}"
                  + (f" k {seq.scale:.2f}" if np.isfinite(seq.scale) else ""), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kitchen-sets", type=int, default=20, help="random sets of 8 redkitchen frames (seeded)")
    ap.add_argument("--views", type=int, default=12, help="simulator views per camera")
    ap.add_argument("--skip-single", action="store_true", help="skip the redkitchen's single frames")
    args = ap.parse_args()
    kitchen(args.kitchen_sets, not args.skip_single)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rendered(args.views, Path(tmp))


if __name__ == "__main__":
    main()
