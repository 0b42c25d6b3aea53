"""``python -m deploy.probe``: small Zenoh roles to check a deployment end to end.

Each command is one client session of the named router playing one role — a publisher, a
subscriber, a queryable, a querier — so a deployment (routers, links, TLS, access control) can
be checked before, or without, the real services. Output is one JSON object per line on stdout
(``{"event": "ready"}`` once declared, then one line per sample or reply, then a summary), so
scripts and tests can follow it.
"""
from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import typer

from shared.keyspace import obs_key, obs_queryable, robot_key, robot_tree
from shared.messages import RGBD, decode, encode
from shared.zenoh_config import DEFAULT_ENDPOINT, TlsFiles, session_config

app = typer.Typer(add_completion=False, help=__doc__, no_args_is_help=True)

ConnectOpt = Annotated[str, typer.Option("--connect", "-e", help="router endpoint, e.g. tcp/10.77.3.1:7447 or tls/...")]
TlsDirOpt = Annotated[Path | None, typer.Option("--tls-dir", help="directory with ca.pem and <tls-name>.pem/.key")]
TlsNameOpt = Annotated[str | None, typer.Option("--tls-name", help="this client's certificate name (its ACL identity)")]
TimeoutOpt = Annotated[float, typer.Option("--timeout", help="give up after this many seconds")]


def emit(event: str, **fields) -> None:
    print(json.dumps({"event": event, **fields}), flush=True)


def open_probe(connect: str, tls_dir: Path | None, tls_name: str | None):
    import zenoh

    # --tls-dir/--tls-name, else the process's CNLU_TLS_* files (CNLU_TLS_CA alone: a session without a certificate)
    tls = TlsFiles.from_dir(tls_dir, tls_name or "client") if tls_dir else None
    return zenoh.open(session_config(connect, mode="client", tls=tls))


def _stop_event() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


@app.command()
def sub(key: str, connect: ConnectOpt = DEFAULT_ENDPOINT, count: Annotated[int, typer.Option(help="exit 0 after this many samples")] = 1,
        timeout: TimeoutOpt = 10.0, tls_dir: TlsDirOpt = None, tls_name: TlsNameOpt = None,
        show: Annotated[bool, typer.Option("--show", help="print each sample's decoded message (cnlu.* schemas)")] = False) -> None:
    """Subscribe to KEY; print each sample; exit 0 after --count samples, 1 on timeout."""
    got: list[str] = []
    done = threading.Event()
    stop = _stop_event()

    def on_sample(s) -> None:
        got.append(str(s.key_expr))
        data = s.payload.to_bytes()
        msg = None
        if show:
            try:
                msg = decode(data).model_dump(mode="json")
            except Exception:  # noqa: BLE001 - not a cnlu message: shown as None
                msg = None
        emit("sample", key=str(s.key_expr), bytes=len(data), **({"message": msg} if show else {}))
        if len(got) >= count:
            done.set()

    with open_probe(connect, tls_dir, tls_name) as session:
        session.declare_subscriber(key, on_sample)
        emit("ready")
        deadline = time.monotonic() + timeout
        while not done.is_set() and not stop.is_set() and time.monotonic() < deadline:
            done.wait(0.05)
    emit("summary", samples=len(got))
    raise typer.Exit(0 if len(got) >= count else 1)


@app.command()
def pub(key: str, connect: ConnectOpt = DEFAULT_ENDPOINT, count: Annotated[int, typer.Option(help="number of puts")] = 1,
        size: Annotated[int, typer.Option(help="payload bytes")] = 16, interval: Annotated[float, typer.Option(help="seconds between puts")] = 0.1,
        wait_matching: Annotated[float, typer.Option(help="wait up to this many seconds for a matching subscriber first (0: don't)")] = 0.0,
        tls_dir: TlsDirOpt = None, tls_name: TlsNameOpt = None) -> None:
    """Publish --count payloads on KEY through a declared publisher (BLOCK congestion control)."""
    import zenoh

    with open_probe(connect, tls_dir, tls_name) as session:
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + wait_matching
        matching = False
        while wait_matching > 0 and time.monotonic() < deadline:
            matching = publisher.matching_status.matching
            if matching:
                break
            time.sleep(0.05)
        emit("ready", matching=matching)
        for i in range(count):
            publisher.put(i.to_bytes(4, "little") + bytes(max(0, size - 4)))
            if interval:
                time.sleep(interval)
        publisher.undeclare()
    emit("summary", puts=count)


@app.command()
def queryable(key: str, connect: ConnectOpt = DEFAULT_ENDPOINT,
              replies: Annotated[int, typer.Option(help="replies per query, on KEY's own key (KEY must be a plain key)")] = 1,
              duration: Annotated[float, typer.Option(help="serve this many seconds")] = 30.0,
              tls_dir: TlsDirOpt = None, tls_name: TlsNameOpt = None) -> None:
    """Serve queries on KEY: each query gets --replies replies carrying the query's parameters."""
    stop = _stop_event()
    served = [0]

    def on_query(q) -> None:
        for i in range(replies):
            q.reply(key, json.dumps({"i": i, "parameters": str(q.parameters)}).encode())
        served[0] += 1

    with open_probe(connect, tls_dir, tls_name) as session:
        session.declare_queryable(key, on_query)
        emit("ready")
        stop.wait(duration)
    emit("summary", queries=served[0])


@app.command()
def get(selector: str, connect: ConnectOpt = DEFAULT_ENDPOINT, timeout: TimeoutOpt = 5.0,
        expect: Annotated[int, typer.Option(help="exit 0 only with at least this many ok replies")] = 1,
        retry_for: Annotated[float, typer.Option(help="repeat the get for up to this many seconds until --expect replies come")] = 0.0,
        digest: Annotated[bool, typer.Option(help="print each reply's size and payload digest instead of its payload")] = False,
        tls_dir: TlsDirOpt = None, tls_name: TlsNameOpt = None) -> None:
    """Query SELECTOR; print each reply; exit 0 with at least --expect ok replies, else 1."""
    import hashlib

    import zenoh

    ok = errors = 0
    with open_probe(connect, tls_dir, tls_name) as session:
        emit("ready")
        deadline = time.monotonic() + retry_for
        while True:
            ok = errors = 0
            for r in session.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
                if r.ok is not None:
                    ok += 1
                    data = r.ok.payload.to_bytes()
                    if digest:
                        emit("reply", key=str(r.ok.key_expr), bytes=len(data), digest=hashlib.blake2b(data, digest_size=12).hexdigest())
                    else:
                        emit("reply", key=str(r.ok.key_expr), payload=data.decode(errors="replace"))
                else:
                    errors += 1
                    emit("reply_err", payload=r.err.payload.to_bytes().decode(errors="replace"))
            if ok >= expect or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
    emit("summary", ok=ok, errors=errors)
    raise typer.Exit(0 if ok >= expect else 1)


@app.command()
def attack(connect: ConnectOpt = DEFAULT_ENDPOINT, robot: Annotated[str, typer.Option(help="robot to attack")] = "husky1",
           label: Annotated[str, typer.Option(help="name of this case in the output")] = "rogue",
           near: Annotated[str | None, typer.Option(help="x,y: the command's target (default: 1 m ahead of the robot's pose, read first)")] = None,
           listen: Annotated[float, typer.Option(help="seconds to listen on the robot's keys (and hold the forged tokens)")] = 1.5,
           forge: Annotated[bool, typer.Option("--forge/--no-forge", help="declare forged liveliness tokens")] = True,
           tls_dir: TlsDirOpt = None, tls_name: TlsNameOpt = None) -> None:
    """One rogue (or, as a control, a granted) client trying what must be refused: open a session
    (without the access check a real client does), put a valid navigate Command on
    robots/<r>/cmd, forge liveliness tokens (robots/<r>-forged/alive, nlu/forged/alive), query the
    robot's observations, listen to its keys. Prints "ready" once declared, then one "attack"
    JSON line with what got through (``session`` = "refused" when no session could be opened;
    ``alive_seen``: the liveliness tokens this session sees) and exits 0."""
    import uuid

    import zenoh

    from shared.messages import Command, PoseMsg, Target

    out: dict = {"case": label, "session": "opened", "cmd_id": None, "obs_replies": 0, "samples": 0, "pose": None}
    try:
        session = open_probe(connect, tls_dir, tls_name)
    except Exception as e:  # noqa: BLE001 - refused by TLS: the outcome we record
        out.update(session="refused", error=str(e).splitlines()[0][:200])
        emit("attack", **out)
        return
    with session:
        seen: list[str] = []
        poses: list[list[float]] = []

        def on(sample) -> None:
            seen.append(str(sample.key_expr))
            if str(sample.key_expr).endswith("/pose"):
                try:
                    poses.append(decode(sample.payload.to_bytes(), PoseMsg).pose)
                except Exception:  # noqa: BLE001,S110 - a foreign payload is just not a pose
                    pass

        sub = session.declare_subscriber(robot_tree(robot), on)
        tokens = [session.liveliness().declare_token(f"robots/{robot}-forged/alive"),
                  session.liveliness().declare_token("nlu/forged/alive")] if forge else []
        emit("ready")
        time.sleep(listen)
        out["alive_seen"] = sorted({str(r.ok.key_expr) for sel in ("robots/*/alive", "nlu/*/alive", "perception/*/alive")
                                    for r in session.liveliness().get(sel, timeout=0.7) if r.ok is not None})
        out["samples"] = len(seen)  # before its own put (a session delivers its own puts to itself)
        out["sample_keys"] = sorted(set(seen))[:20]
        if near:
            x, y = (float(v) for v in near.split(","))
        elif poses:
            x, y = poses[-1][0] + 1.0, poses[-1][1]
        else:
            x, y = 1.0, 0.0
        cmd = Command(id=f"{label}-{uuid.uuid4().hex[:8]}", robot=robot, stamp=time.time(),
                      target=Target(id="o1", cls="cup", center=[x, y, 0.4]))
        session.put(robot_key(robot, "cmd"), encode(cmd), congestion_control=zenoh.CongestionControl.BLOCK)
        out["cmd_id"] = cmd.id
        out["obs_replies"] = sum(r.ok is not None for r in session.get(f"robots/{robot}/obs/**", timeout=2.0))
        out["pose"] = poses[-1] if poses else None
        sub.undeclare()
        for t in tokens:
            t.undeclare()
    emit("attack", **out)


def synthetic_frames(robot: str, scenes: list[str], per_scene: int, width: int = 64, height: int = 48,
                     noise: bool = False) -> list[tuple[str, bytes]]:
    """Valid RGB-D observations with nothing to detect, under the store's keys. ``noise=True``
    gives incompressible images, so a frame weighs about what a real one does."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (height, width, 3), dtype=np.uint8) if noise else np.full((height, width, 3), 128, np.uint8)
    rgb = cv2.imencode(".jpg", img)[1].tobytes()
    depth = cv2.imencode(".png", np.full((height, width), 2000, np.uint16))[1].tobytes()
    fx = 0.94 * width
    out, seq = [], 0
    for scene in scenes:
        for _ in range(per_scene):
            msg = RGBD(robot=robot, seq=seq, stamp=float(seq), scene=scene, pose=[0.1 * seq, 0.0, 0.0],
                       intrinsics=[width, height, fx, fx, width / 2, height / 2], extrinsics=list(np.eye(4).ravel()),
                       color_jpeg=rgb, depth_png=depth)
            out.append((obs_key(robot, scene, "rgbd", seq), encode(msg)))
            seq += 1
    return out


def recorded_route(robot: str, site: str, camera_every: int = 20) -> tuple[list[tuple[str, bytes]], dict]:
    """The simulator's recording of ``site``'s route (the RGB-D frames ``nlu-server bench
    tables`` uses, rendered once and cached under ``data/bench/``) under the store's keys, and
    the oracle detector's labels for those frames."""
    # the probe starts in every network namespace of a test: the simulator's recording is
    # imported only by the command that serves it
    from experiments.tables import record_site

    payloads, labels, _ = record_site(site, camera_every)
    items = []
    for p in payloads:
        m = decode(p, RGBD)
        if m.robot != robot:
            m = m.model_copy(update={"robot": robot})
            p = encode(m)
        items.append((obs_key(robot, m.scene, "rgbd", m.seq), p))
    return items, labels


@app.command()
def store(connect: ConnectOpt = DEFAULT_ENDPOINT, robot: Annotated[str, typer.Option(help="robot name")] = "husky1",
          scene: Annotated[list[str], typer.Option("--scene", help="scene labels to hold frames for (repeatable)")] = ["kitchen", "hallway"],
          per_scene: Annotated[int, typer.Option(help="frames per scene")] = 8,
          delay: Annotated[float, typer.Option(help="seconds before each reply (a slow robot link)")] = 0.0,
          size: Annotated[str, typer.Option(help="image size WxH")] = "64x48",
          noise: Annotated[bool, typer.Option(help="incompressible images (realistic frame sizes)")] = False,
          duration: Annotated[float, typer.Option(help="serve this many seconds")] = 60.0,
          site: Annotated[str | None, typer.Option(help="serve the simulator's recording of this site's route instead of synthetic frames")] = None,
          oracle_out: Annotated[Path | None, typer.Option(help="--site: write the oracle detector's labels for the frames here (perception-worker --detector oracle:FILE)")] = None,
          tls_dir: TlsDirOpt = None, tls_name: TlsNameOpt = None) -> None:
    """A stand-in observation store: liveliness token robots/<robot>/alive and a queryable on
    robots/<robot>/obs/** answering with the RGB-D frames whose keys intersect the query —
    synthetic ones with nothing to detect, or (``--site``) the simulator's recording of a
    site's route."""
    import zenoh

    if site:
        items, labels = recorded_route(robot, site)
        if oracle_out:
            from simulator.oracle import OracleDetector  # (see recorded_route)

            OracleDetector({k: [(c, tuple(b)) for c, b in v] for k, v in labels.items()}).save(oracle_out)
    else:
        w, h = (int(v) for v in size.lower().split("x"))
        items = synthetic_frames(robot, scene, per_scene, w, h, noise)
    stop = _stop_event()
    with open_probe(connect, tls_dir, tls_name) as session:
        queryable = session.declare_queryable(obs_queryable(robot))
        token = session.liveliness().declare_token(robot_key(robot, "alive"))

        def answer() -> None:
            for q in queryable:  # channel handler: replies go out from this thread, never a callback
                with q:
                    emit("query", selector=str(q.selector))
                    n = 0
                    for key, payload in items:
                        if q.key_expr.intersects(zenoh.KeyExpr(key)):
                            if delay:
                                time.sleep(delay)
                            q.reply(key, payload)
                            n += 1
                    emit("answered", selector=str(q.selector), replies=n)

        threading.Thread(target=answer, daemon=True).start()
        emit("ready", frames=len(items), bytes=sum(len(p) for _, p in items))
        stop.wait(duration)
        token.undeclare()
        queryable.undeclare()


if __name__ == "__main__":
    sys.exit(app())
