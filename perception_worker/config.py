"""Typed configuration of the perception pipeline and its fusion step."""
from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.messages import DepthSensor

# the largest dimension of each object class (m): a size prior for checking that the depth
# cluster a box was placed on can be the object (typical objects of the class, not a site's)
CLASS_EXTENT: dict[str, float] = {
    "cup": 0.12, "ball": 0.22, "umbrella": 0.95, "suitcase": 0.68, "keyboard": 0.45, "chair": 0.9, "cone": 0.7,
    "microwave": 0.5, "refrigerator": 1.8, "sink": 1.05, "laptop": 0.34, "monitor": 0.55, "car": 4.3, "bench": 1.6,
    "potted_plant": 0.85, "fire_extinguisher": 0.55,
}


# what objects of a class measure in a room (not a site's): the larger side of a fused object's footprint (m)
# and the height of its centre above the floor (m); a fused object outside them is not its class (a
# kitchen's red cabinet front is no bench, a photo frame on the counter no monitor)
CLASS_SIZE: dict[str, tuple[float, float]] = {
    "cup": (0.04, 0.16), "ball": (0.05, 0.4), "umbrella": (0.25, 1.3), "suitcase": (0.3, 1.0), "keyboard": (0.25, 0.6),
    "chair": (0.3, 1.0), "cone": (0.15, 0.7), "microwave": (0.35, 0.8), "refrigerator": (0.5, 1.3), "sink": (0.3, 1.2),
    "laptop": (0.25, 0.5), "monitor": (0.3, 1.6), "car": (1.5, 5.5), "bench": (0.8, 2.5), "potted_plant": (0.1, 1.2),
    "fire_extinguisher": (0.08, 0.45),
}
CLASS_HEIGHT: dict[str, tuple[float, float]] = {
    "keyboard": (0.4, 1.4), "chair": (0.45, 0.95), "microwave": (0.15, 2.0), "refrigerator": (0.5, 1.2),
    "sink": (0.75, 1.2), "laptop": (0.3, 1.4), "monitor": (0.4, 2.2), "car": (0.3, 1.2), "bench": (0.15, 0.7),
}
# the least height a fused object's points span (m): an object that stands up is no slab 3 cm thick (a chair's
# box whose depth caught only a table's edge; a magazine on the table taken for a laptop: the laptops a COCO
# detector knows are open, their screens up); flat things (a keyboard, a sink's rim seen level) have none
CLASS_THICKNESS: dict[str, float] = {c: 0.03 for c in CLASS_SIZE if c not in ("keyboard", "sink")}

# the same priors for the indoor classes a COCO detector adds to the project's 16 (shared.vocabulary.COCO_CLASSES):
# class -> (typical largest dimension, footprint's larger side range, centre-height range or None, stands up).
# What such objects measure in homes and offices, generous; not fitted to any sequence. Without them a
# table top seen from above stood as a bed and a chair's seat with the table behind it as a 1.3 m "book"
COCO_ROOM_PRIORS: dict[str, tuple[float, tuple[float, float], tuple[float, float] | None, bool]] = {
    "person": (1.7, (0.2, 1.0), (0.3, 1.4), True), "bicycle": (1.7, (0.5, 2.0), (0.2, 1.0), True),
    "backpack": (0.5, (0.15, 0.7), None, True), "handbag": (0.4, (0.12, 0.6), None, True),
    "bottle": (0.3, (0.04, 0.16), None, True), "wine_glass": (0.2, (0.04, 0.12), None, True),
    "bowl": (0.25, (0.08, 0.4), None, True), "fork": (0.2, (0.1, 0.3), None, False),
    "knife": (0.25, (0.1, 0.4), None, False), "spoon": (0.2, (0.1, 0.3), None, False),
    "couch": (2.0, (0.7, 3.2), (0.15, 0.8), True), "bed": (2.0, (0.9, 2.5), (0.15, 0.8), True),
    "dining_table": (1.6, (0.5, 3.0), (0.2, 0.95), False), "toilet": (0.7, (0.3, 0.9), (0.1, 0.7), True),
    "mouse": (0.12, (0.04, 0.15), None, False), "remote": (0.2, (0.08, 0.3), None, False),
    "cell_phone": (0.16, (0.05, 0.2), None, False), "oven": (0.7, (0.4, 1.0), (0.15, 1.5), True),
    "toaster": (0.3, (0.15, 0.45), None, True), "book": (0.3, (0.1, 0.5), None, False),
    "clock": (0.4, (0.1, 0.6), None, False), "vase": (0.4, (0.05, 0.5), None, True),
    "scissors": (0.2, (0.08, 0.3), None, False), "teddy_bear": (0.5, (0.1, 0.8), None, True),
    "hair_drier": (0.3, (0.1, 0.35), None, True), "toothbrush": (0.2, (0.1, 0.25), None, False),
    "cat": (0.5, (0.2, 0.8), None, True), "dog": (1.0, (0.3, 1.2), None, True),
}
# the real-room fusion's priors over every class a COCO backend reports that has them (the real presets carry
# these; FusionConfig's defaults stay the simulator's: no priors)
ROOM_CLASS_EXTENT: dict[str, float] = CLASS_EXTENT | {c: p[0] for c, p in COCO_ROOM_PRIORS.items()}
ROOM_CLASS_SIZE: dict[str, tuple[float, float]] = CLASS_SIZE | {c: p[1] for c, p in COCO_ROOM_PRIORS.items()}
ROOM_CLASS_HEIGHT: dict[str, tuple[float, float]] = CLASS_HEIGHT | {
    c: p[2] for c, p in COCO_ROOM_PRIORS.items() if p[2] is not None}
ROOM_CLASS_THICKNESS: dict[str, float] = CLASS_THICKNESS | {c: 0.03 for c, p in COCO_ROOM_PRIORS.items() if p[3]}


class DenoiseConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    max_range: float = Field(3.5, gt=0, description="keep points within this distance of the camera (m)")
    max_points: int = Field(1500, gt=50, description="subsample a detection's depth crop to about this many pixels")
    depth_gap: float = Field(0.12, gt=0, description="a jump in depth larger than this splits clusters (m)")
    min_share: float = Field(0.2, gt=0, le=1, description="the object is the nearest depth cluster with this share of the largest one")
    min_central: float = Field(0.15, ge=0, le=1, description="... and at least this share of the box's middle")
    min_extent: float = Field(0.35, ge=0, le=1, description="... and spans at least this share of the box's width and height "
                              "(5th-95th percentile: a cone, narrow at the top, spans about 0.45 of its box)")
    depth_trim: float = Field(1.0, ge=0, description="keep the object's cluster only this many class extents "
                              "deep (0: no trim) ...")
    trim_densest: bool = Field(True, description="... behind its nearest points, or where its points crowd most when "
                               "that slab holds more of the box's middle and lies mostly behind the nearest one (a "
                               "wall at a grazing angle along the box's edge runs toward the camera, in front of the "
                               "object); off: behind its nearest points")
    open_objects: bool = Field(True, description="when the cluster that fills the box's middle cannot be the object "
                               "(beyond the range, or of a size its class cannot have), take the nearest cluster in "
                               "front of it that passes every test but the middle's (an open umbrella, a chair seen "
                               "through: the background fills their middle)")
    min_in_range: float = Field(0.5, ge=0, le=1, description="drop a detection when less of its object's cluster "
                                "than this lies within max_range")
    class_extent: dict[str, float] = Field(default_factory=lambda: dict(CLASS_EXTENT),
                                           description="largest dimension of each class (m); unknown classes: no check")
    size_ratio: tuple[float, float] = Field((0.35, 3.0), description="the box's larger side at the cluster's range, "
                                            "over the class's extent, must lie in this range")
    gate_ratio: float = Field(0.5, ge=0, description="before any depth is decoded, drop a box whose larger side, "
                              "placed at max_range, would be smaller than this share of its class's extent: its "
                              "object lies beyond the range (or is mostly hidden)")
    floor_z: float = Field(0.03, description="drop points below this height above the floor (m, base frame)")
    outlier_k: int = Field(8, ge=2, description="neighbours for statistical outlier removal")
    outlier_std: float = Field(2.0, gt=0, description="drop points whose mean neighbour distance exceeds mean + std·σ")
    min_points: int = Field(15, ge=3, description="a detection with fewer clean points is dropped")
    # frames from a real depth camera (``RGBD.depth_sensor`` set; simulated frames carry none and skip these)
    edge_radius: int = Field(1, ge=0, description="real sensors: a reading is at a depth edge when the readings within "
                             "this many pixels span more than edge_margin + edge_rel x its depth (0: no edge test)")
    edge_margin: float = Field(0.04, ge=0, description="real sensors: the edge test's fixed part (m)")
    edge_rel: float = Field(0.02, ge=0, description="real sensors: the edge test's part proportional to depth")


class ColorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    achromatic_c_over_l: float = Field(0.45, gt=0, description="chroma/lightness below this: white, gray or black")
    achromatic_c_min: float = Field(8.0, ge=0, description="chroma C* below this: white, gray or black (dark pixels)")
    white_l: float = Field(55.0, description="achromatic with L* above this is white")
    black_l: float = Field(20.0, description="achromatic with L* below this is black")


class FusionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    radius_min: float = Field(0.3, gt=0, description="smallest association radius (m)")
    radius_max: float = Field(1.5, gt=0, description="largest association radius (m)")
    radius_size_factor: float = Field(0.6, gt=0, description="radius = factor × the larger footprint side")
    default_radius: float = Field(0.4, gt=0, description="radius when no object size is known (bbox off)")
    class_extent: dict[str, float] = Field(default_factory=lambda: dict(CLASS_EXTENT), description="typical largest "
                                           "dimension per class (m): the radius is at least factor × this")
    min_observations: int = Field(1, ge=1, description="drop fused objects seen in fewer frames")
    class_min_observations: dict[str, int] = Field(default_factory=dict, description="per class, instead of "
                                                   "min_observations (calibrated on labelled frames)")
    min_confidence: float = Field(0.0, ge=0, le=1, description="drop fused objects with a lower noisy-or confidence")
    weak_min_observations: int = Field(2, ge=1, description="a fused object resting only on weak evidence (placed "
                                       "beyond the depth range, PipelineConfig.far_range) stands when seen in at least "
                                       "this many frames ...")
    weak_min_confidence: float = Field(0.85, ge=0, le=1, description="... with at least this noisy-or confidence")
    split_frames: bool = Field(False, description="never merge two detections of one frame: neighbours the detector "
                               "tells apart in a frame (two chairs side by side) stay two objects")
    split_factor: float = Field(0.5, gt=0, description="split_frames: two detections of one frame stay apart when "
                                "their centres lie this share of their class's extent apart or more (two boxes on one "
                                "chair, nearer, are one object)")
    yield_radius: float = Field(0.0, ge=0, description="an object yields to one of another class within this distance "
                                "(3-D, m) seen in yield_ratio times as many frames (0: off)")
    yield_ratio: float = Field(2.0, ge=1, description="see yield_radius")
    agree_views: int = Field(0, ge=0, description="a fused object stands only when this many of its frames place it "
                             "within agree_factor x its class's extent (at least agree_min m) of its centre: views that "
                             "agree in 3-D, not scattered detections pulled together (0: off)")
    agree_factor: float = Field(0.35, gt=0, description="the agreement radius, as a share of the class's extent")
    agree_min: float = Field(0.1, gt=0, description="the smallest agreement radius (m)")
    class_size: dict[str, tuple[float, float]] = Field(default_factory=dict, description="per class, the range of a "
                                                      "fused object's larger footprint side (m); outside: dropped")
    class_height: dict[str, tuple[float, float]] = Field(default_factory=dict, description="per class, the range of a "
                                                        "fused object's centre height above the floor (m)")
    class_thickness: dict[str, float] = Field(default_factory=dict, description="per class, the least height a fused "
                                              "object's points span (m); thinner: a surface, not the object (dropped)")
    compete_radius: float = Field(0.3, ge=0, description="a fused object resting on weak evidence alone yields to an "
                                  "object of another class within this distance that is strong, or weak and seen in "
                                  "more frames (m; 0: no competition)")


class PipelineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    min_score: float = Field(0.35, ge=0, le=1, description="detections below this score are ignored")
    class_min_score: dict[str, float] = Field(default_factory=dict, description="per class, instead of min_score "
                                              "(a real-image detector scores some classes low: COCO sinks 0.2-0.4)")
    class_weak_score: dict[str, float] = Field(default_factory=dict, description="per class, detections scoring "
                                               "below this (instead of min_score) are weak evidence that fusion keeps "
                                               "only when other frames confirm it (FusionConfig.weak_*)")
    cross_class_iou: float = Field(0.6, gt=0, le=1, description="boxes of different classes overlapping more than "
                                   "this: only the best-scoring one stands (1: classes do not compete)")
    border_margin: int = Field(2, ge=0, description="a box this close to the left/right image edge is truncated")
    truncated_max_width: float = Field(0.35, gt=0, le=1, description="boxes at the image edge narrower than this "
                                       "share of the image width are truncated (their centre is less certain)")
    truncated_weight: float = Field(0.2, ge=0, le=1, description="fusion weight of a truncated box (0: not placed)")
    edge_cut_sizes: bool = Field(True, description="a box side within border_margin of the image's border (any edge) "
                                 "shows only part of its object: the depth stage's range gate and its too-small "
                                 "size test do not judge the object by it (a car, a sofa cut by the image's edge)")
    far_range: float = Field(6.0, ge=0, description="a detection the depth stage cannot place within denoise.max_range "
                             "is placed again with this range, as weak evidence that fusion keeps only when other "
                             "frames confirm it (FusionConfig.weak_*; 0 or at most max_range: not)")
    tiles: int = Field(0, ge=0, le=4, description="small objects: also detect the asked classes on an n x n grid of "
                       "overlapping tiles, each resized to the detector's input (0 or 1: off; cost about n² + 1 "
                       "detector runs per frame and asked pass)")
    tile_overlap: float = Field(0.2, ge=0, lt=0.5, description="tiles overlap their neighbours by this share")
    tile_classes: list[str] | None = Field(None, description="only these asked classes are tiled (None: every asked one)")
    tile_full_resolution: bool = Field(True, description="cut the tiles from the camera's full-resolution image (a "
                                       "detector with a smaller input otherwise gets its frames decoded smaller, and the "
                                       "tiles would only enlarge those pixels); False: from the image the detector gets")
    mirror: Literal["max", "mean"] | None = Field(None, description="test-time augmentation: also detect on the mirrored image and merge "
                               "the two looks per class, 'max' (the union, duplicates suppressed) or 'mean' (matched "
                               "boxes averaged, a box one look finds at half its score); None: off; cost one more "
                               "detector run per frame and pass (stages.mirror)")
    geometry_always: bool = Field(False, description="run the depth stages (denoise, bbox) on every detection whatever "
                                  "P* asks: the fusion's size priors need the object's size, and OF+AP then places "
                                  "and judges objects as B does")
    detector_score: float | None = Field(None, ge=0, le=1, description="the detector reports from this score (None: "
                                         "its own threshold); below min_score for class_min_score to reach lower")
    classes: list[str] | None = Field(None, description="report only these of the detector's classes (a COCO "
                                      "backend: any of shared.vocabulary.COCO_CLASSES); None: all it reports")
    depth_sensor: DepthSensor | None = Field(None, description="the depth camera of frames that name none (their "
                                             "depth is otherwise taken as exact): ``perception-worker serve --camera``")
    denoise: DenoiseConfig = DenoiseConfig()
    color: ColorConfig = ColorConfig()
    fusion: FusionConfig = FusionConfig()

    def fingerprint(self) -> str:
        """Short hash of everything that changes a per-frame result (the cache's namespace)."""
        body = self.model_dump(exclude={"fusion"})
        return hashlib.blake2b(json.dumps(body, sort_keys=True).encode(), digest_size=6).hexdigest()
