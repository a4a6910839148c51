"""``chainwatch alarms list | show | ack | clear`` on a store a monitor wrote: what they
print, what they change, and one line ``error: ...`` with exit status 2 for an unknown id, a
bad state or time, a refused change and a missing store (which is not created)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from _store_helpers import fresh_schema, make_alarm, postgres_server
from chainwatch.cli import cli
from chainwatch.monitor.store import AlarmStore


def run(*args: str):
    return CliRunner().invoke(cli, list(args))


@pytest.fixture
def store_path(tmp_path):
    """A store with three alarms: two on face-3 (one acknowledged), one on face-4."""
    path = str(tmp_path / "alarms.db")
    with AlarmStore(path) as store:
        a = store.add("face-3", make_alarm(3.01, time_iso="2024-05-01T04:00:03.021+00:00"),
                      onset_sample=301, tail_distance_m=48.5).alarm_id
        store.add("face-4", make_alarm(5.0, type="jam", point=90, severity=2.0,
                                       severity_unit="factor",
                                       time_iso="2024-05-01T05:00:00.000+00:00"),
                  onset_sample=500, tail_distance_m=None)
        store.add("face-3", make_alarm(7.0, side="right", time_iso="2024-05-01T06:00:00Z"),
                  onset_sample=700, tail_distance_m=12.0)
        store.acknowledge(a, by="ann")
    return path


def test_list_as_text_and_json_with_filters(store_path):
    with AlarmStore(store_path) as store:
        every = [a.as_json() for a in store.alarms()]
    res = run("alarms", "list", "--store", store_path, "--json")
    assert res.exit_code == 0, res.output
    assert [json.loads(line) for line in res.output.splitlines()] == every
    res = run("alarms", "list", "--store", store_path)
    lines = res.output.splitlines()
    assert res.exit_code == 0 and len(lines) == 3
    assert lines[0].startswith(every[0]["id"]) and "acknowledged" in lines[0]
    assert "BREAKAGE left chain at point 37" in lines[0] and "48.5 m from the tail" in lines[0]
    assert "JAM" in lines[1] and "from the tail" not in lines[1]

    def ids(*extra):
        out = run("alarms", "list", "--store", store_path, "--json", *extra)
        assert out.exit_code == 0, out.output
        return [json.loads(line)["id"] for line in out.output.splitlines()]

    assert ids("--conveyor", "face-3") == [every[0]["id"], every[2]["id"]]
    assert ids("--state", "raised") == [every[1]["id"], every[2]["id"]]
    assert ids("--since", "2024-05-01T07:00:00.001+02:00") == [every[2]["id"]]
    assert ids("--conveyor", "face-9") == []
    res = run("alarms", "list", "--store", store_path, "--state", "cleared")
    assert res.exit_code == 0 and res.stdout == "" and "no alarm matches" in res.stderr


def test_show_by_a_prefix_of_the_id(store_path):
    with AlarmStore(store_path) as store:
        one = store.alarms()[0]
    res = run("alarms", "show", one.alarm_id[:6], "--store", store_path, "--json")
    assert res.exit_code == 0 and json.loads(res.output) == one.as_json()
    res = run("alarms", "show", one.alarm_id, "--store", store_path)
    assert res.exit_code == 0
    assert f"id            {one.alarm_id}" in res.output
    assert "from tail     48.5 m" in res.output and "onset sample  301" in res.output
    assert "acknowledged  " in res.output and " by ann" in res.output


def test_ack_then_clear_change_the_store_and_its_outbox(store_path):
    with AlarmStore(store_path) as store:
        raised = store.alarms(state="raised")[0].alarm_id
        before = len(store.outbox())
    res = run("alarms", "ack", raised, "--by", "bob", "--note", "fitter on the way",
              "--store", store_path)
    assert res.exit_code == 0, res.output
    assert res.output.startswith(f"{raised}  acknowledged")
    res = run("alarms", "clear", raised[:8], "--by", "cid", "--store", store_path)
    assert res.exit_code == 0, res.output
    with AlarmStore(store_path) as store:
        got = store.get(raised)
        new_rows = store.outbox()[before:]
    assert (got.state, got.acknowledged_by, got.acknowledged_note, got.cleared_by) == (
        "cleared", "bob", "fitter on the way", "cid")
    assert [(r.alarm_id, r.event) for r in new_rows] == [(raised, "acknowledged"),
                                                        (raised, "cleared")]


@pytest.mark.parametrize(("args", "message"), [
    (["show", "feedfeed"], "no alarm with id 'feedfeed'"),
    (["ack", "nothex", "--by", "ann"], "no alarm with id 'nothex'"),
    (["list", "--state", "open"], "state 'open': must be one of raised, acknowledged, cleared"),
    (["list", "--since", "last week"], "since 'last week': not an ISO-8601 time"),
    (["list", "--since", "0001-01-01T00:00+01:00"], "not an ISO-8601 time"),
    (["ack", "{acked}", "--by", "ann"], "is already acknowledged (acknowledged by ann at"),
    (["clear", "{raised}", "--by", "ann"], "it is raised (raised by monitor at"),
    (["ack", "{raised}", "--by", " "], "by: who made the change must be a non-empty name"),
])
def test_refusals_are_one_line_with_status_2(store_path, args, message):
    with AlarmStore(store_path) as store:
        ids = {"acked": store.alarms(state="acknowledged")[0].alarm_id,
               "raised": store.alarms(state="raised")[0].alarm_id}
        before = [a.as_json() for a in store.alarms()]
    res = run("alarms", *[a.format(**ids) for a in args], "--store", store_path)
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith("error: ") and res.stderr.count("\n") == 1
    assert message in res.stderr and res.stdout == ""
    with AlarmStore(store_path) as store:
        assert [a.as_json() for a in store.alarms()] == before


def test_a_missing_or_foreign_store_is_an_error_and_is_not_created(tmp_path):
    missing = tmp_path / "typo.db"
    res = run("alarms", "list", "--store", str(missing))
    assert res.exit_code == 2 and res.stderr.startswith("error: store")
    assert "no such file" in res.stderr and res.stderr.count("\n") == 1
    assert not missing.exists()
    text = tmp_path / "notes.txt"
    text.write_text("not a database\n" * 200)
    res = run("alarms", "show", "abcd", "--store", str(text))
    assert res.exit_code == 2 and "not a database" in res.stderr
    res = run("alarms", "list", "--store", "mysql://x/y")
    assert res.exit_code == 2 and "a postgresql:// URL" in res.stderr


def test_the_store_from_the_environment(store_path, monkeypatch):
    monkeypatch.setenv("CHAINWATCH_STORE", store_path)
    res = run("alarms", "list", "--json")
    assert res.exit_code == 0 and len(res.output.splitlines()) == 3


@pytest.fixture(scope="module")
def pg_base():
    with postgres_server() as found:
        yield found


def test_the_commands_on_postgresql(pg_base):
    url, why = pg_base
    if url is None:
        pytest.skip(f"no PostgreSQL server to test on: {why}")
    with fresh_schema(url) as target:
        with AlarmStore(target) as store:
            aid = store.add("face-3", make_alarm(), onset_sample=301,
                            tail_distance_m=48.5).alarm_id
        res = run("alarms", "ack", aid[:5], "--by", "ann", "--store", target)
        assert res.exit_code == 0, res.output
        res = run("alarms", "list", "--store", target, "--json")
        assert [json.loads(line)["state"] for line in res.output.splitlines()] == [
            "acknowledged"]
        res = run("alarms", "clear", aid, "--by", "ann", "--store", target)
        assert res.exit_code == 0, res.output
        with AlarmStore(target) as store:
            assert [r.event for r in store.outbox()] == ["raised", "acknowledged", "cleared"]
    res = run("alarms", "list", "--store", url + "?options=-csearch_path%3Dcw_no_such_schema")
    assert res.exit_code == 2 and "not a chainwatch alarm store" in res.stderr


def _three_alarms(path: str) -> list[str]:
    """Fill a store as the ``store_path`` fixture does; the ids."""
    with AlarmStore(path) as store:
        ids = [store.add(c, make_alarm(t, side=side), onset_sample=k,
                         tail_distance_m=1.0).alarm_id
               for k, (c, t, side) in enumerate([("face-3", 3.0, "left"),
                                                 ("face-4", 5.0, "right"),
                                                 ("face-3", 7.0, "right")])]
        store.acknowledge(ids[0], by="ann")
        return ids


def _snapshot(path: str) -> tuple[list[dict], int]:
    with AlarmStore(path, create=False) as store:
        return [a.as_json() for a in store.alarms()], len(store.outbox())


TEXT = st.text(st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=12)


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck), database=None)
@given(st.data())
def test_fuzz_the_alarms_commands(data):
    """Any arguments: exit 0, or 2 with one line ``error: ...`` and the store as it was; a
    change that went through wrote exactly one outbox row."""
    with tempfile.TemporaryDirectory() as folder:
        path = str(Path(folder) / "alarms.db")
        ids = _three_alarms(path)
        junk = Path(folder) / "junk.db"
        junk.write_bytes(b"\x00garbage" * 50)
        store = data.draw(st.sampled_from([path, path, path, str(junk),
                                           str(Path(folder) / "none.db")]))
        verb = data.draw(st.sampled_from(["list", "show", "ack", "clear"]))
        args = ["alarms", verb]
        if verb != "list":
            args.append(data.draw(st.one_of(st.sampled_from(ids),
                                            st.sampled_from(ids).map(lambda i: i[:5]),
                                            st.sampled_from(["", "face", "00000000"]), TEXT)))
        if verb == "list":
            for option, values in (("--state", ["raised", "cleared", "open"]),
                                   ("--since", ["2024-05-01", "2024-13-01", "now"]),
                                   ("--conveyor", ["face-3", "none"])):
                if data.draw(st.booleans()):
                    args += [option, data.draw(st.one_of(st.sampled_from(values), TEXT))]
        if verb in ("ack", "clear"):
            args += ["--by", data.draw(st.one_of(st.just("ann"), TEXT))]
            if data.draw(st.booleans()):
                args += ["--note", data.draw(TEXT)]
        if data.draw(st.booleans()):
            args.append("--json")
        before = _snapshot(path)
        res = run(*args, "--store", store)
        after = _snapshot(path)
        event(f"{verb} exit {res.exit_code}")
        assert res.exit_code in (0, 2), (args, res.output)
        assert "Traceback" not in res.output
        if res.exit_code == 2 and res.stderr.startswith("error: "):
            assert res.stderr.count("\n") == 1 and after == before
        elif res.exit_code == 2:  # click's own usage error (an option it cannot parse)
            assert res.stderr.startswith("Usage:") and after == before
        elif verb in ("ack", "clear"):
            assert after[1] == before[1] + 1
        else:
            assert after == before
    assert not Path(folder).exists()


PROBE = """
import sys
from click.testing import CliRunner
from chainwatch.cli import cli
for args in (["--help"], ["alarms", "--help"], ["alarms", "list", "--help"],
             ["alarms", "ack", "--help"]):
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, (args, res.output)
heavy = ("numpy", "psycopg", "sqlite3", "chainwatch.monitor.store")
print(",".join(m for m in heavy if m in sys.modules))
"""


def test_help_of_the_alarms_commands_loads_no_library():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    res = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""
