"""Client side of ``nlu/<name>/instruct`` (used by ``instruct``, the demo, the tables and tests).

    with open_session(DEFAULT_ENDPOINT) as s:
        res = send_instruction(s, "go to the farthest cup in the kitchen", "husky1")   # InstructResult
        # to follow the robot: StatusWatch(s, "husky1") around the send, then watch.follow(res.command.id)

:func:`send_instruction` raises :class:`InstructError` with the service's code and message
(``robot_absent``, ``no_worker``, …) or ``no_service`` / ``timeout`` of its own, never
waiting longer than the request's timeout plus a small margin.
"""
from __future__ import annotations

import queue
import time
from collections.abc import Iterator

import zenoh

from shared.errors import CodedError
from shared.keyspace import NLU, alive_selector, instruct_key, robot_key
from shared.messages import DecodeError, ErrorMsg, InstructRequest, InstructResult, Status, decode, encode
from shared.modes import Mode
from shared.zenoh_config import alive_names

TERMINAL = ("arrived", "failed", "cancelled")


class InstructError(CodedError):
    """An instruction did not come back with a result; ``code`` says why."""


def alive_services(session: zenoh.Session, timeout: float = 1.0) -> list[str]:
    return alive_names(session, NLU, timeout)


def send_instruction(session: zenoh.Session, text: str, robot: str, mode: str | Mode = Mode.OF_AP,
                     service: str | None = None, timeout: float = 30.0, dry_run: bool = False,
                     robot_pose: list[float] | None = None) -> InstructResult:
    """Send one instruction to the NLU service ``service`` (default: the first one alive)."""
    try:
        req = InstructRequest(text=text, robot=robot, mode=mode, dry_run=dry_run, timeout_s=timeout,
                              robot_pose=robot_pose)
    except ValueError as e:
        raise InstructError("bad_request", str(e).splitlines()[0]) from None
    if service is None:
        names = alive_services(session)
        if not names:
            raise InstructError("no_service", f"no NLU service is alive (no liveliness token {alive_selector(NLU)}); "
                                "start one with `nlu-server serve`")
        service = names[0]
    margin = 3.0  # the service's own robot check and reply on top of the perception bound
    for reply in session.get(instruct_key(service), payload=encode(req), timeout=timeout + margin,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            try:
                return decode(reply.ok.payload.to_bytes(), InstructResult)
            except DecodeError as e:
                raise InstructError("bad_reply", f"the NLU service sent an invalid result: {e}") from None
        try:
            err = decode(reply.err.payload.to_bytes(), ErrorMsg)
        except DecodeError:
            raise InstructError("internal", f"the NLU service failed: {reply.err.payload.to_bytes()[:200]!r}") from None
        raise InstructError(err.code, err.message)
    raise InstructError("timeout", f"NLU service {service!r} did not answer within {timeout + margin:.0f} s "
                        f"(is it running? `nlu-server serve --name {service}`)")


class StatusWatch:
    """Subscribe to ``robots/<robot>/status`` *before* sending, so no early update is missed.

        with StatusWatch(session, "husky1") as watch:
            res = send_instruction(session, ...)
            for st in watch.follow(res.command.id, timeout=60): ...
    """

    def __init__(self, session: zenoh.Session, robot: str):
        self.session, self.robot = session, robot
        self._inbox: queue.Queue = queue.Queue()

    def __enter__(self) -> "StatusWatch":
        self._sub = self.session.declare_subscriber(robot_key(self.robot, "status"), self._inbox.put)
        return self

    def __exit__(self, *exc) -> None:
        self._sub.undeclare()

    def follow(self, command_id: str, timeout: float = 120.0) -> Iterator[Status]:
        """Status updates for ``command_id`` until a terminal state; ``status_timeout`` error after ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise InstructError("status_timeout", f"{self.robot} reported no final status for command "
                                    f"{command_id} within {timeout:.0f} s")
            try:
                sample = self._inbox.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            try:
                st = decode(sample.payload.to_bytes(), Status)
            except DecodeError:
                continue
            if st.command_id == command_id:
                yield st
                if st.state in TERMINAL:
                    return
