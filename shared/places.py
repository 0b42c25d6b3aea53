"""A map of labelled places: free space labelled by the scene labels of the poses that saw it.

The robot knows two things that together say which room a point of the map belongs to: where
it was when its scene classifier named the place (every stored scan carries the label and the
localised pose), and what its LIDAR saw as free space from there. Each beam of a scan marks
the cells it crosses as free and its end as occupied; every cell it crosses also receives the
scan's label with a weight that falls with the distance from the robot,
``1 / (d0 + d)²``. A cell's place is the label with the largest weight: space is named by the
poses that saw it from close by, which are the poses inside the same room, since walls stop
the beams and doorways only let a narrow fan of them through.

:meth:`PlaceMap.label_at` gives an object the place at its position (the labelled cells
around it, with a confidence; ``None`` where the map has no label), and
:meth:`PlaceMap.labels_in_view` the places a camera frustum covers (rays cast through the
grid until they meet an occupied cell): what an observation shows, besides where it was taken.

Where two rooms meet without a wall between them (a wide opening), the nearest pose can stand
in the wrong room: the space just inside one room may be closer to the other room's route.
The robot also knows where it *crossed* from one place into the next (consecutive scans with
different labels), so the builder cuts the free space there: a line through the crossing,
square to the robot's motion, drawn out to the walls on both sides. The cuts and the walls
split free space into regions; a region takes the label of the labelled poses inside it
(their majority), so an opening is divided where the robot passed from one room into the other,
not where the nearest poses happen to be. A region no labelled pose stood in (a corner cut off by
two cuts) keeps its cells' nearest-pose labels. A crossing within ``cut_skip`` of an earlier
cut draws none (the robot going back and forth through one opening). The cuts trust where the
label changed: they are on (``cuts=True``) where the labels are exact at the crossings (true or
given labels, e.g. the recorded routes); with a scene classifier that changes its label only
after the door they hand a stretch of the next room to the previous one, so they are off by
default (docs/results.md).

``doors=True`` moves each cut to the doorway the robot passed on its way to the crossing, when
there is one: along the path up to ``door_search`` metres before the crossing (and a quarter of
that after it), the nearest pose where the free space across the robot's motion, wall to wall,
is narrower than ``door_ratio`` of the widest passage within ``door_side`` metres on *each* side
of it along the path (a door in a wall, not a corridor, which is narrow throughout). The poses
between the doorway and the crossing then count for the room beyond the doorway. Without such a
narrowing (an open boundary) the cut stays at the crossing.

``rooms=True`` (the robot's default) first splits the seen free space into rooms where it narrows
(:func:`room_segments`: islands of high clearance from the walls that meet only through a passage
much narrower than themselves; objects and furniture under ``room_clutter`` m² do not count as
walls; rooms meet along the narrowest line between them, a doorway's or a wide opening's), and
names each room by the plurality of the labelled poses inside it: a scene classifier that calls
the first metres of a room by another name (site 1's storage room, called ``conference_room`` for
its first 3 m) is outvoted by the rest of the stay, where a cut at its label change would have
split the room. A room is divided by the cuts (at the doorways, as above) only where its parts'
own majorities differ and together hold ``room_purity`` of its poses — an open boundary with no
narrowing (site 2's lobby onto the office through a 12 m opening), where only the labels can
tell the two places apart. A room also takes the labelled cells along its walls (within 0.5 m);
cells in no room (beyond the walls, where beams leaked through) keep their nearest poses' labels.

The robot builds the map (:class:`PlaceMapBuilder`, from its scans); what travels is the
compact :class:`PlaceMap` (one label and one confidence per cell, and the occupied cells).
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import msgpack
import numpy as np
from scipy import ndimage

UNKNOWN = 255  # a cell no labelled beam crossed


@dataclass
class PlaceMap:
    """Per cell of a grid in the map frame: the index of its place label (``UNKNOWN``), the
    label's share of the weight (0-255), how close the nearest pose that named it was
    (``strength``, 255 at the robot's own position, falling as ``1 / (d0 + d)²``) and whether a
    beam ended there (occupied)."""

    resolution: float
    origin: tuple[float, float]  # map coordinates of cell (0, 0)'s corner
    labels: list[str]
    label: np.ndarray  # (H, W) uint8
    confidence: np.ndarray  # (H, W) uint8, share of the winning label × 255
    occupied: np.ndarray  # (H, W) bool
    strength: np.ndarray | None = None  # (H, W) uint8; None: every labelled cell counts the same
    version: int = 0  # scans the map was built from

    # ---- lookups ---------------------------------------------------------------------------
    def cell(self, xy) -> tuple[int, int]:
        return (int(math.floor((xy[1] - self.origin[1]) / self.resolution)),
                int(math.floor((xy[0] - self.origin[0]) / self.resolution)))

    def _inside(self, r: int, c: int) -> bool:
        return 0 <= r < self.label.shape[0] and 0 <= c < self.label.shape[1]

    def label_at(self, xy, radius: float = 0.6) -> tuple[str | None, float]:
        """The place at ``xy`` and its confidence: a vote of the labelled cells within
        ``radius`` (an object stands on or in occupied space; the free space around it says
        which room it is in), each cell weighted by its confidence and its strength (a cell seen
        from close by outvotes one seen from across a room: an object at an open boundary
        belongs to the side the robot saw it from inside)."""
        if not all(math.isfinite(v) for v in xy[:2]):
            return None, 0.0
        r0, c0 = self.cell(xy)
        k = int(math.ceil(radius / self.resolution))
        rows = slice(max(r0 - k, 0), max(min(r0 + k + 1, self.label.shape[0]), 0))
        cols = slice(max(c0 - k, 0), max(min(c0 + k + 1, self.label.shape[1]), 0))
        if rows.start >= rows.stop or cols.start >= cols.stop:  # outside the map
            return None, 0.0
        lab, conf = self.label[rows, cols], self.confidence[rows, cols].astype(float) / 255.0
        if self.strength is not None:
            conf = conf * self.strength[rows, cols].astype(float) / 255.0
        rr, cc = np.mgrid[rows, cols]
        near = (np.hypot((rr + 0.5) * self.resolution + self.origin[1] - xy[1],
                         (cc + 0.5) * self.resolution + self.origin[0] - xy[0]) <= radius) & (lab != UNKNOWN)
        if not near.any():
            return None, 0.0
        votes = np.bincount(lab[near].astype(int), weights=conf[near], minlength=len(self.labels))
        best = int(np.argmax(votes))
        return self.labels[best], float(votes[best] / max(votes.sum(), 1e-9))

    def free_point(self, label: str, min_confidence: float = 0.3) -> tuple[float, float] | None:
        """A point inside the place ``label`` to drive to: of the free cells the map names
        ``label`` (with at least ``min_confidence``: a room named by the plurality of three labels
        may hold under half of its poses' votes), the one farthest from anything else (walls,
        furniture the LIDAR saw, other places, unseen space); None when the map names no such cell."""
        if label not in self.labels:
            return None
        inside = ((self.label == self.labels.index(label)) & ~self.occupied
                  & (self.confidence >= int(round(min_confidence * 255))))
        if not inside.any():
            return None
        clearance = ndimage.distance_transform_edt(inside)
        r, c = np.unravel_index(int(np.argmax(clearance)), clearance.shape)
        return (float(self.origin[0] + (c + 0.5) * self.resolution), float(self.origin[1] + (r + 0.5) * self.resolution))

    def labels_in_view(self, pose, yaw_offset: float, hfov: float, max_range: float = 3.5,
                       min_share: float = 0.05) -> dict[str, float]:
        """Places a camera at ``pose`` (x, y, yaw of the robot; the optical axis at
        ``yaw_offset`` from the robot's heading, ``hfov`` radians wide) sees within
        ``max_range``: for each place, its share of the visible labelled cells (those at least
        ``min_share``)."""
        if self.label.size == 0 or not all(math.isfinite(v) for v in pose):
            return {}
        x, y, yaw = pose
        step = self.resolution / 2
        angles = yaw + yaw_offset + np.linspace(-hfov / 2, hfov / 2, max(int(math.degrees(hfov)), 2))
        d = np.arange(step, max_range, step)
        px = x + np.cos(angles)[:, None] * d[None, :]
        py = y + np.sin(angles)[:, None] * d[None, :]
        rows = np.floor((py - self.origin[1]) / self.resolution).astype(int)
        cols = np.floor((px - self.origin[0]) / self.resolution).astype(int)
        inside = (rows >= 0) & (rows < self.label.shape[0]) & (cols >= 0) & (cols < self.label.shape[1])
        rows, cols = np.where(inside, rows, 0), np.where(inside, cols, 0)
        blocked = self.occupied[rows, cols] | ~inside
        visible = np.cumsum(blocked, axis=1) == 0  # up to the first occupied cell on each ray
        lab = self.label[rows[visible], cols[visible]]
        lab = lab[lab != UNKNOWN]
        if lab.size == 0:
            return {}
        share = np.bincount(lab.astype(int), minlength=len(self.labels)) / lab.size
        return {self.labels[i]: float(s) for i, s in enumerate(share) if s >= min_share}

    # ---- wire form -------------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        return zlib.compress(msgpack.packb({
            "resolution": self.resolution, "origin": list(self.origin), "labels": self.labels,
            "shape": list(self.label.shape), "version": self.version, "label": self.label.tobytes(),
            "confidence": self.confidence.tobytes(), "occupied": np.packbits(self.occupied).tobytes(),
            "strength": None if self.strength is None else self.strength.tobytes()},
            use_bin_type=True), 6)

    @staticmethod
    def from_bytes(data: bytes) -> "PlaceMap":
        """The map from :meth:`to_bytes`; ``ValueError`` on anything else."""
        try:
            d = msgpack.unpackb(zlib.decompress(data), raw=False)
            h, w = (int(v) for v in d["shape"])
            label = np.frombuffer(d["label"], np.uint8).reshape(h, w)
            confidence = np.frombuffer(d["confidence"], np.uint8).reshape(h, w)
            occupied = np.unpackbits(np.frombuffer(d["occupied"], np.uint8))[: h * w].reshape(h, w).astype(bool)
            strength = None if d.get("strength") is None else np.frombuffer(d["strength"], np.uint8).reshape(h, w)
            labels = [str(s) for s in d["labels"]]
            resolution = float(d["resolution"])
            origin = (float(d["origin"][0]), float(d["origin"][1]))
        except Exception as e:  # zlib, msgpack, shape and key errors alike: not a place map
            raise ValueError(f"not a place map: {type(e).__name__}: {e}") from None
        if not (resolution > 0 and math.isfinite(resolution)) or (label[label != UNKNOWN] >= len(labels)).any():
            raise ValueError("not a place map: bad resolution or label index")
        return PlaceMap(resolution, origin, labels, label, confidence, occupied, strength, int(d.get("version", 0)))


class PlaceMapBuilder:
    """Accumulates labelled scans into per-cell label weights; :meth:`snapshot` is the map.

    The grid grows as the robot explores (``margin`` metres beyond each new scan's reach)."""

    def __init__(self, resolution: float = 0.1, max_range: float = 8.0, beam_step: int = 2, near: float = 0.5,
                 margin: float = 4.0, cut_reach: float = 15.0, cut_skip: float = 0.5, cuts: bool = False,
                 doors: bool = False, door_search: float = 4.0, door_side: float = 1.0, door_ratio: float = 0.6,
                 door_width: float = 1.8, door_close: int = 1, rooms: bool = False, room_ratio: float = 0.85,
                 room_clutter: float = 1.0, room_purity: float = 0.8, room_cell: float = 0.2):
        self.resolution, self.max_range, self.beam_step, self.near, self.margin = (
            resolution, max_range, beam_step, near, margin)
        self.rooms, self.room_ratio, self.room_clutter, self.room_purity = rooms, room_ratio, room_clutter, room_purity
        self.room_cell = room_cell
        self.cut_reach, self.cut_skip, self.cuts = cut_reach, cut_skip, cuts
        self.doors, self.door_search, self.door_side, self.door_ratio = doors, door_search, door_side, door_ratio
        self.door_width, self.door_close = door_width, door_close
        self.crossings: list[tuple[float, float, float, float]] = []  # (x, y) before and after a label change
        self._crossing_visits: list[int] = []  # per crossing: the index in ``visits`` of its first pose after it
        self.visits: list[tuple[float, float, str]] = []  # labelled poses, ≥ 0.2 m apart (or at a label change)
        self._last_visit: tuple[float, float, str] | None = None
        self.labels: list[str] = []
        self.origin = np.zeros(2)
        self.weights = np.zeros((0, 0, 0), np.float32)  # (labels, H, W)
        self.free = np.zeros((0, 0), np.float32)
        self.hits = np.zeros((0, 0), np.float32)
        self.scans = 0

    def _label_index(self, label: str) -> int:
        if label not in self.labels:
            self.labels.append(label)
            self.weights = np.concatenate([self.weights, np.zeros((1, *self.free.shape), np.float32)])
        return self.labels.index(label)

    def _cover(self, x: float, y: float) -> None:
        """Grow the grid so that it covers a disc of max_range + margin around (x, y)."""
        reach = self.max_range + self.margin
        h, w = self.free.shape
        lo = np.array([x - reach, y - reach])
        hi = np.array([x + reach, y + reach])
        if h and w:
            cur_lo, cur_hi = self.origin, self.origin + np.array([w, h]) * self.resolution
            if (lo >= cur_lo).all() and (hi <= cur_hi).all():
                return
            lo, hi = np.minimum(lo, cur_lo), np.maximum(hi, cur_hi)
        lo = np.floor(lo / self.resolution) * self.resolution
        shape = tuple(int(v) for v in np.ceil((hi - lo) / self.resolution)[::-1])  # (H, W)
        off = np.round((self.origin - lo) / self.resolution).astype(int) if h and w else np.zeros(2, int)

        def grown(a: np.ndarray) -> np.ndarray:
            out = np.zeros(a.shape[:-2] + shape, np.float32)
            out[..., off[1]:off[1] + h, off[0]:off[0] + w] = a
            return out

        self.weights, self.free, self.hits = grown(self.weights), grown(self.free), grown(self.hits)
        self.origin = lo

    def visit(self, pose, label: str | None) -> None:
        """The robot stood at ``pose`` while its place was ``label``: where it crosses from one
        place into another cuts the free space there (:meth:`snapshot`). Called by :meth:`observe`;
        call it also for the scans not observed (between keyframes) to place the crossings closely."""
        x, y = float(pose[0]), float(pose[1])
        if not label or label == "unknown" or not (math.isfinite(x) and math.isfinite(y)):
            return
        last = self._last_visit
        if last is not None and last[2] != label:
            self.crossings.append((last[0], last[1], x, y))
            self._crossing_visits.append(len(self.visits))
        if last is None or last[2] != label or math.hypot(x - last[0], y - last[1]) >= 0.2:
            self.visits.append((x, y, label))
            self._last_visit = (x, y, label)

    def observe(self, pose, label: str | None, ranges: np.ndarray, angle_min: float, angle_increment: float,
                range_max: float) -> None:
        """Add one scan taken at ``pose`` (map frame) while the robot's place was ``label``
        (``None`` / ``"unknown"``: the scan marks free and occupied space but names nothing)."""
        x, y, yaw = (float(v) for v in pose)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return
        self._cover(x, y)
        self.visit(pose, label)
        r = np.asarray(ranges, np.float32)[:: self.beam_step]
        a = yaw + angle_min + angle_increment * self.beam_step * np.arange(len(r))
        valid = np.isfinite(r) & (r > 0.05)
        reach = min(float(range_max), self.max_range)
        length = np.where(valid, np.minimum(r, reach), reach)
        hit = valid & (r < reach)
        step = self.resolution / 2
        d = np.arange(step, reach, step)
        along = d[None, :] < (length[:, None] - self.resolution)
        px = x + np.cos(a)[:, None] * d[None, :]
        py = y + np.sin(a)[:, None] * d[None, :]
        cols = np.floor((px - self.origin[0]) / self.resolution).astype(int)[along]
        rows = np.floor((py - self.origin[1]) / self.resolution).astype(int)[along]
        dist = np.broadcast_to(d[None, :], along.shape)[along]
        flat = rows * self.free.shape[1] + cols
        order = np.argsort(dist, kind="stable")
        flat, dist = flat[order], dist[order]
        flat, first = np.unique(flat, return_index=True)  # each cell once, at its nearest sample
        dist = dist[first]
        self.free.reshape(-1)[flat] += 1.0
        ex = np.floor((x + np.cos(a[hit]) * r[hit] - self.origin[0]) / self.resolution).astype(int)
        ey = np.floor((y + np.sin(a[hit]) * r[hit] - self.origin[1]) / self.resolution).astype(int)
        ends = np.unique(ey * self.free.shape[1] + ex)
        self.hits.reshape(-1)[ends] += 1.0
        if label and label != "unknown":
            li = self._label_index(label)
            w = self.weights[li].reshape(-1)
            w[flat] = np.maximum(w[flat], (1.0 / (self.near + dist) ** 2).astype(np.float32))
        self.scans += 1

    def snapshot(self) -> PlaceMap:
        total = self.weights.sum(axis=0) if len(self.labels) else np.zeros_like(self.free)
        if len(self.labels):
            best = np.argmax(self.weights, axis=0)
            top = np.take_along_axis(self.weights, best[None], axis=0)[0]
            share = top / np.maximum(total, 1e-12)
        else:
            best = np.zeros(self.free.shape, int)
            top = share = np.zeros(self.free.shape)
        strength = np.clip(top * self.near ** 2, 0.0, 1.0)  # 1 where the naming pose stood
        label = np.where(total > 0, best, UNKNOWN).astype(np.uint8)
        occupied = (self.hits >= 2) & (self.hits > 0.3 * self.free)
        confidence = np.round(share * 255).astype(np.uint8)
        if self.rooms and self.visits and len(self.labels):
            self._label_rooms(label, confidence, occupied)
        elif self.cuts and self.crossings and len(self.labels):
            self._label_regions(label, confidence, occupied)
        return PlaceMap(self.resolution, (float(self.origin[0]), float(self.origin[1])), list(self.labels), label,
                        confidence, occupied, np.round(strength * 255).astype(np.uint8), self.scans)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return (int(math.floor((y - self.origin[1]) / self.resolution)),
                int(math.floor((x - self.origin[0]) / self.resolution)))

    def _across(self, cx: float, cy: float, dx: float, dy: float, occupied: np.ndarray):
        """The free cells square to the motion ``(dx, dy)`` through ``(cx, cy)``, out to the first
        wall on each side (or ``cut_reach``), and the passage's width there (m)."""
        h, w = occupied.shape
        t = np.arange(0.0, self.cut_reach, self.resolution / 2)
        n = float(np.hypot(dx, dy))
        px, py = -dy / n, dx / n
        cells, width = [], 0.0
        for sign in (1.0, -1.0):
            rows = np.floor((cy + sign * t * py - self.origin[1]) / self.resolution).astype(int)
            cols = np.floor((cx + sign * t * px - self.origin[0]) / self.resolution).astype(int)
            inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
            stop = np.flatnonzero(~inside)
            end = stop[0] if stop.size else len(t)
            rows, cols = rows[:end], cols[:end]
            wall = np.flatnonzero(occupied[rows, cols])
            end = wall[0] if wall.size else len(rows)  # out to the first wall
            cells.append((rows[:end], cols[:end]))
            width += float(t[end]) if wall.size else self.cut_reach
        return cells, width

    def _along(self) -> np.ndarray:
        """Each labelled pose's distance along the robot's path (m)."""
        xy = np.asarray([(x, y) for x, y, _ in self.visits], float).reshape(-1, 2)
        return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])

    def _doorway(self, k: int, walls: np.ndarray, along: np.ndarray | None = None) -> int | None:
        """The index in ``visits`` of the doorway the robot passed on its way to crossing ``k``
        (see the module's note), or None. ``walls``: the occupied cells grown by ``door_close``
        (no passage leaks through a gap in a wall); ``along``: :meth:`_along`, when already computed."""
        j = self._crossing_visits[k]
        v = self.visits
        if not 0 < j < len(v):
            return None
        along = self._along() if along is None else along
        lo = int(np.searchsorted(along, along[j] - self.door_search - self.door_side))
        hi = int(np.searchsorted(along, along[j] + self.door_search / 4 + self.door_side, side="right"))
        width = {}
        for i in range(max(lo, 1), min(hi, len(v) - 1)):
            dx, dy = v[i + 1][0] - v[i - 1][0], v[i + 1][1] - v[i - 1][1]
            if math.hypot(dx, dy) > 1e-6:
                width[i] = self._across(v[i][0], v[i][1], dx, dy, walls)[1] + 2 * self.door_close * self.resolution
        best = None
        for i, wi in width.items():
            if not -self.door_search <= along[i] - along[j] <= self.door_search / 4:
                continue
            sides = [[width[m] for m in width if 0 < s * (along[m] - along[i]) <= self.door_side] for s in (-1, 1)]
            if all(sides) and wi <= self.door_width and wi < self.door_ratio * min(max(sd) for sd in sides):
                if best is None or abs(along[i] - along[j]) < abs(along[best] - along[j]):
                    best = i
        return best

    def _moved(self, occupied: np.ndarray) -> tuple[list[tuple[float, float, float, float]], list]:
        """The cuts' motions ``(x0, y0, x1, y1)`` (at the crossings, or at their doorways with
        ``doors``) and the labelled poses with those between a doorway and its crossing relabelled."""
        visits, cuts = list(self.visits), []
        if self.doors:
            walls, along = ndimage.binary_dilation(occupied, iterations=self.door_close), self._along()
        for k, crossing in enumerate(self.crossings):
            i = self._doorway(k, walls, along) if self.doors else None
            if i is None:
                cuts.append(crossing)
                continue
            j = self._crossing_visits[k]
            cuts.append((visits[i - 1][0], visits[i - 1][1], visits[i + 1][0], visits[i + 1][1]))
            before, after = visits[j - 1][2], visits[j][2]
            for m in range(min(i, j), max(i, j)):  # the doorway's side of the crossing: the room beyond it
                x, y, _ = visits[m]
                visits[m] = (x, y, after if m >= i else before)
        return cuts, visits

    def _cut_lines(self, occupied: np.ndarray, moves=None) -> np.ndarray:
        """The cells of the cuts at the robot's crossings (see the module's note)."""
        cuts = np.zeros_like(occupied)
        skip = int(math.ceil(self.cut_skip / self.resolution))
        for x0, y0, x1, y1 in (self.crossings if moves is None else moves):
            if float(np.hypot(x1 - x0, y1 - y0)) < 1e-6:
                continue
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            r0, c0 = self._cell(cx, cy)
            if cuts[max(r0 - skip, 0):r0 + skip + 1, max(c0 - skip, 0):c0 + skip + 1].any():
                continue  # this opening is cut already
            for rows, cols in self._across(cx, cy, x1 - x0, y1 - y0, occupied)[0]:
                cuts[rows, cols] = True
        return cuts

    def _label_regions(self, label: np.ndarray, confidence: np.ndarray, occupied: np.ndarray) -> None:
        """Relabel, in place, each region of free space between the walls and the cuts with the
        majority label of the poses the robot stood at inside it."""
        moves, visits = self._moved(occupied)
        regions, n = ndimage.label((label != UNKNOWN) & ~occupied & ~self._cut_lines(occupied, moves))
        if n == 0 or not visits:
            return
        votes = self._pose_votes(regions, n, visits)
        counted = votes.sum(axis=1)
        winner = np.argmax(votes, axis=1)
        share = np.where(counted > 0, votes[np.arange(n + 1), winner] / np.maximum(counted, 1), 0.0)
        _assign(label, confidence, regions, share >= 0.5, winner, share)  # number 0 (walls, cuts, unseen) never

    def _label_rooms(self, label: np.ndarray, confidence: np.ndarray, occupied: np.ndarray) -> None:
        """Relabel, in place, each room of the free space (:func:`room_segments`) with the plurality
        of the labelled poses inside it, or, where the cuts split the room into parts whose own
        majorities differ and hold ``room_purity`` of its poses, each part with its majority (see
        the module's note)."""
        rooms = self._room_map(label, occupied)
        if self.cuts and self.crossings:
            moves, visits = self._moved(occupied)
            lines = self._cut_lines(occupied, moves)
        else:
            visits, lines = self.visits, np.zeros_like(occupied)
        n = int(rooms.max())
        if n == 0 or not visits:
            return
        edge = np.zeros_like(occupied)  # one side of each pair of neighbouring cells in different rooms
        edge[:, :-1] |= rooms[:, :-1] != rooms[:, 1:]
        edge[:-1, :] |= rooms[:-1, :] != rooms[1:, :]
        parts, m = ndimage.label((rooms > 0) & ~lines & ~edge)  # a room's pieces between cuts
        room_of = np.zeros(m + 1, np.int64)
        room_of[parts.ravel()] = rooms.ravel()
        room_of[0] = 0
        k = len(self.labels)
        room_votes, part_votes = self._pose_votes(rooms, n, visits), self._pose_votes(parts, m, visits)
        part_win, part_top, part_n = part_votes.argmax(1), part_votes.max(1), part_votes.sum(1)
        pure = np.zeros(n + 1)  # per room: its poses that agree with their part's majority
        np.add.at(pure, room_of, part_top)
        winners = np.zeros((n + 1, k), bool)
        winners[room_of[part_n > 0], part_win[part_n > 0]] = True
        room_n = room_votes.sum(1)
        split = (winners.sum(1) > 1) & (pure >= self.room_purity * np.maximum(room_n, 1))
        split[0] = False
        _assign(label, confidence, rooms, (room_n > 0) & ~split, room_votes.argmax(1),
                room_votes.max(1) / np.maximum(room_n, 1))
        part_share = part_top / np.maximum(part_n, 1)
        _assign(label, confidence, parts, split[room_of] & (part_share >= 0.5), part_win, part_share)

    def _pose_votes(self, numbers: np.ndarray, count: int, visits) -> np.ndarray:
        """(count + 1, labels): per number of ``numbers`` (a cell's region, room or part; 0: none)
        the labelled poses that stood in its cells, by label; row 0 stays empty."""
        h, w = numbers.shape
        votes = np.zeros((count + 1, len(self.labels)))
        for x, y, name in visits:
            r, c = self._cell(x, y)
            if 0 <= r < h and 0 <= c < w:
                votes[numbers[r, c], self.labels.index(name)] += 1
        votes[0] = 0
        return votes

    def _room_map(self, label: np.ndarray, occupied: np.ndarray) -> np.ndarray:
        """The rooms of the seen free space as numbers (0: no room): :func:`room_segments` on the
        free cells away from the walls (occupied blobs and unseen holes smaller than
        ``room_clutter`` m², objects and the shadows behind them, count as free), then grown into
        the labelled cells along the walls (within 0.5 m)."""
        res = self.resolution
        out = np.zeros(label.shape, np.int32)
        seen = label != UNKNOWN
        rows, cols = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
        if not rows.size:
            return out
        box = np.s_[max(rows[0] - 1, 0):rows[-1] + 2, max(cols[0] - 1, 0):cols[-1] + 2]
        seen, occupied = seen[box], occupied[box]
        free = seen & ~ndimage.binary_dilation(occupied)
        holes, _ = ndimage.label(~free)
        area = np.bincount(holes.ravel()) * res * res
        area[0] = np.inf
        free = ndimage.binary_opening(free | (area[holes] < self.room_clutter))
        f = max(1, int(round(self.room_cell / res)))  # rooms are found on cells of about room_cell m
        h, w = free.shape
        coarse = np.pad(free, ((0, -h % f), (0, -w % f))).reshape((h + f - 1) // f, f, (w + f - 1) // f, f)
        found = room_segments(coarse.mean(axis=(1, 3)) >= 0.5, res * f, self.room_ratio)
        rooms = np.repeat(np.repeat(found, f, axis=0), f, axis=1)[:h, :w]
        rooms[~free] = 0
        # the fine cells of a coarse one that was not free, and the labelled cells along the walls
        _grow(rooms, free | (seen & ~occupied), steps=max(2 * f, int(round(0.5 / res))))
        out[box] = rooms
        return out


def _assign(label: np.ndarray, confidence: np.ndarray, numbers: np.ndarray, decided: np.ndarray,
            winner: np.ndarray, share: np.ndarray) -> None:
    """Give, in place, the cells of every ``decided`` number of ``numbers`` (never 0: no region)
    that number's ``winner`` label and its ``share`` (0-1) as the confidence."""
    decided = decided.copy()
    decided[0] = False
    cell = decided[numbers]
    label[cell] = winner[numbers][cell].astype(np.uint8)
    confidence[cell] = np.round(share[numbers][cell] * 255).astype(np.uint8)


def room_segments(free: np.ndarray, resolution: float, ratio: float = 0.85, step: float = 0.1,
                  floor: float = 0.3, min_peak: float = 0.6) -> np.ndarray:
    """Split free space into rooms where it narrows: ``free`` (H, W) bool in, room numbers (H, W)
    int32 out (0 where not free).

    The clearance ``D`` (distance to the nearest non-free cell) is high in a room's middle and low
    in a doorway. Lowering a level from the highest clearance down to ``floor`` metres, the cells
    above it form islands that grow and join: an island born at clearance ``p`` that meets an
    older (higher) one at a level ``t < ratio × p`` is a room of its own (the passage between
    them is narrow for its size), unless ``p < min_peak`` (a nook, not a room); otherwise it is
    part of the older one. Each room keeps the island it had just before the meeting (the older
    one too, at its first such meeting), and a line is drawn across the passage where they met
    (:func:`_critical_line`); every other free cell is flooded from these islands, highest
    clearance first, a cell a step, never across such a line or a wall."""
    if not free.any():
        return np.zeros(free.shape, np.int32)
    clearance, nearest = ndimage.distance_transform_edt(np.pad(free, 1), return_indices=True)  # beyond the edge: not free
    clearance, nearest = clearance[1:-1, 1:-1] * resolution, nearest[:, 1:-1, 1:-1] - 1
    lines = np.zeros(free.shape, bool)  # the rooms' critical lines (doorways), drawn as they are found
    peak: dict[int, float] = {}  # island → its highest clearance
    seed: dict[int, int] = {}  # island → one of its cells (flat index)
    cores: dict[int, np.ndarray] = {}  # room → its island just before it met another room
    grid = np.zeros(free.shape, np.int32)
    island_at: dict[int, int] = {}  # component number at the last level → island
    born, above = 0, np.inf  # above: the last level
    for t in _levels(float(clearance.max()), floor, step):
        comp, n = ndimage.label(clearance >= t)
        members: dict[int, list[int]] = {}
        for island, flat in seed.items():
            members.setdefault(int(comp.flat[flat]), []).append(island)
        boxes = ndimage.find_objects(comp) if len(members) < n else []  # only where islands are born
        now: dict[int, int] = {}
        for c in range(1, n + 1):
            old = members.get(c)
            if not old:  # a new island: it rose above the level since the last one
                sl = boxes[c - 1]
                inside = np.flatnonzero((comp[sl] == c).ravel())[0]
                r, col = np.unravel_index(inside, comp[sl].shape)
                seed[born] = int(np.ravel_multi_index((r + sl[0].start, col + sl[1].start), comp.shape))
                peak[born] = float(clearance[sl][comp[sl] == c].max())
                now[c], born = born, born + 1
                continue
            old.sort(key=lambda i: -peak[i])
            now[c] = old[0]
            rooms = [i for i in old[1:] if t < ratio * peak[i] and peak[i] >= min_peak]
            before = {i: grid == next(g for g, j in island_at.items() if j == i) for i in old} if rooms else {}
            for i in ([old[0], *rooms] if rooms else []):
                if i not in cores:
                    cores[i] = before[i]
            for i in rooms:
                others = np.logical_or.reduce([before[j] for j in old if j != i])
                _critical_line(lines, clearance, nearest, (comp == c) & (clearance < above), before[i], others, free)
            for i in old[1:]:
                del seed[i]
        grid, island_at, above = comp, now, t
    for c, i in island_at.items():
        if i not in cores:
            cores[i] = grid == c
    out = np.zeros(free.shape, np.int32)
    for number, core in enumerate(cores.values(), start=1):
        out[core & (out == 0)] = number
    for t in [*_levels(float(clearance.max()), floor, 2 * step), 0.0]:
        _flood(out, free & ~lines & (clearance >= t) if t > 0 else free)
    return out


def _levels(top: float, floor: float, step: float) -> list[float]:
    """Levels from ``top`` down to ``floor``, ``step`` apart, or 5 % of the level where that is more
    (the test for a room is relative: a passage under ``ratio`` of an island's clearance)."""
    out, t = [], top
    while t >= floor - 1e-9:
        out.append(t)
        t -= max(step, 0.05 * t)
    return out


def _flood(out: np.ndarray, allowed: np.ndarray) -> None:
    """:func:`_grow` without a limit, in one step for each patch of ``allowed`` cells that touches a
    single number (most of them), cell by cell only where a patch touches several."""
    patches, n = ndimage.label(allowed & (out == 0))
    if n == 0:
        return
    pairs = []
    for a, b in ((np.s_[1:], np.s_[:-1]), (np.s_[:-1], np.s_[1:])):  # a patch cell and its neighbour
        for pa, pb in (((a, slice(None)), (b, slice(None))), ((slice(None), a), (slice(None), b))):
            touch = (patches[pa] > 0) & (out[pb] > 0)
            pairs.append(np.stack([patches[pa][touch], out[pb][touch]]))
    pairs = np.concatenate(pairs, axis=1).astype(np.int64)
    base = int(out.max()) + 1
    key = np.unique(pairs[0] * base + pairs[1])
    pairs = np.stack([key // base, key % base])
    count = np.bincount(pairs[0], minlength=n + 1)
    single = count == 1
    number = np.zeros(n + 1, out.dtype)
    number[pairs[0][single[pairs[0]]]] = pairs[1][single[pairs[0]]]
    cell = single[patches]
    out[cell] = number[patches][cell]
    several = (count > 1)[patches]
    if several.any():  # cell by cell, within the box around those patches (and one cell more)
        rows, cols = np.flatnonzero(several.any(axis=1)), np.flatnonzero(several.any(axis=0))
        box = np.s_[max(rows[0] - 1, 0):rows[-1] + 2, max(cols[0] - 1, 0):cols[-1] + 2]
        _grow(out[box], several[box])


def _grow(out: np.ndarray, allowed: np.ndarray, steps: int | None = None) -> None:
    """Spread the numbers of ``out`` (0: none yet), in place, into the ``allowed`` cells, a cell
    (4-neighbour) a step, until nothing changes or after ``steps`` steps."""
    while steps is None or steps > 0:
        todo = allowed & (out == 0)
        if not todo.any():
            return
        reach = np.zeros_like(out)
        reach[1:] = out[:-1]
        reach[:-1] = np.where(reach[:-1] == 0, out[1:], reach[:-1])
        reach[:, 1:] = np.where(reach[:, 1:] == 0, out[:, :-1], reach[:, 1:])
        reach[:, :-1] = np.where(reach[:, :-1] == 0, out[:, 1:], reach[:, :-1])
        grow = todo & (reach > 0)
        if not grow.any():
            return
        out[grow] = reach[grow]
        steps = None if steps is None else steps - 1



def _critical_line(lines: np.ndarray, clearance: np.ndarray, nearest: np.ndarray, joined: np.ndarray,
                   room: np.ndarray, others: np.ndarray, free: np.ndarray) -> None:
    """Draw into ``lines`` the narrowest line across the passage where island ``room`` joined
    ``others``: through the highest cell of the passage (``joined``: the cells that rose above the
    level with the join, touching both) from its nearest wall straight on to the wall opposite."""
    rows, cols = np.flatnonzero(joined.any(axis=1)), np.flatnonzero(joined.any(axis=0))
    if not rows.size:
        return
    box = np.s_[max(rows[0] - 4, 0):rows[-1] + 5, max(cols[0] - 4, 0):cols[-1] + 5]  # the passage is in there
    for grow in (1, 2, 3):
        touch = (joined[box] & ndimage.binary_dilation(room[box], iterations=grow)
                 & ndimage.binary_dilation(others[box], iterations=grow))
        if touch.any():
            break
    else:
        return
    r, c = np.unravel_index(int(np.argmax(np.where(touch, clearance[box], -1.0))), touch.shape)
    r, c = r + box[0].start, c + box[1].start
    wr, wc = nearest[0][r, c], nearest[1][r, c]  # the nearest cell that is not free
    d = np.array([r - wr, c - wc], float)
    n = float(np.hypot(*d))
    if n < 1e-9:
        return
    h, w = free.shape
    for sign in (1.0, -1.0):  # from the saddle towards the wall behind it and on to the opposite one
        k = np.arange(0.0, 4.0 * n + 2.0, 0.5)
        rr = np.round(r + sign * k * d[0] / n).astype(int)
        cc = np.round(c + sign * k * d[1] / n).astype(int)
        ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        stop = np.flatnonzero(~ok)
        rr, cc = rr[: stop[0] if stop.size else len(rr)], cc[: stop[0] if stop.size else len(cc)]
        wall = np.flatnonzero(~free[rr, cc])
        end = wall[0] if wall.size else 0  # a line that meets no wall would cut nothing off: not drawn
        lines[rr[:end], cc[:end]] = True


def camera_view(intrinsics, extrinsics) -> tuple[float, float]:
    """(yaw of the optical axis from the robot's heading, horizontal field of view) of a camera
    given as ``[width, height, fx, fy, cx, cy]`` and its camera-to-base 4x4 (row-major list or array)."""
    m = np.asarray(extrinsics, float).reshape(4, 4)
    axis = m[:3, 2]  # the optical axis (camera z) in the base frame
    width, fx = float(intrinsics[0]), float(intrinsics[2])
    return float(math.atan2(axis[1], axis[0])), 2.0 * math.atan(width / (2.0 * fx))
