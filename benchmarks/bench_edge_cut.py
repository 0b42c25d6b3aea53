"""What judging boxes cut by the image's border by their uncut sides changes (``PipelineConfig.edge_cut_sizes``).

    python benchmarks/bench_edge_cut.py [--site site1 --site site2] [--camera-every 20]

Every frame of the site's recorded route is perceived under B (every classifier) with the trained
detector; the same detections are then placed by the pipeline with the rule and without it
(alternating which goes first), and every observation one of them makes and the other does not is
printed with its nearest true object of its class. Also printed: the stages after the detector,
per frame (median and mean, both configurations in this process: compare them side by side, the
machine's load moves both).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import typer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from bench_recall import raw_detections  # noqa: E402

from experiments.route import record, true_objects_map  # noqa: E402
from perception_worker.config import PipelineConfig  # noqa: E402
from perception_worker.frame import Frame  # noqa: E402
from perception_worker.pipeline import Pipeline  # noqa: E402
from perception_worker.plan import parse_classifiers  # noqa: E402
from perception_worker.runner import load_detector_spec  # noqa: E402
from shared.vocabulary import ALL_CLASSIFIERS  # noqa: E402

app = typer.Typer(add_completion=False, help=__doc__)


@app.command()
def main(site: list[str] = typer.Option(["site1", "site2"], help="sites (repeatable)"),
         camera_every: int = typer.Option(20, help="an RGB-D frame every n-th 10 Hz step")) -> None:
    det = load_detector_spec("cnlu")
    plan = parse_classifiers(ALL_CLASSIFIERS)
    pipes = {"with": Pipeline(det, PipelineConfig(), detector_id="cnlu"),
             "without": Pipeline(det, PipelineConfig(edge_cut_sizes=False), detector_id="cnlu")}
    for s in site:
        payloads, *_ = record(s, camera_every)
        truth = true_objects_map(s)
        times: dict[str, list[float]] = {k: [] for k in pipes}
        changed = []
        for k, p in enumerate(payloads):
            found: dict[str, list] = {}
            for d in raw_detections(pipes["with"], Frame.from_payload(p), plan):
                found.setdefault(d.cls, []).append([d.score, list(d.box)])
            placed = {}
            for name in (("with", "without") if k % 2 == 0 else ("without", "with")):
                f = Frame.from_payload(p)
                t0 = time.perf_counter()
                r = pipes[name].process(f, plan, detections=found)
                times[name].append(time.perf_counter() - t0)
                placed[name] = {(o.cls, tuple(o.box)): o for o in r.objects}
            for a, b in (("with", "without"), ("without", "with")):
                for key in placed[a].keys() - placed[b].keys():
                    o = placed[a][key]
                    off, oid = min(((float(np.hypot(*(np.asarray(t[3]) - o.center[:2]))), t[0]) for t in truth
                                    if t[1] == o.cls), default=(float("inf"), "-"))
                    changed.append(f"  frame {k}: {o.cls} {o.score:.2f} placed only {a} the rule "
                                   f"({'weak' if o.weak else 'strong'}; nearest true {oid}, {off:.2f} m)")
        ms = {n: (1e3 * float(np.median(v)), 1e3 * float(np.mean(v))) for n, v in times.items()}
        print(f"{s}: {len(payloads)} frames; stages after the detector, ms per frame (median / mean): with the rule "
              f"{ms['with'][0]:.2f} / {ms['with'][1]:.2f}, without {ms['without'][0]:.2f} / {ms['without'][1]:.2f}; "
              f"load {os.getloadavg()[0]:.1f}")
        print("\n".join(changed) if changed else "  no observation differs")


if __name__ == "__main__":
    app()
