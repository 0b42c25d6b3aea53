"""The Zenoh key space (DESIGN §3). Every key the system uses is built and parsed here.

    robots/<robot>/obs/<scene>/<sensor>/<seq>     stored observations (queryable)
    robots/<robot>/live/<scene>/<sensor>          live stream (declared publishers)
    robots/<robot>/pose | scene | cmd | status | alive
    nlu/<name>/instruct                           instruction queryable
    perception/<worker>/build                     world-model queryable
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from shared.vocabulary import SCENE_LABELS, SENSORS

CHUNK_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")
SEQ_WIDTH = 6
UNLABELLED = "unknown"  # scene chunk for observations the classifier could not label


class KeyError_(ValueError):
    """A key or key chunk does not follow the key space."""


def check_chunk(value: str, what: str = "chunk") -> str:
    if not isinstance(value, str) or not CHUNK_RE.match(value):
        raise KeyError_(f"invalid {what} {value!r}: use lower-case letters, digits, '_' or '-'")
    return value


def seq_chunk(seq: int) -> str:
    if seq < 0:
        raise KeyError_(f"sequence numbers are non-negative, got {seq}")
    return f"{seq:0{SEQ_WIDTH}d}"


def scene_chunk(scene: str | None) -> str:
    if scene is None:
        return UNLABELLED
    if scene != UNLABELLED and scene not in SCENE_LABELS:
        raise KeyError_(f"unknown scene label {scene!r}")
    return scene


def obs_key(robot: str, scene: str | None, sensor: str, seq: int) -> str:
    if sensor not in SENSORS:
        raise KeyError_(f"unknown sensor {sensor!r}; expected one of {', '.join(SENSORS)}")
    return f"robots/{check_chunk(robot, 'robot name')}/obs/{scene_chunk(scene)}/{sensor}/{seq_chunk(seq)}"


def obs_selector(robot: str, scene: str | None = None, sensor: str | None = None) -> str:
    """Key expression for stored observations; ``None`` means any (``*``)."""
    s = "*" if scene is None else scene_chunk(scene)
    n = "*" if sensor is None else sensor
    return f"robots/{check_chunk(robot, 'robot name')}/obs/{s}/{n}/*"


def obs_queryable(robot: str) -> str:
    return f"robots/{check_chunk(robot, 'robot name')}/obs/**"


def live_key(robot: str, scene: str | None, sensor: str) -> str:
    return f"robots/{check_chunk(robot, 'robot name')}/live/{scene_chunk(scene)}/{sensor}"


def robot_key(robot: str, leaf: str) -> str:
    if leaf not in ("pose", "scene", "cmd", "status", "alive"):
        raise KeyError_(f"unknown robot key {leaf!r}")
    return f"robots/{check_chunk(robot, 'robot name')}/{leaf}"


def instruct_key(name: str) -> str:
    return f"nlu/{check_chunk(name, 'NLU service name')}/instruct"


def build_key(worker: str) -> str:
    return f"perception/{check_chunk(worker, 'worker name')}/build"


@dataclass(frozen=True, slots=True)
class ObsKey:
    robot: str
    scene: str
    sensor: str
    seq: int

    def __str__(self) -> str:
        return obs_key(self.robot, self.scene, self.sensor, self.seq)


def parse_obs_key(key: str) -> ObsKey:
    parts = str(key).split("/")
    if len(parts) != 6 or parts[0] != "robots" or parts[2] != "obs":
        raise KeyError_(f"not an observation key: {key!r}")
    _, robot, _, scene, sensor, seq = parts
    if not seq.isdigit():
        raise KeyError_(f"observation key {key!r} has a non-numeric seq")
    return ObsKey(robot, scene, sensor, int(seq))
