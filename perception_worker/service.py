"""Zenoh wiring of a perception worker.

Declares the queryable ``perception/<worker>/build`` and the liveliness token
``perception/<worker>/alive``. A request (:class:`shared.messages.BuildRequest`) is handled
on a thread of its own (:class:`shared.service_loop.QueryLoop`): check P*, the scene labels
and that the robot is alive (``robots/<robot>/alive``); then one get per asked-for label
(``robots/<robot>/obs/<scene>/rgbd/**``, or ``robots/<robot>/obs/*/rgbd/**`` for all),
consolidation NONE, replies handed to the frame pool the moment they arrive; then fuse and
reply with a :class:`shared.messages.WorldModelMsg`. Every failure is a ``reply_err``
carrying a :class:`shared.messages.ErrorMsg`; a corrupted frame is skipped, counted and
logged, and the worker keeps serving.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field

import msgpack
import zenoh

from detectors import parse_detector_spec
from detectors.coco import COCO_BACKENDS, missing_for, unsupported, unsupported_message
from perception_worker.builder import WorldModelBuilder
from perception_worker.config import PipelineConfig
from perception_worker.observation import FrameResult
from perception_worker.plan import UnknownClassifier, parse_classifiers
from perception_worker.runner import FrameRunner
from shared.errors import CodedError
from shared.identity import ForgedName, same_name, sender
from shared.keyspace import (
    PERCEPTION,
    ROBOTS,
    UNLABELLED,
    KeyError_,
    build_key,
    building_key,
    check_chunk,
    log_lines_key,
    obs_fetch_selector,
    parse_frame_key,
    parts_selector,
    poses_key,
    robot_key,
    shows_any_of_selector,
    shows_fetch_selector,
    shows_root,
    worker_alive_key,
    worker_info_key,
)
from shared.log_lines import LogLines
from shared.messages import (
    ENCODING,
    BuildRequest,
    DecodeError,
    MessageTooLarge,
    WorkerInfo,
    WorldModelMsg,
    decode,
    encode,
)
from shared.pose_revisions import PoseRevision, RevisionError
from shared.service_loop import QueryLoop, reply_error, serve_until
from shared.vocabulary import KNOWN_CLASSES, OBJECT_CLASSES, PROPERTY_CLASSIFIERS, SCENE_LABELS, detector_symbol
from shared.zenoh_config import RouterCheck

log = logging.getLogger("cnlu.perception")


class BuildError(CodedError):
    """A build request was refused or could not be finished; ``code`` says why."""


def shard_suffixes(index: int, count: int) -> list[str] | None:
    """The fewest seq endings selecting ``seq % count == index``: one digit when ``count``
    divides 10 (2 workers: 5 gets per label, not 50; every get costs the store a pass over its
    index), else two (None when count does not divide 100)."""
    if count <= 1:
        return None
    if 100 % count:
        return None
    if 10 % count == 0:
        return [str(s) for s in range(10) if s % count == index]
    return [f"{s:02d}" for s in range(100) if s % count == index]


def selectors(robot: str, scenes: list[str] | None, shard: list[int] | None,
              classes: list[str] | None = None, any_of: bool = False) -> tuple[list[str], bool]:
    """Key expressions that fetch exactly z* (and the shard); second value: whether seqs must still be filtered.

    With ``classes``, only the frames of z*'s places that show one of them (the robot's class
    labels, ``robots/<r>/shows/<place>/<class>/...``): observation filtering by class as well as by place.
    ``any_of``: the store takes ``_classes`` (one get per place for several classes, each frame sent
    once; with one get per class a frame showing two of them comes twice)."""
    labels = scenes if scenes else [None]
    suf = shard_suffixes(*shard) if shard is not None else None
    endings = [None] if suf is None else suf
    if classes and any_of and len(classes) > 1:
        sels = [shows_any_of_selector(robot, s, classes, "rgbd", e) for s in labels for e in endings]
    elif classes:
        sels = [shows_fetch_selector(robot, s, c, "rgbd", e) for s in labels for c in classes for e in endings]
    else:
        sels = [obs_fetch_selector(robot, s, "rgbd", e) for s in labels for e in endings]
    return sels, shard is not None and suf is None


def detector_classes(detector: str, restrict: list[str] | None = None) -> tuple[str, ...]:
    """The classes a worker with this ``--detector`` spec reports: a COCO backend COCO's 80, the
    project's detector (and the test oracle) the project's 16; only ``restrict``'s when given
    (``PipelineConfig.classes``). This is what the worker announces (``perception/<worker>/info``)."""
    kind = parse_detector_spec(detector)[0]
    base = (tuple(c for c in KNOWN_CLASSES if not missing_for(kind, [c])) if kind in COCO_BACKENDS
            else OBJECT_CLASSES)
    return base if restrict is None else tuple(c for c in base if c in set(restrict))


@dataclass
class WorkerSettings:
    name: str
    detector: str = "cnlu"
    cache_path: str | None = None
    processes: int = 2
    robot_timeout_s: float = 2.0
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    depth_on_demand: bool = True  # AP: fetch a frame's depth image only when a detection needs it
    class_filter: bool = True  # OF+AP: fetch only the frames whose robot-side class labels include P*'s classes


class PerceptionWorker:
    def __init__(self, session: zenoh.Session, settings: WorkerSettings):
        self.session = session
        self.s = settings
        self.runner = FrameRunner(settings.detector, settings.pipeline, settings.cache_path, settings.processes)
        self._loop = QueryLoop(session, build_key(settings.name), self._serve, threads=4, name="build",
                               alive_key=worker_alive_key(settings.name))
        self.served = 0
        # robot → (asked at, its store indexes classes, it takes _classes)
        self._class_index: dict[str, tuple[float, bool, bool]] = {}
        self._store_answered: set[str] = set()  # robots whose store has answered the probe (robots/<r>/shows)
        self.router = RouterCheck(session)  # a stale session is told apart from an absent robot
        self.classes = detector_classes(settings.detector, settings.pipeline.classes)
        self.all_classifiers = [detector_symbol(c) for c in self.classes] + list(PROPERTY_CLASSIFIERS)
        self._info = encode(WorkerInfo(worker=settings.name, detector=parse_detector_spec(settings.detector)[0],
                                       classes=list(self.classes)))

    # -- lifetime ------------------------------------------------------------------------
    def __enter__(self):
        # what it can see is announced before it is alive: whoever sees the token can ask
        self._info_q = self.session.declare_queryable(worker_info_key(self.s.name), self._on_info)
        self._log_lines = LogLines(self.session, log_lines_key(PERCEPTION, self.s.name)).__enter__()  # review
        self._loop.start()
        log.info("worker %s serving %s; it sees %d classes", self.s.name, build_key(self.s.name), len(self.classes))
        return self

    def __exit__(self, *exc):
        self._loop.close()
        self._info_q.undeclare()
        self._log_lines.__exit__()
        self.runner.close()

    def _on_info(self, query: zenoh.Query) -> None:
        """The announcement: a reply of a few hundred bytes made once, so answered here."""
        query.reply(worker_info_key(self.s.name), self._info,
                    encoding=zenoh.Encoding(f"{ENCODING};{WorkerInfo.SCHEMA}"))

    # -- one request ---------------------------------------------------------------------
    def _serve(self, query: zenoh.Query) -> None:
        key = build_key(self.s.name)
        try:
            req = self._parse(query)
            msg = self.build(req)
            query.reply(key, encode(msg), encoding=zenoh.Encoding(f"{ENCODING};{WorldModelMsg.SCHEMA}"))
            self.served += 1
        except (BuildError, MessageTooLarge) as e:  # too_large: a model the transport would drop unseen
            log.warning("build request refused (%s): %s", e.code, e)
            reply_error(query, e.code, str(e))
        except Exception as e:
            log.exception("build request failed")
            reply_error(query, "internal", f"{type(e).__name__}: {e}")

    @staticmethod
    def _parse(query: zenoh.Query) -> BuildRequest:
        if query.payload is None:
            raise BuildError("bad_request", "a build request needs a cnlu.BuildRequest/1 payload")
        try:
            return decode(query.payload.to_bytes(), BuildRequest)
        except DecodeError as e:
            raise BuildError("bad_request", f"cannot decode the build request: {e}") from None

    def _check(self, req: BuildRequest):
        try:
            # P* None (B, the exhaustive model): every class this worker's detector reports, not the 16 only
            plan = parse_classifiers(req.classifiers if req.classifiers is not None else self.all_classifiers)
        except UnknownClassifier as e:
            raise BuildError("unknown_classifier", str(e)) from None
        try:
            check_chunk(req.robot, "robot name")
        except KeyError_ as e:
            raise BuildError("bad_request", str(e)) from None
        for s in req.scenes or []:
            if s not in SCENE_LABELS and s != UNLABELLED:
                raise BuildError("unknown_scene", f"unknown scene label {s!r}; expected one of {', '.join(SCENE_LABELS)}")
        if req.shard is not None:
            i, n = (req.shard + [0, 0])[:2]
            if len(req.shard) != 2 or not (n >= 1 and 0 <= i < n):
                raise BuildError("bad_request", f"shard must be [index, count] with 0 <= index < count, got {req.shard}")
        return plan

    def _ask_alive(self, robot: str):
        """Ask whether ``robot`` is alive (its liveliness token); :meth:`_require_alive` reads the answer."""
        return self.session.liveliness().get(robot_key(robot, "alive"), timeout=self.s.robot_timeout_s)

    def _require_alive(self, robot: str, replies) -> None:
        if not any(r.ok is not None for r in replies):
            self._require_answering_router()
            raise BuildError("unknown_robot", f"unknown robot {robot!r}: no liveliness token "
                             f"{robot_key(robot, 'alive')} within {self.s.robot_timeout_s:.1f} s")

    def _require_answering_router(self) -> None:
        """``connection_lost`` when this session is linked to its router and the router, which answered
        its ping before, answers nothing now: after its router hung past the link lease, a session can
        stay linked and get no reply to anything (no robot, no store, no ping) while new sessions get
        everything (issue 29, ``benchmarks/bench_restart.py --freeze``). Nothing it sees then is true
        of the robot: not "unknown robot", not an empty store."""
        if self.router.stale():
            raise BuildError("connection_lost", "this worker's session is linked to its router but the router answers "
                             "nothing from it any more (not even its ping): a stale session after the router hung or "
                             "restarted; restart this worker")

    def colour_first(self, plan) -> bool:
        """Whether to fetch the observations without their depth images first: when P* asks for
        some of the detector's classes only (AP), most frames show none of them within reach,
        and a frame's depth image (five sixths of its bytes) is fetched only for those that do."""
        return self.s.depth_on_demand and len(plan.classes) < len(self.classes)

    def filter_classes(self, req: BuildRequest, plan) -> list[str] | None:
        """The classes to filter the fetch by: P*'s, when the request filters by place too (OF+AP),
        P* asks for fewer than every class and the robot's store indexes frames by class; None
        otherwise (B, OF and AP fetch as before; so does OF+AP from a store without the index). Nor
        when the pipeline detects one of P*'s classes on tiles (``PipelineConfig.tiles``): the robot's
        labels come from one pass over the whole frame, which misses the small objects the tiles find."""
        if not (self.s.class_filter and req.scenes and req.classifiers) or len(plan.classes) >= len(self.classes):
            return None
        cfg = self.s.pipeline
        if cfg.tiles >= 2 and any(cfg.tile_classes is None or c in cfg.tile_classes for c in plan.classes):
            return None
        return sorted(plan.classes) if self._indexes_classes(req.robot) else None

    def _indexes_classes(self, robot: str) -> bool:
        """Whether ``robot``'s store answers ``robots/<r>/shows`` (the answer kept a minute; a
        store without the index is asked again after 5 s, as the robot may have restarted)."""
        now = time.monotonic()
        known = self._class_index.get(robot)
        if known is not None and now - known[0] < (60.0 if known[1] else 5.0):
            return known[1]
        answers = [r.ok for r in self.session.get(shows_root(robot), timeout=2.0) if r.ok is not None]
        if not answers:
            log.info("the store of %s does not index frames by class: OF+AP fetches by place only", robot)
        self._class_index[robot] = (now, bool(answers), any(_takes_classes(a) for a in answers))
        return bool(answers)

    def takes_classes(self, robot: str) -> bool:
        """Whether ``robot``'s store (asked by :meth:`_indexes_classes`) takes ``_classes``."""
        known = self._class_index.get(robot)
        return bool(known and known[2])

    def build(self, req: BuildRequest) -> WorldModelMsg:
        t_start = time.perf_counter()
        links = _router_links(self.session)  # a fetch across a router restart may be cut short: told below
        plan = self._check(req)
        alive = self._ask_alive(req.robot)  # read once the frames are asked for (a get to no robot ends at once)
        builder = WorldModelBuilder(plan, req.scenes, self.s.pipeline.fusion, partial=req.shard is not None)
        by_class = self.filter_classes(req, plan)
        sels, filter_seq = selectors(req.robot, req.scenes, req.shard, by_class,
                                     any_of=bool(by_class) and self.takes_classes(req.robot))
        # frames fetched because they show P*'s classes mostly need their depth (70-90 % on the
        # recorded routes): they come whole, without a second get and a second pass per frame
        colour_only = self.colour_first(plan) and not by_class
        inbox: queue.Queue = queue.Queue()
        deadline = time.monotonic() + req.timeout_s
        for sel in sels:
            self.session.get(parts_selector(sel, "color") if colour_only else sel,
                             zenoh.handlers.Callback(inbox.put, lambda: inbox.put(None)),
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=req.timeout_s)
        # while the store answers: whether the robot is alive and its newest pose revision (round trips
        # that used to come before the gets, ~1 ms each on a quiet machine and 5-10 ms under load)
        revision_replies = self._ask_pose_revision(req.robot)
        probe = self.session.get(shows_root(req.robot), timeout=2.0)  # "how many frames do you hold?"
        self._require_alive(req.robot, alive)
        revised, revision = self.pose_revision(req.robot, revision_replies)
        pending, open_gets, store_errors, fetched, repeated = [], len(sels), [], set(), 0
        t_fetch0 = time.perf_counter()
        while open_gets:
            try:
                reply = inbox.get(timeout=max(0.05, deadline - time.monotonic()))
            except queue.Empty:
                raise BuildError("timeout", f"the store of {req.robot!r} did not finish answering within "
                                 f"{req.timeout_s:.1f} s") from None
            if reply is None:
                open_gets -= 1
                continue
            if reply.ok is None:
                err = reply.err.payload.to_bytes()[:200]
                if err.strip().lower().startswith(b"timeout"):  # zenoh ends an unfinished get so: late, not damaged
                    raise BuildError("timeout", f"the store of {req.robot!r} did not finish answering within "
                                     f"{req.timeout_s:.1f} s")
                if err not in store_errors:  # one lost frame, asked for under two places (or parts), counts once
                    store_errors.append(err)
                continue
            sample = reply.ok
            key = str(sample.key_expr)
            try:
                k = parse_frame_key(key)
            except KeyError_ as e:
                builder.skip(None, str(e), len(sample.payload.to_bytes()))
                continue
            if k.robot != req.robot:  # never another robot's frame, whatever the store (or a forger) sends
                log.warning("refusing an observation on %s for a request about %s", key, req.robot)
                builder.skip(k.seq, f"identity_mismatch: {key} is not an observation of {req.robot}",
                             len(sample.payload.to_bytes()))
                continue
            if filter_seq and k.seq % req.shard[1] != req.shard[0]:
                continue  # not ours (only when the shard cannot be written as key expressions)
            if k.seq in fetched:
                repeated += 1
                continue  # one frame served under two asked places (its own label and a place it views) or classes
            fetched.add(k.seq)
            payload = sample.payload.to_bytes()
            digest = _attachment_digest(sample)
            fut = self.runner.submit(payload, plan, digest=digest, colour_only=colour_only, pose=revised.get(k.seq),
                                     sent_as=(k.robot, k.seq))
            # the colour-only payload is kept for its second pass with the depth image
            pending.append((key, k.seq, payload if colour_only else None, digest, len(payload), fut))
        fetch_wall = time.perf_counter() - t_fetch0
        if _router_links(self.session) != links:
            raise BuildError("connection_lost", f"this worker's link to its router changed while it fetched the frames "
                             f"of {req.robot!r} (a router restarted?): the fetch may have been cut short")
        store_says = _probe_answer(req.robot, probe)  # (frames, damaged chunks) or None: a store without the probe
        if not fetched and not store_errors:
            self._check_store_reached(req, store_says)
        depth_fetch = _DepthFetch(self.session, deadline) if colour_only else None
        shown = _Building(self._building_publisher(req.robot), req.robot, self.s.name)
        later = []  # (seq, nbytes, first pass, future) of frames processed again with their depth

        def take_depths(block: bool) -> None:
            for key, seq, payload, digest, nbytes, first, depth in depth_fetch.arrived(block):
                if depth is None and time.monotonic() >= deadline - 0.1:  # the time ran out: late, not damaged
                    raise BuildError("timeout", f"the depth images did not arrive within {req.timeout_s:.1f} s")
                if depth is None:
                    log.warning("skipping observation %s of %s: its depth image did not arrive", seq, req.robot)
                    builder.skip(seq, "depth image not received", nbytes)
                    continue
                fut = self.runner.submit(payload, plan, digest=digest, depth=depth, detections=first.pending,
                                         pose=revised.get(seq))
                later.append((seq, nbytes + len(depth), first, fut))

        for key, seq, payload, digest, nbytes, fut in pending:
            out = self._result(fut, deadline, req)
            if "ok" not in out:
                log.warning("skipping observation %s of %s: %s", seq, req.robot, out["error"])
                builder.skip(seq, out["error"], nbytes)
                continue
            r = FrameResult.from_dict(out["ok"])
            if r.needs_depth:
                depth_fetch.request(key, seq, payload, digest, nbytes, r)
            else:
                builder.add(r, nbytes)
                shown.maybe(builder)
            if depth_fetch is not None:
                take_depths(block=False)
        while depth_fetch is not None and depth_fetch.outstanding:
            take_depths(block=True)
        for seq, nbytes, first, fut in later:
            out = self._result(fut, deadline, req)
            if "ok" in out:
                r = FrameResult.from_dict(out["ok"])
                r.merge_timings(first)
                builder.add(r, nbytes)
                shown.maybe(builder)
            else:
                log.warning("skipping observation %s of %s: %s", seq, req.robot, out["error"])
                builder.skip(seq, out["error"], nbytes)
        for e in store_errors:
            log.warning("the store answered with an error: %r", e)
        wm = builder.finish()
        self._say_missing(wm, plan)
        wm.frames_missing = len(builder.skipped) + len(store_errors)
        if store_says is not None and store_says[1]:  # lost before they could be listed: not counted, but said
            wm.warnings.append(f"the robot's store lost {store_says[1]} chunk(s) of its log to damage (about a second "
                               "of recording each): what they held is in no world model")
        if wm.frames_missing:  # a partial model: the NLU must not answer "no X" from it (issue 29)
            wm.warnings.append(f"partial world model: {wm.frames_missing} of the store's frames for this request are "
                               f"missing ({len(store_errors)} the store could not read, {len(builder.skipped)} "
                               "unusable)")
        wm.timings["fetch_wall"] = fetch_wall
        wm.timings["depth_fetched"] = float(depth_fetch.requested if depth_fetch else wm.frames)
        wm.timings["wall"] = time.perf_counter() - t_start
        wm.timings["store_errors"] = float(len(store_errors))
        wm.timings["frames_repeated"] = float(repeated)  # replies with a frame already received (not processed)
        wm.timings["pose_revision"] = float(revision)
        log.info("built %d objects from %d frames (%d bytes, %d skipped) for %s in %.3f s", len(wm), wm.frames,
                 wm.bytes_fetched, len(builder.skipped), req.robot, wm.timings["wall"])
        return wm.to_msg(req.robot, worker=self.s.name)

    def _building_publisher(self, robot: str):
        """The publisher of the world model as it is built for ``robot`` (declared once per robot)."""
        pubs = self.__dict__.setdefault("_building_pubs", {})
        if robot not in pubs:
            pubs[robot] = self.session.declare_publisher(building_key(self.s.name, robot))
        return pubs[robot]

    def _check_store_reached(self, req: BuildRequest, store_says: tuple[int, int] | None) -> None:
        """Nothing came from the store: an empty world model only if the store is reachable. Its
        probe (``robots/<r>/shows``, answered by a robot's own store with its frame count) tells:
        it answered that it holds frames and a request for all of them got none, or a store that
        answered before answers nothing now while the robot is alive — a route that went stale
        (seen after a base-router restart, issue 29; cf. zenoh issue 2767): ``store_unreachable``,
        never "no match (0 objects)". A stand-in store that never answers the probe stays as before."""
        frames = None if store_says is None else store_says[0]
        if frames is not None:
            self._store_answered.add(req.robot)
            if frames > 0 and not req.scenes and not req.shard:  # a get of every frame (B, AP)
                raise BuildError("store_unreachable", f"the store of {req.robot!r} holds {frames} frames, and a get "
                                 "of all of them brought none: its observations do not reach this worker")
        elif req.robot in self._store_answered:
            self._require_answering_router()
            raise BuildError("store_unreachable", f"the store of {req.robot!r} answered before and answers nothing now, "
                             "although the robot is alive: a stale route (a router restarted?); try again, or restart "
                             "the robot router")

    def _ask_pose_revision(self, robot: str):
        return self.session.get(poses_key(robot, "rgbd"), timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE)

    def pose_revision(self, robot: str, replies=None) -> tuple[dict[int, tuple[float, float, float]], int]:
        """The newest revision of the robot's RGB-D frame poses (``robots/<r>/map/poses/rgbd``):
        ``(seq → pose, revision number)``; ``({}, 0)`` when the robot has none (no loop closure, or
        not yet) or its answer is malformed (logged): the frames' stored poses are used. ``replies``:
        of a get already asked (:meth:`_ask_pose_revision`), else asked here."""
        best: PoseRevision | None = None
        for r in replies if replies is not None else self._ask_pose_revision(robot):
            if r.ok is None:
                continue
            try:
                rev = PoseRevision.from_bytes(r.ok.payload.to_bytes())
                sender(r.ok.key_expr, ROBOTS, rev.robot, "pose revision")
                same_name(robot, rev.robot, "pose revision", str(r.ok.key_expr))
            except (RevisionError, ForgedName) as e:
                log.warning("ignoring a pose revision of %s: %s", robot, e)
                continue
            if best is None or rev.revision > best.revision:
                best = rev
        return ({}, 0) if best is None else (best.pose_of(), best.revision)

    def _say_missing(self, wm, plan) -> None:
        """Name the asked classes this worker's detector never reports (a COCO detector has no cone),
        so that an empty answer reads as "cannot see", not "not there"."""
        kind = parse_detector_spec(self.s.detector)[0]
        missing = unsupported(self.classes, plan.classes)
        if missing:
            wm.missing_classes = missing
            wm.warnings.append(unsupported_message(kind, missing))

    @staticmethod
    def _result(fut, deadline: float, req: BuildRequest) -> dict:
        try:
            return fut.result(timeout=max(deadline - time.monotonic(), 0.05))
        except TimeoutError:
            raise BuildError("timeout", f"perception did not finish within {req.timeout_s:.1f} s") from None


def _probe_answer(robot: str, probe) -> tuple[int, int] | None:
    """``(frames, damaged chunks)`` from a store's ``robots/<r>/shows`` answer; None when none came."""
    for r in probe:
        if r.ok is not None and str(r.ok.key_expr) == shows_root(robot):
            try:
                body = msgpack.unpackb(r.ok.payload.to_bytes(), raw=False)
                return int(body.get("frames", 0)), int(body.get("damaged_chunks", 0))
            except Exception:  # noqa: BLE001 - an answer, whatever its body: the store is there
                return 0, 0
    return None


def _router_links(session) -> set[str]:
    """The routers this session is linked to (a restarted router comes back with another id)."""
    try:
        return {str(z) for z in session.info.routers_zid()}
    except Exception:  # noqa: BLE001 - a closed session: none
        return set()


def _takes_classes(sample: zenoh.Sample) -> bool:
    """Whether a store's ``robots/<r>/shows`` answer says it takes ``_classes`` (an older store's does not)."""
    try:
        meta = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
    except Exception:
        return False
    return isinstance(meta, dict) and meta.get("classes_parameter") is True


def _attachment_digest(sample: zenoh.Sample) -> str | None:
    """The stored observation's digest from a store reply's attachment (None when absent)."""
    att = sample.attachment
    if att is None:
        return None
    try:
        meta = msgpack.unpackb(att.to_bytes(), raw=False)
    except Exception:
        return None
    d = meta.get("digest") if isinstance(meta, dict) else None
    return d if isinstance(d, str) else None


class _Building:
    """The world model as it grows, put after its first frame and then at most every ``every_s``
    while someone listens (a viewer): the fusion of the frames so far, on
    ``perception/<worker>/building/<robot>``."""

    def __init__(self, publisher, robot: str, worker: str, every_s: float = 0.5):
        self.pub, self.robot, self.worker, self.every_s = publisher, robot, worker, every_s
        self.next = 0.0

    def maybe(self, builder) -> None:
        if time.monotonic() < self.next:
            return
        try:
            if not self.pub.matching_status.matching:
                return
            self.next = time.monotonic() + self.every_s
            self.pub.put(encode(builder.snapshot().to_msg(self.robot, worker=self.worker)))
        except Exception as e:  # noqa: BLE001 - a viewer's picture must never fail the build
            log.debug("building world model not shown: %s", e)


class _DepthFetch:
    """The depth images of colour-only frames, one get (``<key>?_parts=depth``) per frame, issued
    as soon as a frame's detections turn out to need them; replies are collected as they come."""

    def __init__(self, session: zenoh.Session, deadline: float):
        self.session, self.deadline = session, deadline
        self.inbox: queue.Queue = queue.Queue()
        self.waiting: dict[int, tuple] = {}
        self.got: dict[int, bytes] = {}
        self.requested = 0

    @property
    def outstanding(self) -> int:
        return len(self.waiting)

    def request(self, key: str, seq: int, *context) -> None:
        self.waiting[seq] = (key, seq, *context)
        self.requested += 1
        left = max(self.deadline - time.monotonic(), 0.05)
        self.session.get(parts_selector(key, "depth"),
                         zenoh.handlers.Callback(lambda r, seq=seq: self.inbox.put((seq, r)),
                                                 lambda seq=seq: self.inbox.put((seq, None))),
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=left)

    def arrived(self, block: bool):
        """``(*context, depth payload or None)`` of each frame whose get has finished."""
        done = []
        while self.waiting:
            try:
                if block:
                    seq, reply = self.inbox.get(timeout=max(0.05, self.deadline - time.monotonic()))
                else:
                    seq, reply = self.inbox.get_nowait()
            except queue.Empty:
                if block:
                    raise BuildError("timeout", "the robot's store did not send the depth images in time") from None
                break
            if reply is not None:
                if reply.ok is not None and seq not in self.got:
                    self.got[seq] = reply.ok.payload.to_bytes()
                continue
            if seq in self.waiting:  # the get is finished
                done.append((*self.waiting.pop(seq), self.got.pop(seq, None)))
                if block:
                    break
        return done


def serve(settings: WorkerSettings, connect: str | list[str], stop: threading.Event, ready=None) -> None:
    serve_until(stop, connect, lambda session: PerceptionWorker(session, settings), ready)
