"""Randomised detector-training renders: shapes, determinism and labels consistent with the id image."""
import numpy as np

from simulator.training_data import MIN_PIXELS, random_training_sample, render_training_scene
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


def test_shuffled_site_keeps_the_building_and_replaces_every_object():
    from simulator.site_layouts import _clear_of_walls, shuffled_site, wall_segments
    from shared.site import load_site, site_path

    site = load_site(site_path("site2"))
    layout = shuffled_site(site, np.random.default_rng(5))
    assert layout.walls == site.walls and layout.regions == site.regions and layout.furniture == site.furniture
    assert len(layout.objects) >= 20
    original = {(o.cls, o.color, round(o.pose[0], 1), round(o.pose[1], 1)) for o in site.objects}
    assert not original & {(o.cls, o.color, round(o.pose[0], 1), round(o.pose[1], 1)) for o in layout.objects}
    for o in layout.objects:
        xy = np.asarray(o.pose[:2])
        assert site.region_at(xy) is not None, o.id
        if o.z == 0.0:
            assert _clear_of_walls(wall_segments(site), xy, 0.05), o.id
        if o.cls == "car":
            assert site.label_at(xy) == "parking_lot"
    again = shuffled_site(site, np.random.default_rng(5))
    assert [o.model_dump() for o in again.objects] == [o.model_dump() for o in layout.objects]


def test_layout_views_box_the_shuffled_objects():
    from simulator.site_layouts import layout_views
    from shared.site import load_site, site_path

    views = layout_views(load_site(site_path("site1")), np.random.default_rng(2), 6, scale=0.25)
    assert len(views) == 6
    boxed = 0
    for image, boxes in views:
        assert image.shape == (120, 160, 3) and image.dtype == np.uint8
        for cls, (x0, y0, x1, y1) in boxes:
            assert cls in OBJECT_CLASSES and 0 <= x0 < x1 <= 160 and 0 <= y0 < y1 <= 120
            boxed += 1
    assert boxed >= 3  # most views are aimed at an object


def test_dataset_renders_and_reloads_both_kinds_of_split(tmp_path):
    from training.dataset import load_split, render_dataset

    for split in ("val", "val_sites"):
        render_dataset(tmp_path, split, 3, seed=1, shard_size=2, workers=1, niceness=0, scale=0.25)
    random_split, site_split = load_split(tmp_path, "val"), load_split(tmp_path, "val_sites")
    assert len(random_split) == 3 and len(site_split) == 3
    for s in random_split + site_split:
        assert s.image.shape == (120, 160, 3) and len(s.boxes) == len(s.labels)
        assert all(0 <= l < len(OBJECT_CLASSES) for l in s.labels)
    import json
    assert "site_layouts" in json.loads((tmp_path / "val_sites" / "recipe.json").read_text())["generator"]
    # a shard is reproduced exactly from its seed
    again = tmp_path / "again"
    render_dataset(again, "val_sites", 3, seed=1, shard_size=2, workers=1, niceness=0, scale=0.25)
    assert all(np.array_equal(a.image, b.image) for a, b in zip(site_split, load_split(again, "val_sites")))


def test_shuffled_sinks_are_mostly_set_into_a_counter_front_to_the_room():
    from simulator.site_layouts import shuffled_site
    from shared.site import load_site, site_path

    site = load_site(site_path("site1"))
    counter = next(f for f in site.furniture if f.kind == "counter")   # along y = 0.35, wall behind at y = 0
    sinks = [o for seed in range(30) for o in shuffled_site(site, np.random.default_rng(seed)).objects if o.cls == "sink"]
    inside = [o for o in sinks if abs(o.pose[1] - counter.pose[1]) < 1e-6
              and abs(o.pose[0] - counter.pose[0]) <= counter.size[0] / 2]
    assert len(sinks) >= 20 and 0.5 <= len(inside) / len(sinks) <= 0.9
    assert all(o.z == 0.0 and abs(o.pose[2] - np.pi / 2) < 1e-6 for o in inside)   # faces +y, away from the wall
