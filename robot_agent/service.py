"""The robot agent on Zenoh: live stream, pose and scene, liveliness, the observation store's
queryable and the command subscriber. Everything zenoh-specific of the robot lives here.

- :class:`LivePublisher` implements :class:`robot_agent.agent.Publisher`: one *declared*
  publisher per scene × sensor on ``robots/<robot>/live/<scene>/<sensor>`` (stamp and seq in
  the attachment), each with a matching listener, so the agent knows — before it even
  encodes a frame — whether anybody subscribes; frames nobody subscribes to never leave
  the robot. Pose and current scene go out on ``robots/<robot>/pose`` and ``.../scene``.
- :class:`StoreQueryable` answers gets on ``robots/<robot>/obs/**`` with exactly the stored
  observations whose keys intersect the query's key expression, one reply each (clients
  use ``ConsolidationMode.NONE`` to receive them as they come), honouring
  ``_time=[t0..t1]`` and ``_parts=color|depth|all`` (an RGB-D observation with only its colour
  image or only its depth image; the attachment carries stamp, seq and the digest of the
  whole stored observation); a malformed selector gets one ``reply_err`` with a
  ``cnlu.Error/1`` payload. Queries are handed from the zenoh callback to worker threads.
- :class:`CommandService` subscribes to ``robots/<robot>/cmd``, decodes each
  :class:`shared.messages.Command` and hands it to the :class:`robot_agent.executor.Executor`;
  its progress goes out on ``robots/<robot>/status``.
- The store's queryable also answers ``robots/<robot>/map/poses/<sensor>`` with the newest pose
  revision (:mod:`robot_agent.localization.pose_revisions`), and :class:`RobotService` puts every new revision there.
- :class:`RobotService` ties them together with the liveliness token ``robots/<robot>/alive``.

Observations and statuses are sent with BLOCK congestion control (never dropped).
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import OrderedDict, defaultdict

import msgpack
import zenoh

from robot_agent.places_index import PlaceIndex
from robot_agent.recording.store import ObsEntry, ObservationStore, parse_time_range
from shared.errors import CodedError
from shared.keyspace import (
    SEQ_WIDTH,
    UNLABELLED,
    KeyError_,
    check_chunk,
    live_key,
    obs_queryable,
    obs_selector,
    places_key,
    poses_key,
    poses_tree,
    robot_key,
    shows_queryable,
    shows_root,
    shows_selector,
)
from shared.messages import (
    ENCODING,
    MAX_STATUS_CHARS,
    RGBD_PARTS,
    Command,
    DecodeError,
    ErrorMsg,
    Message,
    MessageTooLarge,
    PoseMsg,
    SceneMsg,
    Status,
    decode,
    encode,
    observation_digest,
    rgbd_part,
)
from shared.places import PlaceMapBuilder
from shared.pose_revisions import POSE_REVISION_ENCODING, PoseRevision
from shared.vocabulary import KNOWN_CLASSES, SCENE_LABELS, SENSORS

MAX_LOST_REPLIES = 10_000  # damaged-error replies for one lost chunk (a chunk holds ~1 s of recording)
log = logging.getLogger("cnlu.agent.service")

SELECTOR_PARAMETERS = ("_time", "_parts", "_classes")  # _classes: gets by what frames show only
SCHEMA_OF = {"rgbd": "cnlu.RGBD/1", "scan": "cnlu.Scan/1", "odom": "cnlu.Odom/1"}
PLACE_MAP_ENCODING = "application/zlib;cnlu.PlaceMap/1"  # shared.places.PlaceMap.to_bytes


def encoding(schema: str) -> zenoh.Encoding:
    return zenoh.Encoding(f"{ENCODING};{schema}")


class SelectorError(ValueError):
    """A get's selector cannot be answered (bad parameter, impossible key chunk)."""


def check_selector(key_expr: str, parameters: dict[str, str], now: float | None = None
                   ) -> tuple[float, float] | None:
    """Validate a get on the store: the time range (or None), or :class:`SelectorError`.

    Literal chunks of ``robots/<robot>/obs/<scene>/<sensor>/<seq>`` must be possible values
    (a known scene label or ``unknown``, a sensor, a numeric seq); unknown selector
    parameters are refused so that a typo (``_tim=``) is not silently ignored.
    """
    check_parameters(parameters)
    parts = key_expr.split("/")
    if "**" not in parts and len(parts) != 6:
        raise SelectorError(f"{key_expr!r} cannot match an observation key robots/<robot>/obs/<scene>/<sensor>/<seq>")

    def literal(i: int) -> str | None:  # chunk i, when its position is fixed and it has no wildcard
        if len(parts) <= i or "**" in parts[:i] or "*" in parts[i]:
            return None
        return parts[i]

    scene, sensor, seq = literal(3), literal(4), literal(5)
    if scene is not None and scene != UNLABELLED and scene not in SCENE_LABELS:
        raise SelectorError(f"unknown scene label {scene!r} in {key_expr!r}; known: {', '.join(SCENE_LABELS)}, {UNLABELLED}")
    if sensor is not None and sensor not in SENSORS:
        raise SelectorError(f"unknown sensor {sensor!r} in {key_expr!r}; known: {', '.join(SENSORS)}")
    if seq is not None and not seq.isdigit():
        raise SelectorError(f"observation seq {seq!r} in {key_expr!r} is not a number "
                            f"(keys end in a {SEQ_WIDTH}-digit counter)")
    return check_parameters(parameters, now)


def check_parameters(parameters: dict[str, str], now: float | None = None) -> tuple[float, float] | None:
    """Validate a get's selector parameters (``_parts``, ``_time``): the time range (or None), or
    :class:`SelectorError`; an unknown parameter is refused so that a typo (``_tim=``) is not ignored."""
    unknown = [k for k in parameters if k not in SELECTOR_PARAMETERS]
    if unknown:
        raise SelectorError(f"unknown selector parameter(s) {', '.join(map(repr, unknown))}; "
                            f"supported: {', '.join(SELECTOR_PARAMETERS)} (e.g. _time=[t0..t1])")
    if parameters.get("_parts", "all") not in RGBD_PARTS:
        raise SelectorError(f"_parts={parameters['_parts']}: expected one of {', '.join(RGBD_PARTS)} "
                            "(RGB-D observations: colour image only, depth image only, or both)")
    bad = [c for c in parameters["_classes"].split(",") if c not in KNOWN_CLASSES] if "_classes" in parameters else []
    if bad:
        raise SelectorError(f"_classes={parameters['_classes']}: unknown object class(es) {', '.join(map(repr, bad))}; "
                            f"known: shared.vocabulary.KNOWN_CLASSES, e.g. {', '.join(KNOWN_CLASSES[:4])}")
    if "_time" in parameters:
        try:
            return parse_time_range(parameters["_time"], now)
        except ValueError as e:
            raise SelectorError(f"_time={parameters['_time']}: {e}") from None
    return None


class LivePublisher:
    """Declared publishers for the live stream, pose and scene (the agent's Publisher seam)."""

    def __init__(self, session: zenoh.Session, robot: str, scenes: list[str] | None = None):
        self.session = session
        self.robot = check_chunk(robot, "robot name")
        self._lock = threading.Lock()
        self._pubs: dict[tuple[str, str], zenoh.Publisher] = {}
        self._listeners: dict[tuple[str, str], object] = {}
        self._matching: dict[tuple[str, str], bool] = {}
        self.sent_bytes: dict[str, int] = defaultdict(int)
        self.sent_frames: dict[str, int] = defaultdict(int)
        for scene in list(scenes or SCENE_LABELS) + [UNLABELLED]:
            for sensor in SENSORS:
                self._declare(scene, sensor)
        self._pose = session.declare_publisher(robot_key(robot, "pose"), encoding=encoding(PoseMsg.SCHEMA))
        self._scene = session.declare_publisher(robot_key(robot, "scene"), encoding=encoding(SceneMsg.SCHEMA))

    def _declare(self, scene: str, sensor: str) -> None:
        key = (scene, sensor)
        if key in self._pubs:
            return
        pub = self.session.declare_publisher(live_key(self.robot, scene, sensor), encoding=encoding(SCHEMA_OF[sensor]),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._pubs[key] = pub

        def changed(status, key=key):
            self._matching[key] = bool(status.matching)  # MatchingStatus itself is always truthy

        self._listeners[key] = pub.declare_matching_listener(changed)
        self._matching[key] = bool(pub.matching_status.matching)

    def wants(self, scene: str, sensor: str) -> bool:
        key = (scene, sensor)
        if key not in self._pubs:
            with self._lock:
                try:
                    self._declare(scene, sensor)
                except KeyError_:
                    return False
        return self._matching.get(key, False)

    def observation(self, scene: str, sensor: str, msg: Message, payload: bytes) -> None:
        if not self.wants(scene, sensor):
            return
        att = msgpack.packb({"stamp": float(getattr(msg, "stamp", 0.0)), "seq": int(getattr(msg, "seq", 0))})
        self._pubs[(scene, sensor)].put(payload, attachment=att)
        k = live_key(self.robot, scene, sensor)
        self.sent_bytes[k] += len(payload)
        self.sent_frames[k] += 1

    def pose(self, msg: PoseMsg) -> None:
        self._pose.put(encode(msg))

    def scene(self, msg: SceneMsg) -> None:
        self._scene.put(encode(msg))

    def close(self) -> None:
        for lst in self._listeners.values():
            try:
                lst.undeclare()
            except Exception:
                pass
        for p in [*self._pubs.values(), self._pose, self._scene]:
            try:
                p.undeclare()
            except Exception:
                pass


class PayloadCache:
    """Encoded payloads of recently served observations, least recently used out first (stored
    observations never change, so a hit is always right); ``max_bytes=0`` disables it."""

    def __init__(self, max_bytes: int):
        from collections import OrderedDict

        self.max_bytes = max_bytes
        self._items: "OrderedDict[str, bytes]" = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: str) -> bytes | None:
        with self._lock:
            v = self._items.get(key)
            if v is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return v

    def put(self, key: str, value: bytes) -> None:
        if len(value) > self.max_bytes:
            return
        with self._lock:
            if key in self._items:
                return
            self._items[key] = value
            self._bytes += len(value)
            while self._bytes > self.max_bytes:
                _, old = self._items.popitem(last=False)
                self._bytes -= len(old)


class StoreQueryable:
    """``robots/<robot>/obs/**``: the stored observations whose keys intersect the get's key expression."""

    def __init__(self, session: zenoh.Session, store: ObservationStore, robot: str, workers: int = 2,
                 cache_bytes: int = 256 * 2**20, places: PlaceIndex | None = None):
        self.store = store
        self.robot = robot
        self.places = places
        self.cache = PayloadCache(cache_bytes)
        self._digests: "OrderedDict[str, str]" = OrderedDict()  # key → whole payload's digest (bounded)
        self._digest_lock = threading.Lock()
        self._place_bytes: tuple[object, bytes] | None = None  # (the map, its wire form)
        self._inbox: queue.Queue = queue.Queue()
        self.served = 0
        self.errors = 0
        # each query is queued with the answer of the queryable that received it (a get such as
        # robots/<r>/** reaches both); the place map is answered on the same threads, never in the callback
        self._queryable = session.declare_queryable(obs_queryable(robot), lambda q: self._inbox.put((self.answer, q)))
        self._places_queryable = (session.declare_queryable(places_key(robot),
                                                            lambda q: self._inbox.put((self._answer_places, q)))
                                  if places is not None else None)
        self._shows_queryable = (session.declare_queryable(shows_queryable(robot),
                                                           lambda q: self._inbox.put((self.answer_shows, q)))
                                 if places is not None else None)
        self._poses_queryable = session.declare_queryable(poses_tree(robot),
                                                          lambda q: self._inbox.put((self._answer_poses, q)))
        self._threads = [threading.Thread(target=self._work, name=f"obs-query-{i}", daemon=True) for i in range(workers)]
        for t in self._threads:
            t.start()

    def _work(self) -> None:
        while True:
            item = self._inbox.get()
            if item is None:
                return
            answer, q = item
            try:
                answer(q)
            except Exception as e:  # never die on one query
                log.exception("query %s failed", q.selector)
                try:
                    q.reply_err(encode(ErrorMsg(code="internal", message=f"{type(e).__name__}: {e}")),
                                encoding=encoding(ErrorMsg.SCHEMA))
                except Exception:
                    pass
            finally:
                q.drop()

    def _digest(self, key: str, payload: bytes) -> str:
        with self._digest_lock:
            d = self._digests.get(key)
        if d is None:
            d = observation_digest(payload)
            with self._digest_lock:
                self._digests[key] = d
                while len(self._digests) > 200_000:
                    self._digests.popitem(last=False)
        return d

    def answer(self, q: zenoh.Query) -> int:
        key_expr = str(q.key_expr)
        params = {k: v for k, v in dict(q.parameters).items()}
        try:
            time_range = check_selector(key_expr, params)
        except SelectorError as e:
            self.errors += 1
            log.warning("refusing get %s: %s", q.selector, e)
            q.reply_err(encode(ErrorMsg(code="bad_selector", message=str(e))), encoding=encoding(ErrorMsg.SCHEMA))
            return 0
        if "_classes" in params and "/obs/" in key_expr:
            q.reply_err(encode(ErrorMsg(code="bad_selector", message="_classes selects by what frames show: "
                                        f"robots/{self.robot}/shows/<place>/*/rgbd/**?_classes=a,b, not {key_expr}")),
                        encoding=encoding(ErrorMsg.SCHEMA))
            return 0
        ke = q.key_expr

        def group(robot: str, scene: str, sensor: str) -> int:  # whole (scene, sensor) groups first
            if robot != self.robot:  # a log may hold other robots' observations: not ours to serve
                return 0
            g = obs_selector(robot, scene, sensor)
            return 2 if ke.includes(g) else 1 if ke.intersects(g) else 0

        entries = self.store.select(group, lambda k: ke.intersects(k), time_range)
        replies = [(e.key, e) for e in entries] + self._viewed(ke, time_range, {e.key for e in entries})
        n = self._reply(q, replies, params.get("_parts", "all"))
        viewing = self.places is not None  # frames are served for the places they view: a lost one may view any
        self._reply_lost(q, lambda sensor, scene: ke.intersects(
            obs_selector(self.robot, None if viewing or scene is None else scene, sensor)), time_range)
        return n

    def answer_shows(self, q: zenoh.Query) -> int:
        """``robots/<robot>/shows/<place>/<class>/<sensor>/<seq>``: the stored RGB-D frames taken in
        or viewing the place in which the robot's detector found the class (see ``PlaceIndex``)."""
        if str(q.key_expr).split("/")[2:3] != ["shows"]:
            return 0  # a get of the whole tree (robots/<r>/**) has every frame from the observation queryable
        if str(q.key_expr) == shows_root(self.robot):  # "do you index frames by class?"
            # classes_parameter: a get may ask for the frames showing any of several classes, each once
            # damaged_chunks: what damage cost the log (its observations are listed nowhere): workers say so
            q.reply(shows_root(self.robot), msgpack.packb({"frames": len(self.store.query(lambda k: "/rgbd/" in k)),
                                                           "classes_parameter": True,
                                                           "damaged_chunks": int(self.store.damaged_chunks)}))
            return 0
        params = {k: v for k, v in dict(q.parameters).items()}
        try:
            time_range = check_parameters(params)
        except SelectorError as e:
            self.errors += 1
            log.warning("refusing get %s: %s", q.selector, e)
            q.reply_err(encode(ErrorMsg(code="bad_selector", message=str(e))), encoding=encoding(ErrorMsg.SCHEMA))
            return 0
        ke = q.key_expr
        classes = params["_classes"].split(",") if "_classes" in params else None
        replies = self.places.shown_entries(self.store, self.robot, ke.intersects, time_range, classes)
        n = self._reply(q, replies, params.get("_parts", "all"))
        # what a lost frame showed is not known: it may have shown any class in any place
        self._reply_lost(q, lambda sensor, scene: ke.intersects(shows_selector(self.robot, None, None, sensor)),
                         time_range)
        return n

    def _reply_lost(self, q: zenoh.Query, covers, time_range) -> int:
        """A get that covers observations lost to damage found when the store opened (listed nowhere,
        :class:`~robot_agent.recording.store.LostChunk`) is told so as damage found while serving is:
        a ``damaged`` error per lost observation (one when their number is not known), so that a world
        model built from the rest says it is partial. ``covers(sensor, scene)``: whether the get asks
        for ``sensor`` observations of that place (``None``: any)."""
        n = 0
        for sensor in SENSORS:
            for lost in self.store.lost_for(self.robot, sensor, lambda scene, s=sensor: covers(s, scene), time_range):
                count, text = lost.count(sensor), lost.describe(sensor)
                for i in range(1 if count is None else min(count, MAX_LOST_REPLIES)):
                    which = "some" if count is None else f"{i + 1} of {count}"
                    q.reply_err(encode(ErrorMsg(code="damaged", message=f"lost {sensor} observation {which}: {text}")),
                                encoding=encoding(ErrorMsg.SCHEMA))
                    n += 1
        if n:
            log.warning("get %s covers %d observation(s) lost to damage before the store opened", q.selector, n)
        return n

    def _reply(self, q: zenoh.Query, replies: list[tuple[str, ObsEntry]], part: str) -> int:
        n = 0
        for key, e in replies:
            try:
                payload = self.cache.get(e.key)
                if payload is None:
                    payload = self.store.payload(e)
                    self.cache.put(e.key, payload)
                digest = self._digest(e.key, payload)
                if e.sensor == "rgbd" and part != "all":
                    payload = rgbd_part(payload, part)
            except Exception as err:  # a damaged record (or one the transport would drop unseen): say so, go on
                log.warning("cannot serve stored %s: %s", e.key, err)
                code = err.code if isinstance(err, MessageTooLarge) else "damaged"
                q.reply_err(encode(ErrorMsg(code=code, message=f"{e.key}: {err}"[:MAX_STATUS_CHARS])),
                            encoding=encoding(ErrorMsg.SCHEMA))
                continue
            # the digest is the whole stored observation's, also in a partial reply
            q.reply(key, payload, encoding=encoding(SCHEMA_OF[e.sensor]),
                    attachment=msgpack.packb({"stamp": e.stamp, "seq": e.seq, "digest": digest}),
                    congestion_control=zenoh.CongestionControl.BLOCK)
            n += 1
        self.served += n
        log.debug("get %s: %d observations", q.selector, n)
        return n

    def _viewed(self, ke: zenoh.KeyExpr, time_range, served: set[str]) -> list[tuple[str, ObsEntry]]:
        if self.places is None:
            return []
        return self.places.viewed_entries(self.store, self.robot, ke.intersects, time_range, served)

    def _answer_places(self, q: zenoh.Query) -> None:
        place_map = self.places.place_map()
        with self._digest_lock:  # the map's bytes, kept while the map is the same (compressing costs tens of ms)
            cached = self._place_bytes
        if cached is None or cached[0] is not place_map:
            cached = (place_map, place_map.to_bytes())
            with self._digest_lock:
                self._place_bytes = cached
        q.reply(places_key(self.robot), cached[1], encoding=zenoh.Encoding(PLACE_MAP_ENCODING))

    def _answer_poses(self, q: zenoh.Query) -> None:
        """``robots/<robot>/map/poses/<sensor>``: the newest pose revision of each asked-for sensor
        (none before the robot's pose graph was first solved)."""
        if str(q.key_expr).split("/")[2:4] != ["map", "poses"]:
            return  # a get of the whole tree (robots/<r>/**) is answered with the observations themselves
        for sensor in SENSORS:
            rev = self.store.revisions.latest(sensor)
            if rev is not None and q.key_expr.intersects(poses_key(self.robot, sensor)):
                q.reply(poses_key(self.robot, sensor), rev.to_bytes(), encoding=zenoh.Encoding(POSE_REVISION_ENCODING))

    def close(self) -> None:
        for queryable in (self._queryable, self._places_queryable, self._shows_queryable, self._poses_queryable):
            try:
                if queryable is not None:
                    queryable.undeclare()
            except Exception:
                pass
        for _ in self._threads:
            self._inbox.put(None)
        for t in self._threads:
            t.join(5)


class CommandService:
    """``robots/<robot>/cmd`` → executor; its statuses → ``robots/<robot>/status``."""

    def __init__(self, session: zenoh.Session, robot: str, executor_factory):
        self.robot = robot
        self._status = session.declare_publisher(robot_key(robot, "status"), encoding=encoding(Status.SCHEMA),
                                                 congestion_control=zenoh.CongestionControl.BLOCK,
                                                 reliability=zenoh.Reliability.RELIABLE)
        self.executor = executor_factory(self.publish_status)
        self.rejected = 0
        self._sub = session.declare_subscriber(robot_key(robot, "cmd"), self._on_cmd)

    def publish_status(self, st: Status) -> None:
        self._status.put(encode(st))

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        # runs in a zenoh callback: decode (cheap) and hand over, never block here
        try:
            cmd = decode(sample.payload.to_bytes(), Command)
        except DecodeError as e:
            self.rejected += 1
            log.warning("ignoring a bad command on %s: %s", sample.key_expr, e)
            threading.Thread(target=self.publish_status, daemon=True,
                             args=(Status(robot=self.robot, command_id="?", state="failed",
                                          message=f"bad command: {e}", stamp=time.time()),)).start()
            return
        log.info("command %s: %s %s", cmd.id, cmd.action, cmd.target.id if cmd.target else "")
        self.executor.submit(cmd)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self.executor.close()
        try:
            self._status.undeclare()
        except Exception:
            pass


class RobotService:
    """All of the robot's declarations on one session; ``with`` closes them in order.

    ``publisher``: live publishers already declared on ``session`` (for an agent built before the
    service); the service then closes them. Without it, ``live`` declares the service's own.
    ``executor_factory(report)`` builds the command executor; the liveliness token comes last,
    once commands can be received."""

    def __init__(self, session: zenoh.Session, robot: str, store: ObservationStore, scenes: list[str] | None = None,
                 executor_factory=None, live: bool = True, query_workers: int = 2, cache_bytes: int = 256 * 2**20,
                 publisher: LivePublisher | None = None, place_cuts: bool = False):
        self.session = session
        self.robot = check_chunk(robot, "robot name")
        self.publisher = publisher if publisher is not None else LivePublisher(session, robot, scenes) if live else None
        # free space is split into rooms where it narrows, each named by the plurality of its poses' labels,
        # cut further at the doorway passed before a label change (else at the change) only where the parts'
        # labels agree within themselves; place_cuts: exactly where the stored labels change (exact labels,
        # shared/places.py)
        self.places = PlaceIndex(builder=PlaceMapBuilder(cuts=True, doors=not place_cuts,
                                                         rooms=not place_cuts)).attach(store)
        self.queryable = StoreQueryable(session, store, robot, workers=query_workers, cache_bytes=cache_bytes,
                                        places=self.places)
        self.commands = CommandService(session, robot, executor_factory) if executor_factory else None
        self._revision_pubs = {s: session.declare_publisher(poses_key(robot, s), encoding=zenoh.Encoding(POSE_REVISION_ENCODING),
                                                            congestion_control=zenoh.CongestionControl.BLOCK)
                               for s in SENSORS}
        store.revisions.robot = self.robot
        store.revisions.listeners.append(self._put_revision)
        self._store = store
        self._token = session.liveliness().declare_token(robot_key(robot, "alive"))

    def _put_revision(self, rev: PoseRevision) -> None:
        """Every new pose revision is also put on ``robots/<robot>/map/poses/<sensor>`` (subscribers hear of it)."""
        self._revision_pubs[rev.sensor].put(rev.to_bytes())

    def close(self) -> None:
        try:
            self._token.undeclare()
        except Exception:
            pass
        try:
            self._store.revisions.listeners.remove(self._put_revision)
        except ValueError:
            pass
        for p in self._revision_pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        if self.commands:
            self.commands.close()
        self.queryable.close()
        if self.publisher:
            self.publisher.close()

    def __enter__(self) -> "RobotService":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- client side (tests, benchmarks, ``robot-agent get``) ------------------------------
class FetchError(CodedError):
    """Observations could not be fetched; ``code`` says why (``bad_selector``, ``unknown_robot``, ``timeout``)."""


def robot_alive(session: zenoh.Session, robot: str, timeout: float = 2.0) -> bool:
    return any(r.ok is not None for r in session.liveliness().get(robot_key(robot, "alive"), timeout=timeout))


def fetch(session: zenoh.Session, selector: str, timeout: float = 30.0, check_robot: bool = True,
          on_reply=None) -> dict:
    """Get stored observations by selector, streaming (consolidation NONE).

    Returns ``{"samples": [(key, payload)], "errors": [ErrorMsg], "first_reply_s", "seconds", "bytes"}``;
    raises :class:`FetchError` ``unknown_robot`` when the robot in the selector has no liveliness token.
    """
    ke = selector.split("?", 1)[0]
    parts = ke.split("/")
    if len(parts) < 3 or parts[0] != "robots" or parts[2] != "obs":
        raise FetchError("bad_selector", f"{selector!r} is not an observation selector robots/<robot>/obs/...")
    if check_robot and "*" not in parts[1] and not robot_alive(session, parts[1]):
        raise FetchError("unknown_robot", f"unknown robot {parts[1]!r}: no liveliness token "
                         f"{robot_key(parts[1], 'alive')} (is its agent running and connected?)")
    inbox: queue.Queue = queue.Queue()
    t0 = time.perf_counter()
    session.get(selector, zenoh.handlers.Callback(inbox.put, lambda: inbox.put(None)),
                consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout)
    out = {"samples": [], "errors": [], "first_reply_s": math.nan, "seconds": 0.0, "bytes": 0}
    deadline = time.monotonic() + timeout + 5.0
    while True:
        try:
            r = inbox.get(timeout=max(0.05, deadline - time.monotonic()))
        except queue.Empty:
            raise FetchError("timeout", f"no end of replies to {selector!r} within {timeout:.0f} s") from None
        if r is None:
            break
        if math.isnan(out["first_reply_s"]):
            out["first_reply_s"] = time.perf_counter() - t0
        if r.ok is None:
            raw = r.err.payload.to_bytes()
            try:
                out["errors"].append(decode(raw, ErrorMsg))
            except DecodeError:
                out["errors"].append(ErrorMsg(code="error", message=raw[:300].decode("utf-8", "replace")))
            continue
        payload = r.ok.payload.to_bytes()
        out["bytes"] += len(payload)
        item = (str(r.ok.key_expr), payload)
        if on_reply is not None:
            on_reply(item)
        else:
            out["samples"].append(item)
    out["seconds"] = time.perf_counter() - t0
    return out
