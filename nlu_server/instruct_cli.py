"""``instruct``: send an instruction to a robot through the NLU service, from any machine that
reaches a router.

    instruct "go to the farthest cup in the kitchen" --robot husky1 [--mode of+ap] [--connect tcp/HOST:7447]
    instruct --robot husky1            # interactive prompt
    instruct "..." --json --no-wait    # for scripts

Exit status: 0 the command was sent (and, unless --no-wait, the robot arrived), 1 no object
matched or the robot failed, 2 the instruction could not be carried through (message says why).
"""
from __future__ import annotations

import json
import sys
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from nlu_server.client import InstructError, StatusWatch, send_instruction
from shared.modes import Mode
from shared.zenoh_config import DEFAULT_ENDPOINT, ZenohConfigError, open_session

app = typer.Typer(add_completion=False, help=__doc__)
out = Console()
err = Console(stderr=True)


STAGES = (("parse", "parse"), ("scene_dcg", "scene DCG"), ("perception_dcg", "perception DCG"),
          ("robot_check", "robot check"), ("perception", "perception (Υ*)"), ("grounding_dcg", "grounding DCG"),
          ("total", "total"))


def show(res) -> None:
    """Human output: what was understood, what the robot will do, how long each stage took."""
    scenes = ", ".join(res.scenes) if res.scenes else "any (no scene constraint)"
    out.print(f"[bold]understood[/bold]  {res.text!r}")
    out.print(f"  scene labels  {scenes}")
    out.print(f"  classifiers   {', '.join(res.classifiers)}")
    out.print(f"  world model   {res.world_model_size} objects from {res.frames} frames "
              f"({res.bytes_fetched / 1e6:.1f} MB fetched, mode {res.mode.upper()})")
    if res.command is not None:
        t = res.command.target
        what = " ".join(filter(None, [t.color, t.cls]))
        where = f" in the {t.scene.replace('_', ' ')}" if t.scene else ""
        out.print(f"[bold green]the robot will[/bold green] navigate to {t.id}: the {what}{where} at "
                  f"({t.center[0]:.2f}, {t.center[1]:.2f}) m [dim](command {res.command.id})[/dim]")
    else:
        out.print(f"[bold yellow]no match[/bold yellow]: {res.no_match}")
    tab = Table(show_header=True, header_style="dim", box=None, padding=(0, 2))
    tab.add_column("stage")
    tab.add_column("ms", justify="right")
    for key, label in STAGES:
        if key in res.timings:
            tab.add_row(label, f"{res.timings[key] * 1e3:.1f}")
    out.print(tab)


def one(session, text: str, robot: str, mode: str, service: Optional[str], timeout: float, as_json: bool,
        wait: bool, status_timeout: float, dry_run: bool) -> int:

    try:
        with StatusWatch(session, robot) as watch:
            if as_json:
                res = send_instruction(session, text, robot, mode, service, timeout, dry_run)
            else:
                with err.status(f"asking the NLU service ({mode.upper()})…"):
                    res = send_instruction(session, text, robot, mode, service, timeout, dry_run)
            doc = res.model_dump(mode="json")
            if not as_json:
                show(res)
            final = None
            if res.command is not None and wait and not dry_run:
                try:
                    if as_json:
                        for st in watch.follow(res.command.id, status_timeout):
                            final = st
                    else:
                        with err.status("waiting for the robot…") as spin:
                            for st in watch.follow(res.command.id, status_timeout):
                                final = st
                                spin.update(f"{robot}: {st.state} {st.progress * 100:.0f}% "
                                            f"at ({st.pose[0]:.1f}, {st.pose[1]:.1f}) {st.message}")
                        out.print(f"[bold]{robot}[/bold]: {final.state}" + (f" — {final.message}" if final.message else ""))
                except InstructError as e:
                    doc["status_error"] = str(e)
                    if not as_json:
                        err.print(f"[yellow]{e}[/yellow]")
                    if as_json:
                        print(json.dumps(doc))
                    return 2
            if final is not None:
                doc["status"] = final.model_dump(mode="json")
            if as_json:
                print(json.dumps(doc))
            if res.command is None or (final is not None and final.state != "arrived"):
                return 1
            return 0
    except InstructError as e:
        if as_json:
            print(json.dumps({"text": text, "robot": robot, "mode": mode, "ok": False, "error": e.code,
                              "message": str(e)}))
        else:
            err.print(f"[red]{e.code}[/red]: {e}")
        return 2


@app.command()
def main(
    instruction: Annotated[Optional[str], typer.Argument(help="the instruction, quoted (none: an interactive prompt)")] = None,
    robot: Annotated[str, typer.Option("--robot", "-r", help="robot name")] = "husky1",
    mode: Annotated[Mode, typer.Option("--mode", "-m", help="b | of | ap | of+ap: which world model to build")] = Mode.OF_AP,
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint")] = DEFAULT_ENDPOINT,
    service: Annotated[Optional[str], typer.Option(help="NLU service name (default: the first one alive)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the result as one JSON line")] = False,
    no_wait: Annotated[bool, typer.Option("--no-wait", help="do not follow the robot's status")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="ground only: send no command to the robot")] = False,
    timeout: Annotated[float, typer.Option(help="seconds for the instruction (perception included)")] = 30.0,
    status_timeout: Annotated[float, typer.Option(help="seconds to wait for the robot to finish")] = 300.0,
) -> None:
    """Send an instruction; show what was understood, what the robot will do, and follow it."""

    try:
        session = open_session(connect)
    except ZenohConfigError as e:
        err.print(f"[red]error[/red]: {e}")
        raise typer.Exit(2)
    with session:
        if instruction is not None:
            raise typer.Exit(one(session, instruction, robot, mode.value, service, timeout, as_json, not no_wait,
                                 status_timeout, dry_run))
        err.print(f"instructions for [bold]{robot}[/bold] (mode {mode.value.upper()}); an empty line or Ctrl-D ends")
        rc = 0
        while True:
            try:
                text = out.input("[bold cyan]> [/bold cyan]").strip()
            except (EOFError, KeyboardInterrupt):
                break
            if not text or text in ("quit", "exit"):
                break
            rc = one(session, text, robot, mode.value, service, timeout, as_json, not no_wait, status_timeout, dry_run)
        raise typer.Exit(rc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
