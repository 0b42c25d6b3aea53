"""Placement fixes for recall (issue 21, item 3): an object whose box's middle shows the wall
behind it (an open umbrella) is placed on its own cluster, an object behind a wall that runs
toward the camera along the box's edge (a microwave on a counter, seen at a grazing angle) on
its own points, and a weak object yields its place to an object of another class there that
rests on more evidence."""
from __future__ import annotations

import numpy as np

from perception_worker.builder import WorldModelBuilder
from perception_worker.config import DenoiseConfig, FusionConfig
from perception_worker.fusion import fuse, merge
from perception_worker.observation import FrameResult, ObjectObservation
from perception_worker.plan import parse_classifiers
from perception_worker.stages.denoise import (
    central_mask,
    denoise,
    densest_window,
    object_cluster,
    object_clusters,
    raw_points,
)
from shared.camera import D435, DEFAULT_EXTRINSICS

K = D435
BOX = (200, 120, 440, 330)


def _open_umbrella(canopy: float, wall: float) -> np.ndarray:
    """A canopy across the top of the box and a thin pole, before a wall that fills the rest."""
    x0, y0, x1, y1 = BOX
    depth = np.full((K.height, K.width), wall, np.float32)
    depth[y0:y0 + 55, x0 + 10:x1 - 10] = canopy  # the canopy: the top quarter of the box, above its middle
    depth[y0 + 55:y1, 318:324] = canopy + 0.05  # the pole
    return depth


def test_an_open_object_is_placed_on_its_own_cluster_when_the_wall_behind_fills_its_middle():
    depth = _open_umbrella(3.2, 8.0)  # the wall lies beyond the depth range
    crop = raw_points(depth, BOX, K, DEFAULT_EXTRINSICS, 1500)
    found = object_clusters(crop, BOX, 0.12, 0.2, 0.15, 15, min_extent=0.35, open_objects=True)
    assert len(found) == 2 and np.median(crop.cam_range[found[0]]) > 7 and np.median(crop.cam_range[found[1]]) < 3.5
    first = object_cluster(crop, BOX, 0.12, 0.2, 0.15, 15, min_extent=0.35)  # the first candidate, as before
    assert np.array_equal(first, found[0])
    assert denoise(depth, BOX, K, DEFAULT_EXTRINSICS, DenoiseConfig(open_objects=False), "umbrella") is None
    placed = denoise(depth, BOX, K, DEFAULT_EXTRINSICS, DenoiseConfig(), "umbrella")
    assert placed is not None and placed.cam_range.max() < 3.5
    # a wall within range that can be the object stays the object: the fallback is only for a first
    # candidate that cannot be
    near_wall = denoise(_open_umbrella(1.6, 3.0), BOX, K, DEFAULT_EXTRINSICS, DenoiseConfig(), "umbrella")
    assert near_wall is not None and np.median(near_wall.cam_range) > 2.9


def test_an_open_object_does_not_stand_in_for_a_cluster_of_implausible_size():
    # the same scene with the "canopy" a thin strip: it fails the extent test and is never a candidate
    x0, y0, x1, y1 = BOX
    depth = np.full((K.height, K.width), 8.0, np.float32)
    depth[y0:y0 + 10, x0:x1] = 3.2
    assert denoise(depth, BOX, K, DEFAULT_EXTRINSICS, DenoiseConfig(), "umbrella") is None


def test_the_depth_trim_keeps_the_object_behind_a_wall_that_runs_toward_the_camera():
    """A microwave face at 4.9 m; along the box's left edge a wall runs from 3.9 m to it without a
    gap (one range cluster). The nearest points are the wall's: cutting one class extent behind
    them keeps only wall; the densest slab of the class's extent, the microwave's face, holds more
    of the box's middle and is taken."""
    box = (300, 200, 400, 260)
    depth = np.full((K.height, K.width), 4.9, np.float32)
    cols = np.arange(300, 325)
    depth[:, 300:325] = (3.9 + (cols - 300) / 25.0)[None, :]  # the wall, 3.9 → 4.9 m
    cfg = DenoiseConfig(max_range=6.0)
    old = denoise(depth, box, K, DEFAULT_EXTRINSICS, cfg.model_copy(update={"trim_densest": False}), "microwave")
    new = denoise(depth, box, K, DEFAULT_EXTRINSICS, cfg, "microwave")
    assert old is not None and np.median(old.cam_range) < 4.5
    assert new is not None and abs(np.median(new.cam_range) - 4.9) < 0.1
    lo, hi = densest_window(np.array([1.0, 2.0, 2.05, 2.1, 2.2, 5.0]), 0.25)
    assert (lo, hi) == (2.0, 2.25)


def _obs(x, seq, cls, score=0.7, weak=True):
    return ObjectObservation(cls, score, (0, 0, 1, 1), seq, "kitchen", np.array([x, 1.0, 1.0]),
                             np.array([0.4, 0.4, 0.3]), 0.0, "white", True, weak=weak)


def test_a_weak_object_yields_its_place_to_an_object_of_another_class_with_more_evidence():
    cfg = FusionConfig()  # compete within 0.3 m
    microwave = [_obs(1.0 + 0.02 * i, i, "microwave") for i in range(3)]
    monitor = [_obs(1.1, 10, "monitor", 0.8), _obs(1.12, 11, "monitor", 0.8)]  # 2 frames, noisy-or 0.96
    got = fuse(microwave + monitor, cfg)
    assert [o.cls for o in got] == ["microwave"]  # weak against weak: more frames win
    assert sorted(o.cls for o in fuse(microwave + monitor, cfg.model_copy(update={"compete_radius": 0.0}))) == \
        ["microwave", "monitor"]
    # a strong object wins over a weak one seen more often; two strong objects both stand
    strong = [_obs(1.0, 20, "microwave", 0.5, weak=False)]
    assert [o.cls for o in fuse(strong + monitor, cfg)] == ["microwave"]
    both = fuse(strong + [_obs(1.1, 10, "monitor", 0.8, weak=False)], cfg)
    assert sorted(o.cls for o in both) == ["microwave", "monitor"]
    # another class farther away than the radius does not compete
    apart = fuse(microwave + [_obs(1.6, 10, "monitor", 0.8), _obs(1.62, 11, "monitor", 0.8)], cfg)
    assert sorted(o.cls for o in apart) == ["microwave", "monitor"]
    # the order of the evidence does not matter
    assert [o.cls for o in fuse((microwave + monitor)[::-1], cfg)] == ["microwave"]


def test_competition_is_decided_by_the_merger_not_by_each_worker():
    plan = parse_classifiers(["detector(microwave)", "detector(monitor)", "denoise", "bbox", "pose"])
    frames = [[_obs(1.0, 0, "microwave"), _obs(1.1, 1, "monitor", 0.8)],
              [_obs(1.02, 2, "microwave"), _obs(1.04, 3, "microwave"), _obs(1.12, 4, "monitor", 0.8)]]
    shards = []
    for obs in frames:
        b = WorldModelBuilder(plan, None, FusionConfig(), partial=True)
        for o in obs:
            b.add(FrameResult(o.seq, "kitchen", (0.0, 0.0, 0.0), [o]), 100)
        shards.append(b.finish().objects)
    assert [sorted(o.cls for o in s) for s in shards] == [["microwave", "monitor"]] * 2  # kept for the merger
    whole = fuse([o for obs in frames for o in obs], FusionConfig())
    merged = merge(shards, FusionConfig())
    assert [o.cls for o in merged] == [o.cls for o in whole] == ["microwave"]
    assert merged[0].observations == whole[0].observations == [0, 2, 3]


def test_the_depth_trim_keeps_an_open_umbrella_before_a_wall_that_runs_on_behind_it():
    """The canopy spans the box's top at 2.6-3.05 m; below it, in the box's middle, a hallway wall
    runs on from 3.1 to 3.9 m without a gap. The densest slab of the class's extent (the wall)
    holds more of the middle than the slab behind the nearest points, but most of it lies in that
    slab: it is the object's depth and what stands right behind, so the nearest slab is kept —
    taking the densest would place the umbrella on the wall, half a metre back."""
    box = (300, 200, 400, 300)
    depth = np.full((K.height, K.width), 8.0, np.float32)
    depth[200:225, 300:400] = np.linspace(2.6, 3.05, 100)[None, :]  # the canopy, across the box
    depth[225:300, 300:400] = np.linspace(3.1, 3.9, 100)[None, :]  # the wall, grazing
    cfg = DenoiseConfig(max_range=6.0)
    crop = raw_points(depth, box, K, DEFAULT_EXTRINSICS, cfg.max_points)
    r = crop.cam_range
    extent = cfg.class_extent["umbrella"]
    near = r <= np.percentile(r, 5) + extent
    lo, hi = densest_window(r, extent)
    dense = (r >= lo) & (r <= hi)
    central = central_mask(crop.pixels[:, 0], crop.pixels[:, 1], box)
    assert lo > np.percentile(r, 5)  # the densest slab is not the nearest one
    assert np.count_nonzero(dense & central) > np.count_nonzero(near & central)  # the old rule would switch
    assert np.count_nonzero(dense & near) > 0.5 * np.count_nonzero(dense)  # ... but the slabs share most points
    kept = denoise(depth, box, K, DEFAULT_EXTRINSICS, cfg, "umbrella")
    plain = denoise(depth, box, K, DEFAULT_EXTRINSICS, cfg.model_copy(update={"trim_densest": False}), "umbrella")
    assert kept is not None and plain is not None
    assert np.median(kept.cam_range) == np.median(plain.cam_range)
