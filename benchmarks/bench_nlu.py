"""NLU benchmark: accuracies, latency (parse + three DCGs) and grounding cost vs world size.

    .venv/bin/python benchmarks/bench_nlu.py            # all three parts
    .venv/bin/python benchmarks/bench_nlu.py --part latency --json

Prints medians. Accuracy: root accuracy per model on the test split (annotated trees and from
the text) and on the hand-written set. Latency: parse + scene + perception + grounding per
instruction on 40-object worlds. Scaling: grounding time for 10 … 1000 objects with the fitted
log-log slope (1 = linear).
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

from corpus.generator import Meaning, random_meaning, world_for  # noqa: E402
from nlu_server.examples import load_split  # noqa: E402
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


def latency_part(nlu: NLU, n: int = 200, objects: int = 40) -> dict:
    test = load_split("test")
    rng = random.Random(5)
    totals, per = [], {k: [] for k in ("parse", "scene", "perception", "grounding")}
    found = 0
    for k in range(n):
        ex = test[k % len(test)]
        m = random_meaning(rng)
        world, _ = world_for(rng, m, n_objects=(objects, objects))
        r = nlu.understand(ex.text, world)
        totals.append(r["timings"]["total"])
        for key in per:
            per[key].append(r["timings"][key])
        found += r["command"] is not None
    return {"objects": objects, "instructions": n, "median_ms": float(np.median(totals) * 1e3),
            "p90_ms": float(np.percentile(totals, 90) * 1e3),
            "median_ms_per_stage": {k: float(np.median(v) * 1e3) for k, v in per.items()}}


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
        ts = []
        for _ in range(reps):
            for t in trees:
                t0 = time.perf_counter()
                nlu.ground(t, world)
                ts.append(time.perf_counter() - t0)
        rows.append({"objects": n, "median_ms": float(np.median(ts) * 1e3)})
    x = np.log([r["objects"] for r in rows])
    y = np.log([r["median_ms"] for r in rows])
    slope = float(np.polyfit(x, y, 1)[0])
    big = [i for i, r in enumerate(rows) if r["objects"] >= 100]
    slope_big = float(np.polyfit(x[big], y[big], 1)[0]) if len(big) >= 2 else slope
    return {"rows": rows, "loglog_slope": slope, "loglog_slope_100_1000": slope_big}


def main(part: str = typer.Option("all", help="all | accuracy | latency | scaling"),
         models_dir: Path = typer.Option(MODELS_DIR), as_json: bool = typer.Option(False, "--json")) -> None:
    nlu = NLU.load(models_dir)
    out: dict = {}
    if part in ("all", "accuracy"):
        out["accuracy"] = accuracy_part(models_dir)
    if part in ("all", "latency"):
        out["latency"] = latency_part(nlu)
    if part in ("all", "scaling"):
        out["scaling"] = scaling_part(nlu)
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
        print(f"latency parse+3 DCGs, {lt['objects']} objects, {lt['instructions']} instructions: "
              f"median {lt['median_ms']:.2f} ms (p90 {lt['p90_ms']:.2f}); per stage " +
              ", ".join(f"{k} {v:.3f}" for k, v in lt["median_ms_per_stage"].items()))
    if "scaling" in out:
        sc = out["scaling"]
        print("grounding time vs world size")
        print(f"{'objects':>8} {'median ms':>10}")
        for r in sc["rows"]:
            print(f"{r['objects']:>8} {r['median_ms']:>10.3f}")
        print(f"fitted log-log slope {sc['loglog_slope']:.2f} (10-1000), {sc['loglog_slope_100_1000']:.2f} (100-1000)")


if __name__ == "__main__":
    typer.run(main)
