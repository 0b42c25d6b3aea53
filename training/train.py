"""Training loop of the detector: AdamW with warm-up and cosine decay over a fixed number of
steps, augmented random crops, evaluation on a held-apart split every ``eval_every`` steps,
``last.pt`` / ``best.pt`` checkpoints (resumable) and an ONNX export of every new best."""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from pydantic import BaseModel, Field

from detectors.cnlu import decode_centernet
from shared.detection import Detection
from shared.vocabulary import NAVIGATION_CLASSES, OBJECT_CLASSES
from training.augment import AugmentConfig, augment
from training.dataset import Sample
from training.export import export_onnx
from training.loss import detection_loss
from training.metrics import ap_per_class, mean_ap
from training.model import CenterNetLite, count_params
from training.targets import build_targets


class TrainConfig(BaseModel):
    seed: int = 0
    steps: int = 6000
    batch: int = 32
    lr: float = 3e-3
    weight_decay: float = 1e-4
    warmup: int = 200
    eval_every: int = 500
    threads: int = 2
    width: tuple[int, int, int, int] = (24, 48, 96, 160)
    neck: int = 48
    blocks: tuple[int, int, int, int] = (1, 2, 3, 2)
    input_w: int = 320
    input_h: int = 240
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    time_budget_s: float | None = None
    init: str | None = None  # start from this checkpoint's weights (fine-tuning)


def make_batch(samples: list[Sample], idx: np.ndarray, rng: np.random.Generator, cfg: TrainConfig,
               num_classes: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    images, targets = [], []
    a = cfg.augment
    for i in idx:
        s = samples[i]
        img, boxes, labels = augment(s.image, s.boxes, s.labels, rng, a)
        images.append(img)
        targets.append(build_targets(boxes, labels, num_classes, a.crop_h // 4, a.crop_w // 4))
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float()
    t = {k: torch.from_numpy(np.stack([d[k] for d in targets])) for k in targets[0]}
    return x, t


def predict(model: CenterNetLite, images: list[np.ndarray], classes: tuple[str, ...], threshold: float = 0.05,
            batch: int = 16) -> list[list[Detection]]:
    """Detections of the torch model on full-size images (the same decoding as the run-time backend)."""
    model.eval()
    out: list[list[Detection]] = []
    with torch.no_grad():
        for k in range(0, len(images), batch):
            x = torch.from_numpy(np.stack(images[k:k + batch])).permute(0, 3, 1, 2).float()
            heat, wh, off = (t.numpy() for t in model(x))
            for j in range(len(x)):
                boxes, scores, labels = decode_centernet(heat[j], wh[j], off[j], model.stride, threshold)
                out.append([Detection(classes[c], float(sc), tuple(float(v) for v in b))
                            for b, sc, c in zip(boxes, scores, labels)])
    return out


def evaluate_model(model: CenterNetLite, samples: list[Sample], classes: tuple[str, ...]) -> dict:
    dets = predict(model, [s.image for s in samples], classes)
    truths = [[(classes[l], tuple(b)) for l, b in zip(s.labels, s.boxes)] for s in samples]
    per = ap_per_class(dets, truths, classes=classes)
    return {"map": mean_ap(per), "map_nav": mean_ap(per, NAVIGATION_CLASSES),
            "per_class": {c: round(v["ap"], 4) for c, v in per.items()}}


def lr_at(step: int, cfg: TrainConfig, elapsed: float = 0.0) -> float:
    """Linear warm-up, then cosine decay over the steps — or over the time budget, if that runs out first."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    if cfg.time_budget_s:
        t = max(t, elapsed / cfg.time_budget_s)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def train(cfg: TrainConfig, train_set: list[Sample], val_set: list[Sample], run_dir: Path, card: dict | None = None,
          log: Callable[[dict], None] = lambda r: print(json.dumps(r), flush=True),
          refresh: Callable[[], list[Sample]] | None = None) -> dict:
    """Train (resuming from ``run_dir/last.pt`` if present); returns the best evaluation.
    ``refresh``, if given, is called after every evaluation and may return a larger training
    set (training can start while the data set is still being rendered)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    classes = OBJECT_CLASSES
    model = CenterNetLite(len(classes), cfg.width, cfg.neck, cfg.blocks)
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    no_decay = [p for n, p in model.named_parameters() if p.ndim <= 1]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr)
    start, best, elapsed0 = 0, {"map": -1.0}, 0.0
    last = run_dir / "last.pt"
    if cfg.init and not last.exists():
        model.load_state_dict(torch.load(cfg.init, weights_only=False)["model"])
        log({"event": "init", "from": cfg.init})
    if last.exists():
        ck = torch.load(last, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        start, best, elapsed0 = ck["step"], ck["best"], ck.get("elapsed", 0.0)
        log({"event": "resume", "step": start, "best_map": best["map"]})
    rng = np.random.default_rng([cfg.seed, start])
    t0 = time.perf_counter() - elapsed0
    card = {**(card or {}), "params": count_params(model), "train_config": json.loads(cfg.model_dump_json())}
    running: dict[str, float] = {}
    for step in range(start, cfg.steps):
        model.train()
        lr = lr_at(step, cfg, time.perf_counter() - t0)
        for g in opt.param_groups:
            g["lr"] = lr
        x, t = make_batch(train_set, rng.integers(0, len(train_set), cfg.batch), rng, cfg, len(classes))
        loss, parts = detection_loss(model.forward_train(x), t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        for k, v in {"loss": float(loss.detach()), **parts}.items():
            running[k] = 0.98 * running.get(k, v) + 0.02 * v
        done = step + 1
        out_of_time = cfg.time_budget_s is not None and time.perf_counter() - t0 > cfg.time_budget_s
        if done % 50 == 0:
            log({"step": done, "lr": round(lr, 6), "elapsed_s": round(time.perf_counter() - t0, 1),
                 **{k: round(v, 4) for k, v in running.items()}})
        if done % cfg.eval_every == 0 or done == cfg.steps or out_of_time:
            ev = evaluate_model(model, val_set, classes)
            ev.update(step=done, elapsed_s=round(time.perf_counter() - t0, 1))
            log({"event": "eval", **ev})
            if ev["map"] > best["map"]:
                best = ev
                torch.save({"model": model.state_dict(), "config": cfg.model_dump(), "eval": ev}, run_dir / "best.pt")
                export_onnx(model, run_dir / "best.onnx", cfg.input_w, cfg.input_h,
                            {**card, "classes": list(classes), "val": ev, "steps_trained": done,
                             "train_images_at_best": len(train_set),
                             "train_seconds": ev["elapsed_s"], "score_threshold": 0.3})
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": done, "best": best,
                        "elapsed": time.perf_counter() - t0}, last)
            if refresh is not None:
                grown = refresh()
                if len(grown) > len(train_set):
                    train_set = grown
                    log({"event": "train_set", "images": len(train_set)})
        if out_of_time:
            log({"event": "time_budget_reached", "step": done})
            break
    return best
