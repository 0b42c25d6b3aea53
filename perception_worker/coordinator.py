"""Scale-out: one world-model request served by every perception worker that is alive.

The requester finds the workers by their liveliness tokens (``perception/*/alive``), sends
each a :class:`BuildRequest` with ``shard=[index, count]`` (worker *i* fetches and
processes the frames with ``seq % count == i``), and merges the partial world models with
the same fusion. A worker that errs for a reason of its own (timeout, gone) has its shard
retried once on a worker that answered; a request that is wrong (unknown classifier,
unknown robot) fails at once with the worker's message. Nothing waits longer than the
request's timeout.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import zenoh

from perception_worker.config import FusionConfig
from perception_worker.fusion import merge
from shared.errors import CodedError
from shared.identity import ForgedName, same_name, sender
from shared.keyspace import PERCEPTION, alive_selector, build_key, places_key
from shared.messages import BuildRequest, DecodeError, ErrorMsg, WorldModelMsg, decode, encode
from shared.places import PlaceMap
from shared.world import WorldModel
from shared.zenoh_config import alive_names

log = logging.getLogger("cnlu.perception")
RETRYABLE = {"timeout", "internal", "no_reply", "gone"}


class PerceptionError(CodedError):
    """A world-model request failed; ``code`` says why (``unknown_classifier``, ``timeout``, …)."""


def alive_workers(session: zenoh.Session, timeout: float = 1.0) -> list[str]:
    return alive_names(session, PERCEPTION, timeout)


def ask_worker(session: zenoh.Session, worker: str, req: BuildRequest, timeout: float) -> WorldModelMsg:
    """One build request to one worker; raises :class:`PerceptionError` (never hangs past ``timeout``)."""
    deadline = time.monotonic() + timeout
    replies = session.get(build_key(worker), payload=encode(req), timeout=timeout,
                          consolidation=zenoh.ConsolidationMode.NONE)
    for reply in replies:
        if reply.ok is not None:
            try:
                msg = decode(reply.ok.payload.to_bytes(), WorldModelMsg)
            except DecodeError as e:
                raise PerceptionError("bad_reply", f"worker {worker} sent an invalid world model: {e}") from None
            try:  # the worker is the one whose key answered, the robot the one asked for
                sender(reply.ok.key_expr, PERCEPTION, msg.worker, "world model")
                if str(reply.ok.key_expr) != build_key(worker):
                    raise ForgedName(f"a world model for worker {worker} came on {reply.ok.key_expr}")
                same_name(req.robot, msg.robot, "world model", f"worker {worker}")
            except ForgedName as e:
                raise PerceptionError(e.code, str(e)) from None
            return msg
        raw = reply.err.payload.to_bytes()
        try:
            err = decode(raw, ErrorMsg)
        except DecodeError:
            if raw.strip().lower().startswith(b"timeout"):  # zenoh ends an unanswered query with a bare "Timeout"
                raise PerceptionError("timeout", f"perception worker {worker} did not answer within {timeout:.1f} s") from None
            raise PerceptionError("internal", f"worker {worker} failed: {raw[:200]!r}") from None
        raise PerceptionError(err.code, f"worker {worker}: {err.message}")
    waited = timeout - max(0.0, deadline - time.monotonic())
    if time.monotonic() >= deadline - 0.05:
        raise PerceptionError("timeout", f"perception worker {worker} did not answer within {timeout:.1f} s")
    raise PerceptionError("gone", f"perception worker {worker} went away without answering (after {waited:.1f} s)")


def merge_models(parts: Sequence[WorldModelMsg], fusion: FusionConfig | None = None) -> WorldModel:
    models = [WorldModel.from_msg(p) for p in parts]
    if len(models) == 1:
        return models[0]
    objects = merge([m.objects for m in models], fusion or FusionConfig())
    timings: dict[str, float] = {}
    for m in models:
        for k, v in m.timings.items():
            timings[k] = max(timings.get(k, 0.0), v) if k in ("wall", "fetch_wall") else timings.get(k, 0.0) + v
    latest = models[0].robot_pose
    return WorldModel(objects=objects, robot_pose=latest, scenes=models[0].scenes, classifiers=models[0].classifiers,
                      frames=sum(m.frames for m in models), bytes_fetched=sum(m.bytes_fetched for m in models),
                      timings=timings, detections_before_fusion=sum(m.detections_before_fusion for m in models),
                      detections_after_fusion=len(objects),
                      missing_classes=list(dict.fromkeys(c for m in models for c in m.missing_classes)),
                      warnings=list(dict.fromkeys(w for m in models for w in m.warnings)),
                      frames_missing=sum(m.frames_missing for m in models),
                      input_codes=list(dict.fromkeys(c for m in models for c in m.input_codes)))


MIN_PLACE_CONFIDENCE = 0.3  # below it an object's place is unknown, not a guess
PLACE_MAP_TIMEOUT_S = 1.5


def fetch_place_map(session: zenoh.Session, robot: str, timeout: float = PLACE_MAP_TIMEOUT_S) -> PlaceMap | None:
    """The robot's map of labelled places, or None when its store serves none (an older robot,
    or one that has stored no labelled scan yet)."""
    for reply in session.get(places_key(robot), timeout=timeout):
        if reply.ok is None:
            continue
        if str(reply.ok.key_expr) != places_key(robot):
            log.warning("ignoring a place map of %s that came on %s", robot, reply.ok.key_expr)
            continue
        try:
            return PlaceMap.from_bytes(reply.ok.payload.to_bytes())
        except ValueError:
            continue
    return None


def attribute_places(world: WorldModel, place_map: PlaceMap | None) -> WorldModel:
    """Every object's scene becomes the place it stands in (with the map's confidence; ``None``,
    i.e. unknown, where the map has no confident label). Without a map, objects keep the label of
    the frames that saw them, as with a map that names no place yet (a robot with no labelled scan)."""
    if place_map is None or not place_map.labels:
        world.timings["place_map"] = 0.0
        return world
    for o in world.objects:
        label, confidence = place_map.label_at(o.center[:2])
        o.scene = label if label is not None and confidence >= MIN_PLACE_CONFIDENCE else None
        o.scene_confidence = round(confidence, 3)
    world.timings["place_map"] = 1.0
    return world


def request_world_model(session: zenoh.Session, robot: str, scenes: Sequence[str] | None = None,
                        classifiers: Sequence[str] | None = None, timeout: float = 30.0,
                        workers: Sequence[str] | None = None, fusion: FusionConfig | None = None,
                        request_id: str = "") -> WorldModel:
    """The world model Υ* for (robot, z* = ``scenes``, P* = ``classifiers``) from the live workers.

    ``None`` scenes: every label; ``None`` classifiers: every classifier (the baseline B).
    Raises :class:`PerceptionError` with a clear message on any failure, within ``timeout``.
    """
    t0 = time.perf_counter()
    deadline = time.monotonic() + timeout
    names = list(workers) if workers else alive_workers(session)
    if not names:
        raise PerceptionError("no_worker", f"no perception worker is alive (no liveliness token "
                              f"{alive_selector(PERCEPTION)})")
    n = len(names)

    def req(i: int) -> BuildRequest:
        return BuildRequest(robot=robot, scenes=list(scenes) if scenes else None,
                            classifiers=list(classifiers) if classifiers is not None else None,
                            request_id=request_id, shard=[i, n] if n > 1 else None,
                            timeout_s=max(0.5, deadline - time.monotonic() - 0.5))

    parts: dict[int, WorldModelMsg] = {}
    failed: dict[int, PerceptionError] = {}
    lock = threading.Lock()

    def run(i: int, worker: str) -> None:
        try:
            msg = ask_worker(session, worker, req(i), max(0.1, deadline - time.monotonic()))
            with lock:
                parts[i] = msg
                failed.pop(i, None)
        except PerceptionError as e:
            with lock:
                failed[i] = e

    with ThreadPoolExecutor(max(n, 1) + 1) as ex:
        # the robot's map of places is fetched while the workers perceive (it names the objects' places after)
        place_map = ex.submit(fetch_place_map, session, robot, max(0.2, min(PLACE_MAP_TIMEOUT_S, timeout)))
        list(ex.map(lambda iw: run(*iw), enumerate(names)))
    for e in failed.values():
        if e.code not in RETRYABLE:
            raise e
    if failed:
        survivors = [names[i] for i in parts]
        if not survivors or deadline - time.monotonic() < 0.5:
            e = next(iter(failed.values()))
            raise PerceptionError(e.code, f"{e} (shard(s) {sorted(failed)} of {n} lost; no time or worker left to retry)")
        todo = sorted(failed)
        with ThreadPoolExecutor(len(todo)) as ex:
            list(ex.map(lambda k: run(todo[k], survivors[k % len(survivors)]), range(len(todo))))
        if failed:
            e = next(iter(failed.values()))
            raise PerceptionError(e.code, f"{e} (retry on {', '.join(survivors)} failed too)")
    wm = merge_models([parts[i] for i in sorted(parts)], fusion)
    t_places = time.perf_counter()
    attribute_places(wm, place_map.result())
    wm.timings["places"] = time.perf_counter() - t_places
    wm.timings["request_wall"] = time.perf_counter() - t0
    wm.timings["workers"] = float(n)
    return wm
