"""Observation store: a chunked, indexed MCAP log on disk plus an in-memory index of what it holds.

Layout on disk: a log ``run.mcap`` is a series of *segments* ``run.mcap``, ``run-001.mcap``,
``run-002.mcap``, ... Every time a store opens for writing it re-indexes the existing
segments and appends new observations to a **new segment** — an existing file is never
written to again, so a crash, a truncated tail or a damaged file can never lose what it holds.

A segment is standard MCAP: Foxglove schemas in protobuf (:mod:`robot_agent.recording.mcap_schemas`),
records in zstd-compressed **chunks** with message indexes, and on a clean close a summary
(schemas, channels, statistics, chunk indexes) and footer, so indexed readers (Foxglove, the
TypeScript ``McapIndexedReader``, ``mcap``'s Python reader) seek without reading it all. A chunk
is closed after ``chunk_seconds`` (default 1 s) of wall clock (also when no new observation
comes) or of recorded time, or at ``chunk_bytes``, always between observations: a ``kill -9``
loses at most the observations of the last second, and damage to a chunk at most ~1 s of data. Each chunk repeats the channel records its messages use, so
every chunk can be read on its own.

Re-indexing reads the segments record by record and needs neither summary nor footer. Each
chunk's CRC is checked when it is indexed and again whenever it is read to serve an
observation (a mismatch is a :class:`~robot_agent.recording.mcap_schemas.RecordError`, never wrong
bytes). The writer always writes the CRC, so a CRC field of 0 (MCAP's "not computed") is held to
the data's own CRC like any other: a zeroed field is damage, not a licence to skip the check. After damage (bad bytes, a bad chunk, a damaged file header) the indexer scans
forward for the next valid record and goes on: damage costs the chunks it touches, nothing
after it. What was skipped is said in :attr:`ObservationStore.problems`. A file that is not
MCAP at all (no header and no intact record) raises :class:`StoreError` and is left untouched.
Old logs (unchunked JSON records) are still read, without checksums.

The index maps each observation's key ``robots/<robot>/obs/<scene>/<sensor>/<seq>`` to where
its records lie; queries select by a key-expression matcher (the service passes
``zenoh.KeyExpr`` intersection) and by a time range (``_time=[t0..t1]``, see :func:`parse_time_range`).
"""
from __future__ import annotations

import json
import math
import mmap
import re
import struct
import threading
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from robot_agent.localization.pose_revisions import PoseRevisions
from robot_agent.recording import mcap_schemas as ms
from shared.geometry import Pose2D, wrap_angle
from shared.keyspace import KeyError_, check_chunk, obs_key, scene_chunk
from shared.messages import Message, encode
from shared.vocabulary import SENSORS

MAGIC = b"\x89MCAP0\r\n"
(OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX,
 OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET,
 OP_DATA_END) = range(1, 16)
MESSAGE_HEADER = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
CHUNK_HEADER = 8 + 8 + 8 + 4  # start, end, uncompressed size, uncompressed crc (then compression, data)
MAX_RECORD = 256 * 1024 * 1024
IN_MEMORY = -2  # chunk position of an observation whose chunk is still being filled
RAW = -1  # chunk position of an unchunked (old JSON) record: the offset is the file's
CHANNEL_METADATA = "cnlu.channel"  # a Metadata record repeating a Channel record outside the chunks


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
    # stream -> (segment, chunk record's file offset | RAW | IN_MEMORY, data offset in the chunk (or file), length)
    parts: dict[str, tuple[int, int, int, int]] = field(default_factory=dict)

    @property
    def stored_bytes(self) -> int:
        return sum(p[3] for p in self.parts.values())


@dataclass
class LostChunk:
    """A chunk damaged before the store opened its log: its observations are listed nowhere, so a
    query that covers them is answered with ``damaged`` errors (a partial answer), not as if whole.

    ``counts`` (sensor → observations) comes from the chunk's message indexes, which the writer puts
    right after it and which the damage may have spared (``None``: lost too, the number is unknown).
    ``scenes`` and ``t0``/``t1`` come from the intact observations written just before and after it
    (a chunk holds ~1 s of recording): the places the robot was in on either side (``None``: no
    neighbour, any place) and the stamps between which the lost ones were taken."""
    segment: str
    pos: int
    after: int  # index, in the segment's entries (file order), of the first entry written after it
    counts: dict[str, int] = field(default_factory=dict)  # from the message indexes read ("meta": all sensors, v3)
    indexed: bool = False  # a message index of a named channel was read
    unnamed: bool = False  # a message index of a channel named nowhere else was read
    robot: str | None = None
    scenes: frozenset[str] | None = None
    t0: float = -math.inf
    t1: float = math.inf

    def count(self, sensor: str) -> int | None:
        """Observations of ``sensor`` it held (at least; ``None``: not known)."""
        if not self.indexed or self.unnamed:
            return None
        if "meta" in self.counts:  # cnlu-pb/3: one meta record per observation of any sensor
            parts = {"rgbd": self.counts.get("rgbd", 0), "scan": self.counts.get("scan", 0)}
            return parts.get(sensor, max(0, self.counts["meta"] - sum(parts.values())))
        return self.counts.get(sensor, 0)

    def describe(self, sensor: str) -> str:
        n = self.count(sensor)
        n = "an unknown number of" if n is None else str(n)
        where = "any place" if self.scenes is None else " or ".join(sorted(self.scenes))
        return (f"{self.segment}: the chunk at byte {self.pos} was damaged before the store opened; {n} {sensor} "
                f"observation(s) in {where} between t={self.t0:.3f} and t={self.t1:.3f} are lost")


@dataclass
class SegmentIndex:
    path: Path
    entries: list[ObsEntry]
    complete: bool  # footer (or the end of the data section) reached
    problem: str | None = None  # the first problem, for one-line messages
    problems: list[str] = field(default_factory=list)
    damaged_chunks: int = 0  # chunks that failed their CRC or decompression
    skipped_bytes: int = 0  # bytes passed over while resynchronising
    chunked: bool = False  # holds chunks (not the old unchunked JSON layout)
    lost: list[LostChunk] = field(default_factory=list)  # the damaged chunks, in file order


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


# ---- records ----------------------------------------------------------------------------
def _str(buf, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > len(buf):
        raise ValueError("string runs past its record")
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _metadata(body, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", body, pos)
    pos += 4
    end = pos + n
    if end > len(body):
        raise ValueError("metadata runs past its record")
    out = {}
    while pos < end:
        k, pos = _str(body, pos)
        v, pos = _str(body, pos)
        out[k] = v
    return out, pos


def _parse_channel(body) -> tuple[int, dict[str, str], str]:
    """(channel id, metadata, message encoding) of a Channel record body; raises on any inconsistency."""
    cid, _sid, _topic, enc, meta = parse_channel(body)
    return cid, meta, enc


def parse_channel(body) -> tuple[int, int, str, str, dict[str, str]]:
    """(channel id, schema id, topic, message encoding, metadata) of a Channel record body."""
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, p = _str(body, 4)
    enc, p = _str(body, p)
    meta, p = _metadata(body, p)
    if p != len(body):
        raise ValueError("channel record length does not match its fields")
    return cid, sid, topic, enc, meta


def parse_schema(body) -> tuple[int, str, str, bytes]:
    """(schema id, name, encoding, data) of a Schema record body."""
    (sid,) = struct.unpack_from("<H", body, 0)
    name, p = _str(body, 2)
    enc, p = _str(body, p)
    (n,) = struct.unpack_from("<I", body, p)
    if p + 4 + n != len(body):
        raise ValueError("schema record length does not match its data")
    return sid, name, enc, bytes(body[p + 4:p + 4 + n])


def _decompress(compression: str, data, size: int) -> bytes:
    if size > MAX_RECORD:
        raise ValueError(f"chunk claims {size} bytes uncompressed")
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(bytes(data))
    if compression == "":
        return bytes(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def read_chunk(body) -> tuple[int, bytes]:
    """(start time, uncompressed records) of a Chunk record body, its CRC checked; raises ValueError."""
    start, _end, usize, crc = struct.unpack_from("<QQQI", body, 0)
    comp, p = _str(body, CHUNK_HEADER)
    (clen,) = struct.unpack_from("<Q", body, p)
    if p + 8 + clen != len(body):
        raise ValueError("chunk record length does not match its data")
    data = _decompress(comp, memoryview(body)[p + 8:p + 8 + clen], usize)
    if len(data) != usize:
        raise ValueError(f"chunk decompressed to {len(data)} bytes, its header says {usize}")
    if zlib.crc32(data) != crc:  # this store's writer always writes the CRC: 0 is a damaged field, not "none"
        raise ValueError("chunk CRC mismatch (the stored bytes changed)" if crc else
                         "chunk CRC field is 0, which this store's writer never writes for such data (damaged)")
    return start, data


@dataclass(slots=True)
class _Chan:
    stream: str
    scene: str  # "" in cnlu-pb/3 (the scene is in each observation's meta record)
    robot: str
    pb: bool  # a protobuf layout (True) or the old JSON one
    v3: bool = False  # cnlu-pb/3: one channel per stream per robot


class _Indexer:
    """Reads one segment's records; see :func:`index_segment`."""

    def __init__(self, path: Path, seg_no: int, data, sink=None):
        self.path, self.seg_no, self.data, self.size = path, seg_no, data, len(data)
        self.sink = sink  # given: every intact schema, channel and chunked message goes to it too (repair)
        self.channels: dict[int, _Chan] = {}
        self.entries: list[ObsEntry] = []
        self.out = SegmentIndex(path, self.entries, False)
        self.seen_chunk = False
        self._lost: LostChunk | None = None  # the damaged chunk whose message indexes may follow
        self.legacy_pending: dict[tuple[str, str, int], dict[str, tuple[int, int, int, int]]] = {}

    def problem(self, text: str) -> None:
        self.out.problems.append(f"{self.path.name}: {text}")

    def _channel(self, body) -> None:
        cid, sid, topic, enc, meta = parse_channel(body)
        if self.sink is not None:
            self.sink.channel(cid, sid, topic, enc, meta)
        self._channel_meta(cid, meta)

    def _channel_meta(self, cid: int, meta: dict[str, str]) -> None:
        if meta.get("format") == ms.FORMAT and "stream" in meta and "robot" in meta:
            if meta["stream"] in ms.KNOWN_STREAMS:
                check_chunk(meta["robot"], "robot name")
                self.channels[cid] = _Chan(meta["stream"], "", meta["robot"], True, True)
            return
        if not ("stream" in meta and "scene" in meta and "robot" in meta):
            return
        if meta["stream"] not in ms.STREAM_SENSOR:
            return
        scene_chunk(meta["scene"])  # a damaged name would make a key no query can match (or no key at all)
        check_chunk(meta["robot"], "robot name")
        self.channels[cid] = _Chan(meta["stream"], meta["scene"], meta["robot"], meta.get("format") == ms.FORMAT_V2)

    def metadata(self, body) -> None:
        """A ``cnlu.channel`` Metadata record: the channel, also when its Channel record was lost."""
        name, p = _str(body, 0)
        if name != CHANNEL_METADATA:
            return
        meta, _ = _metadata(body, p)
        cid = int(meta.get("id", "-1"))
        if self.sink is not None:
            self.sink.metadata(name, meta)
        if 0 <= cid <= 0xFFFF and cid not in self.channels:
            self._channel_meta(cid, meta)

    def _complete(self, ch: _Chan, seq: int, log_time: int, parts: dict) -> None:
        sensor = ms.STREAM_SENSOR[ch.stream]
        self.entries.append(ObsEntry(obs_key(ch.robot, ch.scene, sensor, seq), ch.robot, ch.scene, sensor, seq,
                                     log_time / 1e9, parts))

    # -- a chunk of this layout --
    def chunk(self, pos: int, body) -> None:
        self.seen_chunk = True
        try:
            _, data = read_chunk(body)
        except Exception as e:  # noqa: BLE001 - zstd/lz4 raise their own error types
            self.out.damaged_chunks += 1
            self.problem(f"damaged chunk at byte {pos} ({e}); its observations are lost, the rest is kept")
            self._lost = LostChunk(self.path.name, pos, len(self.entries))
            self.out.lost.append(self._lost)
            return
        self._lost = None
        pending: dict[tuple[str, str, int], dict[str, tuple[int, int, int, int]]] = {}
        found: list[ObsEntry] = []
        p, n = 0, len(data)
        try:
            while p + 9 <= n:
                op, length = struct.unpack_from("<BQ", data, p)
                if p + 9 + length > n:
                    raise ValueError("record runs past the chunk")
                if op == OP_CHANNEL:
                    self._channel(memoryview(data)[p + 9:p + 9 + length])
                elif op == OP_SCHEMA and self.sink is not None:
                    self.sink.schema(*parse_schema(memoryview(data)[p + 9:p + 9 + length]))
                elif op == OP_MESSAGE and length >= MESSAGE_HEADER:
                    cid, seq, log_time, pub_time = struct.unpack_from("<HIQQ", data, p + 9)
                    if self.sink is not None:
                        self.sink.message(cid, seq, log_time, pub_time, data[p + 9 + MESSAGE_HEADER:p + 9 + length])
                    ch = self.channels.get(cid)
                    if ch is not None and ch.v3:
                        self._v3_message(ch, seq, (self.seg_no, pos, p + 9 + MESSAGE_HEADER, length - MESSAGE_HEADER),
                                         data, pending, found)
                    elif ch is not None and ch.pb:
                        sensor = ms.STREAM_SENSOR[ch.stream]
                        parts = pending.setdefault((ch.robot, sensor, seq), {})
                        if ch.stream in ms.SENSOR_STREAMS[sensor]:
                            parts[ch.stream] = (self.seg_no, pos, p + 9 + MESSAGE_HEADER, length - MESSAGE_HEADER)
                        if ch.stream == ms.LAST_STREAM[sensor]:
                            del pending[(ch.robot, sensor, seq)]
                            if all(s in parts for s in ms.SENSOR_STREAMS[sensor]):
                                e = ObsEntry(obs_key(ch.robot, ch.scene, sensor, seq), ch.robot, ch.scene, sensor,
                                             seq, log_time / 1e9, parts)
                                found.append(e)
                p += 9 + length
        except (ValueError, KeyError_, KeyError, TypeError, struct.error, UnicodeDecodeError) as e:
            # the CRC matched, so the writer wrote this: keep what was read before the bad record
            self.problem(f"chunk at byte {pos} holds a bad record ({e}); kept its {len(found)} observations before it")
        self.entries.extend(found)

    def message_index(self, body) -> None:
        """A Message Index record: after a damaged chunk, how many observations of which sensor it held."""
        lost = self._lost
        if lost is None:
            return
        cid, n = struct.unpack_from("<HI", body, 0)
        if n % 16 or 6 + n > len(body):
            raise ValueError("message index length does not match its records")
        ch = self.channels.get(cid)
        if ch is None:  # a channel this segment names nowhere else: what it held cannot be said
            lost.unnamed = True
            return
        lost.robot, lost.indexed = ch.robot, True
        part = ms.PART_SENSOR.get(ch.stream)  # cnlu-pb/3: an observation's first part, or its meta record
        counted = ("meta" if ch.stream == "meta" else part if part and ms.STREAMS[part][0] == ch.stream else None) \
            if ch.v3 else next((sensor for sensor, last in ms.LAST_STREAM.items() if ch.stream == last), None)
        if counted:
            lost.counts[counted] = lost.counts.get(counted, 0) + n // 16

    @staticmethod
    def _v3_message(ch: _Chan, seq: int, at: tuple[int, int, int, int], data: bytes,
                    pending: dict, found: list[ObsEntry]) -> None:
        """One message of a cnlu-pb/3 chunk: a part of an observation, or its meta record that completes it."""
        if ch.stream in ms.PART_SENSOR:
            pending.setdefault((ch.robot, ms.PART_SENSOR[ch.stream], seq), {})[ch.stream] = at
            return
        if ch.stream != "meta":
            return  # display only (calibration, raw depth, tf, pose, scene)
        meta = json.loads(data[at[2]:at[2] + at[3]])
        sensor = ms.SENSOR_OF_SCHEMA.get(meta.get("schema"))
        if sensor is None or meta.get("seq") != seq or meta.get("robot") != ch.robot:
            raise ValueError(f"meta record of seq {seq} does not match its channel")
        parts = pending.pop((ch.robot, sensor, seq), {})
        parts["meta"] = at
        if all(s in parts for s in ms.STREAMS[sensor]):
            scene = scene_chunk(meta["scene"])
            stamp = meta["stamp"] if isinstance(meta.get("stamp"), float | int) else 0.0
            found.append(ObsEntry(obs_key(ch.robot, scene, sensor, seq), ch.robot, scene, sensor, seq, float(stamp),
                                  parts))

    # -- an unchunked record of the old JSON layout --
    def legacy_message(self, pos: int, length: int) -> None:
        cid, seq, log_time, _ = struct.unpack_from("<HIQQ", self.data, pos + 9)
        ch = self.channels.get(cid)
        if ch is None or ch.pb or ch.stream not in ms.LEGACY_SENSOR_STREAMS.get(ms.STREAM_SENSOR[ch.stream], ()):
            return
        sensor = ms.STREAM_SENSOR[ch.stream]
        key = (ch.robot, sensor, seq)
        parts = self.legacy_pending.setdefault(key, {})
        parts[ch.stream] = (self.seg_no, RAW, pos + 9 + MESSAGE_HEADER, length - MESSAGE_HEADER)
        if ch.stream == ms.LEGACY_LAST_STREAM[sensor]:
            del self.legacy_pending[key]
            if all(s in parts for s in ms.LEGACY_SENSOR_STREAMS[sensor]):
                self._complete(ch, seq, log_time, parts)

    # -- record framing and resynchronisation --
    def header_at(self, pos: int) -> tuple[int, int] | None:
        """(opcode, length) of a plausible record starting at ``pos`` that fits in the file."""
        if pos + 9 > self.size:
            return None
        op, length = struct.unpack_from("<BQ", self.data, pos)
        if not (OP_HEADER <= op <= OP_DATA_END) or length > MAX_RECORD or pos + 9 + length > self.size:
            return None
        return op, length

    def plausible(self, pos: int) -> bool:
        """A stricter check for resynchronisation: the record's own fields agree with its length."""
        h = self.header_at(pos)
        if h is None:
            return False
        op, length = h
        body = memoryview(self.data)[pos + 9:pos + 9 + length]
        try:
            if op == OP_CHUNK:
                comp, p = _str(body, CHUNK_HEADER)
                (clen,) = struct.unpack_from("<Q", body, p)
                return comp in ("", "zstd", "lz4") and p + 8 + clen == length
            if op == OP_CHANNEL:
                _parse_channel(body)
                return True
            if op == OP_MESSAGE:  # unchunked (old logs only): a known channel, and the next record must look right
                return (not self.seen_chunk and length >= MESSAGE_HEADER
                        and struct.unpack_from("<H", body, 0)[0] in self.channels
                        and (pos + 9 + length == self.size or self.header_at(pos + 9 + length) is not None))
            if op == OP_DATA_END:
                return length == 4
            if op == OP_FOOTER:
                return length == 20
            if op == OP_HEADER:
                return _str(body, _str(body, 0)[1])[1] == length
            if op == OP_SCHEMA:
                p = _str(body, _str(body, 2)[1])[1]
                return p + 4 + struct.unpack_from("<I", body, p)[0] == length
            if op == OP_MESSAGE_INDEX:
                (n,) = struct.unpack_from("<I", body, 2)
                return n % 16 == 0 and 6 + n == length
            if op == OP_STATISTICS:
                (n,) = struct.unpack_from("<I", body, 42)
                return n % 10 == 0 and 46 + n == length
            if op == OP_SUMMARY_OFFSET:
                return length == 17
            if op == OP_METADATA:  # its name and map fill it exactly (a grown length would swallow the next chunk)
                return _metadata(body, _str(body, 0)[1])[1] == length
            return op in (OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_METADATA_INDEX)
        except (ValueError, struct.error, UnicodeDecodeError):
            return False

    def resync(self, start: int) -> int | None:
        """The next position at or after ``start`` where a plausible record begins."""
        data = self.data
        nxt = {op: data.find(bytes([op]), start) for op in (OP_CHUNK, OP_CHANNEL, OP_MESSAGE, OP_DATA_END, OP_FOOTER)}
        while True:
            live = [(c, op) for op, c in nxt.items() if c >= 0]
            if not live:
                return None
            c, op = min(live)
            if self.plausible(c):
                return c
            nxt[op] = data.find(bytes([op]), c + 1)

    def run(self) -> SegmentIndex:
        try:
            return self._run()
        finally:
            self.out.chunked = self.seen_chunk

    def _run(self) -> SegmentIndex:
        data, size = self.data, self.size
        if data[:len(MAGIC)] == MAGIC:
            pos = len(MAGIC)
        else:
            pos = self.resync(0)
            if pos is None:
                return self.out  # the caller decides: not MCAP at all, or an empty/cut segment
            self.problem(f"damaged file header (bad magic {bytes(data[:8])!r}); read on from byte {pos}")
            self.out.skipped_bytes += pos
        while pos < size:
            h = self.header_at(pos)
            if h is None or not self.plausible(pos):  # a record's framing is not checksummed: check its fields
                if pos + 9 > size or self._cut_tail(pos):
                    self.problem(f"ends after {pos} bytes without a footer (truncated, e.g. killed); "
                                 f"kept every complete observation before it")
                    break
                nxt = self.resync(pos + 1)
                self.out.skipped_bytes += (nxt or size) - pos
                if nxt is None:
                    self.problem(f"damaged bytes from {pos} to the end ({size - pos} bytes) skipped")
                    break
                self.problem(f"damaged bytes {pos}..{nxt} ({nxt - pos} bytes) skipped; read on from byte {nxt}")
                pos = nxt
                continue
            op, length = h
            body = memoryview(data)[pos + 9:pos + 9 + length]
            try:
                if op == OP_CHUNK:
                    self.chunk(pos, body)
                elif op == OP_CHANNEL:
                    self._channel(body)
                elif op == OP_METADATA:
                    self.metadata(body)
                elif op == OP_MESSAGE_INDEX:
                    self.message_index(body)
                elif op == OP_SCHEMA and self.sink is not None:
                    self.sink.schema(*parse_schema(body))
                elif op == OP_MESSAGE:
                    if length < MESSAGE_HEADER:
                        raise ValueError("message record too short")
                    self.legacy_message(pos, length)
                elif op in (OP_DATA_END, OP_FOOTER):
                    self.out.complete = True
                    break
            except (ValueError, KeyError_, struct.error, UnicodeDecodeError) as e:
                self.problem(f"damaged record at byte {pos} ({e}); skipped")
            pos += 9 + length
        else:
            self.problem(f"ends after {size} bytes without a footer (truncated or not closed, e.g. killed); "
                         f"kept every complete chunk")
        return self.out

    def _cut_tail(self, pos: int) -> bool:
        """A record header that is intact but runs past the end of the file: a cut (killed) tail."""
        if pos + 9 > self.size:
            return True
        op, length = struct.unpack_from("<BQ", self.data, pos)
        return (OP_HEADER <= op <= OP_DATA_END and pos + 9 + length > self.size
                and self.resync(pos + 1) is None)


def index_segment(path: Path, seg_no: int, sink=None) -> SegmentIndex:
    """Read one segment record by record (no summary or footer needed), resynchronising after damage;
    with ``sink``, its intact schemas, channels, metadata and chunked messages are handed to it in order."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            size = f.seek(0, 2)
            if size == 0:
                return SegmentIndex(path, [], False, f"{path.name}: empty (nothing stored)",
                                    [f"{path.name}: empty (nothing stored)"])
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                head = data[:len(MAGIC)]
                if size < len(MAGIC) and MAGIC.startswith(head):
                    msg = f"{path.name}: cut before the header (nothing stored)"
                    return SegmentIndex(path, [], False, msg, [msg])
                out = _Indexer(path, seg_no, data, sink).run()
                if head != MAGIC and not out.entries and not out.problems:
                    raise StoreError(f"{path} is not an MCAP file (bad magic {head[:8]!r} and no intact record); "
                                     f"it was left untouched — move it away or record to another path")
    except OSError as e:
        raise StoreError(f"cannot read MCAP log {path}: {e}") from None
    out.problem = out.problems[0] if out.problems else None
    return out


# ---- writing ----------------------------------------------------------------------------
class SegmentWriter:
    """Writes one MCAP segment with the ``mcap`` package's :class:`~mcap.writer.Writer`: messages in
    compressed chunks, each followed by its message indexes, a computed data-section CRC, and on
    :meth:`finish` the summary and footer. Chunks close where the store says (between observations,
    :meth:`flush_chunk`), never on the writer's own size limit.

    The writer puts a channel's record once, in the chunk where the channel is first used. A reader
    that resynchronises after damage must still know every channel when that chunk is lost, so each
    channel is also written as a ``cnlu.channel`` Metadata record outside the chunks (standard MCAP,
    indexed in the summary; viewers ignore it)."""

    def __init__(self, f, compression: str = "zstd", library: str = "compact-nlu robot_agent.recording.store"):
        from mcap.writer import CompressionType, Writer

        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"unknown compression {compression!r}: zstd, lz4 or ''")
        self.f = f
        self.w = Writer(f, chunk_size=2**62, compression=kinds[compression], enable_data_crcs=True)
        self.w.start(profile="", library=library)
        self.schemas: dict[str, int] = {}
        self.channels: dict[tuple, int] = {}
        self.pending: list[bytes] = []  # the bodies of the messages in the chunk being filled, in order
        self.size = 0  # their bytes, records included
        self.t0 = self.t1 = 0
        self.opened_at: float | None = None  # monotonic time of the chunk's first message
        f.flush()

    def channel_id(self, topic: str, schema: str, metadata: dict[str, str]) -> int:
        key = (topic, schema, tuple(sorted(metadata.items())))
        if key not in self.channels:
            if schema not in self.schemas:
                self.schemas[schema] = self.w.register_schema(schema, *ms.schema(schema))
            enc = ms.message_encoding(schema)
            cid = self.w.register_channel(topic, enc, self.schemas[schema], metadata)
            self.w.add_metadata(CHANNEL_METADATA, {**metadata, "id": str(cid), "topic": topic,
                                                   "message_encoding": enc, "schema": schema})
            self.channels[key] = cid
        return self.channels[key]

    def add(self, cid: int, seq: int, t: int, data: bytes) -> int:
        """Buffer one message; returns its place in the chunk being filled."""
        if self.opened_at is None:
            self.opened_at = time.monotonic()
            self.t0 = self.t1 = t
        self.w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=seq & 0xFFFFFFFF)
        self.pending.append(data)
        self.size += 9 + MESSAGE_HEADER + len(data)
        self.t0, self.t1 = min(self.t0, t), max(self.t1, t)
        return len(self.pending) - 1

    def flush_chunk(self) -> int | None:
        """Write the chunk being filled (and its message indexes) to the disk; returns its file offset."""
        if not self.pending:
            return None
        start = self.f.tell()  # the writer has nothing else buffered: its chunk record starts here
        self.w.flush()
        self.pending, self.size, self.opened_at = [], 0, None
        return start

    def age(self) -> float:
        return 0.0 if self.opened_at is None else time.monotonic() - self.opened_at

    def finish(self) -> None:
        self.w.finish()
        self.pending = []
        self.f.flush()


def message_offsets(data: bytes) -> list[tuple[int, int]]:
    """(data offset, length) of each Message record of an uncompressed chunk, in order."""
    out, p, n = [], 0, len(data)
    while p + 9 <= n:
        op, length = struct.unpack_from("<BQ", data, p)
        if op == OP_MESSAGE:
            out.append((p + 9 + MESSAGE_HEADER, length - MESSAGE_HEADER))
        p += 9 + length
    return out


class _ChunkCache:
    """The last few decompressed (CRC-checked) chunks, by (segment, offset)."""

    def __init__(self, max_bytes: int = 64 * 2**20):
        self.items: OrderedDict[tuple[int, int], bytes] = OrderedDict()
        self.bytes, self.max_bytes = 0, max_bytes

    def get(self, key):
        v = self.items.get(key)
        if v is not None:
            self.items.move_to_end(key)
        return v

    def put(self, key, data: bytes) -> None:
        if key in self.items:
            return
        self.items[key] = data
        self.bytes += len(data)
        while self.bytes > self.max_bytes and len(self.items) > 1:
            _, old = self.items.popitem(last=False)
            self.bytes -= len(old)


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
        return datetime.fromisoformat(t).timestamp()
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
    for name, v, given in (("start", lo, lo_txt), ("end", hi, hi_txt)):
        if given.strip() and not math.isfinite(v):  # nan, 1e400: would silently select nothing
            raise ValueError(f"bad _time range {text!r}: the {name} {given.strip()!r} is not a finite time")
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
    """Append-only observation log with an in-memory index (thread-safe).

    ``chunk_seconds`` bounds how long an observation waits in memory before its chunk is on
    disk (what a ``kill -9`` can lose) and the recorded time a chunk spans (what damage to one
    chunk can cost); ``chunk_bytes`` bounds a chunk's size."""

    def __init__(self, path: str | Path, robot: str | None = None, read_only: bool = False,
                 chunk_seconds: float = 1.0, chunk_bytes: int = 4 * 2**20, compression: str = "zstd",
                 repair: bool | None = None):
        if not (chunk_seconds > 0 and math.isfinite(chunk_seconds)):
            raise ValueError(f"chunk_seconds must be a positive number of seconds, not {chunk_seconds!r}")
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"unknown compression {compression!r}: zstd, lz4 or ''")
        self.base = Path(path)
        self.robot = robot
        self.read_only = read_only
        self.repair = not read_only if repair is None else repair  # give killed segments a summary on open
        self.repaired: list[str] = []
        self.chunk_seconds, self.chunk_bytes, self.compression = chunk_seconds, chunk_bytes, compression
        self._lock = threading.RLock()
        self.segments: list[Path] = []
        self.entries: list[ObsEntry] = []
        self.by_key: dict[str, ObsEntry] = {}
        self.groups: dict[tuple[str, str, str], list[ObsEntry]] = {}  # (robot, scene, sensor) -> entries, write order
        self.problems: list[str] = []
        self.damaged_chunks = 0
        self.lost: list[LostChunk] = []  # chunks damaged before it opened (what they held is listed nowhere)
        self.skipped_bytes = 0
        self._readers: dict[int, object] = {}
        self._chunks = _ChunkCache()
        self._writer: SegmentWriter | None = None
        self._wfile = None
        self._wseg = -1
        self._open: list[ObsEntry] = []  # entries whose chunk is still in memory
        self._flusher: threading.Thread | None = None
        self._closing = threading.Event()
        self._next_seq: dict[str, int] = {s: 0 for s in SENSORS}
        self._scene: dict[str, str] = {}  # robot -> the scene label last written on /<r>/scene (this segment)
        self._odom_robots: set[str] = set()
        self.listeners: list[Callable[[Message], None]] = []  # called with each appended observation
        # the optimised poses of the stored observations (loop closure), served on robots/<r>/map/poses/<sensor>
        self.revisions = PoseRevisions(robot or "")
        self._reindex()

    # -- opening ------------------------------------------------------------------------
    def _reindex(self) -> None:
        if self.base.exists() and self.base.is_dir():
            raise StoreError(f"{self.base} is a directory, expected an .mcap file path")
        flat: list[ObsEntry] = []  # every segment's entries in file order (a damaged chunk's neighbours)
        self._lost_at: list[tuple[LostChunk, int]] = []
        for seg_no, p in enumerate(segment_paths(self.base)):
            try:
                idx = index_segment(p, seg_no)
            except StoreError:
                if p == self.base:
                    raise  # the file the user named is not MCAP at all: refuse, touch nothing
                idx = SegmentIndex(p, [], False, problems=[f"{p.name}: not an MCAP segment (no intact record); skipped, left untouched"])
            if self.repair and not idx.complete:
                idx = self._repaired(p, seg_no, idx)
            self.segments.append(p)
            self.problems += idx.problems
            self.damaged_chunks += idx.damaged_chunks
            self.skipped_bytes += idx.skipped_bytes
            self._place_lost(idx, flat)
            flat += idx.entries
            for e in idx.entries:
                self._add(e)
        for lost, at in self._lost_at:
            self._between(lost, flat[at - 1] if at > 0 else None, flat[at] if at < len(flat) else None)

    def _place_lost(self, idx: SegmentIndex, flat: list[ObsEntry]) -> None:
        for lost in idx.lost:
            self.lost.append(lost)
            self._lost_at.append((lost, len(flat) + lost.after))

    @staticmethod
    def _between(lost: LostChunk, before: ObsEntry | None, after: ObsEntry | None) -> None:
        """Where and when a damaged chunk's observations were taken: between its intact neighbours."""
        near = [e for e in (before, after) if e is not None]
        lost.scenes = frozenset(e.scene for e in near) if near else None
        lost.robot = lost.robot or (near[0].robot if near else None)
        if before is not None:
            lost.t0 = before.stamp
        if after is not None:
            lost.t1 = after.stamp
        if lost.t0 > lost.t1:
            lost.t0, lost.t1 = lost.t1, lost.t0

    def lost_for(self, robot: str, sensor: str, place: Callable[[str | None], bool],
                 time_range: tuple[float, float] | None = None) -> list[LostChunk]:
        """The damaged chunks that may have held ``sensor`` observations of ``robot`` in a place
        ``place`` accepts (``None``: a chunk whose place is not known) within ``time_range``."""
        lo, hi = time_range or (-math.inf, math.inf)
        out = []
        for lost in self.lost:
            if lost.robot not in (None, robot) or lost.count(sensor) == 0 or lost.t1 < lo or lost.t0 > hi:
                continue
            if lost.scenes is None and place(None) or lost.scenes is not None and any(map(place, lost.scenes)):
                out.append(lost)
        return out

    def _repaired(self, p: Path, seg_no: int, idx: SegmentIndex) -> SegmentIndex:
        from robot_agent.recording.repair import repair_segment

        done, why = repair_segment(p, seg_no, idx)
        if done is None:
            if why:
                idx.problems.append(why)
            return idx
        self.repaired.append(done.line())
        again = index_segment(p, seg_no)
        again.problems = idx.problems + [done.line()]
        again.problem = again.problems[0]
        return again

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
        if self.read_only:
            raise StoreError("store is read-only")
        path = next_segment_path(self.base)
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._wfile = open(path, "xb")  # noqa: SIM115 - never overwrite; held until close()
        except FileExistsError:
            raise StoreError(f"segment {path} appeared while opening; not overwriting it") from None
        import fcntl

        fcntl.flock(self._wfile.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # "being written": no repair from outside
        self._writer = SegmentWriter(self._wfile, self.compression)
        self.segments.append(path)
        self._wseg = len(self.segments) - 1
        self._flusher = threading.Thread(target=self._flush_loop, name="store-chunk-flusher", daemon=True)
        self._flusher.start()

    def _flush_loop(self) -> None:
        """Closes the chunk being filled once it is ``chunk_seconds`` old, also when no new observation comes."""
        poll = min(0.1, self.chunk_seconds / 4)
        while not self._closing.wait(poll):
            with self._lock:  # one poll early, so that nothing waits longer than chunk_seconds
                if self._writer is not None and self._writer.age() >= self.chunk_seconds - poll:
                    self._flush_chunk()

    def _flush_chunk(self) -> None:
        start = self._writer.flush_chunk()
        if start is None:
            return
        # where the writer put each message in the chunk: read it back (CRC-checked, and cached for reads)
        self._chunks.items.pop((self._wseg, start), None)
        try:
            offsets = message_offsets(self._chunk(self._wseg, start))
        except ms.RecordError as e:  # the disk gave back other bytes: those observations are not served
            self.problems.append(f"{self.segments[self._wseg].name}: chunk just written reads back damaged ({e})")
            offsets = []
        for e in self._open:
            if any(k >= len(offsets) for _, _, k, _ in e.parts.values()):
                self._drop(e)
                continue
            e.parts = {s: (seg, start, offsets[k][0], n) for s, (seg, _, k, n) in e.parts.items()}
        self._open = []

    def _drop(self, e: ObsEntry) -> None:
        if self.by_key.get(e.key) is e:
            del self.by_key[e.key]
            self.entries.remove(e)
            self.groups[(e.robot, e.scene, e.sensor)].remove(e)

    def flush(self) -> None:
        """Write the chunk being filled now (tests, and before handing the file to another reader)."""
        with self._lock:
            if self._writer is not None:
                self._flush_chunk()

    def append(self, msg: Message) -> ObsEntry:
        """Write one observation (RGBD, Scan or Odom) and index it; returns its entry."""
        sensor = {"cnlu.RGBD/1": "rgbd", "cnlu.Scan/1": "scan", "cnlu.Odom/1": "odom"}.get(msg.SCHEMA)
        if sensor is None:
            raise TypeError(f"cannot store a {type(msg).__name__}")
        recs = ms.records(msg)  # encode outside the lock
        with self._lock:
            if self._writer is None:
                self._open_writer()
            w = self._writer
            key = obs_key(msg.robot, msg.scene, sensor, msg.seq)
            entry = ObsEntry(key, msg.robot, msg.scene, sensor, msg.seq, msg.stamp)
            t = ms.stamp_ns(msg.stamp)
            if msg.scene != self._scene.get(msg.robot) and (sensor == "odom" or msg.robot not in self._odom_robots):
                recs.insert(0, ms.scene_record(msg))  # the robot's scene label, on /<r>/scene when it changes
                self._scene[msg.robot] = msg.scene
            if sensor == "odom":
                self._odom_robots.add(msg.robot)
            for stream, schema, data in recs:
                cid = w.channel_id(ms.topic(msg.robot, stream), schema,
                                   {"robot": msg.robot, "stream": stream, "format": ms.FORMAT})
                k = w.add(cid, msg.seq, t, data)
                if stream in ms.STREAMS[sensor]:
                    entry.parts[stream] = (self._wseg, IN_MEMORY, k, len(data))
            self._open.append(entry)
            self._add(entry)
            if (w.size >= self.chunk_bytes or w.age() >= self.chunk_seconds
                    or w.t1 - w.t0 >= self.chunk_seconds * 1e9):  # also ≤ 1 s of recorded time (faster replays)
                self._flush_chunk()
        for listener in self.listeners:
            listener(msg)
        return entry

    def close(self) -> None:
        self._closing.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5)
        with self._lock:
            if self._writer is not None:
                self._flush_chunk()
                self._writer.finish()
                self._wfile.close()
                self._writer = None
            for r in self._readers.values():
                r.close()
            self._readers.clear()

    def __enter__(self) -> ObservationStore:  # noqa: PYI034
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading ------------------------------------------------------------------------
    def _file(self, seg: int):
        f = self._readers.get(seg)
        if f is None:
            f = self._readers[seg] = open(self.segments[seg], "rb")  # noqa: SIM115 - closed in close()
        return f

    def _chunk(self, seg: int, at: int) -> bytes:
        data = self._chunks.get((seg, at))
        if data is None:
            f = self._file(seg)
            f.seek(at)
            hdr = f.read(9)
            if len(hdr) < 9 or hdr[0] != OP_CHUNK:
                raise ms.RecordError(f"{self.segments[seg].name}: no chunk at byte {at} any more (damaged)")
            (length,) = struct.unpack_from("<Q", hdr, 1)
            body = f.read(length) if length <= MAX_RECORD else b""
            if len(body) != length:
                raise ms.RecordError(f"{self.segments[seg].name}: chunk at byte {at} is cut short")
            try:
                _, data = read_chunk(body)
            except Exception as e:  # noqa: BLE001 - zstd/lz4 raise their own error types
                raise ms.RecordError(f"{self.segments[seg].name}: chunk at byte {at} is damaged: {e}") from None
            self._chunks.put((seg, at), data)
        return data

    def _read(self, seg: int, chunk: int, offset: int, length: int) -> bytes:
        if chunk == IN_MEMORY:
            data = self._writer.pending[offset]
        elif chunk == RAW:
            f = self._file(seg)
            f.seek(offset)
            data = f.read(length)
        else:
            data = self._chunk(seg, chunk)[offset:offset + length]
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

    def iter_messages(self, skipped: list[str] | None = None) -> Iterator[Message]:
        """Every observation in time order; with ``skipped``, damaged ones are noted there and passed over."""
        for e in sorted(self.query(), key=lambda e: (e.stamp, SENSORS.index(e.sensor))):
            if skipped is None:
                yield self.message(e)
                continue
            try:
                yield self.message(e)
            except ms.RecordError as err:
                skipped.append(f"{e.key}: {err}")


def convert(src: str | Path, dst: str | Path, compression: str = "zstd") -> tuple[int, list[str]]:
    """Copy every readable observation of a log (any layout, damaged or not) into a new chunked,
    indexed log; returns (observations written, what was skipped)."""
    dst = Path(dst)
    if dst.exists() or segment_paths(dst):
        raise StoreError(f"{dst} exists; convert writes a new log only")
    skipped: list[str] = []
    n = 0
    with ObservationStore(src, read_only=True) as old, ObservationStore(dst, compression=compression) as new:
        skipped += old.problems
        for m in old.iter_messages(skipped):
            new.append(m)
            n += 1
    return n, skipped
