"""The tables' expected targets: in the site's true world, and among the objects a drive observed."""
from __future__ import annotations

from experiments.tables import true_targets


def test_expected_targets_among_observed_objects_follow_what_was_seen():
    full, objects = true_targets("site2")
    ids = {o.id for o in objects}
    same, _ = true_targets("site2", only=ids)
    assert same == full  # every object observable: the same answers
    nothing, _ = true_targets("site2", only=set())
    assert set(nothing.values()) == {None}  # nothing observed: nothing to ground to
    # the farthest orange cone in the parking lot, when the farthest was never seen: the next one
    ins = "navigate to the farthest orange cone in the parking lot"
    far = full[ins]
    cones = {o.id for o in objects if o.cls == "cone" and o.color == "orange"}
    rest, _ = true_targets("site2", only=ids - {far})
    assert rest[ins] in cones - {far}
