"""Command line of detector training: ``python -m training <command>``."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import typer

from detectors import load_detector
from robot_agent.scene_classifier import SceneModel, floor_lookahead, load_scene_detector
from shared.site import load_site, site_path
from shared.vocabulary import OBJECT_CLASSES
from training.dataset import DEFAULT_ROOT, load_split, render_dataset
from training.evaluate import evaluate_onnx, print_table
from training.metrics import f1_threshold
from training.passes import choose_passes
from training.scene import (
    add_room_term,
    detect_frames,
    learn_scene_model,
    pick_hyperparameters,
    simulate_scans,
    tune_filter,
)
from training.site_frames import load_frames, render_site_task, scene_training_poses

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
app = typer.Typer(help="Render the detector's training data, train it, export it to ONNX and evaluate it.",
                  no_args_is_help=True, add_completion=False)
SHIPPED = Path(__file__).resolve().parents[1] / "detectors" / "models" / "cnlu_detector.onnx"

# The recipe of the shipped model (see detectors/models/cnlu_detector.json).
TRAIN_SAMPLES, VAL_SAMPLES = 4700, 600
SITE_TRAIN_SAMPLES, SITE_VAL_SAMPLES = 3000, 300  # views of shuffled site layouts (simulator.site_layouts)


@app.command("render-data")
def render_data(root: Path = typer.Option(DEFAULT_ROOT, help="data set folder (gitignored)"),
                train: int = typer.Option(TRAIN_SAMPLES, help="training images"),
                val: int = typer.Option(VAL_SAMPLES, help="held-apart validation images"),
                seed: int = typer.Option(0, help="data seed (each shard is seeded with (seed, split, shard))"),
                train_sites: int = typer.Option(SITE_TRAIN_SAMPLES, help="training views of shuffled site layouts"),
                val_sites: int = typer.Option(SITE_VAL_SAMPLES, help="validation views of shuffled site layouts"),
                workers: int = typer.Option(2, help="spawned render processes (nice'd)")) -> None:
    """Render randomised simulator scenes (simulator.training_data) and views of the sites'
    buildings with shuffled objects (simulator.site_layouts) to compressed shards."""
    for split, n in (("val", val), ("val_sites", val_sites), ("train", train), ("train_sites", train_sites)):
        if n:
            render_dataset(root, split, n, seed=seed, workers=workers)


@app.command("train-detector")
def train_detector(seed: int = typer.Option(0, help="training seed (weights init, batch order, augmentation)"),
                   data_seed: int = typer.Option(0, help="data set seed"),
                   root: Path = typer.Option(DEFAULT_ROOT, help="data set folder; rendered first if missing"),
                   steps: int = typer.Option(None, help="optimiser steps (default: the shipped recipe)"),
                   batch: int = typer.Option(None, help="batch size"),
                   run: Path = typer.Option(Path("data/detector/runs/shipped"), help="run folder (checkpoints, log)"),
                   ship: bool = typer.Option(False, help="copy the best model to detectors/models/"),
                   time_budget: float = typer.Option(None, help="anneal the learning rate over this many seconds "
                                                     "and stop then, if that comes before --steps"),
                   init: Path = typer.Option(None, help="start from the weights of this checkpoint (a run's best.pt); "
                                             "fresh optimiser"),
                   lr: float = typer.Option(None, help="peak learning rate"),
                   sites: bool = typer.Option(True, help="also train/validate on views of shuffled site layouts "
                                              "(train_sites/val_sites splits)"),
                   no_render: bool = typer.Option(False, help="do not render missing data first; pick up shards "
                                                  "rendered meanwhile by render-data at every evaluation")) -> None:
    """Train the detector (resumes from RUN/last.pt), exporting every new best to RUN/best.onnx."""
    from training.train import TrainConfig, train  # needs torch (the train extra)

    splits = [("val", VAL_SAMPLES), ("train", TRAIN_SAMPLES)]
    if sites:
        splits += [("val_sites", SITE_VAL_SAMPLES), ("train_sites", SITE_TRAIN_SAMPLES)]
    if not no_render:
        for split, n in splits:
            render_dataset(root, split, n, seed=data_seed)
    cfg = TrainConfig(seed=seed, time_budget_s=time_budget, init=str(init) if init else None)
    if steps:
        cfg.steps = steps
    if batch:
        cfg.batch = batch
    if lr:
        cfg.lr = lr

    def load(kind: str) -> dict[str, list]:
        return {split: load_split(root, split) for split, _ in splits if split.startswith(kind)}

    def joined(parts: dict[str, list]) -> list:
        return [s for samples in parts.values() for s in samples]

    train_parts, val_parts = load("train"), load("val")
    train_set, val_set = joined(train_parts), joined(val_parts)
    generators = ["simulator.training_data.random_training_sample"] + (
        ["simulator.site_layouts.layout_views"] if sites else [])
    recipe = {"data": {"generator": " + ".join(generators), "data_seed": data_seed,
                       "train_images": len(train_set), "val_images": len(val_set), "resolution": [320, 240],
                       "splits": {split: len(v) for split, v in {**val_parts, **train_parts}.items()}},
              "seed": seed, "command": "python -m training train-detector " + " ".join(
                  f"--{k.replace('_', '-')} {v}" for k, v in (("seed", seed), ("data_seed", data_seed), ("steps", steps),
                                                             ("batch", batch), ("time_budget", time_budget),
                                                             ("init", init), ("lr", lr)) if v is not None)
              + ("" if sites else " --no-sites")}
    best = train(cfg, train_set, val_set, run, card=recipe, refresh=lambda: joined(load("train")))
    typer.echo(json.dumps({"best": best}, indent=1))
    if ship:
        ship_model(run)


@app.command("export-run")
def export_run(run: Path = typer.Option(Path("data/detector/runs/shipped"), help="run folder with best.pt/best.json")
               ) -> None:
    """Export RUN/best.pt to RUN/best.onnx again, its card (RUN/best.json) updated with the
    checkpoint's evaluation (for a run whose last export was interrupted)."""
    import torch

    from training.export import export_onnx  # needs torch (the train extra)
    from training.model import CenterNetLite  # needs torch (the train extra)
    from training.train import TrainConfig  # needs torch (the train extra)

    ck = torch.load(run / "best.pt", weights_only=False)
    cfg = TrainConfig(**ck["config"])
    card = json.loads((run / "best.json").read_text())
    ev = ck["eval"]
    model = CenterNetLite(len(card["classes"]), cfg.width, cfg.neck, cfg.blocks)
    model.load_state_dict(ck["model"])
    card.update(val=ev, steps_trained=ev["step"], train_seconds=ev["elapsed_s"])
    for k in ("input_size", "stride", "onnx_max_abs_diff_vs_torch", "onnx_heat_peak_flips_vs_torch"):
        card.pop(k, None)
    export_onnx(model, run / "best.onnx", cfg.input_w, cfg.input_h, card)
    typer.echo(f"exported {run / 'best.onnx'}: step {ev['step']}, val mAP {ev['map']:.3f} (navigation {ev['map_nav']:.3f})")


def ship_model(run: Path, extra: dict | None = None, passes: bool = False) -> Path:
    """Copy ``run/best.onnx`` and its card to ``detectors/models/`` (the card merged with ``extra``);
    ``passes``: with the passes of ``run/passes.json`` (``choose-passes``) and their exports."""
    SHIPPED.parent.mkdir(parents=True, exist_ok=True)
    card = json.loads((run / "best.json").read_text())
    card.update(extra or {})
    for old in SHIPPED.parent.glob(f"{SHIPPED.stem}_*.onnx"):
        old.unlink()
    card.pop("passes", None)
    card.pop("pass_choice", None)
    if passes:
        chosen = json.loads((run / "passes.json").read_text())
        for spec in chosen["passes"][1:]:
            target = f"{SHIPPED.stem}_{spec['input_size'][0]}x{spec['input_size'][1]}.onnx"
            shutil.copyfile(run / spec["file"], SHIPPED.parent / target)
            spec["file"] = target
        card.update(chosen)
    shutil.copyfile(run / "best.onnx", SHIPPED)
    SHIPPED.with_suffix(".json").write_text(json.dumps(card, indent=1))
    typer.echo(f"shipped {run / 'best.onnx'} ({SHIPPED.stat().st_size / 1e6:.2f} MB, step {card.get('steps_trained')}, "
               f"val mAP {card.get('val', {}).get('map', float('nan')):.3f}) -> {SHIPPED}")
    return SHIPPED


@app.command("choose-passes")
def choose_passes_cmd(run: Path = typer.Option(Path("data/detector/runs/shipped"), help="run folder with best.pt/.json"),
                      views: int = typer.Option(800, min=20, help="held-apart 640x480 site-layout views"),
                      seed: int = typer.Option(0, help="seed of the views (split pass_sites)"),
                      margin: float = typer.Option(0.02, help="AP gain a class needs to move to a larger pass")) -> None:
    """Choose per class the input size (pass) the detector reports it at; writes RUN/passes.json
    (``ship-model`` puts it in the card). Needs torch (exports RUN/best.pt at each size)."""

    result = choose_passes(run, views=views, seed=seed, margin=margin)
    for spec in result["passes"]:
        typer.echo(f"pass {spec['input_size'][0]}x{spec['input_size'][1]}: {', '.join(spec['classes']) or '-'}")
    for cls, aps in result["pass_choice"]["ap"].items():
        typer.echo(f"  {cls:18s} " + "  ".join(f"{n} {v:.3f}" for n, v in aps.items()))
    typer.echo(f"wrote {run / 'passes.json'}")


@app.command("ship-model")
def ship_model_cmd(run: Path = typer.Option(Path("data/detector/runs/shipped"), help="run folder with best.onnx/.json"),
                   command: str = typer.Option(None, help="the exact training command, if it differs from the card's"),
                   note: str = typer.Option(None, help="a note for the card (e.g. 'interim: training still running')"),
                   bench: Path = typer.Option(None, help="a bench_detector.py --json result to record in the card"),
                   tune_threshold: bool = typer.Option(True, help="set the card's score threshold to the one with "
                                                       "the best F1 on the held-apart val split of random scenes"),
                   root: Path = typer.Option(DEFAULT_ROOT, help="data set folder (val split)"),
                   passes: bool = typer.Option(False, help="ship the passes chosen by choose-passes (RUN/passes.json) "
                                               "too; off: one pass at the training size")) -> None:
    """Ship a run's best model as detectors/models/cnlu_detector.onnx (+ .json card)."""
    extra: dict = {}
    if tune_threshold:
        det = load_detector("cnlu", run / "best.onnx", passes="base")
        val = load_split(root, "val")
        choice = f1_threshold([det.detect(v.image, score_threshold=0.05) for v in val],
                              [[(OBJECT_CLASSES[l], tuple(b)) for l, b in zip(v.labels, v.boxes)] for v in val])
        extra["score_threshold"] = round(choice["threshold"], 3)
        extra["score_threshold_choice"] = {"rule": f"best F1 over all classes at IoU 0.5 on the {len(val)} val images",
                                           **{k: round(v, 4) for k, v in choice.items()}}
        typer.echo(f"score threshold {choice['threshold']:.3f}: F1 {choice['f1']:.3f}, precision "
                   f"{choice['precision']:.3f}, recall {choice['recall']:.3f} on val")
    if command:
        extra["command"] = command
    if note:
        extra["note"] = note
    if bench:
        extra["benchmark"] = json.loads(bench.read_text())
    ship_model(run, extra, passes=passes)


SCENE_ROOT = Path(__file__).resolve().parents[1] / "data" / "scene"
RANDOM_POSES_PER_SITE = 300


def site_cache(site: str, kind: str, root: Path = SCENE_ROOT, scale: float = 0.5) -> Path:
    """The cache file of a site's frames; 320x240 (``scale`` 0.5) unsuffixed, other sizes ``_WxH``."""
    if scale == 0.5:
        return root / f"{site}_{kind}.npz"
    return root / f"{site}_{kind}_{round(640 * scale)}x{round(480 * scale)}.npz"


@app.command("render-sites")
def render_sites(sites: list[str] = typer.Option(["site1", "site2"], "--site", help="site names (corpus/sites)"),
                 random_poses: int = typer.Option(RANDOM_POSES_PER_SITE, help="random-pose frames per site (scene "
                                                  "model training)"),
                 route_every: int = typer.Option(2, help="keep every n-th camera frame of the route (5 Hz camera; "
                                                 "2: 2.5 Hz)"),
                 seed: int = typer.Option(0, help="render seed"),
                 workers: int = typer.Option(2, help="spawned render processes"),
                 niceness: int = typer.Option(10, help="niceness of the render processes"),
                 reverse: bool = typer.Option(False, help="also the route driven backwards (validation drive for "
                                              "the scene filter's settings)"),
                 scale: float = typer.Option(0.5, help="resolution as a fraction of the camera's 640x480 (1.0: what "
                                             "the perception worker gets)"),
                 random_frames: bool = typer.Option(True, "--random/--no-random", help="also the random-pose frames"),
                 per_region: bool = typer.Option(False, help="random-pose frames split evenly over each site's scene "
                                                 "labels (default: uniform over the site's area)"),
                 sample_poses: bool = typer.Option(False, help="draw new random poses even for a site that "
                                                   "corpus/scene_poses.json lists (the poses the shipped scene "
                                                   "model was learned from, rendered by default)"),
                 root: Path = typer.Option(SCENE_ROOT, help="cache folder (gitignored)")) -> None:
    """Render and cache held-apart site frames: the camera frames of each route (evaluation) and
    random poses inside each site's regions (scene-model training), at 320x240 by default. A
    site listed in corpus/scene_poses.json gets its random-pose frames at the listed poses."""
    import multiprocessing as mp

    root.mkdir(parents=True, exist_ok=True)
    tasks = [(s, "route", route_every, seed, str(site_cache(s, "route", root, scale)), niceness, scale) for s in sites]
    if random_frames:
        for s in sites:
            listed = None if (sample_poses or per_region) else scene_training_poses(s)
            tasks.append((s, "random", random_poses, seed, str(site_cache(s, "random", root, scale)), niceness, scale,
                          per_region, None if listed is None else [p.as_tuple() for p in listed]))
    if reverse:
        tasks += [(s, "reverse", route_every, seed + 1, str(site_cache(s, "reverse", root, scale)), niceness, scale)
                  for s in sites]
    tasks = [t for t in tasks if not Path(t[4]).exists()]
    with mp.get_context("spawn").Pool(workers) as pool:
        for out in pool.imap_unordered(render_site_task, tasks):
            typer.echo(f"wrote {out}")


SCENE_MODEL = Path(__file__).resolve().parents[1] / "robot_agent" / "models" / "scene_model.json"


@app.command("train-scene")
def train_scene(sites: list[str] = typer.Option(["site1", "site2"], "--site", help="sites whose random-pose frames "
                                                "the model learns from"),
                model: Path = typer.Option(SHIPPED, help="detector (ONNX) whose detections are the features"),
                out: Path = typer.Option(SCENE_MODEL, help="where to write the scene model"),
                root: Path = typer.Option(SCENE_ROOT, help="frame cache (render-sites)"),
                switch: float = typer.Option(0.01, help="HMM probability of changing scene between frames"),
                min_information: float = typer.Option(0.02, help="bits below which a class is not characteristic"),
                appearance: bool = typer.Option(True, help="add the learned appearance term (floor/ceiling "
                                                "statistics); --no-appearance: object co-occurrence only"),
                lookahead: bool = typer.Option(True, help="report the belief from where the robot was when the "
                                               "camera saw the floor it stands on now (needs odometry at run time)"),
                validate: bool = typer.Option(True, help="choose the filter's switch probability and look-ahead on "
                                              "the backward drives (render-sites --reverse), if rendered"),
                passes: str = typer.Option("base", help="detector passes the robot runs: base (the first pass for "
                                           "every class) or all (each class from its pass; see the detector card)"),
                scale: float = typer.Option(0.5, help="frame caches of this resolution (fraction of 640x480; "
                                            "render-sites --scale)"),
                room: bool = typer.Option(True, help="add the learned room-shape term (statistics of the LIDAR scan "
                                          "taken with each frame; its weight chosen on the backward drives)")
                ) -> None:
    """Learn the scene classifier's object/scene co-occurrence model (and appearance term) from
    random-pose site frames (labelled with their true region) as the trained detector sees them.
    The detection threshold and appearance weight are chosen by cross-validation on these frames."""

    frames, scans = _random_pose_frames(sites, root, scale, room)
    detector = load_detector("cnlu", model, passes=passes)  # as the robot runs it
    dets = detect_frames(detector, frames)
    weights = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0) if appearance else (None,)
    choice = pick_hyperparameters(frames, dets, appearance_weights=weights,
                                  temperatures=(0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0))
    threshold, weight, cv_acc = choice["threshold"], choice["appearance_weight"], choice["accuracy"]
    meta = {"learned_from": f"{len(frames)} random-pose frames of {', '.join(sites)} (not the route frames)",
            "detector": model.name, "detector_steps_trained": detector.meta.get("steps_trained"),
            "detector_passes": passes, "frame_size": [round(640 * scale), round(480 * scale)],
            "cross_validation": {"folds": 4, "rule": "lowest log-loss of the true label per frame",
                                 **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in choice.items()}},
            "command": "python -m training train-scene"
            + ("" if model == SHIPPED else f" --model {_repo_relative(model)}") + ("" if appearance else " --no-appearance")
            + ("" if lookahead else " --no-lookahead") + ("" if room else " --no-room")
            + ("" if passes == "base" else f" --passes {passes}")
            + ("" if scale == 0.5 else f" --scale {scale}") + ("" if root == SCENE_ROOT else f" --root {root}")}
    scene_model = learn_scene_model(frames, dets, score_threshold=threshold, min_information=min_information,
                                    switch=switch, meta=meta, appearance_weight=weight,
                                    evidence_weight=choice["evidence_weight"],
                                    lookahead_m=round(floor_lookahead(), 3) if lookahead else 0.0)
    if room:
        scene_model = add_room_term(scene_model, frames, scans)
        scene_model.meta["room_term"] = {"learned_from": scene_model.meta["learned_from"] + ", with the simulated "
                                         "LIDAR's scan at each frame's pose"}
    if validate:
        _validate_filter(scene_model, sites, _validation_drives(sites, root, scale, detector, room), lookahead)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(scene_model.to_json(), indent=1))
    typer.echo(f"wrote {out}: labels {scene_model.labels}, characteristic classes {scene_model.classes}, "
               f"detection threshold {threshold}, appearance weight {weight}, evidence weight "
               f"{choice['evidence_weight']}, 4-fold CV per-frame accuracy {cv_acc:.3f}, log-loss {choice['log_loss']:.3f}")


def _random_pose_frames(sites: list[str], root: Path, scale: float, scans: bool) -> tuple[list, list]:
    """The sites' cached random-pose frames (``render-sites``) and, where asked, the simulated
    LIDAR scan at each frame's pose."""

    frames, ranges = [], []
    for s in sites:
        path = site_cache(s, "random", root, scale)
        if not path.exists():
            raise typer.BadParameter(f"{path} missing: run `python -m training render-sites --site {s}"
                                     f"{'' if scale == 0.5 else f' --scale {scale}'}`")
        site_frames = load_frames(path)
        frames += site_frames
        if scans:
            ranges += simulate_scans(s, site_frames)
    return frames, ranges


def _repo_relative(path: Path) -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        return str(path.resolve().relative_to(root))
    except ValueError:
        return str(path)


ROOM_WEIGHTS = (0.25, 0.5, 1.0, 2.0)


def _validation_drives(sites: list[str], root: Path, scale: float, detector, scans: bool) -> list | None:
    """The sites' backward drives (``render-sites --reverse``) as ``tune_filter`` takes them, with
    the simulated scans where asked; None where they are not rendered."""

    paths = [site_cache(s, "reverse", root, scale) for s in sites]
    if not all(p.exists() for p in paths):
        return None
    val = []
    for s, p in zip(sites, paths):
        fr = [f for f in load_frames(p) if f.label]
        val.append((fr, detect_frames(detector, fr), load_site(site_path(s)).labels,
                    simulate_scans(s, fr, seed=1) if scans else None))
    return val


def _validate_filter(scene_model, sites: list[str], val: list | None, lookahead: bool) -> None:
    """Choose the filter's switch probability and look-ahead (and the room-shape term's weight)
    on the validation drives; records the choice in the model's meta."""

    if val is None:
        typer.echo("no backward drives rendered (render-sites --reverse): filter settings left as they are")
        return
    switches = (0.003, 0.01, 0.03, 0.1)
    lookaheads = tuple(round(k * floor_lookahead(), 3) for k in (0.0, 0.25, 0.5, 0.75, 1.0)) if lookahead else (0.0,)
    best = tune_filter(scene_model, val, switches, lookaheads,
                       room_weights=ROOM_WEIGHTS if scene_model.room is not None else (None,))
    scene_model.switch, scene_model.lookahead_m = best["switch"], best["lookahead_m"]
    if "room_weight" in best:
        scene_model.room.weight = best["room_weight"]
    scene_model.meta["filter_validation"] = {
        "drives": [f"{s} route driven backwards ({len(fr)} frames)" for s, (fr, *_) in zip(sites, val)],
        "rule": "best mean per-frame accuracy over the validation drives", **best}
    typer.echo(f"filter settings from the backward drives: switch {best['switch']}, look-ahead "
               f"{best['lookahead_m']} m" + (f", room-shape weight {best['room_weight']}" if "room_weight" in best else "")
               + f" (validation accuracy {best['accuracy']:.3f})")


@app.command("add-room-term")
def add_room_term_cmd(model: Path = typer.Option(SCENE_MODEL, help="scene model to extend"),
                      out: Path = typer.Option(SCENE_MODEL, help="where to write the extended model"),
                      sites: list[str] = typer.Option(["site1", "site2"], "--site", help="sites whose random-pose "
                                                      "frames the term learns from"),
                      root: Path = typer.Option(SCENE_ROOT, help="frame cache (render-sites)"),
                      keep_if_worse: bool = typer.Option(False, help="write the model even if the backward drives "
                                                         "label worse with the term")) -> None:
    """Add the room-shape term (statistics of the LIDAR scan taken with each frame) to a learned
    scene model, from the random-pose frames of the sites and the simulated scans at their
    poses; its weight, the switch probability and the look-ahead are chosen again on the
    backward drives. The model is written only if those drives are labelled better than without."""
    import copy

    base = SceneModel.from_json(json.loads(model.read_text()))
    scale = base.meta.get("frame_size", [320, 240])[0] / 640
    detector = load_scene_detector(base)
    val = _validation_drives(sites, root, scale, detector, scans=True)
    if val is None:
        raise typer.BadParameter("the backward drives are not rendered: run `python -m training "
                                 "render-sites --reverse` first")
    before = tune_filter(base, val, (base.switch,), (base.lookahead_m,))["accuracy"]  # the model as it is
    frames, scans = _random_pose_frames(sites, root, scale, scans=True)
    extended = add_room_term(copy.deepcopy(base), frames, scans)
    extended.meta["room_term"] = {
        "learned_from": f"{len(frames)} random-pose frames of {', '.join(sites)} with the simulated LIDAR's scan at "
                        f"each frame's pose (not the route frames)",
        "command": "python -m training add-room-term", "validation_before": before}
    _validate_filter(extended, sites, val, lookahead=base.lookahead_m > 0)
    after = extended.meta["filter_validation"]["accuracy"]
    if after <= before and not keep_if_worse:
        typer.echo(f"not written: the backward drives are labelled {after:.4f} with the term, {before:.4f} without")
        raise typer.Exit(1)
    out.write_text(json.dumps(extended.to_json(), indent=1))
    typer.echo(f"wrote {out}: room-shape term weight {extended.room.weight} (backward drives {before:.4f} -> "
               f"{after:.4f})")


@app.command("eval-detector")
def eval_detector(model: Path = typer.Option(SHIPPED, help="ONNX model (with its .json card)"),
                  root: Path = typer.Option(DEFAULT_ROOT, help="data set folder"),
                  split: str = typer.Option("val", help="held-apart split of random scenes to evaluate on"),
                  limit: int = typer.Option(600, help="images at most")) -> None:
    """Print mAP@0.5 per class of an exported model on held-apart random-scene renders."""

    samples = load_split(root, split, limit)
    if not samples:
        raise typer.BadParameter(f"no rendered samples in {root / split} (run render-data first)")
    print_table(evaluate_onnx(model, [(s.image, s.boxes, s.labels) for s in samples]), f"{split} random scenes")


if __name__ == "__main__":
    app()
