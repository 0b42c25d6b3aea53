"""How a service answers queries on Zenoh: the part the NLU service and the perception worker share.

A :class:`QueryLoop` owns one queryable, the queue its queries wait on, one dispatch thread
and a pool of threads that run the service's handler:

- the zenoh callback only puts each query on the queue (a callback must never block);
- the dispatch thread takes them off in order and hands each to a pool thread;
- with ``max_pending``, at most that many queries are taken at once (running or waiting for a
  thread); one more is refused at once through ``on_busy`` (e.g. an ``overloaded`` error reply)
  instead of waiting behind the others;
- the handler replies (``query.reply`` or :func:`reply_error`); the loop finalises the query
  after it, whatever happened, and an exception escaping the handler is logged, never fatal;
- with ``alive_key``, the service's liveliness token is declared once queries are answered and
  undeclared first on close.

    loop = QueryLoop(session, build_key("w1"), handle, threads=4, name="build",
                     alive_key=worker_alive_key("w1"))
    with loop:
        stop.wait()

:func:`serve_until` runs a whole service this way: one session, the service, a ready call,
then until ``stop`` is set; a session that went stale is reopened with its service.
"""
from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING

from shared.messages import ENCODING, ErrorMsg, encode
from shared.zenoh_config import ZenohConfigError, connected_routers, open_session, router_answers

if TYPE_CHECKING:  # only the objects zenoh hands over are used here, never the module itself
    import zenoh

log = logging.getLogger("cnlu.service")

Handler = Callable[["zenoh.Query"], None]
ERROR_ENCODING = f"{ENCODING};{ErrorMsg.SCHEMA}"


def reply_error(query: zenoh.Query, code: str, message: str) -> None:
    """Answer ``query`` with a ``cnlu.Error/1`` error reply; one that cannot be sent is logged."""
    try:
        query.reply_err(encode(ErrorMsg(code=code, message=message)), encoding=ERROR_ENCODING)
    except Exception:
        log.exception("could not send an error reply")


class QueryLoop:
    """A queryable on ``key`` whose queries ``handler`` answers on ``threads`` pool threads."""

    def __init__(self, session: zenoh.Session, key: str, handler: Handler, *, threads: int, name: str,
                 max_pending: int | None = None, on_busy: Handler | None = None, alive_key: str | None = None):
        self.session = session
        self.key = key
        self.handler = handler
        self.name = name
        self._on_busy = on_busy
        self._alive_key = alive_key
        self._queries: queue.Queue = queue.Queue()
        self._slots = threading.Semaphore(max_pending) if max_pending is not None else None
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix=name)
        self._dispatch = threading.Thread(target=self._dispatch_loop, name=f"{name}-dispatch", daemon=True)
        self._queryable = None
        self._token = None

    # -- lifetime ------------------------------------------------------------------------
    def start(self) -> "QueryLoop":
        """Start dispatching, declare the queryable, then the liveliness token."""
        self._dispatch.start()
        self._queryable = self.session.declare_queryable(self.key, self._queries.put)
        if self._alive_key is not None:
            self._token = self.session.liveliness().declare_token(self._alive_key)
        return self

    def close(self) -> None:
        """Undeclare the token and the queryable, let the dispatch thread finish and wait for
        the handlers that are running; queries still waiting for a thread are abandoned."""
        if self._token is not None:
            self._token.undeclare()
        if self._queryable is not None:
            self._queryable.undeclare()
        if self._dispatch.ident is not None:
            self._queries.put(None)
            self._dispatch.join(timeout=5)
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "QueryLoop":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- queries -------------------------------------------------------------------------
    def _dispatch_loop(self) -> None:
        while (query := self._queries.get()) is not None:
            if self._slots is not None and not self._slots.acquire(blocking=False):
                self._refuse(query)
                continue
            self._pool.submit(self._serve, query)

    def _refuse(self, query: zenoh.Query) -> None:
        try:
            if self._on_busy is not None:
                self._on_busy(query)
        except Exception:
            log.exception("%s: could not refuse a query", self.name)
        finally:
            query.drop()

    def _serve(self, query: zenoh.Query) -> None:
        try:
            self.handler(query)
        except Exception:
            log.exception("%s: a query's handler failed", self.name)
        finally:
            if self._slots is not None:
                self._slots.release()
            query.drop()


STALE_CHECK_S = 5.0  # how often a serving session asks its router's ping
STALE_AFTER = 3  # unanswered pings in a row, while linked, that make a session stale


class SessionWatch:
    """Whether a session has gone stale: linked to its router, which answered its ping before, and
    answering nothing now, :data:`STALE_AFTER` times in a row. After a base router hung past the
    link lease, a session can stay so for good while new sessions get everything (zenoh issue
    2806's one-sided lease expiry; issue 29, ``benchmarks/bench_restart.py --freeze``)."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self.answered_once = False
        self.unanswered = 0

    def stale(self) -> bool:
        if not connected_routers(self.session):
            self.unanswered = 0  # not linked: zenoh dials again by itself
            return False
        if router_answers(self.session, timeout=2.0, window=0.0):
            self.answered_once, self.unanswered = True, 0
            return False
        self.unanswered += self.answered_once
        return self.unanswered >= STALE_AFTER


def serve_until(stop: threading.Event, connect: str | list[str],
                service: Callable[[zenoh.Session], AbstractContextManager], ready: Callable[[], None] | None = None
                ) -> None:
    """Open a session to ``connect``, run ``service(session)`` in it, call ``ready`` once it
    serves, and keep it until ``stop`` is set; then close the service and the session. A session
    gone stale (:class:`SessionWatch`) is closed with its service and both are opened again."""
    first = True
    while not stop.is_set():
        try:
            session = open_session(connect)
        except ZenohConfigError as e:
            if first:
                raise
            log.warning("reopening the session failed (%s); trying again", e)
            stop.wait(2.0)
            continue
        with session, service(session):
            if first and ready:
                ready()
            first = False
            watch = SessionWatch(session)
            while not stop.wait(STALE_CHECK_S):
                if watch.stale():
                    log.warning("this session is linked to its router but the router has answered nothing from it "
                                "for %d pings: a stale session (zenoh issue 2806); reopening it", watch.unanswered)
                    break
