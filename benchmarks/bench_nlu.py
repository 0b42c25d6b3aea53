"""NLU benchmark: accuracies, latency (parse + three DCGs) and grounding cost vs world size.

    .venv/bin/python benchmarks/bench_nlu.py            # all three parts
    .venv/bin/python benchmarks/bench_nlu.py --part latency --json

Accuracy: root (and complete-tree) accuracy per model on the test split, from the annotated
trees and from the text, and on the hand-written set. Latency: parse + scene + perception +
grounding per instruction on 40-object worlds. Scaling: grounding time for 10 … 1000 objects,
with the fitted log-log slope (1 = linear) and a linear fit (µs per object, R²).

Times are medians of the wall clock, of the process's CPU time, and of the best of several
runs of the same call (the run that waited least for a core): on a busy shared machine the
wall clock mostly measures the waits; the best-of-k time is what the work costs on an idle one.
"""
from __future__ import annotations

import json
import random
import sys
import time
from pathlib import Path

import numpy as np
import typer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nlu_server.examples import HANDWRITTEN, load_split  # noqa: E402
from nlu_server.generator import Meaning, random_meaning, world_for  # noqa: E402
from nlu_server.nlu import MODELS_DIR, NLU  # noqa: E402
from nlu_server.training import evaluate  # noqa: E402
from shared.world import WorldModel, WorldObject  # noqa: E402


def accuracy_part(models_dir: Path) -> dict:
    r = evaluate(models_dir)
    return {"test_examples": r["test_examples"],
            "root_accuracy_test": {m: v["annotated_trees"]["root"] for m, v in r["models"].items()},
            "complete_tree_accuracy_test": {m: v["annotated_trees"]["complete_tree"] for m, v in r["models"].items()},
            "root_accuracy_test_from_text": {m: v["parsed_text"]["root"] for m, v in r["models"].items()},
            "root_accuracy_handwritten": {m: r["handwritten"][m] for m in r["models"]},
            "handwritten_n": r["handwritten"]["n"], "handwritten_parse_errors": r["handwritten"]["parse_errors"],
            "handwritten_no_match_ok": f"{r['handwritten']['no_match_correct']}/{r['handwritten']['no_match_cases']}",
            "parser_exact_match": r["parser_exact_match"],
            "paper_instructions_ok": f"{r['paper_instructions']['correct']}/{r['paper_instructions']['n']}"}


def _timed(fn, *args):
    """(result, wall seconds, CPU seconds of the process): on a busy machine the CPU time is the
    cost of the work, the wall time adds the waits for a core."""
    c0, t0 = time.process_time(), time.perf_counter()
    r = fn(*args)
    return r, time.perf_counter() - t0, time.process_time() - c0


def latency_part(nlu: NLU, n: int = 200, objects: int = 40) -> dict:
    test = load_split("test")
    hw = [json.loads(l)["text"] for l in HANDWRITTEN.read_text().splitlines() if l.strip()]
    rng = random.Random(5)
    out: dict = {"objects": objects, "instructions": n}
    # corpus test sentences, then the hand-written phrasings (many read by the parser's robust
    # fallback), each on a fresh 40-object world
    for name, texts in (("test", [e.text for e in test]), ("handwritten", hw)):
        wall, cpu, best, per = [], [], [], {k: [] for k in ("parse", "scene", "perception", "grounding")}
        nlu.understand(texts[0], world_for(rng, random_meaning(rng), n_objects=(objects, objects))[0])  # warm-up
        for k in range(n):
            world, _ = world_for(rng, random_meaning(rng), n_objects=(objects, objects))
            r, w, c = _timed(nlu.understand, texts[k % len(texts)], world)
            wall.append(w)
            cpu.append(c)
            # best of 3: the run that waited least for a core (what the work costs on an idle machine)
            best.append(min([w] + [_timed(nlu.understand, texts[k % len(texts)], world)[1] for _ in range(2)]))
            for key in per:
                if key in r["timings"]:
                    per[key].append(r["timings"][key])
        out[name] = {"median_ms": float(np.median(wall) * 1e3), "p90_ms": float(np.percentile(wall, 90) * 1e3),
                     "median_cpu_ms": float(np.median(cpu) * 1e3), "p90_cpu_ms": float(np.percentile(cpu, 90) * 1e3),
                     "median_best_of_3_ms": float(np.median(best) * 1e3),
                     "median_ms_per_stage": {k: float(np.median(v) * 1e3) for k, v in per.items() if v}}
    return out


def big_world(rng: random.Random, n: int) -> WorldModel:
    """A world of n objects: a 40-object corpus world plus random objects around it."""
    world, _ = world_for(rng, Meaning("cup", None, "kitchen", "farthest"), n_objects=(min(n, 16), min(n, 16)))
    objs = list(world.objects)
    from shared.vocabulary import COLORS, OBJECT_CLASSES, SCENE_LABELS

    while len(objs) < n:
        objs.append(WorldObject(id=f"x{len(objs)}", cls=rng.choice(OBJECT_CLASSES), color=rng.choice(COLORS),
                                center=np.array([rng.uniform(0, 24), rng.uniform(0, 24), 0.5]),
                                scene=rng.choice(SCENE_LABELS)))
    return WorldModel(objects=objs[:n], robot_pose=world.robot_pose)


def scaling_part(nlu: NLU, sizes=(10, 20, 50, 100, 200, 500, 1000), reps: int = 30) -> dict:
    texts = ["go to the farthest cup in the kitchen", "navigate to the nearest cone in the parking lot",
             "drive to the blue ball in the laboratory", "go to the nearest keyboard in the office"]
    trees = [nlu.parse(t) for t in texts]
    rng = random.Random(9)
    rows = []
    for n in sizes:
        world = big_world(rng, n)
        nlu.ground(trees[0], world)  # warm-up
        wall, cpu, best = [], [], []
        for t in trees:
            ws = []
            for _ in range(reps):
                _, w, c = _timed(nlu.ground, t, world)
                ws.append(w)
                cpu.append(c)
            wall += ws
            best.append(min(ws))
        rows.append({"objects": n, "median_ms": float(np.median(wall) * 1e3), "median_cpu_ms": float(np.median(cpu) * 1e3),
                     "best_ms": float(np.median(best) * 1e3)})
    n = np.array([r["objects"] for r in rows], float)
    # fitted on the best-of-reps wall time (per instruction, the run that waited least for a core)
    ms = np.array([r["best_ms"] for r in rows])
    x, y = np.log(n), np.log(ms)
    slope = float(np.polyfit(x, y, 1)[0])
    big = [i for i, r in enumerate(rows) if r["objects"] >= 100]
    slope_big = float(np.polyfit(x[big], y[big], 1)[0]) if len(big) >= 2 else slope
    # linear model ms = a + b·n: b is the cost per object; R² near 1 means linear
    b, a = np.polyfit(n, ms, 1)
    r2 = 1.0 - float(np.sum((ms - (a + b * n)) ** 2) / np.sum((ms - ms.mean()) ** 2))
    return {"rows": rows, "reps": reps, "loglog_slope": slope, "loglog_slope_100_1000": slope_big,
            "linear_fit": {"ms_per_object": float(b), "intercept_ms": float(a), "r2": r2}}


def relations_part(nlu: NLU, n: int = 200, objects: int = 40, sizes=(10, 20, 50, 100, 200, 500, 1000),
                   reps: int = 20, figure: Path | None = None) -> dict:
    """Issue 15: parse + three DCGs on 40-object worlds with an object-relative relation (or an
    ordinal), and relation grounding vs world size (the landmark and its relation fixed, objects
    added around them), with the scaling plot."""
    from nlu_server.generator import instruction_tree, random_construct, world_for_construct
    from nlu_server.training import evaluate_constructs

    rng = random.Random(13)
    wall, cpu, best, per = [], [], [], {k: [] for k in ("parse", "scene", "perception", "grounding")}
    cases = []
    while len(cases) < n:
        m = random_construct(rng)
        if m.landmark is None:
            continue
        world, target, lm = world_for_construct(rng, m, n_objects=(objects, objects))
        cases.append((instruction_tree(rng, m, target, lm).text(), world, target))
    nlu.understand(*cases[0][:2])  # warm-up
    right = correct = 0
    for text, world, target in cases:
        r, w, c = _timed(nlu.understand, text, world)
        wall.append(w)
        cpu.append(c)
        best.append(min([w] + [_timed(nlu.understand, text, world)[1] for _ in range(2)]))
        right += r["command"] is not None
        correct += bool(r["command"]) and r["command"].get("target", {}).get("id") == target
        for key in per:
            if key in r["timings"]:
                per[key].append(r["timings"][key])
    out: dict = {"objects": objects, "instructions": n, "grounded": right, "right_target": correct,
                 "wrong_target": right - correct,
                 "median_ms": float(np.median(wall) * 1e3), "median_cpu_ms": float(np.median(cpu) * 1e3),
                 "median_best_of_3_ms": float(np.median(best) * 1e3),
                 "median_ms_per_stage": {k: float(np.median(v) * 1e3) for k, v in per.items() if v}}
    texts = ["go to the cup closest to the black microwave", "go to the chair farthest from the sink",
             "go to the ball behind the bench", "go to the second closest chair to the left of the car"]
    rows = []
    from shared.vocabulary import COLORS, OBJECT_CLASSES, SCENE_LABELS

    for size in sizes:
        world = WorldModel(objects=[
            WorldObject(id="lm_microwave", cls="microwave", color="black", center=np.array([12.0, 12.0, 0.5]), scene="kitchen"),
            WorldObject(id="lm_sink", cls="sink", color="gray", center=np.array([4.0, 4.0, 0.5]), scene="kitchen"),
            WorldObject(id="lm_bench", cls="bench", color="red", center=np.array([20.0, 4.0, 0.5]), scene="lobby"),
            WorldObject(id="lm_car", cls="car", color="blue", center=np.array([20.0, 20.0, 0.5]), scene="parking_lot")],
            robot_pose=world.robot_pose)
        lm_cls = {"microwave", "sink", "bench", "car"}
        while len(world.objects) < size:
            world.objects.append(WorldObject(id=f"x{len(world.objects)}",
                                             cls=rng.choice([c for c in OBJECT_CLASSES if c not in lm_cls]),
                                             color=rng.choice(COLORS), scene=rng.choice(SCENE_LABELS),
                                             center=np.array([rng.uniform(0, 24), rng.uniform(0, 24), 0.5])))
        trees = [nlu.parse(t) for t in texts]
        nlu.ground(trees[0], world)
        ws, bs, ok = [], [], 0
        for t in trees:
            one = []
            for _ in range(reps):
                g, w, _c = _timed(nlu.ground, t, world)
                one.append(w)
            ok += g.command is not None
            ws += one
            bs.append(min(one))
        rows.append({"objects": size, "median_ms": float(np.median(ws) * 1e3), "best_ms": float(np.median(bs) * 1e3),
                     "grounded": ok, "instructions": len(trees)})
    nn_ = np.array([r["objects"] for r in rows], float)
    ms = np.array([r["best_ms"] for r in rows])
    big = nn_ >= 100
    out["scaling"] = {"rows": rows, "reps": reps, "texts": texts,
                      "loglog_slope_100_1000": float(np.polyfit(np.log(nn_[big]), np.log(ms[big]), 1)[0])}
    out["heldapart_constructs"] = {k: v for k, v in evaluate_constructs(nlu).items() if k != "rows"}
    if figure is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.loglog(nn_, [r["median_ms"] for r in rows], "o-", label="median wall")
        ax.loglog(nn_, ms, "s-", label="median best-of-reps")
        ax.axhline(50, color="gray", ls="--", lw=0.8, label="50 ms target")
        ax.set_xlabel("objects in the world model")
        ax.set_ylabel("grounding with a relation (ms)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        Path(figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=120)
        out["figure"] = str(figure)
    return out


def main(part: str = typer.Option("all", help="all | accuracy | latency | scaling | relations"),
         figure: Path = typer.Option(Path("out/bench_nlu_relations.png"), help="relations part: scaling plot"),
         models_dir: Path = typer.Option(MODELS_DIR), as_json: bool = typer.Option(False, "--json")) -> None:
    nlu = NLU.load(models_dir)
    out: dict = {}
    if part in ("all", "accuracy"):
        out["accuracy"] = accuracy_part(models_dir)
    if part in ("all", "latency"):
        out["latency"] = latency_part(nlu)
    if part in ("all", "scaling"):
        out["scaling"] = scaling_part(nlu)
    if part in ("all", "relations"):
        out["relations"] = relations_part(nlu, figure=figure)
    if as_json:
        print(json.dumps(out, indent=2))
        return
    if "accuracy" in out:
        a = out["accuracy"]
        print(f"root accuracy, test split ({a['test_examples']}): " +
              ", ".join(f"{k} {v:.3f}" for k, v in a["root_accuracy_test"].items()))
        print("complete-tree accuracy, test split: " +
              ", ".join(f"{k} {v:.3f}" for k, v in a["complete_tree_accuracy_test"].items()))
        print("root accuracy from text, test split: " +
              ", ".join(f"{k} {v:.3f}" for k, v in a["root_accuracy_test_from_text"].items()))
        print(f"root accuracy, hand-written ({a['handwritten_n']}): " +
              ", ".join(f"{k} {v:.3f}" for k, v in a["root_accuracy_handwritten"].items()) +
              f"; parse errors {a['handwritten_parse_errors']}; no-match cases {a['handwritten_no_match_ok']}")
        print(f"parser exact match {a['parser_exact_match']:.3f}; paper instructions {a['paper_instructions_ok']}")
    if "latency" in out:
        lt = out["latency"]
        for name, label in (("test", "test-split sentences"), ("handwritten", "hand-written phrasings")):
            r = lt[name]
            print(f"latency parse+3 DCGs, {lt['objects']} objects, {lt['instructions']} {label}: median "
                  f"{r['median_ms']:.2f} ms wall (p90 {r['p90_ms']:.2f}), {r['median_cpu_ms']:.2f} ms CPU "
                  f"(p90 {r['p90_cpu_ms']:.2f}), best of 3 {r['median_best_of_3_ms']:.2f} ms; per stage (wall) " +
                  ", ".join(f"{k} {v:.3f}" for k, v in r["median_ms_per_stage"].items()))
    if "relations" in out:
        rl = out["relations"]
        print(f"relations: parse+3 DCGs, {rl['objects']} objects with a landmark, {rl['instructions']} instructions: "
              f"median {rl['median_ms']:.2f} ms wall, {rl['median_cpu_ms']:.2f} ms CPU, best of 3 "
              f"{rl['median_best_of_3_ms']:.2f} ms; per stage " +
              ", ".join(f"{k} {v:.3f}" for k, v in rl["median_ms_per_stage"].items()) +
              f"; commands {rl['grounded']} ({rl['right_target']} right, {rl['wrong_target']} wrong), the rest refused")
        for r in rl["scaling"]["rows"]:
            print(f"  relation grounding, {r['objects']:>5} objects: median {r['median_ms']:.3f} ms, best {r['best_ms']:.3f} ms"
                  f" ({r['grounded']}/{r['instructions']} grounded)")
        print(f"  log-log slope 100-1000: {rl['scaling']['loglog_slope_100_1000']:.2f}; held-apart per construct: " +
              ", ".join(f"{k} {v['correct']}/{v['n']}" for k, v in rl["heldapart_constructs"]["constructs"].items()))
    if "scaling" in out:
        sc = out["scaling"]
        print("grounding time vs world size")
        print(f"{'objects':>8} {'wall ms':>10} {'CPU ms':>10} {'best ms':>10}")
        for r in sc["rows"]:
            print(f"{r['objects']:>8} {r['median_ms']:>10.3f} {r['median_cpu_ms']:>10.3f} {r['best_ms']:>10.3f}")
        lf = sc["linear_fit"]
        print(f"best-of-{sc['reps']} time: fitted log-log slope {sc['loglog_slope']:.2f} (10-1000), {sc['loglog_slope_100_1000']:.2f} (100-1000); "
              f"linear fit {lf['intercept_ms']:.3f} ms + {lf['ms_per_object'] * 1e3:.2f} us/object (R^2 {lf['r2']:.3f})")


if __name__ == "__main__":
    typer.run(main)
