"""Mutual TLS (with the deployment's access control) against plain TCP, side by side, on loopback.

For each transport it starts a real router (``cnlu-router``; for mTLS ``--tls-dir --acl
deploy/acl/access-control.json5``), a stand-in observation store (``deploy.probe store``,
synthetic frames), one perception worker (oracle detector, nothing to detect) and the NLU
service, each with its own certificate under mTLS (``--tls-cert/--tls-key/--tls-ca``), and
measures:

- connection set-up: ``open_session`` to the router and back, ``--connects`` times (mTLS: with
  the access check a client does, and without it);
- instruction latency: ``send_instruction`` (dry run) ``--instructions`` times under B and
  OF+AP, from a granted instruction client.

    python benchmarks/bench_tls.py [--connects 30] [--instructions 10] [--json out.json]

Prints a table (median / p90 in ms) and, with ``--json``, writes the raw numbers.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import typer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

app = typer.Typer(add_completion=False, help=__doc__)
TEXT = "go to the nearest cup in the kitchen"


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


def _summary(xs: list[float]) -> dict:
    return {
        "n": len(xs),
        "median_ms": statistics.median(xs) * 1e3,
        "p90_ms": _pct(xs, 0.9) * 1e3,
        "min_ms": min(xs) * 1e3,
    }


def run_transport(secure: bool, certs: Path, connects: int, instructions: int) -> dict:
    from experiments.launch import ChildProcess, RouterProcess, child_env, free_port
    from nlu_server.client import send_instruction
    from shared.zenoh_config import TlsFiles, open_session

    proto = "tls" if secure else "tcp"
    ep = f"{proto}/127.0.0.1:{free_port()}"
    router_args = ["--listen", ep, "--no-shm"]
    if secure:
        router_args += [
            "--tls-dir",
            str(certs),
            "--tls-name",
            "base-router",
            "--acl",
            str(ROOT / "deploy/acl/access-control.json5"),
        ]

    def tls_args(name: str) -> list[str]:
        if not secure:
            return []
        return [
            "--tls-cert",
            str(certs / f"{name}.pem"),
            "--tls-key",
            str(certs / f"{name}.key"),
            "--tls-ca",
            str(certs / "ca.pem"),
        ]

    oracle = certs / "oracle.json"
    oracle.write_text("{}")
    py = sys.executable
    env = child_env()
    for v in ("CNLU_TLS_CERT", "CNLU_TLS_KEY", "CNLU_TLS_CA"):
        env.pop(v, None)
    client_tls = TlsFiles.from_dir(certs, "instruct-client") if secure else TlsFiles()
    out: dict = {"transport": "mTLS + ACL" if secure else "plain TCP"}
    with (
        RouterProcess(router_args, env=env),
        ChildProcess(
            [
                py,
                "-m",
                "deploy.probe",
                "store",
                "--connect",
                ep,
                "--per-scene",
                "8",
                "--duration",
                "100000",
                *(["--tls-dir", str(certs), "--tls-name", "robot-husky1"] if secure else []),
            ],
            name="store",
            ready_marker='{"event": "ready"',
            env=env,
        ),
        ChildProcess(
            [
                py,
                "-m",
                "perception_worker.cli",
                "serve",
                "--name",
                "w1",
                "--connect",
                ep,
                "--detector",
                f"oracle:{oracle}",
                "--processes",
                "0",
                *tls_args("perception-worker-w1"),  # worker w1's own identity (deploy/acl.py)
            ],
            name="worker",
            ready_timeout=120,
            env=env,
        ),
        ChildProcess(
            [py, "-m", "nlu_server.cli", "serve", "--name", "nlu1", "--connect", ep, *tls_args("nlu")],
            name="nlu",
            ready_timeout=180,
            env=env,
        ),
    ):
        times = []
        for _ in range(connects):
            t0 = time.perf_counter()
            open_session(ep, tls=client_tls, check_access=False).close()
            times.append(time.perf_counter() - t0)
        out["connect"] = _summary(times)
        if secure:
            times = []
            for _ in range(connects):
                t0 = time.perf_counter()
                open_session(ep, tls=client_tls, check_access=True).close()
                times.append(time.perf_counter() - t0)
            out["connect_with_access_check"] = _summary(times)
        with open_session(ep, tls=client_tls, check_access=False) as s:
            for mode in ("b", "of+ap"):
                send_instruction(s, TEXT, "husky1", mode, "nlu1", timeout=30, dry_run=True)  # warm-up
                times = []
                for _ in range(instructions):
                    t0 = time.perf_counter()
                    res = send_instruction(s, TEXT, "husky1", mode, "nlu1", timeout=30, dry_run=True)
                    times.append(time.perf_counter() - t0)
                out[f"instruct_{mode}"] = {**_summary(times), "frames": res.frames}
    return out


@app.command()
def main(
    connects: Annotated[int, typer.Option(help="sessions opened per transport")] = 30,
    instructions: Annotated[int, typer.Option(help="instructions per mode and transport")] = 10,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the numbers here")] = None,
) -> None:
    """Measure plain TCP and mTLS + ACL one after the other, print them side by side."""
    from deploy.tls.certs import generate

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    with tempfile.TemporaryDirectory() as d:
        certs = generate(
            Path(d) / "certs", ["base-router", "nlu", "perception-worker-w1", "robot-husky1", "instruct-client"], local=True
        )
        rows = [run_transport(False, certs, connects, instructions), run_transport(True, certs, connects, instructions)]
    load = os.getloadavg()[0]
    print(f"loopback, load average {load:.1f}; median / p90 ms")
    print(f"{'measure':34s} {'plain TCP':>20s} {'mTLS + ACL':>20s}")
    for key, label in (
        ("connect", "session set-up"),
        ("connect_with_access_check", "session set-up + access check"),
        ("instruct_b", "instruction B (dry run)"),
        ("instruct_of+ap", "instruction OF+AP (dry run)"),
    ):
        cells = []
        for r in rows:
            v = r.get(key)
            cells.append(f"{v['median_ms']:8.1f} / {v['p90_ms']:7.1f}" if v else f"{'-':>18s}")
        print(f"{label:34s} {cells[0]:>20s} {cells[1]:>20s}")
    if json_out:
        json_out.write_text(json.dumps({"load_average": load, "rows": rows}, indent=1))


if __name__ == "__main__":
    app()
