"""The alarm store (chainwatch.monitor.store) on SQLite and on a real PostgreSQL server:
idempotent inserts across restarts, the life cycle and its refusals, the outbox's order and
what survives, the resume record written with its step, a writer killed with SIGKILL, two
writer processes at once, and a property over any sequence of operations."""

from __future__ import annotations

import itertools
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _store_helpers import fresh_schema, make_alarm, postgres_server
from chainwatch.detection.alarms import ALARM_TYPES
from chainwatch.errors import ConfigError, StoreError, TransitionError, UnknownAlarmError
from chainwatch.monitor.store import (
    SCHEMA_VERSION,
    STATES,
    AlarmStore,
    NewAlarm,
    alarm_id,
)

T0 = datetime(2026, 5, 1, 4, 0, tzinfo=UTC)


def ticking_clock():
    """A wall clock that moves 1 s each time it is read, from T0."""
    ticks = itertools.count()
    return lambda: T0 + timedelta(seconds=next(ticks))


@pytest.fixture(scope="module")
def pg_base():
    with postgres_server() as found:
        yield found


@pytest.fixture(params=["sqlite", "postgresql"])
def target(request, tmp_path, pg_base):
    """A fresh store target: a SQLite file, or a schema of its own on the PostgreSQL
    server."""
    if request.param == "sqlite":
        yield str(tmp_path / "alarms.db")
        return
    url, why = pg_base
    if url is None:
        pytest.skip(f"no PostgreSQL server to test on: {why}")
    with fresh_schema(url) as schema_url:
        yield schema_url


def test_an_alarm_comes_back_as_it_went_in(target):
    a = make_alarm(extra={"low_tension": {"side": "left", "start_s": 2.9, "end_s": 3.0,
                                          "point": 36, "min_n": 812.0}},
                   time_iso="2024-05-01T04:00:03.021+00:00")
    with AlarmStore(target, clock=ticking_clock()) as store:
        ins = store.add("face-3", a, onset_sample=3010, tail_distance_m=48.5, by="monitor-7")
        got = store.get(ins.alarm_id)
    assert ins.new and ins.alarm_id == alarm_id("face-3", "breakage", "left", 3010)
    assert got.alarm == a.as_json()
    assert (got.conveyor, got.onset_sample, got.tail_distance_m) == ("face-3", 3010, 48.5)
    assert (got.state, got.raised_by, got.raised_at) == (
        "raised", "monitor-7", "2026-05-01T04:00:00.000000+00:00")
    assert got.as_json()["id"] == ins.alarm_id and "acknowledged_at" not in got.as_json()


def test_the_same_alarm_after_a_restart_is_not_stored_twice(target):
    alarms = [make_alarm(3.0 + k, point=10 + k) for k in range(4)]
    with AlarmStore(target) as store:
        first = [store.add("c", a, onset_sample=300 + 100 * k, tail_distance_m=2.0 * k)
                 for k, a in enumerate(alarms[:3])]
    # a restarted monitor re-raises the last two (its confidence has moved: same alarm) and
    # raises one new
    with AlarmStore(target) as store:
        again = [store.add("c", replace(a, confidence=0.8), onset_sample=300 + 100 * k,
                           tail_distance_m=2.0 * k) for k, a in enumerate(alarms[1:3], 1)]
        new = store.add("c", alarms[3], onset_sample=600, tail_distance_m=6.0)
        stored = store.alarms()
        outbox = store.outbox()
    assert all(i.new for i in first) and new.new and not any(i.new for i in again)
    assert [i.alarm_id for i in again] == [i.alarm_id for i in first[1:]]
    assert sorted(a.alarm_id for a in stored) == sorted(
        [i.alarm_id for i in first] + [new.alarm_id])
    assert {a.alarm["confidence"] for a in stored} == {1.0}  # the first one kept
    assert [r.event for r in outbox] == ["raised"] * 4


def test_the_id_is_conveyor_type_side_and_onset_sample():
    base = alarm_id("c", "jam", "left", 10)
    assert base == alarm_id("c", "jam", "left", 10)
    others = {alarm_id("d", "jam", "left", 10), alarm_id("c", "stuck", "left", 10),
              alarm_id("c", "jam", "right", 10), alarm_id("c", "jam", None, 10),
              alarm_id("c", "jam", "left", 11)}
    assert base not in others and len(others) == 5
    assert len(base) == 16 and int(base, 16) >= 0


def test_life_cycle_with_who_and_when_and_its_refusals(target):
    with AlarmStore(target, clock=ticking_clock()) as store:
        aid = store.add("c", make_alarm(), onset_sample=301, tail_distance_m=1.0).alarm_id
        with pytest.raises(TransitionError, match=r"raised .*not acknowledged; acknowledge"):
            store.clear(aid, by="ann")
        acked = store.acknowledge(aid, by=" ann ", note="crew sent")
        with pytest.raises(TransitionError, match=r"already acknowledged .*by ann"):
            store.acknowledge(aid, by="bob")
        cleared = store.clear(aid, by="bob")
        for change in (store.acknowledge, store.clear):
            with pytest.raises(TransitionError, match=r"cleared .*by bob"):
                change(aid, by="cid")
        with pytest.raises(UnknownAlarmError, match="no alarm with id 'feedfeedfeedfeed'"):
            store.acknowledge("feedfeedfeedfeed", by="ann")
        with pytest.raises(ConfigError, match=r"by: .*non-empty"):
            store.acknowledge(aid, by="  ")
        got = store.get(aid)
        events = [(r.event, r.payload["by"], r.payload["alarm"]["state"])
                  for r in store.outbox()]
    assert acked.state == "acknowledged" and cleared == got
    assert got.history() == [
        ("raised", "2026-05-01T04:00:00.000000+00:00", "monitor", None),
        ("acknowledged", "2026-05-01T04:00:01.000000+00:00", "ann", "crew sent"),
        ("cleared", "2026-05-01T04:00:02.000000+00:00", "bob", None)]
    # each refusal left no outbox row
    assert events == [("raised", "monitor", "raised"), ("acknowledged", "ann", "acknowledged"),
                      ("cleared", "bob", "cleared")]


def test_outbox_in_order_sent_only_when_marked_and_pending_survives_restart(target):
    with AlarmStore(target) as store:
        ids = [store.add("c", make_alarm(3.0 + k), onset_sample=k,
                         tail_distance_m=None).alarm_id for k in range(3)]
        store.acknowledge(ids[1], by="ann")
        store.add("d", make_alarm(9.0), onset_sample=9, tail_distance_m=None)
        store.clear(ids[1], by="ann")
        rows = store.pending()
        assert [(r.alarm_id, r.event) for r in rows] == [
            (ids[0], "raised"), (ids[1], "raised"), (ids[2], "raised"),
            (ids[1], "acknowledged"), (alarm_id("d", "breakage", "left", 9), "raised"),
            (ids[1], "cleared")]
        assert [r.outbox_id for r in rows] == sorted(r.outbox_id for r in rows)
        assert [r.outbox_id for r in store.pending(limit=2)] == [r.outbox_id for r in rows[:2]]
        # the publisher got the broker's acknowledgement of the first two, then died
        assert store.mark_sent([rows[0].outbox_id, rows[1].outbox_id]) == 2
    with AlarmStore(target) as store:
        assert [r.outbox_id for r in store.pending()] == [r.outbox_id for r in rows[2:]]
        assert store.mark_sent([rows[1].outbox_id, rows[2].outbox_id]) == 1  # one was sent
        assert len(store.outbox()) == 6
        assert [r.sent_at is None for r in store.outbox()] == [False] * 3 + [True] * 3
        assert store.mark_sent([]) == 0


def _where(store, conveyor):
    r = store.resume(conveyor)
    return r.sample_time_s, r.sequence


def test_the_resume_record_is_written_with_its_step_or_not_at_all(target):
    with AlarmStore(target) as store:
        assert store.resume("c") is None
        out = store.record_step("c", [NewAlarm(make_alarm(1.0), 100, 3.0)],
                                sample_time_s=1.25, sequence=125)
        assert _where(store, "c") == (1.25, 125) and out[0].new
        bad_step = [NewAlarm(make_alarm(1.3), 130, 3.0),
                    NewAlarm(make_alarm(1.4, type="meltdown"), 140, 3.0)]
        with pytest.raises(ConfigError, match=r"alarm.type 'meltdown'"):
            store.record_step("c", bad_step, sample_time_s=1.5, sequence=150)
        with pytest.raises(StoreError, match="sequence 120 is before the stored 125"):
            store.record_step("c", [NewAlarm(make_alarm(1.2), 120, 3.0)],
                              sample_time_s=1.2, sequence=120)
        # neither refused step wrote anything: no alarm, no outbox row, no resume
        assert len(store.alarms()) == 1 and len(store.outbox()) == 1
        assert _where(store, "c") == (1.25, 125)
        store.record_step("c", [], sample_time_s=1.5, sequence=150)
        store.record_step("d", [], sample_time_s=0.5, sequence=3)
    with AlarmStore(target) as store:
        assert _where(store, "c") == (1.5, 150) and _where(store, "d") == (0.5, 3)


def test_filters_of_the_list(target):
    with AlarmStore(target, clock=ticking_clock()) as store:
        a = store.add("c", make_alarm(1.0, time_iso="2024-05-01T04:00:01.011+00:00"),
                      onset_sample=1, tail_distance_m=1.0).alarm_id
        b = store.add("d", make_alarm(2.0, time_iso="2024-05-01T06:00:00.000+02:00"),
                      onset_sample=2, tail_distance_m=1.0).alarm_id
        c = store.add("c", make_alarm(3.0), onset_sample=3, tail_distance_m=1.0).alarm_id
        store.acknowledge(a, by="ann")

        def ids(**kw):
            return [x.alarm_id for x in store.alarms(**kw)]

        # b is 04:00:00 UTC, a 04:00:01; c has no time_iso: listed at when it was stored
        assert ids() == [b, a, c]
        assert ids(conveyor="c") == [a, c] and ids(state="raised") == [b, c]
        assert ids(since="2024-05-01T04:00:00.5Z") == [a, c]
        assert ids(since="2024-05-01T06:00:00.5+02:00") == [a, c]
        assert ids(since="2026-05-01") == [c] and ids(conveyor="c", state="cleared") == []
        with pytest.raises(ConfigError, match="state 'open': must be one of raised"):
            store.alarms(state="open")
        with pytest.raises(ConfigError, match="since 'yesterday': not an ISO-8601"):
            store.alarms(since="yesterday")
        assert store.resolve(a[:6]) == a and store.resolve(a.upper()) == a
        with pytest.raises(UnknownAlarmError, match="no alarm with id 'zz'"):
            store.resolve("zz")


@pytest.mark.parametrize(("kw", "message"), [
    (dict(onset_sample=-1), "onset_sample -1: must be an integer >= 0"),
    (dict(onset_sample=True), "onset_sample True"),
    (dict(tail_distance_m=float("nan")), "tail_distance_m nan: must be a finite"),
    (dict(tail_distance_m=-2.0), "tail_distance_m -2.0"),
    (dict(alarm={"type": "jam"}), "alarm: .*missing"),
    (dict(alarm={**make_alarm().as_json(), "colour": "red"}), "unknown field.* colour"),
    (dict(alarm=make_alarm(side="up")), "alarm.side 'up'"),
    (dict(conveyor=""), "conveyor: must be a non-empty name"),
])
def test_bad_input_is_refused_naming_the_field(tmp_path, kw, message):
    args = dict(conveyor="c", alarm=make_alarm(), onset_sample=5, tail_distance_m=1.0) | kw
    with AlarmStore(tmp_path / "a.db") as store:
        with pytest.raises(ConfigError, match=message):
            store.add(args.pop("conveyor"), args.pop("alarm"), **args)
        assert store.alarms() == [] and store.outbox() == []


def test_a_dict_alarm_is_stored_as_the_alarm_it_describes(tmp_path):
    a = make_alarm(type="sensor", subtype="sensor-bias", side="right", point=12,
                   severity=2500.0, severity_unit="N")
    with AlarmStore(tmp_path / "a.db") as store:
        one = store.get(store.add("c", a.as_json(), onset_sample=7, tail_distance_m=9.0)[0])
    assert one.alarm == a.as_json() and one.alarm_id == alarm_id("c", "sensor", "right", 7, 12)
    # another sensor failing at the same sample is another alarm
    b = make_alarm(type="sensor", subtype="sensor-bias", side="right", point=22)
    with AlarmStore(tmp_path / "a.db") as store:
        assert store.add("c", b, onset_sample=7, tail_distance_m=19.0).new


def test_what_is_not_a_store_is_refused(tmp_path):
    with pytest.raises(StoreError, match="no such file"):
        AlarmStore(tmp_path / "none.db", create=False)
    assert not (tmp_path / "none.db").exists()
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not sqlite at all " * 100)
    with pytest.raises(StoreError, match=r"junk.db'.*not a database"):
        AlarmStore(junk, create=False)
    with pytest.raises(StoreError, match="is a folder"):
        AlarmStore(tmp_path)
    with pytest.raises(StoreError, match="no folder"):
        AlarmStore(tmp_path / "no" / "a.db")
    other = tmp_path / "other.db"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE t (x)")
    with pytest.raises(StoreError, match="not a chainwatch alarm store"):
        AlarmStore(other, create=False)
    with sqlite3.connect(other) as conn:  # refused before anything was changed in it
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "delete"


def test_sqlite_is_in_wal_mode_and_a_newer_schema_is_refused(tmp_path):
    path = tmp_path / "a.db"
    AlarmStore(path).close()
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        conn.execute("UPDATE cw_meta SET value = ? WHERE key = 'schema_version'",
                     (str(SCHEMA_VERSION + 1),))
    with pytest.raises(StoreError, match=f"schema version {SCHEMA_VERSION + 1}, this "):
        AlarmStore(path)


def test_a_password_is_not_shown_in_a_message():
    pytest.importorskip("psycopg")
    with pytest.raises(StoreError, match="cannot connect") as err:
        AlarmStore("postgresql://ann:s3cret@127.0.0.1:1/test", busy_timeout_s=1)
    assert "s3cret" not in str(err.value) and "ann:***@" in str(err.value)


def test_threads_may_share_one_store(tmp_path):
    with AlarmStore(tmp_path / "a.db", durable=False) as store:
        def write(first):
            for k in range(first, first + 40):
                store.add("c", make_alarm(), onset_sample=k, tail_distance_m=None)

        threads = [threading.Thread(target=write, args=(first,)) for first in (0, 20)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(a.onset_sample for a in store.alarms()) == list(range(60))
        assert len(store.outbox()) == 60


def test_a_lost_postgresql_connection_is_made_again(pg_base):
    url, why = pg_base
    if url is None:
        pytest.skip(f"no PostgreSQL server to test on: {why}")
    import psycopg

    with fresh_schema(url) as target, AlarmStore(target) as store:
        store.add("c", make_alarm(), onset_sample=1, tail_distance_m=None)
        with psycopg.connect(url, autocommit=True) as admin:  # the server drops the session
            admin.execute("SELECT pg_terminate_backend(%s)", (store._db.conn.info.backend_pid,))
        with pytest.raises(StoreError, match="terminating connection"):
            store.add("c", make_alarm(), onset_sample=2, tail_distance_m=None)
        assert store.add("c", make_alarm(), onset_sample=2, tail_distance_m=None).new
        assert [a.onset_sample for a in store.alarms()] == [1, 2]
        assert len(store.outbox()) == 2


# ---------------------------------------------------------------------------------------------
# other processes: killed, and two at once

WRITER = """
import os, sys, time
from _store_helpers import make_alarm
from chainwatch.monitor.store import AlarmStore, NewAlarm
target, conveyor, mode, first, count, go, durable = sys.argv[1:8]
store = AlarmStore(target, durable=durable == "durable")
while not os.path.exists(go):
    time.sleep(0.002)
for seq in range(int(first), int(first) + int(count)):
    entry = NewAlarm(make_alarm(seq * 0.01, point=1 + seq % 146), seq, 0.01 * seq)
    if mode == "steps":
        store.record_step(conveyor, [entry], sample_time_s=seq * 0.01, sequence=seq,
                          by=f"writer-{first}")
    else:
        store.add(conveyor, entry.alarm, onset_sample=seq, tail_distance_m=0.01 * seq,
                  by=f"writer-{first}")
    print(seq, flush=True)
"""


def _writer(target: str, conveyor: str, mode: str, first: int, count: int, go: Path,
            durable: bool = True) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", WRITER, target, conveyor, mode, str(first),
                             str(count), str(go), "durable" if durable else "fast"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("durable", [True, False], ids=["durable", "fast"])
def test_a_writer_killed_mid_stream_leaves_every_committed_step_whole(target, tmp_path,
                                                                     durable):
    go = tmp_path / "go"
    go.touch()
    proc = _writer(target, "c", "steps", 0, 10**6, go, durable)
    printed = [int(proc.stdout.readline()) for _ in range(40)]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    if not target.startswith("postgresql"):
        with sqlite3.connect(target) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    with AlarmStore(target) as store:
        last = store.resume("c").sequence
        stored = sorted(a.onset_sample for a in store.alarms())
        outbox = store.outbox()
        # every step whose commit was seen is there; the steps form an unbroken run up to
        # the resume record's (a step's alarm and its resume record went in together)
        assert set(printed) <= set(stored) and stored == list(range(last + 1))
        assert sorted(r.alarm_id for r in outbox) == sorted(a.alarm_id for a in store.alarms())
        assert store.add("c", make_alarm(), onset_sample=last + 1, tail_distance_m=0.0).new


def test_two_writer_processes_lose_no_row_and_store_none_twice(target, tmp_path):
    go, n = tmp_path / "go", 120
    procs = [_writer(target, "c", "adds", 0, n, go), _writer(target, "c", "adds", n // 2, n, go)]
    go.touch()
    results = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in results]
    with AlarmStore(target) as store:
        stored = sorted(a.onset_sample for a in store.alarms())
        outbox = store.outbox()
    assert stored == list(range(n + n // 2))
    assert sorted(r.alarm_id for r in outbox) == sorted(
        alarm_id("c", "breakage", "left", k) for k in stored)
    assert [r.outbox_id for r in outbox] == sorted({r.outbox_id for r in outbox})
    # each writer's own rows are in the order it wrote them
    for who in ("writer-0", f"writer-{n // 2}"):
        mine = [r.payload["alarm"]["onset_sample"] for r in outbox if r.payload["by"] == who]
        assert mine == sorted(mine)


# ---------------------------------------------------------------------------------------------
# the law over any sequence of operations

KEYS = st.tuples(st.sampled_from(["c1", "c2"]), st.sampled_from(ALARM_TYPES),
                 st.sampled_from(["left", "right"]), st.integers(0, 3))
OPS = st.lists(st.one_of(
    st.tuples(st.just("add"), KEYS, st.floats(0.5, 1.0)),
    st.tuples(st.just("step"), st.lists(KEYS, max_size=3)),
    st.tuples(st.sampled_from(["acknowledged", "cleared"]), KEYS),
    st.tuples(st.just("send"), st.integers(0, 3)),
    st.tuples(st.just("reopen")),
), max_size=25)


def _id(key) -> str:
    """The id :func:`_entry`'s alarm of ``key`` gets (its sensor point is make_alarm's)."""
    return alarm_id(*key, point=37)


def _entry(key, confidence=1.0):
    _, type_, side, onset = key
    return NewAlarm(make_alarm(1.0 + onset, type=type_, side=side, confidence=confidence),
                    onset, 1.5 * onset)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(OPS)
def test_any_sequence_keeps_one_alarm_an_id_and_one_outbox_row_a_change(ops):
    """Whatever is added (again and again), acknowledged, cleared, sent or restarted: the
    store holds exactly the distinct ids, each in the state the rules give it; the outbox
    holds one row per alarm plus one per allowed change, in order, each alarm's events being
    raised, acknowledged, cleared as far as it got; refused changes leave no trace."""
    model: dict[str, str] = {}
    changes = sent = 0
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "a.db"
        store = AlarmStore(path)
        try:
            for op in ops:
                if op[0] == "add":
                    e = _entry(op[1], op[2])
                    new = store.add(op[1][0], e.alarm, onset_sample=e.onset_sample,
                                    tail_distance_m=e.tail_distance_m).new
                    assert new == (_id(op[1]) not in model)
                    model.setdefault(_id(op[1]), "raised")
                elif op[0] == "step":
                    for key in op[1]:
                        store.record_step(key[0], [_entry(key)])
                        model.setdefault(_id(key), "raised")
                elif op[0] == "send":
                    rows = store.pending(limit=op[1])
                    sent += store.mark_sent([r.outbox_id for r in rows])
                elif op[0] == "reopen":
                    store.close()
                    store = AlarmStore(path)
                else:
                    to, aid = op[0], _id(op[1])
                    change = store.acknowledge if to == "acknowledged" else store.clear
                    if aid not in model:
                        with pytest.raises(UnknownAlarmError):
                            change(aid, by="op")
                    elif STATES.index(model[aid]) + 1 != STATES.index(to):
                        with pytest.raises(TransitionError):
                            change(aid, by="op")
                    else:
                        assert change(aid, by="op").state == to
                        model[aid] = to
                        changes += 1
            stored = {a.alarm_id: a.state for a in store.alarms()}
            outbox = store.outbox()
            pending = store.pending(limit=None)
        finally:
            store.close()
    assert stored == model
    assert len(outbox) == len(model) + changes
    assert [r.outbox_id for r in outbox] == sorted({r.outbox_id for r in outbox})
    for aid, state in model.items():
        assert [r.event for r in outbox if r.alarm_id == aid] == list(
            STATES[:STATES.index(state) + 1])
    assert len(pending) == len(outbox) - sent
    assert [r.outbox_id for r in pending] == [r.outbox_id for r in outbox if r.sent_at is None]
