"""Observation store: an MCAP log on disk plus an in-memory index of what it holds.

Layout on disk: a log ``run.mcap`` is a series of *segments* ``run.mcap``, ``run-001.mcap``,
``run-002.mcap``, ... Every time a store opens for writing it re-indexes the existing
segments and appends new observations to a **new segment** — an existing file is never
written to again, so a crash, a truncated tail or a damaged file can never lose what it holds.
Records are written unchunked and flushed after each observation: a ``kill -9`` loses at
most the observation being written. Re-indexing reads the segments record by record and
needs neither summary nor footer; it stops at a truncated or damaged tail and says so
(:attr:`ObservationStore.problems`). A file that is not MCAP at all raises :class:`StoreError`
and is left untouched.

The index maps each observation's key ``robots/<robot>/obs/<scene>/<sensor>/<seq>`` to the
file offsets of its records; queries select by a key-expression matcher (the service passes
``zenoh.KeyExpr`` intersection) and by a time range (``_time=[t0..t1]``, see :func:`parse_time_range`).
"""
from __future__ import annotations

import math
import re
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from robot_agent import mcap_schemas as ms
from shared.geometry import Pose2D, wrap_angle
from shared.keyspace import KeyError_, check_chunk, obs_key, scene_chunk
from shared.messages import Message, encode
from shared.vocabulary import SENSORS

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_FOOTER = 0x03, 0x04, 0x05, 0x02
MESSAGE_HEADER = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
MAX_RECORD = 256 * 1024 * 1024


class StoreError(RuntimeError):
    """The log cannot be used (not MCAP, unreadable); nothing was written to it."""


class KeyframePolicy(BaseModel):
    """Store an RGB-D frame when the robot moved ``distance`` m or turned ``angle_deg`` since the last stored one."""

    model_config = ConfigDict(extra="forbid")
    distance: float = Field(0.5, ge=0)
    angle_deg: float = Field(15.0, ge=0)

    def keep(self, last: Pose2D | None, pose: Pose2D) -> bool:
        if last is None:
            return True
        return (math.hypot(pose.x - last.x, pose.y - last.y) >= self.distance
                or abs(math.degrees(wrap_angle(pose.yaw - last.yaw))) >= self.angle_deg)


@dataclass(slots=True)
class ObsEntry:
    key: str
    robot: str
    scene: str
    sensor: str
    seq: int
    stamp: float
    parts: dict[str, tuple[int, int, int]] = field(default_factory=dict)  # stream -> (segment, offset, length)

    @property
    def stored_bytes(self) -> int:
        return sum(p[2] for p in self.parts.values())


@dataclass
class SegmentIndex:
    path: Path
    entries: list[ObsEntry]
    complete: bool  # footer reached
    problem: str | None = None


def segment_paths(base: Path) -> list[Path]:
    """The existing segments of a log, in order."""
    base = Path(base)
    found = [base] if base.exists() else []
    pat = re.compile(re.escape(base.stem) + r"-(\d{3,})" + re.escape(base.suffix) + "$")
    extra = sorted((int(m.group(1)), p) for p in base.parent.glob(f"{base.stem}-*{base.suffix}")
                   if (m := pat.match(p.name)))
    return found + [p for _, p in extra]


def next_segment_path(base: Path) -> Path:
    base = Path(base)
    segs = segment_paths(base)
    if not segs:
        return base
    n = 1
    pat = re.compile(re.escape(base.stem) + r"-(\d{3,})" + re.escape(base.suffix) + "$")
    for p in segs:
        if m := pat.match(p.name):
            n = max(n, int(m.group(1)) + 1)
    return base.with_name(f"{base.stem}-{n:03d}{base.suffix}")


def _str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return buf[pos + 4:pos + 4 + n].decode(), pos + 4 + n


def index_segment(path: Path, seg_no: int) -> SegmentIndex:
    """Read one segment record by record (no summary or footer needed)."""
    path = Path(path)
    entries: list[ObsEntry] = []
    channels: dict[int, tuple[str, str]] = {}  # id -> (stream, scene)
    robots: dict[int, str] = {}
    pending: dict[tuple[str, int], dict[str, tuple[int, int, int]]] = {}
    problem = None
    complete = False
    try:
        f = open(path, "rb")
    except OSError as e:
        raise StoreError(f"cannot read MCAP log {path}: {e}") from None
    with f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if len(head) < len(MAGIC) and MAGIC.startswith(head):
                return SegmentIndex(path, [], False, f"{path.name}: empty or cut before the header (nothing stored)")
            raise StoreError(f"{path} is not an MCAP file (bad magic {head[:8]!r}); it was left untouched — "
                             f"move it away or record to another path")
        pos = len(MAGIC)
        while True:
            hdr = f.read(9)
            if len(hdr) == 0:
                problem = f"{path.name}: ends after {pos} bytes without a footer (truncated, e.g. killed); kept every complete observation"
                break
            if len(hdr) < 9:
                problem = f"{path.name}: truncated record header at byte {pos}"
                break
            op, length = hdr[0], struct.unpack_from("<Q", hdr, 1)[0]
            if length > MAX_RECORD:
                problem = f"{path.name}: damaged record at byte {pos} (length {length}); indexing stopped there"
                break
            body_at = pos + 9
            if op == OP_MESSAGE:
                mh = f.read(MESSAGE_HEADER)
                if len(mh) < MESSAGE_HEADER or length < MESSAGE_HEADER:
                    problem = f"{path.name}: truncated message at byte {pos}"
                    break
                cid, seq, log_time, _ = struct.unpack("<HIQQ", mh)
                dlen = length - MESSAGE_HEADER
                data_at = body_at + MESSAGE_HEADER
                if data_at + dlen > path.stat().st_size:
                    problem = f"{path.name}: the last observation was cut off at byte {pos} (truncated); it is dropped"
                    break
                ch = channels.get(cid)
                if ch is not None and ch[0] in ms.STREAM_SENSOR:
                    stream, scene = ch
                    sensor = ms.STREAM_SENSOR[stream]
                    parts = pending.setdefault((sensor, seq), {})
                    parts[stream] = (seg_no, data_at, dlen)
                    if stream == ms.LAST_STREAM[sensor]:
                        del pending[(sensor, seq)]
                        if all(s in parts for s in ms.SENSOR_STREAMS[sensor]):
                            robot = robots[cid]
                            entries.append(ObsEntry(obs_key(robot, scene, sensor, seq), robot, scene, sensor, seq,
                                                    log_time / 1e9, parts))
            else:
                body = f.read(length)
                if len(body) < length:
                    problem = f"{path.name}: truncated record at byte {pos}"
                    break
                if op == OP_CHANNEL:
                    try:
                        cid, _sid = struct.unpack_from("<HH", body, 0)
                        topic, p = _str(body, 4)
                        meta = _metadata(body, _str(body, p)[1])
                    except Exception:
                        problem = f"{path.name}: damaged channel record at byte {pos}; indexing stopped there"
                        break
                    if "stream" in meta and "scene" in meta and "robot" in meta:
                        try:  # a damaged name would make a key no query can match (or no key at all)
                            scene_chunk(meta["scene"])
                            check_chunk(meta["robot"], "robot name")
                        except KeyError_:
                            problem = (f"{path.name}: damaged channel record at byte {pos} (robot {meta['robot']!r}, "
                                       f"scene {meta['scene']!r}); indexing stopped there")
                            break
                        channels[cid] = (meta["stream"], meta["scene"])
                        robots[cid] = meta["robot"]
                elif op == OP_FOOTER:
                    complete = True
                    break
            pos = body_at + length
            f.seek(pos)
    return SegmentIndex(path, entries, complete, problem)


def _metadata(body: bytes, pos: int) -> dict[str, str]:
    (n,) = struct.unpack_from("<I", body, pos)
    pos += 4
    end = pos + n
    out = {}
    while pos < end:
        k, pos = _str(body, pos)
        v, pos = _str(body, pos)
        out[k] = v
    return out


# ---- time ranges ----------------------------------------------------------------------
_NOW = re.compile(r"^now\(\s*(?:([+-]?\d+(?:\.\d+)?)\s*(ms|s|m|h|d)?)?\s*\)$")
_UNITS = {"ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, None: 1.0}


def _time_value(text: str, now: float) -> float:
    t = text.strip()
    m = _NOW.match(t)
    if m:
        return now + (float(m.group(1)) * _UNITS[m.group(2)] if m.group(1) else 0.0)
    try:
        return float(t)
    except ValueError:
        pass
    try:
        return datetime.fromisoformat(t.replace("Z", "+00:00")).timestamp()
    except ValueError:
        raise ValueError(f"bad time {text!r}: use seconds (stamp), RFC 3339, or now(-5s)") from None


def parse_time_range(text: str, now: float | None = None) -> tuple[float, float]:
    """Zenoh-style ``[t0..t1]`` (inclusive), ``]t0..t1[`` (exclusive ends), open ends allowed
    (``[..t1]``, ``[t0..]``). Times: stamps in seconds, RFC 3339, or ``now(±N[ms|s|m|h|d])``."""
    now = time.time() if now is None else now
    s = text.strip()
    if len(s) < 4 or s[0] not in "[]" or s[-1] not in "[]" or ".." not in s:
        raise ValueError(f"bad _time range {text!r}: expected [t0..t1]")
    lo_txt, hi_txt = s[1:-1].split("..", 1)
    eps = 1e-9
    lo = _time_value(lo_txt, now) if lo_txt.strip() else -math.inf
    hi = _time_value(hi_txt, now) if hi_txt.strip() else math.inf
    if s[0] == "]":
        lo += eps
    if s[-1] == "[":
        hi -= eps
    if lo > hi:
        raise ValueError(f"bad _time range {text!r}: start after end")
    return lo, hi


def glob_matcher(keyexpr: str) -> Callable[[str], bool]:
    """Pure-Python key-expression matcher for ``*`` and ``**`` chunks (no ``$*``), for tools
    and tests; the Zenoh service uses ``zenoh.KeyExpr.intersects`` instead."""
    if "$" in keyexpr or not keyexpr or keyexpr.startswith("/") or keyexpr.endswith("/") or "//" in keyexpr:
        raise ValueError(f"unsupported key expression {keyexpr!r}")
    pat = keyexpr.split("/")

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return lambda key: match(pat, key.split("/"))


# ---- the store --------------------------------------------------------------------------
class ObservationStore:
    """Append-only observation log with an in-memory index (thread-safe)."""

    def __init__(self, path: str | Path, robot: str | None = None, read_only: bool = False):
        self.base = Path(path)
        self.robot = robot
        self.read_only = read_only
        self._lock = threading.RLock()
        self.segments: list[Path] = []
        self.entries: list[ObsEntry] = []
        self.by_key: dict[str, ObsEntry] = {}
        self.groups: dict[tuple[str, str, str], list[ObsEntry]] = {}  # (robot, scene, sensor) -> entries, write order
        self.problems: list[str] = []
        self._readers: dict[int, object] = {}
        self._writer = None
        self._wfile = None
        self._wseg = -1
        self._channels: dict[tuple[str, str], int] = {}
        self._schemas: dict[str, int] = {}
        self._next_seq: dict[str, int] = {s: 0 for s in SENSORS}
        self.listeners: list[Callable[[Message], None]] = []  # called with each appended observation
        self._reindex()

    # -- opening ------------------------------------------------------------------------
    def _reindex(self) -> None:
        if self.base.exists() and self.base.is_dir():
            raise StoreError(f"{self.base} is a directory, expected an .mcap file path")
        for seg_no, p in enumerate(segment_paths(self.base)):
            idx = index_segment(p, seg_no)
            self.segments.append(p)
            if idx.problem:
                self.problems.append(idx.problem)
            for e in idx.entries:
                self._add(e)

    def _add(self, e: ObsEntry) -> None:
        if e.key in self.by_key:  # the same key twice: the later write wins, keep the index unique
            old = self.by_key[e.key]
            self.entries.remove(old)
            self.groups[(old.robot, old.scene, old.sensor)].remove(old)
        self.entries.append(e)
        self.by_key[e.key] = e
        self.groups.setdefault((e.robot, e.scene, e.sensor), []).append(e)
        self._next_seq[e.sensor] = max(self._next_seq.get(e.sensor, 0), e.seq + 1)

    def next_seq(self, sensor: str) -> int:
        with self._lock:
            return self._next_seq[sensor]

    # -- writing ------------------------------------------------------------------------
    def _open_writer(self) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        if self.read_only:
            raise StoreError("store is read-only")
        path = next_segment_path(self.base)
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._wfile = open(path, "xb")  # never overwrite
        except FileExistsError:
            raise StoreError(f"segment {path} appeared while opening; not overwriting it") from None
        self._writer = Writer(self._wfile, use_chunking=False, compression=CompressionType.NONE,
                              index_types=IndexType.NONE, use_summary_offsets=True)
        self._writer.start(profile="", library="compact-nlu robot_agent.store")
        self._wfile.flush()
        self.segments.append(path)
        self._wseg = len(self.segments) - 1

    def _channel(self, robot: str, scene: str, stream: str, schema: str) -> int:
        key = (scene, stream)
        if key not in self._channels:
            if schema not in self._schemas:
                self._schemas[schema] = self._writer.register_schema(schema, ms.SCHEMA_ENCODING,
                                                                     ms.dumps(ms.SCHEMAS[schema]))
            meta = {"robot": robot, "stream": stream}
            if stream != "tf":
                meta.update(scene=scene, sensor=ms.STREAM_SENSOR[stream])
            t = "/tf" if stream == "tf" else ms.topic(robot, scene, stream)
            self._channels[key] = self._writer.register_channel(t, ms.ENCODING, self._schemas[schema], meta)
        return self._channels[key]

    def append(self, msg: Message) -> ObsEntry:
        """Write one observation (RGBD, Scan or Odom) and index it; returns its entry."""
        sensor = {"cnlu.RGBD/1": "rgbd", "cnlu.Scan/1": "scan", "cnlu.Odom/1": "odom"}.get(msg.SCHEMA)
        if sensor is None:
            raise TypeError(f"cannot store a {type(msg).__name__}")
        with self._lock:
            if self._writer is None:
                self._open_writer()
            key = obs_key(msg.robot, msg.scene, sensor, msg.seq)
            entry = ObsEntry(key, msg.robot, msg.scene, sensor, msg.seq, msg.stamp)
            t = ms.stamp_ns(msg.stamp)
            for stream, schema, body in ms.records(msg):
                cid = self._channel(msg.robot, msg.scene, stream, schema)
                data = ms.dumps(body)
                self._writer.add_message(cid, log_time=t, data=data, publish_time=t, sequence=msg.seq & 0xFFFFFFFF)
                if stream != "tf":  # a message record ends with its data
                    entry.parts[stream] = (self._wseg, self._wfile.tell() - len(data), len(data))
            self._wfile.flush()
            self._add(entry)
        for listener in self.listeners:
            listener(msg)
        return entry

    def close(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.finish()
                self._wfile.close()
                self._writer = None
            for r in self._readers.values():
                r.close()
            self._readers.clear()

    def __enter__(self) -> "ObservationStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading ------------------------------------------------------------------------
    def _read(self, seg: int, offset: int, length: int) -> bytes:
        f = self._readers.get(seg)
        if f is None:
            f = self._readers[seg] = open(self.segments[seg], "rb")
        f.seek(offset)
        data = f.read(length)
        if len(data) != length:
            raise ms.RecordError(f"{self.segments[seg].name}: record at byte {offset} is cut short")
        return data

    def message(self, entry: ObsEntry) -> Message:
        with self._lock:
            parts = {s: self._read(*p) for s, p in entry.parts.items()}
        return ms.to_message(entry.sensor, parts)

    def payload(self, entry: ObsEntry) -> bytes:
        """The msgpack payload of the observation, as served live."""
        return encode(self.message(entry))

    def query(self, matches: Callable[[str], bool] | None = None,
              time_range: tuple[float, float] | None = None) -> list[ObsEntry]:
        """Entries whose key satisfies ``matches`` and whose stamp lies in ``time_range``, in write order."""
        lo, hi = time_range or (-math.inf, math.inf)
        with self._lock:
            snapshot = list(self.entries)
        return [e for e in snapshot if lo <= e.stamp <= hi and (matches is None or matches(e.key))]

    def select(self, group: Callable[[str, str, str], int], matches: Callable[[str], bool] | None = None,
               time_range: tuple[float, float] | None = None) -> list[ObsEntry]:
        """Like :meth:`query`, but decided per (robot, scene, sensor) group first: ``group`` returns
        2 (every key of the group matches), 1 (test each key with ``matches``) or 0 (none); in stamp order."""
        lo, hi = time_range or (-math.inf, math.inf)
        with self._lock:
            groups = {g: list(v) for g, v in self.groups.items()}
        out: list[ObsEntry] = []
        for g, entries in groups.items():
            how = group(*g)
            if how == 2 or (how == 1 and matches is None):
                out += [e for e in entries if lo <= e.stamp <= hi]
            elif how == 1:
                out += [e for e in entries if lo <= e.stamp <= hi and matches(e.key)]
        out.sort(key=lambda e: e.stamp)
        return out

    def __len__(self) -> int:
        return len(self.entries)

    def counts(self) -> dict[tuple[str, str], int]:
        """(scene, sensor) -> number of stored observations."""
        out: dict[tuple[str, str], int] = {}
        for e in self.entries:
            out[(e.scene, e.sensor)] = out.get((e.scene, e.sensor), 0) + 1
        return out

    def iter_messages(self) -> Iterator[Message]:
        for e in sorted(self.query(), key=lambda e: (e.stamp, SENSORS.index(e.sensor))):
            yield self.message(e)
