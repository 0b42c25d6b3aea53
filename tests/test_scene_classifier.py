"""Scene classifier: learning the co-occurrence model, ignoring uninformative classes, smoothing."""
import numpy as np
import pytest

from robot_agent.scene_classifier import SceneClassifier, SceneModel, fit_scene_model, mutual_information
from shared.detection import Detection

CLASSES = ("microwave", "monitor", "chair", "car")


def synthetic_frames(n_per_label: int, rng: np.random.Generator):
    """kitchen: microwave 60 %; office: monitor 70 %; chairs 50 % everywhere; cars nowhere."""
    p = {"kitchen": {"microwave": 0.6, "monitor": 0.05, "chair": 0.5},
         "office": {"microwave": 0.03, "monitor": 0.7, "chair": 0.5}}
    out = []
    for label, probs in p.items():
        for _ in range(n_per_label):
            out.append(({c for c, q in probs.items() if rng.random() < q}, label))
    return out


def det(cls, score=0.9):
    return Detection(cls, score, (0.0, 0.0, 10.0, 10.0))


@pytest.fixture(scope="module")
def model() -> SceneModel:
    return fit_scene_model(synthetic_frames(400, np.random.default_rng(0)), CLASSES, switch=0.01, evidence_weight=0.5)


def test_the_model_learns_co_occurrence_and_ignores_classes_that_say_nothing(model):
    assert set(model.labels) == {"kitchen", "office"}
    assert "microwave" in model.classes and "monitor" in model.classes
    assert "chair" not in model.classes and "car" not in model.classes  # no information about the scene
    k, m = model.labels.index("kitchen"), model.classes.index("microwave")
    assert model.theta[k, m] == pytest.approx(0.6, abs=0.06)
    assert model.information["microwave"] > 0.1 > model.information["chair"]


def test_mutual_information_is_zero_for_independent_and_one_bit_for_determined_features():
    y = np.array([0, 1] * 500)
    assert mutual_information(y.astype(float), y, 2) == pytest.approx(1.0, abs=0.02)
    assert mutual_information(np.array([0, 0, 1, 1] * 250, float), y, 2) == pytest.approx(0.0, abs=0.01)


def test_smoothing_ignores_a_single_spurious_frame_but_follows_a_real_change(model):
    clf = SceneClassifier(model)
    labels = [clf.update([det("microwave")]) for _ in range(10)]
    labels += [clf.update([det("chair")]) for _ in range(10)]  # nothing characteristic: stay
    labels.append(clf.update([det("monitor")]))                 # one odd frame
    assert set(labels) == {"kitchen"}
    seq = [clf.update([det("monitor")]) for _ in range(10)]
    assert seq[-1] == "office" and seq.index("office") <= 4
    clf.reset()
    assert np.allclose(clf.belief, 0.5)


def test_low_score_detections_are_not_evidence(model):
    clf = SceneClassifier(model)
    for _ in range(5):
        clf.update([det("monitor")])
    assert clf.update([det("microwave", score=model.score_threshold / 2)]) == "office"
    assert clf.belief[model.labels.index("office")] > 0.9


def test_save_load_and_label_frame_with_a_detector(model, tmp_path):
    import json
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(model.to_json()))

    class FakeDetector:
        classes = CLASSES
        asked = None

        def detect(self, image, classes=None):
            FakeDetector.asked = classes
            return [det("monitor")] if image.mean() > 100 else [det("microwave")]

    clf = SceneClassifier.load(path, detector=FakeDetector())
    bright, dark = np.full((24, 32, 3), 200, np.uint8), np.zeros((24, 32, 3), np.uint8)
    assert [clf.label_frame(bright) for _ in range(5)][-1] == "office"
    assert set(FakeDetector.asked) == set(model.classes)  # only the characteristic classes are asked for
    assert [clf.label_frame(dark) for _ in range(8)][-1] == "kitchen"
    with pytest.raises(RuntimeError, match="needs a detector"):
        SceneClassifier.load(path).label_frame(bright)


def test_restricting_to_a_sites_labels(model):
    clf = SceneClassifier(model, labels=["office"])
    assert clf.labels == ["office"] and clf.update([det("microwave")]) == "office"


def floor_image(rng, floor, top=(230, 230, 225), h=240, w=320):
    """A frame whose lower sixth (the floor ahead) and top twelfth (ceiling) have the given colours."""
    img = rng.integers(60, 200, (h, w, 3)).astype(np.uint8)
    img[5 * h // 6:] = np.clip(np.asarray(floor) + rng.normal(0, 6, (h - 5 * h // 6, w, 3)), 0, 255)
    img[:h // 12] = np.clip(np.asarray(top) + rng.normal(0, 4, (h // 12, w, 3)), 0, 255)
    return img


def test_the_appearance_term_labels_frames_without_characteristic_objects(tmp_path):
    import json
    from robot_agent.scene_classifier import appearance_features
    rng = np.random.default_rng(1)
    floors = {"kitchen": (200, 190, 170), "office": (120, 90, 60)}
    frames, feats = [], []
    for label, floor in floors.items():
        for _ in range(60):
            frames.append((set(), label))  # no objects at all
            feats.append(appearance_features(floor_image(rng, floor)))
    m = fit_scene_model(frames, CLASSES, appearance_features=np.stack(feats), appearance_weight=1.0)
    assert m.classes == [] and m.appearance is not None
    # resolution independent: a 640x480 frame gives the same features as its 320x240 reduction
    big = floor_image(rng, floors["office"], h=480, w=640)
    import cv2
    np.testing.assert_allclose(appearance_features(big),
                               appearance_features(cv2.resize(big, (320, 240), interpolation=cv2.INTER_AREA)))
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(m.to_json()))
    clf = SceneClassifier.load(path)
    got = [clf.update([], image=floor_image(rng, floors["office"])) for _ in range(5)]
    assert got[-1] == "office"
    got = [clf.update([], image=floor_image(rng, floors["kitchen"])) for _ in range(10)]
    assert got[-1] == "kitchen"
    assert clf.update([]) == "kitchen"  # no image: the appearance term is left out
    only = SceneClassifier(m, labels=["office"])
    assert only.update([], image=floor_image(rng, floors["kitchen"])) == "office"


def test_random_pose_frames_can_be_split_evenly_over_the_scene_labels():
    """Uniform over the area, site 1's storage room is rarely sampled; ``per_region`` gives every
    label the same share, each frame labelled with the region its pose lies in."""
    from collections import Counter

    from training.site_frames import random_pose_frames
    from shared.site import load_site, site_path

    site = load_site(site_path("site1"))
    labels = sorted({r.label for r in site.regions})
    frames = list(random_pose_frames("site1", 2 * len(labels), seed=3, scale=0.125, per_region=True))
    assert Counter(f.label for f in frames) == Counter({lab: 2 for lab in labels})
    assert all(site.label_at((f.pose.x, f.pose.y)) == f.label for f in frames)


def test_the_scene_models_training_poses_are_listed_and_rendered_where_listed():
    """``corpus/scene_poses.json`` holds the 300 poses per site the shipped scene model learned
    from; ``random_pose_frames(poses=…)`` renders exactly those, and a fresh draw's poses come
    from a random stream of their own (rendering does not move them)."""
    from training.site_frames import _random_poses, random_pose_frames, scene_training_poses
    from simulator.world import SimWorld
    from shared.site import load_site, site_path

    for name in ("site1", "site2"):
        site = load_site(site_path(name))
        listed = scene_training_poses(name)
        assert len(listed) == 300 and all(site.label_at((p.x, p.y)) is not None for p in listed)
    listed = scene_training_poses("site1")[:3]
    frames = list(random_pose_frames("site1", 0, scale=0.125, poses=listed))
    assert [f.pose for f in frames] == listed
    assert [f.label for f in frames] == [load_site(site_path("site1")).label_at((p.x, p.y)) for p in listed]
    site = load_site(site_path("site1"))
    drawn = list(_random_poses(site, SimWorld.from_site(site), 3, 5, 0.5, False))
    assert [f.pose for f in random_pose_frames("site1", 3, seed=5, scale=0.125)] == drawn
    assert scene_training_poses("no_such_site") is None
