"""shared.service_loop.QueryLoop on one standalone session: replies, busy refusals, a failing
handler, the liveliness token and shutdown."""
from __future__ import annotations

import threading

import pytest
import zenoh

from shared.messages import ErrorMsg, decode
from shared.service_loop import QueryLoop, reply_error
from shared.zenoh_config import open_session

KEY = "test/loop/echo"
ALIVE = "test/loop/alive"


@pytest.fixture()
def session():
    with open_session(None) as s:
        yield s


def ask(session, timeout: float = 5.0) -> list:
    return list(session.get(KEY, payload=b"ping", timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE))


def test_each_query_gets_its_handlers_reply(session):
    def echo(q):
        q.reply(KEY, b"pong:" + q.payload.to_bytes())

    with QueryLoop(session, KEY, echo, threads=2, name="echo"):
        replies = ask(session)
    assert [r.ok.payload.to_bytes() for r in replies] == [b"pong:ping"]


def test_queries_beyond_max_pending_are_refused_at_once(session):
    release, started = threading.Event(), threading.Event()

    def slow(q):
        started.set()
        release.wait(5)
        q.reply(KEY, b"done")

    with QueryLoop(session, KEY, slow, threads=1, name="slow", max_pending=1,
                   on_busy=lambda q: reply_error(q, "overloaded", "busy; try again")):
        first: list = []
        t = threading.Thread(target=lambda: first.extend(ask(session)))
        t.start()
        assert started.wait(5)
        refused = ask(session)
        release.set()
        t.join(10)
    assert decode(refused[0].err.payload.to_bytes(), ErrorMsg) == ErrorMsg(code="overloaded", message="busy; try again")
    assert str(refused[0].err.encoding) == "application/msgpack;cnlu.Error/1"
    assert [r.ok.payload.to_bytes() for r in first] == [b"done"]


def test_a_failing_handler_does_not_stop_the_loop(session):
    calls = []

    def flaky(q):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("boom")
        q.reply(KEY, b"ok")

    with QueryLoop(session, KEY, flaky, threads=1, name="flaky"):
        assert ask(session, timeout=2.0) == []  # finalised without a reply
        assert [r.ok.payload.to_bytes() for r in ask(session)] == [b"ok"]


def test_the_liveliness_token_lives_with_the_loop(session):
    loop = QueryLoop(session, KEY, lambda q: None, threads=1, name="alive", alive_key=ALIVE)
    with loop:
        assert [str(r.ok.key_expr) for r in session.liveliness().get(ALIVE, timeout=1.0)] == [ALIVE]
    assert [r for r in session.liveliness().get(ALIVE, timeout=1.0) if r.ok is not None] == []


def test_close_without_start_is_harmless(session):
    QueryLoop(session, KEY, lambda q: None, threads=1, name="idle").close()
