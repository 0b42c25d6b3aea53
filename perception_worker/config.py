"""Typed configuration of the perception pipeline and its fusion step."""
from __future__ import annotations

import hashlib
import json

from pydantic import BaseModel, ConfigDict, Field


class DenoiseConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    max_range: float = Field(3.5, gt=0, description="keep points within this distance of the camera (m)")
    max_points: int = Field(1500, gt=50, description="subsample a detection's depth crop to about this many pixels")
    depth_gap: float = Field(0.12, gt=0, description="a jump in depth larger than this splits clusters (m)")
    min_share: float = Field(0.5, gt=0, le=1, description="the object is the nearest depth cluster with this share of the largest one")
    min_central: float = Field(0.25, ge=0, le=1, description="... and at least this share of the box's middle")
    floor_z: float = Field(0.03, description="drop points below this height above the floor (m, base frame)")
    outlier_k: int = Field(8, ge=2, description="neighbours for statistical outlier removal")
    outlier_std: float = Field(2.0, gt=0, description="drop points whose mean neighbour distance exceeds mean + std·σ")
    min_points: int = Field(15, ge=3, description="a detection with fewer clean points is dropped")


class ColorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    achromatic_c_over_l: float = Field(0.45, gt=0, description="chroma/lightness below this: white, gray or black")
    white_l: float = Field(60.0, description="achromatic with L* above this is white")
    black_l: float = Field(20.0, description="achromatic with L* below this is black")


class FusionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    radius_min: float = Field(0.3, gt=0, description="smallest association radius (m)")
    radius_max: float = Field(1.5, gt=0, description="largest association radius (m)")
    radius_size_factor: float = Field(0.6, gt=0, description="radius = factor × the larger footprint side")
    default_radius: float = Field(0.4, gt=0, description="radius when no object size is known (bbox off)")
    min_observations: int = Field(1, ge=1, description="drop fused objects seen in fewer frames")
    min_confidence: float = Field(0.0, ge=0, le=1, description="drop fused objects with a lower noisy-or confidence")


class PipelineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    min_score: float = Field(0.35, ge=0, le=1, description="detections below this score are ignored")
    border_margin: int = Field(2, ge=0, description="a box this close to the left/right image edge is truncated")
    truncated_max_width: float = Field(0.35, gt=0, le=1, description="truncated boxes narrower than this share of "
                                       "the image width are not placed (their centre is unreliable)")
    denoise: DenoiseConfig = DenoiseConfig()
    color: ColorConfig = ColorConfig()
    fusion: FusionConfig = FusionConfig()

    def fingerprint(self) -> str:
        """Short hash of everything that changes a per-frame result (the cache's namespace)."""
        body = self.model_dump(exclude={"fusion"})
        return hashlib.blake2b(json.dumps(body, sort_keys=True).encode(), digest_size=6).hexdigest()
