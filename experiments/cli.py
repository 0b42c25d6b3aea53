"""``nlu-server bench …``: the paper's results (Tables 1-2, figures, held-apart generalisation).

:data:`bench_app` mounts on the NLU's own CLI (:mod:`nlu_server.cli`, the ``nlu-server`` console
script) as an entry point of its command groups (``pyproject.toml``:
``[project.entry-points."compact_nlu.nlu_server"]``), so that the NLU package never imports the
experiments built on it. :data:`app` is that CLI with the group mounted, for ``python -m
experiments.cli`` and for installs whose console script still points here.
"""
from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from nlu_server import cli as nlu_cli

HELDAPART = Path(__file__).resolve().parent.parent / "corpus" / "heldapart.jsonl"
HELDAPART_CONSTRUCTS = Path(__file__).resolve().parent.parent / "corpus" / "heldapart_constructs.jsonl"

bench_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="The paper's results: Tables 1-2, Fig. 4-style figures, held-apart generalisation.")
BENCH = importlib.metadata.EntryPoint("bench", "experiments.cli:bench_app", nlu_cli.COMMAND_GROUPS)
app = nlu_cli.app
nlu_cli.mount_command_groups(app, [BENCH])


@bench_app.command("tables")
def tables(
    site: Annotated[list[str], typer.Option("--site", "-s", help="site (repeatable)")] = ["site1", "site2"],
    detector: Annotated[str, typer.Option(help="cnlu | cnlu:<onnx> (reported figures) | oracle (tests only)")] = "cnlu",
    camera_every: Annotated[int, typer.Option(help="an RGB-D frame every n-th 10 Hz step of the route")] = 20,
    repeats: Annotated[int, typer.Option(help="runs per mode and instruction (median)")] = 3,
    processes: Annotated[int, typer.Option(help="frame processes of the perception worker")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="print the rows as JSON")] = False,
    out: Annotated[Optional[Path], typer.Option(help="also write the JSON here")] = None,
    figures: Annotated[Optional[Path], typer.Option(help="write the Fig. 4-style PNGs and the Table 1 bar chart here")] = None,
    poses: Annotated[int, typer.Option(min=0, help="also judge B and OF+AP from this many robot poses spread evenly "
                                       "along each route (0: off; the worker keeps a result cache for this part)")] = 0,
    poses_only: Annotated[bool, typer.Option("--poses-only", help="only the --poses part, not the start-pose tables")] = False,
    tiles: Annotated[int, typer.Option(min=0, max=4, help="the worker also detects the asked "
                                       "--tile-class classes on NxN tiles (PipelineConfig.tiles; 0: off)")] = 0,
    tile_class: Annotated[list[str] | None, typer.Option("--tile-class", help="with --tiles: tile only these "
                                                           "asked classes (repeatable; default: every asked one)")] = None,
    mirror: Annotated[str | None, typer.Option(help="the worker also detects on the mirrored image, "
                                              "merged 'max' or 'mean' (PipelineConfig.mirror)")] = None,
) -> None:
    """Tables 1-2: perception runtime and objects under B, OF, AP, OF+AP, measured side by side in one
    deployment (router, observation store, perception worker, NLU service) on the same stored frames.
    With --poses N: the same instructions judged from N poses along the route."""
    if poses_only and poses <= 0:
        raise typer.BadParameter("--poses-only needs --poses N (N > 0)", param_hint="--poses-only")
    # the tables bring the simulator and the deployment: imported by the commands, so that
    # ``nlu-server --help`` and the NLU's own commands do not pay for them
    from experiments.tables import print_tables, run_tables
    report = run_tables(site, detector=detector, camera_every=camera_every, repeats=repeats, processes=processes,
                        quiet=as_json, figures_dir=figures, poses=poses, poses_only=poses_only, tiles=tiles,
                        tile_classes=tile_class, mirror=mirror)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=1))
    if as_json:
        print(json.dumps(report))
    else:
        print_tables(report)


@bench_app.command("generalisation")
def generalisation(
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint (default: start a local deployment)")] = "",
    corpus: Annotated[Path, typer.Option(help="held-apart instructions (JSONL with text and meaning)")] = HELDAPART,
    as_json: Annotated[bool, typer.Option("--json")] = False,
    constructs: Annotated[Path | None, typer.Option(help="held-apart phrasings per construct (relations, "
                                                            "ordinals, refusals, places, sequences, stop); "
                                                            "'none' to skip")] = HELDAPART_CONSTRUCTS,
) -> None:
    """Held-apart check: instructions phrased in ways the corpus generator does not produce, through the
    service; how many reach the right object; then the held-apart phrasings per construct."""
    if constructs is not None and str(constructs) == "none":
        constructs = None
    from experiments.tables import run_generalisation  # (see tables)
    report = run_generalisation(corpus, connect or None, quiet=as_json)
    if constructs is not None:  # issue 15: held-apart phrasings per construct (language only, no service)
        from nlu_server.nlu import NLU
        from nlu_server.training import evaluate_classes, evaluate_constructs

        nlu = NLU.load()
        report["constructs"] = evaluate_constructs(nlu, constructs)
        report["classes"] = evaluate_classes(nlu)  # issue 27: classes the corpus never names, by their names
    print(json.dumps(report, indent=1) if as_json else
          f"{report['correct']}/{report['n']} held-apart instructions reached the right object "
          f"({report['no_match_correct']}/{report['no_match_cases']} correctly refused)")
    if constructs is not None and not as_json:
        per = report["constructs"]["constructs"]
        print("held-apart phrasings per construct (right object, place, plan or a refusal naming the word): " +
              ", ".join(f"{c} {e['correct']}/{e['n']}" for c, e in per.items()))
        cl = report["classes"]
        print(f"held-apart phrasings over the classes the corpus never names: {cl['correct']}/{cl['n']}")
        for r in report["constructs"]["rows"] + cl["rows"]:
            if not r["correct"]:
                print(f"  miss [{r['construct']}] {r['text']!r}: expected {r['expected']}, got {str(r['got'])[:100]}")


@bench_app.command("commands")
def commands(
    which: Annotated[str, typer.Option("--set", help="tune | heldout | blind | open | blind2 | blind3 | all (corpus/commands/)")] = "all",
    site: Annotated[list[str], typer.Option("--site", "-s", help="site (repeatable)")] = ["site1", "site2"],
    as_json: Annotated[bool, typer.Option("--json", help="print the report (with every row) as JSON")] = False,
    misses: Annotated[bool, typer.Option("--misses", help="also list every answer that is not right")] = False,
    figure: Annotated[Path | None, typer.Option(help="also draw the outcomes per kind as a PNG here")] = None,
) -> None:
    """People's commands (issue 27): per kind, right ground / right refusal / wrong command / unclear
    refusal on each site, and the issue's numbers."""
    from rich.console import Console
    from rich.table import Table

    from experiments.commands import OUTCOMES, plot_commands, run_commands
    report = run_commands(which, tuple(site))
    if figure is not None:
        plot_commands(report, figure)
    if as_json:
        print(json.dumps(report, indent=1))
        return
    con = Console()
    for w, e in report["sets"].items():
        t = Table(title=f"corpus/commands/{w}.jsonl on {', '.join(report['sites'])}")
        t.add_column("kind")
        for o in OUTCOMES:
            t.add_column(o, justify="right")
        for kind, row in sorted(e["kinds"].items()):
            t.add_row(kind, *(str(row[o]) for o in OUTCOMES))
        t.add_row("[bold]all[/bold]", *(f"[bold]{e['total'][o]}[/bold]" for o in OUTCOMES))
        con.print(t)
    n = report["numbers"]
    con.print(f"{n['lines']} commands, {n['answers']} answers: {n['commands_not_asked_for']} commands not asked for; "
              f"{n['groundable_refused']} groundable requests refused ({n['groundable_refused_answers']} answers); "
              f"refused actions naming the action "
              f"{n['refused_actions_naming_the_action']}; the same command under OF+AP as under B "
              f"{n['same_command_under_of_ap']}; NLU median {n['latency_ms_median']} ms")
    if misses:
        for r in report["rows"]:
            if r["outcome"] not in ("right ground", "right refusal"):
                got = r["command"] or f"{r['code']}: {(r['no_match'] or '')[:110]}"
                con.print(f"  [{r['outcome']}] {r['set']} {r['site']} [{r['kind']}] {r['text']!r}: expected "
                          f"{r['expected']}, got {got}", markup=False)


@bench_app.command("command-variants")
def command_variants(
    which: Annotated[str, typer.Option("--set", help="a set of corpus/commands/, or all")] = "all",
    site: Annotated[list[str], typer.Option("--site", "-s", help="site (repeatable)")] = ["site1", "site2"],
) -> None:
    """Every command of the sets said again wrapped the ways people wrap commands (a vocative, politeness,
    'right now', 'go ahead and', another verb of going): how many then command something else (must be 0)."""
    from experiments.command_variants import run_variants
    from experiments.commands import SETS

    r = run_variants(SETS if which == "all" else (which,), tuple(site), progress=True)
    for name, rows in r["per_variant"].items():
        for x in rows[:3]:
            print(f"  [{name}] {x['site']} {x['said']!r}: {x['got']} (plain {x['text']!r}: {x['plain']})")
    print(f"{r['commands']} commands x {len(r['per_variant'])} wrappings on {', '.join(r['sites'])}: {r['said']} said, "
          f"{r['changed']} commanded something else than the plain command")


if __name__ == "__main__":  # pragma: no cover
    app()
