"""Helpers of the alarm-store tests: alarms to store, and a PostgreSQL server.

The server is the machine's at 127.0.0.1:5432 (trust auth, database ``test``) when it
answers; else a private one made with initdb and started with pg_ctl (from
/usr/lib/postgresql/*/bin) on a free port in a temporary folder, stopped at the end of the
session; else none, with the reason (the tests on PostgreSQL are then skipped with it).
``CHAINWATCH_TEST_PG=private`` skips the machine's server (to try the fallback),
``CHAINWATCH_TEST_PG=URL`` names another server.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote

from chainwatch.detection.alarms import Alarm
from chainwatch.monitor.broker import free_port

MACHINE_PG = "postgresql://127.0.0.1:5432/test"


def make_alarm(onset_s: float = 3.01, *, type: str = "breakage", side: str | None = "left",
               point: int | None = 37, **kw) -> Alarm:
    """An alarm as the detector raises one (the golden q15_f0 breakage by default)."""
    fields = dict(time=onset_s + 0.011, onset=onset_s, type=type, subtype=type, side=side,
                  point=point, point_low=None if point is None else point - 7,
                  point_high=None if point is None else point + 3,
                  severity=31303.3 if type == "breakage" else None,
                  severity_unit="N" if type == "breakage" else None, confidence=1.0,
                  statistic={"name": "glr", "value": 88.5, "threshold": 25.0})
    fields.update(kw)
    return Alarm(**fields)


def _answers(url: str) -> str | None:
    """None when a server at ``url`` takes a connection, else why not."""
    try:
        import psycopg
    except ImportError:
        return "psycopg is not installed (pip install 'chainwatch[live]')"
    try:
        with psycopg.connect(url, connect_timeout=3) as conn:
            conn.execute("SELECT 1")
    except psycopg.Error as exc:
        return f"{url}: {' '.join(str(exc).split())}"
    return None


@contextlib.contextmanager
def _private_server() -> Iterator[tuple[str | None, str]]:
    """A private server in a temporary folder: (URL, "") while it runs, or (None, why)."""
    bins = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if not bins:
        yield None, "no initdb in /usr/lib/postgresql/*/bin"
        return
    bindir = Path(bins[-1]).parent
    folder = Path(tempfile.mkdtemp(prefix="cw-pg-"))
    run_as: list[str] = []
    if os.geteuid() == 0:  # initdb refuses root: run the server as the postgres user
        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            shutil.rmtree(folder, ignore_errors=True)
            yield None, "running as root and there is no user postgres to run initdb as"
            return
        os.chown(folder, user.pw_uid, user.pw_gid)
        run_as = ["runuser", "-u", "postgres", "--"]
    data, port = folder / "data", free_port()
    started = False
    try:
        subprocess.run([*run_as, str(bindir / "initdb"), "-D", str(data), "-A", "trust",
                        "-U", "postgres"], check=True, capture_output=True, timeout=120)
        subprocess.run([*run_as, str(bindir / "pg_ctl"), "-D", str(data), "-w", "-l",
                        str(folder / "log"), "-o",
                        f"-p {port} -c listen_addresses=127.0.0.1 -k {folder} -c fsync=off",
                        "start"], check=True, capture_output=True, timeout=120)
        started = True
        url = f"postgresql://postgres@127.0.0.1:{port}/postgres"
        why = _answers(url)
        yield (None, f"private server: {why}") if why else (url, "")
    except (OSError, subprocess.SubprocessError) as exc:
        yield None, f"private server could not start: {' '.join(str(exc).split())}"
    finally:
        if started:
            subprocess.run([*run_as, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate",
                            "stop"], capture_output=True, timeout=60)
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def postgres_server() -> Iterator[tuple[str | None, str]]:
    """(base URL, "") of a server to test on, or (None, the reason there is none)."""
    choice = os.environ.get("CHAINWATCH_TEST_PG", "")
    if choice and choice != "private":
        why = _answers(choice)
        yield (None, why) if why else (choice, "")
        return
    if choice != "private":
        why = _answers(MACHINE_PG)
        if why is None:
            yield MACHINE_PG, ""
            return
    with _private_server() as (url, why_private):
        yield url, why_private


@contextlib.contextmanager
def fresh_schema(base_url: str) -> Iterator[str]:
    """A URL whose connections work in a new schema of their own, dropped afterwards."""
    import psycopg

    name = f"cw_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(base_url, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {name}")
    sep = "&" if "?" in base_url else "?"
    try:
        yield f"{base_url}{sep}options={quote(f'-csearch_path={name}')}"
    finally:
        with psycopg.connect(base_url, autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA IF EXISTS {name} CASCADE")
