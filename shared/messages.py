"""Message codecs: msgpack maps with a ``schema`` field.

Every message type is a pydantic model with a ``SCHEMA`` id. :func:`encode` turns one into
bytes; :func:`decode` checks the bytes, the schema id and every field, and raises
:class:`DecodeError` with a readable reason for anything malformed. Images travel
compressed: colour as JPEG, depth as 16-bit PNG in millimetres.
"""
from __future__ import annotations

import hashlib
import math
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import msgpack
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from shared.errors import CodedError
from shared.modes import Mode, ModeName
from shared.vocabulary import SCENE_LABELS

ENCODING = "application/msgpack"
# the largest message of any kind (observations, world models, pose revisions, place maps): a 1920x1080
# RGB-D frame of noise is 6.0 MB, 1000 objects seen 300 times each 1.7 MB (docs/architecture.md, "Bounds").
# The sessions and routers drop anything larger at the transport (shared/zenoh_config.py, LINK_MESSAGE_BYTES).
MAX_MESSAGE_BYTES = 16 * 1024 * 1024

# ---- limits: every field a request or command carries is bounded (docs/architecture.md, "Bounds").
# A message beyond them fails to decode, so a service refuses it (``bad_request``) before any work.
MAX_REQUEST_BYTES = 64 * 1024  # a whole request or command (InstructRequest, BuildRequest, Command)
MAX_NAME_CHARS = 64            # robot, worker and service names (one key chunk, shared/keyspace.py)
MAX_ID_CHARS = 64              # command, request and object ids
MAX_TEXT_CHARS = 2000          # an instruction's text
MAX_LABEL_CHARS = 64           # a class, colour, scene or classifier name
MAX_SCENES = 16                # z*: scene labels in one request (deduplicated; the labels are the known ones)
MAX_CLASSIFIERS = 128          # P*: classifier names in one request (deduplicated)
MAX_PLAN_STEPS = 16            # steps of one plan command
MAX_STATUS_CHARS = 2000        # a status's message


class DecodeError(ValueError):
    """A payload is not a valid message of the expected schema."""


class MessageTooLarge(CodedError):
    """A message that would exceed its type's ``MAX_BYTES``: refused before it is sent (the transport
    would drop it, shared/zenoh_config.py ``LINK_MESSAGE_BYTES``, and the receiver never know)."""

    def __init__(self, message: str):
        super().__init__("too_large", message)

    def __reduce__(self):
        return type(self), (self.message,)


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid")
    SCHEMA: ClassVar[str] = ""
    MAX_BYTES: ClassVar[int] = MAX_MESSAGE_BYTES  # a payload longer than this is refused before it is unpacked


Name = Annotated[str, Field(max_length=MAX_NAME_CHARS)]
Id = Annotated[str, Field(max_length=MAX_ID_CHARS)]
Label = Annotated[str, Field(max_length=MAX_LABEL_CHARS)]


def _unique(v: list[str] | None) -> list[str] | None:
    """A list of names without repeats, in first-seen order (``["hallway"] * 1000`` is one label)."""
    return None if v is None else list(dict.fromkeys(v))


def _known_place(v: str | None) -> str | None:
    if v is not None and v not in SCENE_LABELS:
        raise ValueError(f"unknown place {v[:40]!r}; expected one of {', '.join(SCENE_LABELS)}")
    return v


Vec3 = list[float]


class DepthSensor(BaseModel):
    """What a real depth camera can measure, carried with its frames so that the perception
    stages treat its depth as such (a simulated camera sends none: its depth is exact)."""

    model_config = ConfigDict(extra="forbid")
    name: str = ""
    min_range: float = Field(0.0, ge=0, description="readings nearer than this are not trusted (m)")
    max_range: float = Field(gt=0, description="readings farther than this are not trusted (m)")
    flying_pixels: bool = Field(True, description="depth edges carry readings between the near and far surface")


class RGBD(Message):
    SCHEMA: ClassVar[str] = "cnlu.RGBD/1"
    robot: str
    seq: int = Field(ge=0)
    stamp: float
    scene: str
    pose: list[float] = Field(min_length=3, max_length=3, description="robot pose estimate (x, y, yaw), map frame")
    intrinsics: list[float] = Field(min_length=6, max_length=6, description="width, height, fx, fy, cx, cy")
    extrinsics: list[float] = Field(min_length=16, max_length=16, description="camera-to-base 4x4, row-major")
    color_jpeg: bytes
    depth_png: bytes
    depth_scale: float = 0.001
    shows: dict[str, float] | None = Field(None, description="the object classes the robot's detector found in the "
                                           "frame, each with its best score (None: the robot did not label the frame)")
    depth_sensor: DepthSensor | None = Field(None, description="the real depth camera's range and artefacts "
                                             "(None: a simulated camera, exact depth)",
                                             json_schema_extra={"omit_none": True})


class Scan(Message):
    SCHEMA: ClassVar[str] = "cnlu.Scan/1"
    robot: str
    seq: int = Field(ge=0)
    stamp: float
    scene: str
    pose: list[float] = Field(min_length=3, max_length=3)
    angle_min: float
    angle_increment: float
    range_max: float
    ranges: bytes = Field(description="float32 little-endian ranges; inf/0 = no return")


class Odom(Message):
    SCHEMA: ClassVar[str] = "cnlu.Odom/1"
    robot: str
    seq: int = Field(ge=0)
    stamp: float
    scene: str
    odom: list[float] = Field(min_length=3, max_length=3, description="wheel-odometry pose (x, y, yaw)")
    pose: list[float] = Field(min_length=3, max_length=3, description="localised pose (x, y, yaw), map frame")


class PoseMsg(Message):
    SCHEMA: ClassVar[str] = "cnlu.Pose/1"
    robot: str
    stamp: float
    pose: list[float] = Field(min_length=3, max_length=3)
    frame: str = "map"


class SceneMsg(Message):
    SCHEMA: ClassVar[str] = "cnlu.Scene/1"
    robot: str
    stamp: float
    scene: str
    confidence: float = 1.0


class Target(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: Id
    cls: Label
    color: Label | None = None
    center: list[float] = Field(min_length=3, max_length=3)
    scene: Label | None = None


MOTION_MAX_M = 5.0  # one egocentric move at most (issue 27); longer: name a place or an object
MOTION_MAX_DEG = 360.0  # one turn at most


def motion_words(action: str, distance_m: float | None = None, angle_deg: float | None = None) -> str:
    """A motion in words: 'move forward 2.00 m', 'turn left 90 degrees'."""
    if action == "move":
        d = float(distance_m or 0.0)
        return f"move {'forward' if d > 0 else 'back'} {abs(d):.2f} m"
    a = float(angle_deg or 0.0)
    return f"turn {'left' if a > 0 else 'right'} {abs(a):.0f} degrees"


class PlanStep(BaseModel):
    """One step of a ``plan`` command: drive to an object (``target``) or to a place (``place``,
    with ``goal`` = a reachable free point inside it, map frame, when the sender knows one)."""

    model_config = ConfigDict(extra="forbid")
    action: Literal["navigate", "move", "turn"] = "navigate"
    target: Target | None = None
    place: str | None = None
    goal: list[float] | None = Field(None, min_length=2, max_length=2)
    distance_m: float | None = Field(None, description="action 'move': metres ahead (negative: backwards)")
    angle_deg: float | None = Field(None, description="action 'turn': degrees, positive = left (counter-clockwise)")

    _place = field_validator("place")(_known_place)


class Command(Message):
    SCHEMA: ClassVar[str] = "cnlu.Command/1"
    MAX_BYTES: ClassVar[int] = MAX_REQUEST_BYTES
    id: Id
    robot: Name
    action: Literal["navigate", "stop", "plan", "move", "turn"] = "navigate"
    target: Target | None = None
    stamp: float = 0.0
    place: str | None = Field(None, description="navigate to a place (scene label) instead of an object")
    goal: list[float] | None = Field(None, min_length=2, max_length=2,
                                     description="the place's reachable free point (x, y), map frame")
    steps: list[PlanStep] | None = Field(None, max_length=MAX_PLAN_STEPS,
                                         description="action 'plan': the steps, executed in order")
    # egocentric motions (issue 27): the executor bounds them again (robot_agent/executor.py)
    distance_m: float | None = Field(None, description="action 'move': metres ahead (negative: backwards)")
    angle_deg: float | None = Field(None, description="action 'turn': degrees, positive = left (counter-clockwise)")
    speed: float | None = Field(None, gt=0, le=1, description="fraction of the cruise speed ('slowly'); None = cruise")

    _place = field_validator("place")(_known_place)


class Status(Message):
    SCHEMA: ClassVar[str] = "cnlu.Status/1"
    robot: Name
    command_id: Id
    state: Literal["accepted", "moving", "arrived", "failed", "cancelled"]
    progress: float = 0.0
    pose: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3)
    message: str = Field("", max_length=MAX_STATUS_CHARS)
    stamp: float = 0.0


class WorldObjectMsg(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: str
    cls: str
    color: str | None = None
    center: list[float] = Field(min_length=3, max_length=3)
    size: list[float] | None = None
    yaw: float | None = None
    score: float = 1.0
    scene: str | None = None
    observations: list[int] = []
    scene_confidence: float | None = None
    weak: bool = False  # rests only on detections placed beyond the depth range (confirmed by several frames)


class BuildRequest(Message):
    SCHEMA: ClassVar[str] = "cnlu.BuildRequest/1"
    MAX_BYTES: ClassVar[int] = MAX_REQUEST_BYTES
    robot: Name
    scenes: list[Label] | None = Field(None, max_length=MAX_SCENES, description="z*, each label once")
    classifiers: list[Label] | None = Field(None, max_length=MAX_CLASSIFIERS, description="P*, each once")
    request_id: Id = ""
    shard: list[int] | None = Field(None, min_length=2, max_length=2,
                                    description="[index, count]: process seq % count == index only")
    timeout_s: float = Field(30.0, gt=0, le=600, description="bound on the build (fetch and perception)")

    _unique = field_validator("scenes", "classifiers")(_unique)


class WorldModelMsg(Message):
    SCHEMA: ClassVar[str] = "cnlu.WorldModel/1"
    robot: str
    objects: list[WorldObjectMsg]
    robot_pose: list[float] = Field(min_length=3, max_length=3)
    scenes: list[str] | None = None
    classifiers: list[str] | None = None
    frames: int = 0
    bytes_fetched: int = 0
    timings: dict[str, float] = {}
    detections_before_fusion: int = 0
    detections_after_fusion: int = 0
    worker: str = ""
    missing_classes: list[str] = Field(default_factory=list, description="asked-for classes the worker's detector "
                                       "cannot report (a COCO detector has no cone): absent, not unseen")
    warnings: list[str] = Field(default_factory=list, description="sentences for the user, e.g. why classes are missing")
    frames_missing: int = Field(0, ge=0, description="frames the store had for the request that the model is not "
                                "built from (damaged, unreadable, refused): > 0 is a partial model (issue 29)")
    input_codes: list[Label] = Field(default_factory=list, max_length=8, description="why the model may not be the "
                                     "room, one code each: depth_scale_suspect (its objects consistently 0.2x or 5x "
                                     "their classes' size: the robot's depth scale is wrong); the NLU refuses with it")


MAX_POSE_M = 1e5  # a map-frame coordinate beyond 100 km is not a robot's pose


def check_pose(v) -> list[float]:
    """``v`` as an (x, y, yaw) pose, or ``ValueError``: finite, within ``MAX_POSE_M`` of the
    map origin (a NaN or a 1e308 would be grounded as if valid)."""
    if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
        raise ValueError(f"the pose {list(v)} is not finite")
    if abs(v[0]) > MAX_POSE_M or abs(v[1]) > MAX_POSE_M:
        raise ValueError(f"the pose {list(v)} is more than {MAX_POSE_M:g} m from the map origin")
    return [float(x) for x in v]


class InstructRequest(Message):
    SCHEMA: ClassVar[str] = "cnlu.InstructRequest/1"
    MAX_BYTES: ClassVar[int] = MAX_REQUEST_BYTES
    text: str = Field(max_length=MAX_TEXT_CHARS)
    robot: Name
    mode: ModeName = Mode.OF_AP.value
    dry_run: bool = False
    timeout_s: float = Field(30.0, gt=0, le=600, description="bound on the whole instruction (perception included)")
    robot_pose: list[float] | None = Field(None, min_length=3, max_length=3,
                                           description="ground relative to this map-frame pose instead of the robot's current one")
    allow_partial: bool = Field(False, description="answer from a partial world model (frames missing), saying so; "
                                "without it such an instruction fails with the code 'partial'")

    @field_validator("robot_pose")
    @classmethod
    def _sane_pose(cls, v: list[float] | None) -> list[float] | None:
        return None if v is None else check_pose(v)


class InstructResult(Message):
    SCHEMA: ClassVar[str] = "cnlu.InstructResult/1"
    text: str
    robot: str
    mode: str
    ok: bool
    scenes: list[str] = []
    classifiers: list[str] = []
    command: Command | None = None
    no_match: str | None = None
    world_model_size: int = 0
    frames: int = 0
    bytes_fetched: int = 0
    timings: dict[str, float] = {}
    parse: str = ""
    robot_pose: list[float] | None = Field(None, description="map-frame pose the grounding was relative to")
    robot_pose_source: str = Field("", description="request | robot | default (map origin = the start pose)")
    missing_classes: list[str] = Field(default_factory=list, description="classes the instruction needs that the "
                                       "perception workers' detector cannot report (from the world model)")
    warnings: list[str] = Field(default_factory=list, description="the world model's warnings, passed on")
    code: str | None = Field(None, description="why there is no command, as a code beside no_match (issue 27): "
                             "unsupported_action, unknown_word, unknown_place, absent_object, ambiguous, "
                             "not_a_command, … (nlu_server/reasons.py)")
    answer: str | None = Field(None, description="a where-question's answer from the world model (no command)")
    notes: list[str] = Field(default_factory=list, description="how the instruction was read: which of several "
                             "objects and why, speed words honoured or ignored")
    frames_missing: int = Field(0, description="frames the world model lacks (only with allow_partial: a partial answer)")


class WorkerInfo(Message):
    """What a perception worker can see, announced on ``perception/<worker>/info``: its detector's
    kind and the classes it reports (:data:`shared.vocabulary.KNOWN_CLASSES` names, after any
    restriction), so that the NLU refuses a class no worker of the deployment sees."""

    SCHEMA: ClassVar[str] = "cnlu.WorkerInfo/1"
    MAX_BYTES: ClassVar[int] = MAX_REQUEST_BYTES
    worker: Name
    detector: Label
    classes: list[Label] = Field(max_length=MAX_CLASSIFIERS)

    _unique = field_validator("classes")(_unique)


class ErrorMsg(Message):
    SCHEMA: ClassVar[str] = "cnlu.Error/1"
    code: str
    message: str


MESSAGE_TYPES: dict[str, type[Message]] = {
    m.SCHEMA: m
    for m in (RGBD, Scan, Odom, PoseMsg, SceneMsg, Command, Status, BuildRequest, WorldModelMsg,
              InstructRequest, InstructResult, WorkerInfo, ErrorMsg)
}

M = TypeVar("M", bound=Message)


RGBD_PARTS = ("all", "color", "depth")


def observation_digest(payload: bytes | bytearray | memoryview) -> str:
    """Fingerprint of a stored observation's whole payload: a changed store entry gets a new
    one, and a partial reply (``_parts=color``) carries its observation's in the attachment."""
    return hashlib.blake2b(bytes(payload), digest_size=12).hexdigest()


def rgbd_part(payload: bytes, part: str) -> bytes:
    """An encoded RGBD payload with only its colour image (``color``: the depth image left empty)
    or only its depth image (``depth``); ``all`` returns it unchanged."""
    if part == "all":
        return payload
    if part not in RGBD_PARTS:
        raise ValueError(f"unknown RGBD part {part!r}; known: {', '.join(RGBD_PARTS)}")
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:
        return payload  # not a message at all: served as stored, for the receiver to report
    if not isinstance(body, dict) or body.get("schema") != RGBD.SCHEMA:
        return payload
    body["depth_png" if part == "color" else "color_jpeg"] = b""
    return msgpack.packb(body, use_bin_type=True)


def encode(msg: Message) -> bytes:
    body = msg.model_dump(mode="python")
    for name, f in type(msg).model_fields.items():  # optional fields added later stay off the wire when unset,
        if body.get(name, 0) is None and (f.json_schema_extra or {}).get("omit_none"):  # so older payloads keep their bytes
            del body[name]
    body["schema"] = msg.SCHEMA
    data = msgpack.packb(body, use_bin_type=True)
    if len(data) > type(msg).MAX_BYTES:
        raise MessageTooLarge(f"a {msg.SCHEMA} message of {len(data)} bytes exceeds its {type(msg).MAX_BYTES}-byte "
                              "limit: not sent")
    return data


def _unpack(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise DecodeError(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) == 0:
        raise DecodeError("empty payload")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit")
    try:
        body = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several unrelated exception types
        raise DecodeError(f"payload is not valid msgpack: {type(e).__name__}: {e}") from None
    if not isinstance(body, dict):
        raise DecodeError(f"payload must be a msgpack map, got {type(body).__name__}")
    return body


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M | Message:
    """Decode and validate a message; ``expected`` restricts the accepted schema (and a payload
    beyond its ``MAX_BYTES`` is refused before it is unpacked)."""
    if expected is not None and isinstance(payload, (bytes, bytearray, memoryview)) and len(payload) > expected.MAX_BYTES:
        raise DecodeError(f"a {expected.SCHEMA} payload of {len(payload)} bytes exceeds its {expected.MAX_BYTES}-byte limit")
    body = _unpack(payload)
    schema = body.pop("schema", None)
    if not isinstance(schema, str):
        raise DecodeError("payload has no 'schema' field")
    cls = MESSAGE_TYPES.get(schema)
    if cls is None:
        raise DecodeError(f"unknown schema {schema!r}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected schema {expected.SCHEMA!r}, got {schema!r}")
    try:
        return cls.model_validate(body)
    except ValidationError as e:
        first = e.errors()[0]
        loc = ".".join(str(x) for x in first["loc"]) or "(message)"
        raise DecodeError(f"invalid {schema} message: {loc}: {first['msg']} ({e.error_count()} problem(s))") from None


def peek_schema(payload: bytes) -> str:
    """The schema id of a payload, without full validation."""
    body = _unpack(payload)
    schema = body.get("schema")
    if not isinstance(schema, str):
        raise DecodeError("payload has no 'schema' field")
    return schema
