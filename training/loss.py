"""Loss of the CenterNet-style detector: penalty-reduced focal loss on the heat map, L1 on
box size (cells) and centre offset at the object centres, normalised by the object count."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    log_p, log_1p = F.logsigmoid(logits), F.logsigmoid(-logits)
    pos_loss = -(log_p * (1 - p) ** alpha * pos).sum()
    neg_loss = -(log_1p * p ** alpha * (1 - target) ** beta * (1 - pos)).sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1.0)


def gather(feat: torch.Tensor, ind: torch.Tensor) -> torch.Tensor:
    """(N, C, h, w) features at flat indices (N, K) → (N, K, C)."""
    n, c = feat.shape[:2]
    flat = feat.view(n, c, -1)
    return flat.gather(2, ind[:, None, :].expand(n, c, ind.shape[1])).permute(0, 2, 1)


def detection_loss(outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor], targets: dict[str, torch.Tensor],
                   wh_weight: float = 0.1, off_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    logits, wh, off = outputs
    hm = focal_loss(logits, targets["heat"])
    mask = targets["mask"][..., None]
    n = mask.sum().clamp(min=1.0)
    wh_l = (F.l1_loss(gather(wh, targets["ind"]), targets["wh"], reduction="none") * mask).sum() / n
    off_l = (F.l1_loss(gather(off, targets["ind"]), targets["off"], reduction="none") * mask).sum() / n
    total = hm + wh_weight * wh_l + off_weight * off_l
    return total, {"hm": float(hm.detach()), "wh": float(wh_l.detach()), "off": float(off_l.detach())}
