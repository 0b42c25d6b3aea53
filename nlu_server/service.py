"""Zenoh wiring of the NLU service (the paper's Fig. 2, base-station side).

Declares the queryable ``nlu/<name>/instruct`` and the liveliness token ``nlu/<name>/alive``.
A query carries a :class:`shared.messages.InstructRequest`; the zenoh callback only puts it
on a queue, a dispatcher hands it to a thread pool (:class:`shared.service_loop.QueryLoop`,
which refuses what is beyond ``threads + max_queued`` as ``overloaded``), and each
instruction runs on its own thread (:class:`nlu_server.instruction.InstructionPipeline`):
parse → scene DCG → perception DCG → the robot must be alive (``robots/<robot>/alive``) → Υ*
from the perception workers (:func:`perception_worker.coordinator.request_world_model`, z*
and P* by mode) → grounding DCG → the :class:`shared.messages.Command` on
``robots/<robot>/cmd`` (unless ``dry_run``) → the :class:`shared.messages.InstructResult` as
the reply. A slow perception request holds one pool thread, never another instruction's parse.

Every failure is a ``reply_err`` with a :class:`shared.messages.ErrorMsg` whose ``code`` is
one of ``bad_request``, ``parse_error``, ``robot_absent``, ``no_worker``, ``perception_timeout``,
``perception_failed``, ``store_unreachable``, ``identity_mismatch``, ``partial`` (the world model lacks
frames the store had: never "no match" from it unless the request says ``allow_partial``),
``depth_scale_suspect`` (the workers' objects measure consistently 0.2x or 5x their classes' size: the robot's
depth scale is wrong), ``overloaded``, ``internal``; each comes within the request's
``timeout_s`` (plus the robot check), and the service keeps serving. An instruction that is
understood but matches no object is a normal reply with ``ok=False`` and ``no_match``.
"""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from nlu_server.instruction import InstructionFailed, InstructionPipeline
from nlu_server.nlu import MODELS_DIR, NLU
from nlu_server.places import MapPlaces
from nlu_server.workers import DeploymentClasses
from perception_worker.coordinator import PLACE_MAP_TIMEOUT_S, PerceptionError, fetch_place_map, request_world_model
from shared.geometry import Pose2D
from shared.identity import ForgedName, sender
from shared.keyspace import NLU as NLU_ROOT
from shared.keyspace import (
    ROBOTS,
    check_chunk,
    instruct_key,
    log_lines_key,
    nlu_alive_key,
    nlu_world_key,
    parse_alive_key,
    robot_key,
    robot_selector,
)
from shared.log_lines import LogLines
from shared.messages import (
    ENCODING,
    DecodeError,
    InstructRequest,
    InstructResult,
    PoseMsg,
    WorldModelMsg,
    check_pose,
    decode,
    encode,
)
from shared.service_loop import QueryLoop, reply_error, serve_until
from shared.world import WorldModel
from shared.zenoh_config import RouterCheck

log = logging.getLogger("cnlu.nlu")

PERCEPTION_CODES = {"no_worker": "no_worker", "unknown_robot": "robot_absent", "timeout": "perception_timeout",
                    "gone": "perception_failed", "no_reply": "perception_failed",
                    "identity_mismatch": "identity_mismatch", "store_unreachable": "store_unreachable"}


class ServiceSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = "nlu1"
    models_dir: Path = MODELS_DIR
    threads: int = Field(8, ge=1, le=64, description="instructions served at once")
    max_queued: int = Field(64, ge=1, description="instructions waiting beyond that are refused (overloaded)")
    robot_timeout_s: float = Field(1.0, gt=0, description="wait this long for a robot's liveliness token")
    workers: list[str] | None = Field(None, description="perception workers to use (default: every alive one)")


class NLUService:
    def __init__(self, session: zenoh.Session, settings: ServiceSettings, nlu: NLU | None = None):
        self.session = session
        self.s = settings
        self.pipeline = InstructionPipeline(nlu or NLU.load(settings.models_dir))
        self._loop = QueryLoop(session, instruct_key(settings.name), self._serve, threads=settings.threads,
                               name="instruct", max_pending=settings.threads + settings.max_queued,
                               on_busy=self._refuse, alive_key=nlu_alive_key(settings.name))
        self.deployment = DeploymentClasses(session, settings.workers)  # what the workers announce they see
        self.router = RouterCheck(session)  # a stale session is told apart from an absent robot
        self._robots: set[str] = set()
        self._poses: dict[str, Pose2D] = {}
        self._lock = threading.Lock()
        self.served = self.failed = self.forged = 0

    # -- lifetime ------------------------------------------------------------------------
    def __enter__(self) -> "NLUService":
        self._alive_sub = self.session.liveliness().declare_subscriber(robot_selector("alive"), self._on_alive,
                                                                       history=True)
        self._pose_sub = self.session.declare_subscriber(robot_selector("pose"), self._on_pose)
        self._log_lines = LogLines(self.session, log_lines_key(NLU_ROOT, self.s.name)).__enter__()  # review
        self._loop.start()
        log.info("NLU service %s serving %s", self.s.name, instruct_key(self.s.name))
        return self

    def __exit__(self, *exc) -> None:
        self._loop.close()
        self._log_lines.__exit__()
        self._pose_sub.undeclare()
        self._alive_sub.undeclare()

    # -- callbacks: only bookkeeping, never blocking ---------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        robot = parse_alive_key(sample.key_expr)
        if robot is not None:
            with self._lock:
                (self._robots.add if sample.kind == zenoh.SampleKind.PUT else self._robots.discard)(robot)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            m = decode(sample.payload.to_bytes(), PoseMsg)
        except DecodeError as e:
            log.debug("ignoring a bad pose on %s: %s", sample.key_expr, e)
            return
        try:  # whose pose: the key's robot (the ACL guards the key), and the payload must agree
            robot = sender(sample.key_expr, ROBOTS, m.robot, "pose")
        except ForgedName:
            self.forged += 1
            return
        try:
            check_pose(m.pose)
        except ValueError as e:  # never ground from a pose that cannot be true
            log.warning("ignoring the pose of %s: %s", robot, e)
            return
        with self._lock:
            self._poses[robot] = Pose2D(*m.pose)

    def pose_of(self, robot: str) -> Pose2D | None:
        """The robot's last pose as published on ``robots/<robot>/pose`` (None: none heard)."""
        with self._lock:
            return self._poses.get(robot)

    # -- one instruction -----------------------------------------------------------------
    def _refuse(self, query: zenoh.Query) -> None:
        reply_error(query, "overloaded", f"NLU service {self.s.name} is overloaded; try again")

    def _serve(self, query: zenoh.Query) -> None:
        try:
            req = self._request(query)
            res = self.handle(req)
            query.reply(instruct_key(self.s.name), encode(res),
                        encoding=zenoh.Encoding(f"{ENCODING};{InstructResult.SCHEMA}"))
            self.served += 1
        except InstructionFailed as e:
            self.failed += 1
            log.warning("instruction failed (%s): %s", e.code, e)
            reply_error(query, e.code, str(e))
        except Exception as e:  # never let one instruction take the service down
            self.failed += 1
            log.exception("instruction failed")
            reply_error(query, "internal", f"{type(e).__name__}: {e}")

    @staticmethod
    def _request(query: zenoh.Query) -> InstructRequest:
        if query.payload is None:
            raise InstructionFailed("bad_request", "an instruction needs a cnlu.InstructRequest/1 payload")
        try:
            req = decode(query.payload.to_bytes(), InstructRequest)
            check_chunk(req.robot, "robot name")
            return req
        except (DecodeError, ValueError) as e:
            raise InstructionFailed("bad_request", f"cannot decode the instruction: {e}") from None

    def robot_alive(self, robot: str) -> bool:
        with self._lock:
            if robot in self._robots:
                return True
        replies = self.session.liveliness().get(robot_key(robot, "alive"), timeout=self.s.robot_timeout_s)
        return any(r.ok is not None for r in replies)

    def _check_robot(self, robot: str) -> None:
        if not self.robot_alive(robot):
            if self.router.stale():  # nothing this session sees is true of the robot
                raise InstructionFailed("connection_lost", "this NLU service's session is linked to its router but "
                                        "the router answers nothing from it any more (not even its ping): a stale "
                                        "session after the router hung or restarted; it is reopened within about "
                                        "20 s, try again then")
            raise InstructionFailed("robot_absent", f"robot {robot!r} is not connected: no liveliness token "
                                    f"{robot_key(robot, 'alive')} within {self.s.robot_timeout_s:.1f} s")

    def perceive(self, robot: str, scenes, classifiers, timeout: float, request_id: str = "") -> WorldModel:
        t0 = time.monotonic()
        try:
            return request_world_model(self.session, robot, scenes, classifiers, timeout, workers=self.s.workers,
                                       request_id=request_id)
        except PerceptionError as e:
            code = PERCEPTION_CODES.get(e.code, "perception_failed")
            waited = time.monotonic() - t0
            if code == "perception_failed" and waited >= 0.95 * timeout:
                # zenoh ends an unanswered query with a bare 'Timeout' error reply: the time ran out
                code = "perception_timeout"
                raise InstructionFailed(code, f"perception did not finish within {timeout:.1f} s ({e})") from None
            raise InstructionFailed(code, f"perception: {e}") from None

    def places_of(self, robot: str, seconds_left: float) -> MapPlaces | None:
        """The robot's map of labelled places from its store, for a place goal's point (None: the
        store serves none, or not in time; the robot then picks the point on its own map)."""
        try:
            m = fetch_place_map(self.session, robot, min(PLACE_MAP_TIMEOUT_S, max(0.2, seconds_left)))
        except Exception as e:  # the command still goes out, without the point
            log.warning("could not fetch the place map of %s: %s", robot, e)
            return None
        return MapPlaces.of(m, robot)

    def handle(self, req: InstructRequest) -> InstructResult:
        """Carry one instruction through and publish its command; raises :class:`InstructionFailed`."""
        pose = self.pose_of(req.robot)
        res, world = self.pipeline.run(req, lambda z, p, left: self.perceive(req.robot, z, p, left),
                                   robot_pose=pose, pose_source="robot" if pose else "default",
                                   check_robot=lambda: self._check_robot(req.robot),
                                   places_of=lambda left: self.places_of(req.robot, left),
                                   visible=self.deployment.visible)
        if world.frames_missing:  # never "no X" (nor "the nearest X") from frames that did not arrive, unless asked
            if not req.allow_partial:
                raise InstructionFailed("partial", f"the world model lacks {world.frames_missing} of the store's frames "
                                        "for this instruction (damaged or unreadable): not answering from a partial "
                                        "model (allow_partial answers from it, saying so)")
            res.frames_missing = world.frames_missing
            res.warnings = list(dict.fromkeys([*res.warnings, *world.warnings]))
        if world.input_codes:  # the worker doubts its input (the robot's depth scale): no confident answer from it
            said = [w for w in world.warnings if any(f"[{c}]" in w for c in world.input_codes)]
            raise InstructionFailed(world.input_codes[0], said[0] if said else f"the world model is marked "
                                    f"{', '.join(world.input_codes)}: not answering from it")
        if res.command is not None and not req.dry_run:
            self.session.put(robot_key(req.robot, "cmd"), encode(res.command),
                             encoding=zenoh.Encoding(f"{ENCODING};{res.command.SCHEMA}"),
                             congestion_control=zenoh.CongestionControl.BLOCK)
        try:  # small (tens of objects); nobody listening costs one message to the router
            self.session.put(nlu_world_key(self.s.name, req.robot), encode(world.to_msg(req.robot)),
                             encoding=zenoh.Encoding(f"{ENCODING};{WorldModelMsg.SCHEMA}"),
                             attachment=f"{req.mode}|{res.command.id if res.command else ''}|{req.text}".encode())
        except Exception:
            log.exception("could not publish the world model")
        log.info("%r (%s) → %s in %.3f s, %d objects", req.text[:80], req.mode,
                 _said(res.command) if res.command else f"no match: {res.no_match}", res.timings["total"],
                 res.world_model_size)
        return res


def _said(cmd) -> str:
    """A command in a few words for the log (an object, a place, a plan, stop)."""
    if cmd.action == "plan":
        return "plan: " + " → ".join(s.target.id if s.target else str(s.place) for s in cmd.steps)
    if cmd.action == "stop":
        return "stop"
    return cmd.target.id if cmd.target is not None else f"the {cmd.place} at {cmd.goal}"


def serve(settings: ServiceSettings, connect: str | list[str], stop: threading.Event, ready=None) -> None:
    nlu = NLU.load(settings.models_dir)  # load (and fail on missing models) before connecting
    serve_until(stop, connect, lambda session: NLUService(session, settings, nlu), ready)
