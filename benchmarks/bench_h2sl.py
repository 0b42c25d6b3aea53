"""H2SL benchmark: k-fold cross-validation of the H2SL grounding DCG on H2SL's own corpora.

    .venv/bin/python benchmarks/bench_h2sl.py DIR [DIR …] [--folds 5] [--repeats 3] [--json]

DIR is a directory of H2SL example files in either variant (``data/training/example_corpus/``
of tmhoward/h2sl, or the master branch's ``data/training/example_00NN.xml``). H2SL is GPL: keep
its files outside this repository (e.g. under /tmp) and point the benchmark at them.

Per corpus: root and complete-tree accuracy (deterministic: the folds are dealt with a fixed
seed), training time for all k folds and inference time per example. The CV runs ``--repeats``
times: times are reported as the median wall clock, the median process CPU time and the best
wall clock of the repeats (the run that waited least for a core: what the work costs on an idle
machine). The anchor is H2SL's own DCG on the 34-example corpus (issue 15): 5-fold root 44.1 %,
complete tree 41.2 %, 13 s of training for the 5 folds, 0.22–1.07 s per example.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import typer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nlu_server.h2sl_dcg import evaluate_corpus

ANCHOR = {"root": 0.441, "complete_tree": 0.412, "train_seconds": 13.0, "seconds_per_example": (0.22, 1.07)}


def bench(directory: Path, folds: int, repeats: int) -> dict:
    runs = []
    for _ in range(repeats):
        c0 = time.process_time()
        r = evaluate_corpus(directory, k=folds)
        r["cv_cpu_seconds"] = time.process_time() - c0
        runs.append(r)
    r = runs[0]
    per = [x["seconds_per_example"]["median"] for x in runs]
    return {"corpus": str(directory), "variant": r["variant"], "examples": r["examples"], "k": r["k"],
            "skipped": r["skipped"], "root": r["root"], "complete_tree": r["complete_tree"],
            "wrong_root": r["wrong_root"],
            "train_seconds_median": float(np.median([x["train_seconds"] for x in runs])),
            "train_seconds_best": float(min(x["train_seconds"] for x in runs)),
            "train_cpu_seconds_median": float(np.median([x["train_cpu_seconds"] for x in runs])),
            "seconds_per_example_median": float(np.median(per)),
            "seconds_per_example_range": [float(min(x["seconds_per_example"]["min"] for x in runs)),
                                          float(max(x["seconds_per_example"]["max"] for x in runs))],
            "repeats": repeats, "load_average": list(os.getloadavg()), "cpus": os.cpu_count()}


def main(dirs: list[Path] = typer.Argument(..., help="H2SL corpus directories (either variant)"),  # noqa: B008
         folds: int = typer.Option(5, help="cross-validation folds"),
         repeats: int = typer.Option(3, help="CV repeats, for the timings"),
         as_json: bool = typer.Option(False, "--json", help="print JSON")) -> None:
    out = []
    for d in dirs:
        if not d.is_dir():
            print(f"skipping {d}: not a directory (H2SL's files are not in this repository; save them under /tmp)",
                  file=sys.stderr)
            continue
        out.append(bench(d, folds, repeats))
    if as_json:
        print(json.dumps({"anchor_h2sl_example_corpus": ANCHOR, "corpora": out}, indent=2))
        return
    print(f"anchor (H2SL's DCG, 34-example corpus): root {ANCHOR['root']:.1%}, complete tree "
          f"{ANCHOR['complete_tree']:.1%}, training {ANCHOR['train_seconds']:.0f} s / 5 folds, "
          f"{ANCHOR['seconds_per_example'][0]}-{ANCHOR['seconds_per_example'][1]} s per example")
    for r in out:
        lo, hi = r["seconds_per_example_range"]
        print(f"{r['corpus']} ({r['variant']}, {r['examples']} examples, skipped "
              f"{', '.join(s['file'] for s in r['skipped']) or 'none'}): {r['k']}-fold root {r['root']:.1%}, "
              f"complete tree {r['complete_tree']:.1%}; training {r['train_seconds_best']:.2f} s best / "
              f"{r['train_seconds_median']:.2f} s median wall, {r['train_cpu_seconds_median']:.2f} s CPU for "
              f"{r['k']} folds; per example {r['seconds_per_example_median']:.3f} s median ({lo:.3f}-{hi:.3f}); "
              f"load average {r['load_average'][0]:.1f} on {r['cpus']} CPUs")


if __name__ == "__main__":
    typer.run(main)
