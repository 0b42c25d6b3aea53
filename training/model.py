"""The detection network: a small CenterNet-style detector with its heads at stride 4.

Backbone: depthwise-separable residual stages at strides 4, 8, 16 and 32. Neck: a
top-down feature pyramid fused back to stride 4, where the smallest objects (cups of
10-20 px at 320x240) still span a few cells. Heads: a per-class centre heat map, the box
size in cells and the sub-cell centre offset. Pixel normalisation is part of the graph,
and so is the 3x3 max-pool that keeps only heat-map peaks, so the run-time side only
thresholds and reads boxes (see ``detectors/cnlu.py``).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

MEAN = (0.485 * 255, 0.456 * 255, 0.406 * 255)
STD = (0.229 * 255, 0.224 * 255, 0.225 * 255)


def conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class SepConv(nn.Module):
    """Depthwise k x k then pointwise 1x1, each with batch norm; residual when shapes allow."""

    def __init__(self, cin: int, cout: int, stride: int = 1, k: int = 3):
        super().__init__()
        self.dw = nn.Sequential(nn.Conv2d(cin, cin, k, stride, k // 2, groups=cin, bias=False), nn.BatchNorm2d(cin),
                                nn.ReLU(inplace=True))
        self.pw = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pw(self.dw(x))
        return F.relu(y + x if self.residual else y)


def stage(cin: int, cout: int, blocks: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(SepConv(cin, cout, stride=2, k=k), *[SepConv(cout, cout, k=k) for _ in range(blocks)])


class CenterNetLite(nn.Module):
    """Image (N, 3, H, W) RGB 0..255 → (peak heat map (N, C, H/4, W/4), size (N, 2, ..), offset (N, 2, ..))."""

    stride = 4

    def __init__(self, num_classes: int, width: tuple[int, int, int, int] = (24, 48, 96, 160), neck: int = 48,
                 blocks: tuple[int, int, int, int] = (1, 2, 3, 2)):
        super().__init__()
        c4, c8, c16, c32 = width
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))
        self.stem = nn.Sequential(conv_bn(3, 16, 3, 2), conv_bn(16, c4, 3, 2),
                                  *[SepConv(c4, c4) for _ in range(blocks[0])])
        self.s8 = stage(c4, c8, blocks[1])
        self.s16 = stage(c8, c16, blocks[2], k=5)
        self.s32 = stage(c16, c32, blocks[3], k=5)
        self.lat = nn.ModuleList([nn.Conv2d(c, neck, 1) for c in (c4, c8, c16, c32)])
        self.smooth = nn.ModuleList([SepConv(neck, neck) for _ in range(3)])
        self.hm_head = nn.Sequential(SepConv(neck, neck), nn.Conv2d(neck, num_classes, 1))
        self.reg_head = nn.Sequential(SepConv(neck, neck), nn.Conv2d(neck, 4, 1))
        prior = 0.01
        nn.init.constant_(self.hm_head[-1].bias, -math.log((1 - prior) / prior))
        nn.init.zeros_(self.reg_head[-1].bias)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = (x - self.mean) / self.std
        f4 = self.stem(x)
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        f32 = self.s32(f16)
        p = self.lat[3](f32)
        for lat, smooth, f in zip(self.lat[2::-1], self.smooth, (f16, f8, f4)):
            p = smooth(lat(f) + F.interpolate(p, size=f.shape[-2:], mode="nearest"))
        return p

    def forward_train(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Heat-map logits, sizes (cells) and offsets — what the loss needs."""
        p = self.features(x)
        reg = self.reg_head(p)
        return self.hm_head(p), reg[:, :2], reg[:, 2:]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        logits, wh, off = self.forward_train(x)
        heat = torch.sigmoid(logits)
        peaks = F.max_pool2d(heat, 3, 1, 1)
        return heat * (heat >= peaks).to(heat.dtype), wh, off


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
