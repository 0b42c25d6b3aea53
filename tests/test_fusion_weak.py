"""Weak evidence confirmed by other frames (issue 21): a detection the depth stage cannot place
within its range is placed again with ``PipelineConfig.far_range`` and marked weak; fusion keeps
an object resting on weak evidence alone only when several frames confirm it, also when the
frames were perceived by different workers (partial models, then the merge)."""
from __future__ import annotations

import numpy as np

from perception_worker.builder import WorldModelBuilder
from perception_worker.config import DenoiseConfig, FusionConfig, PipelineConfig
from perception_worker.frame import Frame
from perception_worker.fusion import fuse, merge
from perception_worker.observation import FrameResult, ObjectObservation
from perception_worker.pipeline import Pipeline
from perception_worker.plan import parse_classifiers
from shared.world import WorldObject
from tests.test_perception_helpers import OBJECTS, render_store


def _obs(x, seq, score=0.9, weak=False, cls="cone"):
    return ObjectObservation(cls, score, (0, 0, 1, 1), seq, "kitchen", np.array([x, 1.0, 0.3]),
                             np.array([0.4, 0.4, 0.7]), 0.0, "orange", True, weak=weak)


def test_weak_evidence_stands_only_when_other_frames_confirm_it():
    cfg = FusionConfig()  # weak: at least 2 frames and noisy-or 0.85
    assert fuse([_obs(1.0, 0, weak=True)], cfg) == []  # one far sighting, however sure
    two = fuse([_obs(1.0, 0, 0.7, weak=True), _obs(1.05, 1, 0.7, weak=True)], cfg)  # 1 - 0.3² = 0.91
    assert len(two) == 1 and two[0].weak and two[0].observations == [0, 1]
    assert fuse([_obs(1.0, 0, 0.5, weak=True), _obs(1.05, 1, 0.5, weak=True)], cfg) == []  # 0.75: unconfirmed
    # one detection within the depth range makes the object strong: kept as before
    strong = fuse([_obs(1.0, 0, 0.4), _obs(1.05, 1, 0.5, weak=True)], cfg)
    assert len(strong) == 1 and not strong[0].weak
    assert len(fuse([_obs(1.0, 0, 0.4)], cfg)) == 1
    # far sightings of another place do not confirm each other
    assert fuse([_obs(1.0, 0, 0.9, weak=True), _obs(4.0, 1, 0.9, weak=True)], cfg) == []


def test_weak_objects_are_confirmed_across_workers_and_travel_in_messages():
    plan = parse_classifiers(["detector(cone)", "denoise", "bbox", "pose"])
    shards = []
    for seq in (0, 1):  # each worker saw the cone once, from afar
        b = WorldModelBuilder(plan, None, FusionConfig(), partial=True)
        r = FrameResult(seq, "kitchen", (0.0, 0.0, 0.0), [_obs(1.0 + 0.05 * seq, seq, 0.7, weak=True)])
        b.add(r, 100)
        shards.append(b.finish().objects)
    assert [len(s) for s in shards] == [1, 1] and all(s[0].weak for s in shards)  # kept for the merger
    merged = merge(shards, FusionConfig())
    assert len(merged) == 1 and merged[0].weak and merged[0].observations == [0, 1]
    assert merge(shards[:1], FusionConfig()) == []  # one shard alone does not confirm it
    back = WorldObject.from_msg(merged[0].to_msg())
    assert back.weak and back.observations == [0, 1]
    o = _obs(1.0, 3, weak=True)
    assert ObjectObservation.from_dict(o.to_dict()).weak


def test_the_pipeline_places_far_detections_as_weak_and_leaves_near_ones_as_they_were():
    items, oracle = render_store()
    frames = [Frame.from_payload(p) for _, p in items]
    plan = parse_classifiers(["detector(chair)", "detector(cone)", "detector(ball)", "detector(cup)", "denoise",
                              "bbox", "pose"])
    short = DenoiseConfig(max_range=2.4)  # the scene's objects stand 2-3 m away: some lie beyond this range
    near_only = Pipeline(oracle, PipelineConfig(denoise=short, far_range=0.0))
    with_far = Pipeline(oracle, PipelineConfig(denoise=short, far_range=6.0))
    n_weak = 0
    for f in frames:
        a, b = near_only.process(f, plan).objects, with_far.process(f, plan).objects
        strong = [o for o in b if not o.weak]
        # every detection placed within the depth range is placed exactly as before, and is not weak
        assert [(o.cls, o.box, tuple(np.round(o.center, 6))) for o in a] == \
               [(o.cls, o.box, tuple(np.round(o.center, 6))) for o in strong]
        assert not any(o.weak for o in a)
        for o in b:
            if o.weak:  # beyond the depth range of the camera, and on a true object of its class
                n_weak += 1
                assert np.hypot(*(o.center[:2] - np.asarray(f.pose.as_tuple()[:2]))) > 2.0
                assert min(np.hypot(t.x - o.center[0], t.y - o.center[1]) for t in OBJECTS if t.cls == o.cls) < 0.5
    assert n_weak >= 1


def test_observable_counts_what_confirmed_weak_evidence_can_find():
    from experiments.route import observable

    truth = [("a", "cone", "orange", np.array([5.0, 0.0]), "lot"), ("b", "cone", "orange", np.array([0.0, 5.0]), "lot"),
             ("c", "cup", "red", np.array([1.0, 0.0]), "lot")]
    positions = np.zeros((3, 2))
    visible = [[["a", 400, 5.0], ["b", 300, 5.2], ["c", 50, 1.0]], [["a", 420, 4.8]], [["b", 90, 6.5]]]
    ids = lambda **kw: sorted(t[0] for t in observable(truth, positions, visible, **kw))  # noqa: E731
    assert ids() == ["c"]  # within the depth stage's 3.5 m
    assert ids(far=6.0, far_frames=2) == ["a", "c"]  # a: twice within 6 m; b: once (and once beyond)
    assert ids(far=7.0, far_frames=2) == ["a", "b", "c"]
