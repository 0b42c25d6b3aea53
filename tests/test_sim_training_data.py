"""Randomised detector-training renders: shapes, determinism and labels consistent with the id image."""
import numpy as np

from robot_agent.sim.training_data import MIN_PIXELS, random_training_sample, render_training_scene
from shared.camera import D435
from shared.vocabulary import OBJECT_CLASSES


def test_sample_shape_and_determinism():
    intr = D435.scaled(0.5)
    im1, lab1 = random_training_sample(np.random.default_rng(3), intr)
    im2, lab2 = random_training_sample(np.random.default_rng(3), intr)
    assert im1.shape == (intr.height, intr.width, 3) and im1.dtype == np.uint8
    assert np.array_equal(im1, im2) and lab1 == lab2
    im3, _ = random_training_sample(np.random.default_rng(4), intr)
    assert not np.array_equal(im1, im3)
    assert im1.std() > 10  # not a flat image


def test_labels_match_visible_object_pixels():
    rng = np.random.default_rng(11)
    intr = D435.scaled(0.25)
    n_labels = 0
    for _ in range(6):
        s = render_training_scene(rng, intr)
        for cls, (x0, y0, x1, y1) in s.labels:
            assert cls in OBJECT_CLASSES
            assert 0 <= x0 < x1 <= intr.width and 0 <= y0 < y1 <= intr.height
            # the box is the extent of some object's visible pixels, with enough of them
            matches = []
            for i in np.unique(s.ids[s.ids >= 0]):
                ys, xs = np.nonzero(s.ids == i)
                if (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == (x0, y0, x1, y1):
                    matches.append((s.classes[i], len(xs)))
            assert any(c == cls and n >= MIN_PIXELS for c, n in matches)
            n_labels += 1
        # objects too small to label are not labelled
        for i in np.unique(s.ids[s.ids >= 0]):
            if np.count_nonzero(s.ids == i) < MIN_PIXELS:
                ys, xs = np.nonzero(s.ids == i)
                assert (s.classes[i], (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)) not in s.labels
    assert n_labels >= 6
