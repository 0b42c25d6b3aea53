"""The per-frame perception pipeline: the stages P* asks for, and nothing else.

For each asked-for class the detector's boxes are taken; then, per detection, the centre
estimate (``denoise`` → clean points, else the raw depth crop; ``bbox`` → amodal box centre,
size and heading, else the points' median), the colour (``color``) and the map pose
(``pose``). The cost follows |P*|: an unasked stage never runs, the depth image is decoded
only when a detection needs points, and a frame with every result in the cache is not
decoded at all. A detection ``denoise`` cannot place within its range is placed again with
``far_range`` and marked weak (fusion keeps it only when other frames confirm it).
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from perception_worker.cache import NullCache, ResultCache
from perception_worker.config import CLASS_EXTENT, PipelineConfig
from perception_worker.frame import DepthMissing, Frame
from perception_worker.observation import FrameResult, ObjectObservation
from perception_worker.plan import Plan
from perception_worker.stages import bbox as bbox_stage
from perception_worker.stages import color as color_stage
from perception_worker.stages import denoise as denoise_stage
from perception_worker.stages.detect import detect
from perception_worker.stages.mirror import mirrored_detect
from perception_worker.stages.pose import to_map
from perception_worker.stages.tiles import tiled_detect
from shared.depth_check import object_size_ratios
from shared.detection import Detection, Detector, detector_passes
from shared.vocabulary import detector_symbol


def reduction_for(detector: Detector, width: int, height: int) -> int:
    """How much smaller than the camera image the colour image may be decoded: the largest
    of 1, 2, 4, 8 that keeps it at least the detector's network input (``width`` x ``height``
    attributes; 640x480 frames into a 320x240 network: 2). A detector without a declared input
    size gets full-resolution images."""
    w, h = getattr(detector, "width", None), getattr(detector, "height", None)
    if not isinstance(w, int) or not isinstance(h, int) or w <= 0 or h <= 0:
        return 1
    factor = 1
    while factor < 8 and width // (factor * 2) >= w and height // (factor * 2) >= h:
        factor *= 2
    return factor


@contextmanager
def _timed(timings: dict, name: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[name] += time.perf_counter() - t0


class Pipeline:
    def __init__(self, detector: Detector, cfg: PipelineConfig | None = None, cache: ResultCache | None = None,
                 detector_id: str = "detector"):
        self.detector = detector
        self.cfg = cfg or PipelineConfig()
        if self.cfg.detector_score is not None and hasattr(detector, "score_threshold"):
            detector.score_threshold = self.cfg.detector_score
        if self.cfg.classes is not None:
            restrict = getattr(detector, "restrict", None)
            if restrict is None:
                raise ValueError(f"PipelineConfig.classes: the detector {detector_id} cannot be restricted")
            restrict(self.cfg.classes)
        self.cache = cache if cache is not None else NullCache()
        model = getattr(detector, "fingerprint", None)   # new weights or passes: new cache entries
        self.namespace = f"{detector_id}{'@' + model if isinstance(model, str) else ''}:{self.cfg.fingerprint()}"
        self._factors: dict[tuple[int, int], int] = {}
        # per-class scores: the detector's own for classes it scores low (a COCO sink), the config's over them
        own = getattr(detector, "class_min_score", None)
        self._class_min = {**(own if isinstance(own, dict) else {}), **self.cfg.class_min_score}
        dn = self.cfg.denoise  # the depth stage's settings, then those of the weak retry (far_range)
        self._ranges = [(dn, False)] + ([(dn.model_copy(update={"max_range": self.cfg.far_range}), True)]
                                        if self.cfg.far_range > dn.max_range else [])

    # -- cache helpers -------------------------------------------------------------------
    def _key(self, frame: Frame) -> str:
        return f"{self.namespace}/{frame.msg.robot}/{frame.seq}/{frame.digest}"

    def _get(self, frame: Frame, item: str, res: FrameResult):
        v = self.cache.get(self._key(frame), item)
        if v is None:
            res.cache_misses += 1
        else:
            res.cache_hits += 1
        return v

    def _put(self, frame: Frame, item: str, value) -> None:
        self.cache.put(self._key(frame), item, value)

    def _factor(self, frame: Frame, detector: Detector) -> int:
        key = (frame.intrinsics.width, frame.intrinsics.height, getattr(detector, "width", None),
               getattr(detector, "height", None))
        if key not in self._factors:
            self._factors[key] = reduction_for(detector, *key[:2])
        return self._factors[key]

    def _image(self, frame: Frame, res: FrameResult, detector: Detector | None = None) -> tuple[np.ndarray, int]:
        """The colour image at the resolution ``detector`` (default: the pipeline's) works at (see
        :func:`reduction_for`), and its factor."""
        f = self._factor(frame, detector or self.detector)
        if not frame.has_rgb(f):
            with _timed(res.timings, "decode"):
                frame.rgb_at(f)
        return frame.rgb_at(f), f

    # -- stages --------------------------------------------------------------------------
    def _detections(self, frame: Frame, plan: Plan, res: FrameResult) -> dict[str, list[Detection]]:
        out: dict[str, list[Detection]] = {}
        missing = []
        for c in plan.classes:
            v = self._get(frame, detector_symbol(c), res)
            if v is None:
                missing.append(c)
            else:
                out[c] = [Detection(c, s, tuple(b)) for s, b in v]
        if missing:
            found = []
            # each pass of the detector (its own input size) on the image decoded at its size; a
            # pass runs only when one of its classes is asked for, and its classes compete among
            # themselves only, so what a pass reports does not depend on what else is asked
            for part, asked in detector_passes(self.detector, missing):
                rgb, f = self._image(frame, res, part)
                with _timed(res.timings, "detect"):
                    got = detect(part, rgb, asked, self.cfg.min_score, self.cfg.cross_class_iou, self._class_min)
                if self.cfg.mirror:
                    with _timed(res.timings, "mirror"):
                        got = mirrored_detect(part, rgb, got, asked, self.cfg.min_score, self.cfg.cross_class_iou,
                                              self._class_min, self.cfg.mirror)
                tiled = [c for c in asked if self.cfg.tile_classes is None or c in self.cfg.tile_classes]
                if self.cfg.tiles >= 2 and tiled:
                    if f != 1 and self.cfg.tile_full_resolution:  # the tiles' pixels from the camera's image
                        got, f = [Detection(d.cls, d.score, tuple(v * f for v in d.box)) for d in got], 1
                        with _timed(res.timings, "decode"):
                            rgb = frame.rgb_at(1)
                    with _timed(res.timings, "tiles"):
                        got = tiled_detect(part, rgb, got, tiled, self.cfg.min_score, self.cfg.cross_class_iou,
                                           self._class_min, self.cfg.tiles, self.cfg.tile_overlap)
                found += [Detection(d.cls, d.score, tuple(v * f for v in d.box)) for d in got] if f != 1 else got
            for c in missing:
                out[c] = [d for d in found if d.cls == c]
                self._put(frame, detector_symbol(c), [[d.score, list(d.box)] for d in out[c]])
        return {c: out[c] for c in plan.classes}

    def _crop(self, frame: Frame, det: Detection, plan: Plan, res: FrameResult, dn=None, cut=(False, False)):
        # only the box's rows (and a real sensor's edge test border) are read: decode those (Frame.depth_rows)
        m = self.cfg.denoise.edge_radius + 1
        with _timed(res.timings, "decode"):
            depth = frame.depth_rows(int(np.floor(det.box[1])) - m, int(np.ceil(det.box[3])) + m)
        if plan.denoise:
            with _timed(res.timings, "denoise"):
                return denoise_stage.denoise(depth, det.box, frame.intrinsics, frame.extrinsics, dn or self.cfg.denoise, det.cls,
                                             self._sensor(frame), cut)
        crop = denoise_stage.raw_points(depth, det.box, frame.intrinsics, frame.extrinsics, self.cfg.denoise.max_points,
                                        self._sensor(frame), self.cfg.denoise)
        return crop if len(crop.points) else None

    def _sensor(self, frame: Frame):
        """The frame's depth sensor; for a frame that names none, the worker's camera (``PipelineConfig.depth_sensor``)."""
        return frame.msg.depth_sensor or self.cfg.depth_sensor

    def _truncated(self, frame: Frame, d: Detection) -> bool:
        across, _ = denoise_stage.cut_by_edge(d.box, frame.intrinsics, self.cfg.border_margin)
        return across and (d.box[2] - d.box[0]) < self.cfg.truncated_max_width * frame.intrinsics.width

    def _cut(self, frame: Frame, d: Detection) -> tuple[bool, bool]:
        """The box's sides cut by the image's border (``denoise.cut_by_edge``; none when
        ``edge_cut_sizes`` is off): the size tests do not take them for the object's size."""
        if not self.cfg.edge_cut_sizes:
            return False, False
        return denoise_stage.cut_by_edge(d.box, frame.intrinsics, self.cfg.border_margin)

    def _geometry(self, frame: Frame, dets: list[Detection], plan: Plan, res: FrameResult, crops: dict):
        """Per detection ``(centre_base, size, yaw_base, weak)`` or None (no usable points); weak:
        placed only with ``far_range``."""
        item = f"geometry({dets[0].cls},{plan.geometry_key()})"
        v = self._get(frame, item, res)
        if v is not None:
            return [None if g is None else (np.asarray(g[0]), None if g[1] is None else np.asarray(g[1]), g[2],
                                            len(g) > 3 and bool(g[3])) for g in v]
        out = []
        cam_xy = frame.extrinsics[:2, 3]
        for i, d in enumerate(dets):
            out.append(None)
            if self._truncated(frame, d) and self.cfg.truncated_weight <= 0:
                continue
            cut = self._cut(frame, d)
            for dn, weak in self._ranges[:None if plan.denoise else 1]:
                if plan.denoise and not denoise_stage.within_reach(d.box, frame.intrinsics, dn.class_extent.get(d.cls),
                                                                   denoise_stage.max_range_for(dn, self._sensor(frame)),
                                                                   dn.gate_ratio, cut):
                    continue  # beyond the depth range: decided without decoding the depth image
                crop = crops[i] = self._crop(frame, d, plan, res, dn, cut)
                if crop is None:
                    continue
                if plan.bbox:
                    with _timed(res.timings, "bbox"):
                        out[i] = (*bbox_stage.box3d(crop.points, cam_xy), weak)
                else:
                    out[i] = (bbox_stage.center_of(crop.points), None, None, weak)
                break
        self._put(frame, item, [None if g is None else [g[0].tolist(), None if g[1] is None else g[1].tolist(), g[2], g[3]]
                                for g in out])
        if plan.denoise and not isinstance(self.cache, NullCache):
            # the object's pixels, so that a later request adding ``color`` needs no depth decode
            self._put(frame, f"mask({dets[0].cls})", [None if crops.get(i) is None else
                                                      crops[i].pixels.astype(np.uint16).tobytes() for i in range(len(dets))])
        return out

    def _colors(self, frame: Frame, dets: list[Detection], plan: Plan, res: FrameResult, crops: dict, geo: list):
        item = f"color({dets[0].cls},d{int(plan.denoise)})"
        v = self._get(frame, item, res)
        if v is not None:
            return v
        masks = None
        rgb, f = self._image(frame, res)
        out = []
        for i, d in enumerate(dets):
            if geo[i] is None:
                out.append(None)  # not placed: its colour would be discarded
                continue
            if plan.denoise:
                pixels = crops[i].pixels if crops.get(i) is not None else None
                if pixels is None:  # geometry came from the cache: so may the object's pixels
                    if masks is None:
                        masks = self._get(frame, f"mask({d.cls})", res) or []
                    if i < len(masks) and masks[i] is not None:
                        pixels = np.frombuffer(masks[i], np.uint16).reshape(-1, 2).astype(np.intp)
                    else:
                        crop = self._crop(frame, d, plan, res, self._ranges[-1][0] if geo[i][3] else None,
                                          self._cut(frame, d))
                        pixels = None if crop is None else crop.pixels
                if pixels is None:
                    out.append(None)
                    continue
            with _timed(res.timings, "color"):
                if plan.denoise:
                    px = rgb[pixels[:, 0] // f, pixels[:, 1] // f]
                else:
                    px = color_stage.box_centre_pixels(rgb, tuple(v / f for v in d.box))
                out.append(color_stage.name_pixels(px, self.cfg.color))
        self._put(frame, item, out)
        return out

    # -- the frame -----------------------------------------------------------------------
    def process(self, frame: Frame, plan: Plan, detections: dict[str, list] | None = None,
                defer_depth: bool = False) -> FrameResult:
        """The frame's observations under ``plan``. ``detections`` (class → ``[[score, box], …]``):
        what the detector already reported on this frame, not run again. ``defer_depth``: the
        frame came without its depth image; when a detection needs it, the result is returned
        early with ``needs_depth`` set and the detections kept (``pending``), for the caller to
        fetch the depth and process the frame again with them."""
        res = FrameResult(frame.seq, frame.scene, frame.pose.as_tuple())
        if plan.empty:
            return res
        if self.cfg.geometry_always and not (plan.denoise and plan.bbox):
            plan = replace(plan, denoise=True, bbox=True)
        if detections is not None:
            found = {c: [Detection(c, sc, tuple(b)) for sc, b in detections.get(c, [])] for c in plan.classes}
        else:
            found = self._detections(frame, plan, res)
        if defer_depth and not frame.has_depth:
            try:
                return self._observe(frame, plan, found, res)
            except DepthMissing:
                res.objects, res.needs_depth = [], True
                res.pending = {c: [[d.score, list(d.box)] for d in ds] for c, ds in found.items()}
                return res
        return self._observe(frame, plan, found, res)

    def _weak_below(self, cls: str) -> float:
        """Below this score a detection of ``cls`` is weak evidence (PipelineConfig.class_weak_score)."""
        return self.cfg.class_weak_score.get(cls, self.cfg.min_score)

    def _sizes(self, frame: Frame, cls: str, dets: list[Detection], res: FrameResult) -> list[float]:
        """Per detection of a class with a known extent: its box's larger side at the depth of its middle over
        the class's extent (:func:`shared.depth_check.object_size_ratios`), for the request's depth-scale check
        (:func:`shared.depth_check.check_sizes`, in the builder); also for boxes the geometry cannot place
        (millimetres declared as 1/5000 m put every object nearer than the sensor's range). Only the boxes'
        rows of the depth are decoded, once per frame and class (cached)."""
        if cls not in CLASS_EXTENT or not frame.has_depth:
            return []
        item = f"sizes({cls})"
        v = self._get(frame, item, res)
        if v is None:
            k = frame.intrinsics
            rows = frame.depth_rows(max(0, int(min(d.box[1] for d in dets))),
                                    min(k.height, int(max(d.box[3] for d in dets)) + 1))
            v = object_size_ratios([(cls, d.box) for d in dets], rows, k.fx, k.fy, 1.0, CLASS_EXTENT)
            self._put(frame, item, v)
        res.depth_units = 1.0 / frame.msg.depth_scale
        return list(v)

    def _observe(self, frame: Frame, plan: Plan, found: dict[str, list[Detection]], res: FrameResult) -> FrameResult:
        for cls, dets in found.items():
            res.detections += len(dets)
            if not dets:
                continue
            res.size_ratios += self._sizes(frame, cls, dets, res)
            crops: dict = {}
            geo = self._geometry(frame, dets, plan, res, crops)
            colors = self._colors(frame, dets, plan, res, crops, geo) if plan.color else [None] * len(dets)
            for d, g, col in zip(dets, geo, colors):
                if g is None:
                    continue  # no depth backs this box: it cannot be placed
                centre, size, yaw, weak = g
                obs = ObjectObservation(cls, d.score, d.box, frame.seq, frame.scene, centre, size, yaw, col,
                                        weight=self.cfg.truncated_weight if self._truncated(frame, d) else 1.0,
                                        weak=weak or d.score < self._weak_below(cls))  # a low-score class: confirm it
                if plan.pose:
                    with _timed(res.timings, "pose"):
                        obs.center, obs.yaw = to_map(frame.pose, centre, yaw)
                        obs.in_map = True
                res.objects.append(obs)
        return res
