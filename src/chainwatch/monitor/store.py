"""The alarm store of the live monitor: alarms per conveyor with their life cycle, an outbox
for the publisher, and a resume record per conveyor; in SQLite (one file, the default) or in
PostgreSQL (a ``postgresql://`` URL, with the optional extra ``chainwatch[live]``).

* **Alarms** are kept under a stable id, :func:`alarm_id` of conveyor, type, side and onset
  sample, so an alarm raised again (by a monitor restarted over samples it had seen) is
  recognised and not stored twice: :meth:`AlarmStore.add` is idempotent.  Each has its
  distance from the tail sprocket (m, given by the caller) and a life cycle
  ``raised -> acknowledged -> cleared``, each change with who and when (UTC); any other change
  is refused (:class:`~chainwatch.errors.TransitionError`).
* **The outbox** gets one row for every alarm stored and every change of state, in the same
  transaction.  The publisher reads :meth:`AlarmStore.pending` in order and calls
  :meth:`AlarmStore.mark_sent` only once the broker acknowledged; unsent rows outlive a
  restart.
* **The resume record** of a conveyor (time and sequence number of the last sample
  processed) is written by :meth:`AlarmStore.record_step` in the transaction of that step's
  alarms, so a restarted monitor goes on where its last committed step ended.

Every write is one transaction: a process killed at any moment (SIGKILL) leaves the committed
steps whole and nothing of the one in progress. SQLite runs in WAL mode (fully synchronised
unless ``durable=False``), writers take the write lock when they begin (``BEGIN IMMEDIATE``)
and wait for each other up to ``busy_timeout_s``; on PostgreSQL every writing transaction takes
one advisory lock first, so that outbox ids are in commit order there too. The schema (tables
``cw_meta``, ``cw_alarms``, ``cw_outbox``, ``cw_resume``; see docs/alarm-store.md) is created
when absent and carries a version number.

Examples
--------
>>> import tempfile, pathlib
>>> from chainwatch.detection.alarms import Alarm
>>> path = pathlib.Path(tempfile.mkdtemp()) / "alarms.db"
>>> a = Alarm(time=12.5, type="breakage", side="left", point=40, point_low=38, point_high=42,
...           severity=5.2e4, severity_unit="N", confidence=0.97,
...           statistic={"name": "glr", "value": 88.0, "threshold": 25.0}, onset=12.49)
>>> with AlarmStore(path) as store:
...     first = store.add("face-3", a, onset_sample=1249, tail_distance_m=48.0)
...     again = store.add("face-3", a, onset_sample=1249, tail_distance_m=48.0)
...     _ = store.acknowledge(first.alarm_id, by="shift lead")
...     [row.event for row in store.pending()]
['raised', 'acknowledged']
>>> first.new, again.new, first.alarm_id == again.alarm_id
(True, False, True)
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple
from urllib.parse import urlsplit, urlunsplit

from chainwatch.detection.alarms import ALARM_TYPES, Alarm
from chainwatch.errors import ConfigError, StoreError, TransitionError, UnknownAlarmError
from chainwatch.fileio import strict_json

__all__ = [
    "SCHEMA_VERSION",
    "STATES",
    "AlarmStore",
    "Inserted",
    "NewAlarm",
    "OutboxRow",
    "Resume",
    "StoredAlarm",
    "alarm_id",
    "is_postgres",
    "parse_utc",
]

#: Version of the tables' layout, kept in ``cw_meta``; a store of another version is refused.
SCHEMA_VERSION = 1
#: The states of an alarm's life cycle, in order.
STATES = ("raised", "acknowledged", "cleared")
#: The state each change starts from: a change from any other state is refused.
_FROM = {"acknowledged": "raised", "cleared": "acknowledged"}
_SIDES = ("left", "right")
#: Key of the advisory lock every writing transaction takes on PostgreSQL.
_PG_LOCK_KEY = 0x63776C6172  # "cwlar"
_CHUNK = 500

#: The columns of ``cw_alarms``: (name, SQL type, constraint), in order.
ALARM_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("alarm_id", "TEXT", "PRIMARY KEY"),
    ("conveyor", "TEXT", "NOT NULL"),
    ("onset_sample", "BIGINT", "NOT NULL"),
    ("tail_distance_m", "DOUBLE PRECISION", ""),
    ("event_utc", "TEXT", "NOT NULL"),
    ("time_s", "DOUBLE PRECISION", "NOT NULL"),
    ("onset_s", "DOUBLE PRECISION", ""),
    ("time_iso", "TEXT", ""),
    ("onset_iso", "TEXT", ""),
    ("type", "TEXT", "NOT NULL"),
    ("subtype", "TEXT", ""),
    ("side", "TEXT", ""),
    ("point", "INTEGER", ""),
    ("point_low", "INTEGER", ""),
    ("point_high", "INTEGER", ""),
    ("severity", "DOUBLE PRECISION", ""),
    ("severity_unit", "TEXT", ""),
    ("confidence", "DOUBLE PRECISION", "NOT NULL"),
    ("statistic", "TEXT", "NOT NULL"),
    ("detector", "TEXT", "NOT NULL"),
    ("extra", "TEXT", "NOT NULL"),
    ("state", "TEXT", "NOT NULL"),
    ("raised_at", "TEXT", "NOT NULL"),
    ("raised_by", "TEXT", "NOT NULL"),
    ("acknowledged_at", "TEXT", ""),
    ("acknowledged_by", "TEXT", ""),
    ("acknowledged_note", "TEXT", ""),
    ("cleared_at", "TEXT", ""),
    ("cleared_by", "TEXT", ""),
    ("cleared_note", "TEXT", ""),
)
_NAMES = tuple(c[0] for c in ALARM_COLUMNS)
#: The columns holding the detector's alarm fields, and those of the life cycle.
_FIELD_COLUMNS = _NAMES[_NAMES.index("time_s"):_NAMES.index("state")]
_LIFE_COLUMNS = _NAMES[_NAMES.index("state"):]
#: Alarm fields kept in a column of another name (seconds named as such).
_RENAMED = {"time": "time_s", "onset": "onset_s"}
_JSON_FIELDS = ("statistic", "extra")
_OUTBOX_COLUMNS = ("outbox_id", "alarm_id", "conveyor", "event", "payload", "created_at",
                   "sent_at")


def _ddl(identity: str) -> list[str]:
    """The statements creating the schema (each ``IF NOT EXISTS``); ``identity`` is the
    back-end's auto-increasing integer key."""
    cols = ", ".join(" ".join(p for p in c if p) for c in ALARM_COLUMNS)
    states = ", ".join(f"'{s}'" for s in STATES)
    return [
        "CREATE TABLE IF NOT EXISTS cw_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        f"CREATE TABLE IF NOT EXISTS cw_alarms ({cols}, CHECK (state IN ({states})))",
        "CREATE INDEX IF NOT EXISTS cw_alarms_by_time ON cw_alarms (event_utc, alarm_id)",
        f"CREATE TABLE IF NOT EXISTS cw_outbox (outbox_id {identity}, "
        "alarm_id TEXT NOT NULL REFERENCES cw_alarms (alarm_id), conveyor TEXT NOT NULL, "
        "event TEXT NOT NULL, payload TEXT NOT NULL, created_at TEXT NOT NULL, sent_at TEXT)",
        "CREATE INDEX IF NOT EXISTS cw_outbox_pending ON cw_outbox (outbox_id) "
        "WHERE sent_at IS NULL",
        "CREATE TABLE IF NOT EXISTS cw_resume (conveyor TEXT PRIMARY KEY, "
        "sample_time_s DOUBLE PRECISION NOT NULL, sequence BIGINT NOT NULL, "
        "updated_at TEXT NOT NULL)",
    ]


# ---------------------------------------------------------------------------------------------
# plain values


def alarm_id(conveyor: str, type: str, side: str | None, onset_sample: int,
             point: int | None = None) -> str:
    """The stable id of an alarm: 16 hex digits of the SHA-256 of conveyor, type, side and
    onset sample, and for a sensor alarm its sensor's point (two sensors failing at the same
    sample are two alarms); the same alarm raised again gets the same id.

    >>> alarm_id("face-3", "breakage", "left", 1249)
    'dc7b0a0137dad2dd'
    >>> a, b = (alarm_id("face-3", "sensor", "left", 1249, p) for p in (5, 15))
    >>> a == b
    False
    """
    parts = [conveyor, type, side or "", str(int(onset_sample))]
    if type == "sensor":
        parts.append("" if point is None else str(int(point)))
    return hashlib.sha256("\x1f".join(parts).encode()).hexdigest()[:16]


def is_postgres(target: str | os.PathLike[str]) -> bool:
    """Whether a store target names a PostgreSQL database (a ``postgresql://`` or
    ``postgres://`` URL) rather than a SQLite file."""
    return str(target).startswith(("postgresql://", "postgres://"))


def _utc_text(when: datetime) -> str:
    """A time as fixed-width ISO-8601 UTC with microseconds (text order = time order); a time
    without zone is taken as UTC."""
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return when.astimezone(UTC).isoformat(timespec="microseconds")


def parse_utc(text: str | datetime, *, field: str = "since") -> str:
    """An ISO-8601 time (``2024-05-01``, ``2024-05-01T04:00Z``, ``...+02:00``; no zone means
    UTC) as the store's UTC text.

    Raises
    ------
    ConfigError
        Naming ``field`` and the value, if it is not an ISO-8601 time.
    """
    if isinstance(text, datetime):
        return _utc_text(text)
    try:
        return _utc_text(datetime.fromisoformat(str(text).strip()))
    except (ValueError, OverflowError):  # not a time; a time out of datetime's range in UTC
        raise ConfigError(f"{field} {text!r}: not an ISO-8601 time (e.g. 2024-05-01, "
                          "2024-05-01T04:00:00Z or 2024-05-01T06:00:00+02:00)") from None


def _now() -> datetime:
    return datetime.now(UTC)


def _who(by: str, field: str) -> str:
    if not isinstance(by, str) or not by.strip():
        raise ConfigError(f"{field}: who made the change must be a non-empty name (got {by!r})")
    return by.strip()


def _display(target: str) -> str:
    """A store target for messages: a URL's password replaced by ``***``."""
    if not is_postgres(target):
        return target
    parts = urlsplit(target)
    if parts.password is None:
        return target
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return urlunsplit(parts._replace(netloc=netloc))


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# ---------------------------------------------------------------------------------------------
# records


@dataclass(frozen=True)
class NewAlarm:
    """An alarm to store: the detector's alarm, the index of its onset sample in the
    conveyor's stream (part of its id) and its distance from the tail sprocket (m; None when
    the alarm has no point)."""

    alarm: Alarm | Mapping[str, Any]
    onset_sample: int
    tail_distance_m: float | None


class Inserted(NamedTuple):
    """What :meth:`AlarmStore.add` did: the alarm's id, and whether it was new (False: the
    same alarm was stored before and nothing changed)."""

    alarm_id: str
    new: bool


@dataclass(frozen=True)
class StoredAlarm:
    """An alarm as stored: its id, conveyor, onset sample, distance from the tail sprocket
    (m), the detector's alarm fields (``alarm``, as :meth:`Alarm.as_json
    <chainwatch.detection.alarms.Alarm.as_json>`), its state and who changed it when (UTC
    ISO-8601, see the module docstring)."""

    alarm_id: str
    conveyor: str
    onset_sample: int
    tail_distance_m: float | None
    alarm: dict[str, Any]
    state: str
    raised_at: str
    raised_by: str
    acknowledged_at: str | None = None
    acknowledged_by: str | None = None
    acknowledged_note: str | None = None
    cleared_at: str | None = None
    cleared_by: str | None = None
    cleared_note: str | None = None

    def as_json(self) -> dict[str, Any]:
        """One JSON-safe dict: ``id``, ``conveyor``, ``state``, ``onset_sample``,
        ``tail_distance_m``, the alarm's fields, then the life cycle's (None ones left out)."""
        out: dict[str, Any] = {"id": self.alarm_id, "conveyor": self.conveyor,
                               "state": self.state, "onset_sample": self.onset_sample,
                               "tail_distance_m": self.tail_distance_m, **self.alarm}
        for name in _LIFE_COLUMNS[1:]:
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        return out

    def summary(self) -> str:
        """The detector's readable line of the alarm (:meth:`Alarm.line
        <chainwatch.detection.alarms.Alarm.line>`, without its ``ALARM`` prefix)."""
        return Alarm(**self.alarm).line().removeprefix("ALARM ")

    def line(self) -> str:
        """Readable one-line form: id, state, conveyor, the distance from the tail and the
        alarm's own line."""
        where = "" if self.tail_distance_m is None else (
            f", {self.tail_distance_m:.1f} m from the tail")
        return f"{self.alarm_id}  {self.state:<12}  {self.conveyor}{where}: {self.summary()}"

    def history(self) -> list[tuple[str, str, str, str | None]]:
        """The life cycle so far: (state, when, who, note) of each change, oldest first."""
        out: list[tuple[str, str, str, str | None]] = [
            ("raised", self.raised_at, self.raised_by, None)]
        for state in STATES[1:]:
            when = getattr(self, f"{state}_at")
            if when is not None:
                out.append((state, when, getattr(self, f"{state}_by"),
                            getattr(self, f"{state}_note")))
        return out


@dataclass(frozen=True)
class OutboxRow:
    """One row of the outbox: its id (increasing in commit order), the alarm, conveyor, the
    event (``raised``, ``acknowledged``, ``cleared``), the message to publish (``payload``:
    event, at, by, note and the alarm as :meth:`StoredAlarm.as_json` after the event), when
    it was written and when it was marked sent (None while pending)."""

    outbox_id: int
    alarm_id: str
    conveyor: str
    event: str
    payload: dict[str, Any]
    created_at: str
    sent_at: str | None


@dataclass(frozen=True)
class Resume:
    """Where a conveyor's monitor was: the time (s, the stream's axis) and sequence number of
    the last sample whose step was committed, and when (UTC)."""

    conveyor: str
    sample_time_s: float
    sequence: int
    updated_at: str


def _alarm_dict(alarm: Alarm | Mapping[str, Any]) -> dict[str, Any]:
    """The alarm's fields as :meth:`Alarm.as_json`, checked."""
    if not isinstance(alarm, Alarm):
        if not isinstance(alarm, Mapping):
            raise ConfigError(f"alarm: an Alarm or a dict of its fields (got "
                              f"{type(alarm).__name__})")
        known = {f.name for f in fields(Alarm)}
        unknown = sorted(set(alarm) - known)
        if unknown:
            raise ConfigError(f"alarm: unknown field(s) {', '.join(unknown)}")
        try:
            alarm = Alarm(**alarm)
        except TypeError as exc:
            raise ConfigError(f"alarm: {exc}") from None
    d = alarm.as_json()
    if not isinstance(d["type"], str) or d["type"] not in ALARM_TYPES:
        raise ConfigError(f"alarm.type {d['type']!r}: must be one of {', '.join(ALARM_TYPES)}")
    if d["side"] is not None and d["side"] not in _SIDES:
        raise ConfigError(f"alarm.side {d['side']!r}: must be left, right or null")
    for name in ("time", "confidence"):
        if not isinstance(d[name], int | float) or isinstance(d[name], bool):
            raise ConfigError(f"alarm.{name} {d[name]!r}: must be a finite number")
    return d


def _check_entry(conveyor: str, entry: NewAlarm) -> None:
    if not isinstance(conveyor, str) or not conveyor.strip():
        raise ConfigError(f"conveyor: must be a non-empty name (got {conveyor!r})")
    s = entry.onset_sample
    if isinstance(s, bool) or not isinstance(s, int) or s < 0:
        raise ConfigError(f"onset_sample {s!r}: must be an integer >= 0 (the onset's sample "
                          "index in the conveyor's stream)")
    m = entry.tail_distance_m
    if m is not None and (isinstance(m, bool) or not isinstance(m, int | float)
                          or not math.isfinite(m) or m < 0):
        raise ConfigError(f"tail_distance_m {m!r}: must be a finite distance >= 0 (m) or None")


def _row(conveyor: str, entry: NewAlarm, when: str, by: str) -> dict[str, Any]:
    """The ``cw_alarms`` row of a new alarm."""
    _check_entry(conveyor, entry)
    a = _alarm_dict(entry.alarm)
    row: dict[str, Any] = dict.fromkeys(_NAMES)
    for key, value in a.items():
        row[_RENAMED.get(key, key)] = strict_json(value) if key in _JSON_FIELDS else value
    row["extra"] = strict_json(a.get("extra", {}))
    row.update(
        alarm_id=alarm_id(conveyor, a["type"], a["side"], entry.onset_sample, a.get("point")),
        conveyor=conveyor, onset_sample=int(entry.onset_sample),
        tail_distance_m=None if entry.tail_distance_m is None else float(entry.tail_distance_m),
        event_utc=parse_utc(a["time_iso"], field="alarm.time_iso") if a.get("time_iso")
        else when,
        state="raised", raised_at=when, raised_by=by)
    return row


def _stored(row: Mapping[str, Any]) -> StoredAlarm:
    """A ``cw_alarms`` row as a :class:`StoredAlarm`."""
    back = {v: k for k, v in _RENAMED.items()}
    values = {back.get(n, n): row[n] for n in _FIELD_COLUMNS}
    for key in _JSON_FIELDS:
        values[key] = json.loads(values[key])
    return StoredAlarm(
        alarm_id=row["alarm_id"], conveyor=row["conveyor"], onset_sample=row["onset_sample"],
        tail_distance_m=row["tail_distance_m"], alarm=Alarm(**values).as_json(),
        **{n: row[n] for n in _LIFE_COLUMNS})


# ---------------------------------------------------------------------------------------------
# back-ends: the same SQL (with ``?`` placeholders) on either


class _SQLite:
    """One SQLite file in WAL mode, fully synchronised."""

    identity = "INTEGER PRIMARY KEY AUTOINCREMENT"
    errors: tuple[type[BaseException], ...] = (sqlite3.Error,)

    def __init__(self, path: str, *, create: bool, busy_timeout_s: float,
                 durable: bool) -> None:
        p = Path(path)
        if p.is_dir():
            raise StoreError(f"store '{path}': is a folder, not a store file")
        if not create and not p.is_file():
            raise StoreError(f"store '{path}': no such file (a monitor creates it on its first "
                             "start; or give a postgresql:// URL)")
        if create and not p.parent.is_dir():
            raise StoreError(f"store '{path}': no folder '{p.parent}'")
        try:
            self.conn = sqlite3.connect(path, timeout=busy_timeout_s, isolation_level=None,
                                        check_same_thread=False)
        except sqlite3.Error as exc:
            raise StoreError(f"store '{path}': cannot open: {_one_line(exc)}") from None
        try:
            # a file that is not a store is refused before the journal mode is changed in it
            if not self.has_table("cw_meta") and not create:
                raise StoreError(f"store '{path}': not a chainwatch alarm store (no table "
                                 "cw_meta)")
            mode = _wal(self.conn, busy_timeout_s)
            self.conn.execute(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
            self.conn.execute("PRAGMA foreign_keys=ON")
            if str(mode).lower() != "wal":
                raise StoreError(f"store '{path}': cannot use WAL mode (journal mode {mode!r})")
        except (sqlite3.Error, StoreError) as exc:
            self.conn.close()
            if isinstance(exc, StoreError):
                raise
            raise StoreError(f"store '{path}': {_one_line(exc)}") from None

    def run(self, sql: str, params: Sequence[Any] = ()) -> Any:
        return self.conn.execute(sql, tuple(params))

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield
            self.conn.execute("COMMIT")
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                self.conn.execute("ROLLBACK")
            raise

    def has_table(self, name: str) -> bool:
        return self.run("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                        (name,)).fetchone() is not None

    def close(self) -> None:
        self.conn.close()


def _wal(conn: sqlite3.Connection, timeout_s: float) -> str:
    """Put the file in WAL mode, the journal mode it is then in.  Changing the mode takes the
    file for itself and SQLite answers 'locked' at once, without the busy wait, while another
    process opens it at the same moment: tried again until ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return str(conn.execute("PRAGMA journal_mode=WAL").fetchone()[0])
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.01)


class _Postgres:
    """A PostgreSQL database through psycopg 3; reconnected when the connection broke."""

    identity = "BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY"

    def __init__(self, url: str, *, busy_timeout_s: float, durable: bool) -> None:
        try:
            import psycopg  # the optional extra chainwatch[live]
        except ImportError:
            raise StoreError(f"store '{_display(url)}': a PostgreSQL store needs the driver "
                             "psycopg: pip install 'chainwatch[live]'") from None
        self._psycopg = psycopg
        self.errors = (psycopg.Error,)
        self.url = url
        self.timeout_s = busy_timeout_s
        self.durable = durable
        self.conn = self._connect()

    def _connect(self) -> Any:
        try:
            conn = self._psycopg.connect(self.url, autocommit=True,
                                         connect_timeout=max(1, round(self.timeout_s)))
            if not self.durable:
                conn.execute("SET synchronous_commit = off")
            return conn
        except self._psycopg.Error as exc:
            raise StoreError(f"store '{_display(self.url)}': cannot connect: "
                             f"{_one_line(exc)}") from None

    def _live(self) -> Any:
        if self.conn.closed or self.conn.broken:
            self.conn = self._connect()
        return self.conn

    def run(self, sql: str, params: Sequence[Any] = ()) -> Any:
        return self._live().execute(sql.replace("?", "%s"), tuple(params))

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        with self._live().transaction():
            self.run("SELECT pg_advisory_xact_lock(?)", (_PG_LOCK_KEY,))
            yield

    def has_table(self, name: str) -> bool:
        return bool(self.run("SELECT to_regclass(?) IS NOT NULL", (name,)).fetchone()[0])

    def close(self) -> None:
        self.conn.close()


# ---------------------------------------------------------------------------------------------
# the store


class AlarmStore:
    """The alarm store: a SQLite file (a path) or a PostgreSQL database (a ``postgresql://``
    URL; the schema is the connection's first on its ``search_path``, which the URL may set,
    e.g. ``?options=-csearch_path%3Dplant7``).

    Parameters
    ----------
    target
        Path of the SQLite file, or the PostgreSQL URL.
    create
        Create the file and the tables when absent (the monitor); False refuses a missing file
        or a database without the tables (the ``alarms`` commands).
    busy_timeout_s
        How long (s) a writer waits for another one's transaction (SQLite), or for the server
        to answer a connection (PostgreSQL).
    durable
        Every commit on disk before it returns (SQLite ``synchronous=FULL``, PostgreSQL's
        default): about 4 ms a commit on this machine (docs/alarm-store.md).  False
        (``synchronous=NORMAL``; ``synchronous_commit=off``): about 25 times faster; a killed
        process still loses nothing committed, a power cut or an OS crash may lose the last
        commits (the store is never corrupt).
    clock
        The wall clock of the life cycle's times (UTC); for tests.

    Raises
    ------
    StoreError
        If the store cannot be opened, is not an alarm store, or has another schema version.

    Notes
    -----
    One object may be shared by threads (its calls are serialised); each process opens its
    own.  Any number of processes may write one store; one publisher should read its outbox.
    """

    def __init__(self, target: str | os.PathLike[str], *, create: bool = True,
                 busy_timeout_s: float = 30.0, durable: bool = True,
                 clock: Callable[[], datetime] = _now) -> None:
        self.target = str(target)
        self.name = _display(self.target)
        if "://" in self.target and not is_postgres(self.target):
            raise ConfigError(f"store '{self.name}': not a store this chainwatch can use: give "
                              "a SQLite file's path or a postgresql:// URL")
        self._clock = clock
        self._lock = threading.RLock()
        self._db: _SQLite | _Postgres = (
            _Postgres(self.target, busy_timeout_s=busy_timeout_s, durable=durable)
            if is_postgres(self.target)
            else _SQLite(self.target, create=create, busy_timeout_s=busy_timeout_s,
                         durable=durable))
        try:
            with self._guard():
                self._schema(create)
        except BaseException:
            self._db.close()
            raise

    @property
    def backend(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return "postgresql" if isinstance(self._db, _Postgres) else "sqlite"

    def __enter__(self) -> AlarmStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection (every committed change is already on disk)."""
        with self._lock, contextlib.suppress(*self._db.errors):
            self._db.close()

    @contextlib.contextmanager
    def _guard(self) -> Iterator[None]:
        """Serialise a call and turn the driver's errors into :class:`StoreError`."""
        with self._lock:
            try:
                yield
            except self._db.errors as exc:
                raise StoreError(f"store '{self.name}': {_one_line(exc)}") from None

    def _schema(self, create: bool) -> None:
        with self._db.transaction():
            if self._db.has_table("cw_meta"):
                row = self._db.run("SELECT value FROM cw_meta WHERE key = 'schema_version'"
                                   ).fetchone()
                if row is None or row[0] != str(SCHEMA_VERSION):
                    found = "none" if row is None else row[0]
                    raise StoreError(f"store '{self.name}': schema version {found}, this "
                                     f"chainwatch reads version {SCHEMA_VERSION}")
            elif not create:
                raise StoreError(f"store '{self.name}': not a chainwatch alarm store (no "
                                 "table cw_meta)")
            for stmt in _ddl(self._db.identity):
                self._db.run(stmt)
            self._db.run("INSERT INTO cw_meta (key, value) VALUES ('schema_version', ?) "
                         "ON CONFLICT (key) DO NOTHING", (str(SCHEMA_VERSION),))

    # --- writing -------------------------------------------------------------------------

    def add(self, conveyor: str, alarm: Alarm | Mapping[str, Any], *, onset_sample: int,
            tail_distance_m: float | None, by: str = "monitor") -> Inserted:
        """Store one alarm of ``conveyor`` (raised by ``by``), with its outbox row, unless an
        alarm of the same id is stored already (then nothing changes).

        Raises
        ------
        ConfigError
            If a field of the alarm, ``onset_sample`` or ``tail_distance_m`` is not valid.
        """
        return self.record_step(conveyor, [NewAlarm(alarm, onset_sample, tail_distance_m)],
                                by=by)[0]

    def record_step(self, conveyor: str, alarms: Iterable[NewAlarm] = (), *,
                    sample_time_s: float | None = None, sequence: int | None = None,
                    by: str = "monitor") -> list[Inserted]:
        """Store a step's alarms of ``conveyor`` (each as :meth:`add`) and, when ``sequence``
        is given, its resume record (``sample_time_s``, ``sequence``), in one transaction.

        Raises
        ------
        ConfigError
            If an alarm's field is not valid, or ``sequence`` / ``sample_time_s`` are not an
            integer >= 0 and a finite time (nothing is written).
        StoreError
            If ``sequence`` is before the stored one (another monitor writing this conveyor?).
        """
        by = _who(by, "by")
        entries = list(alarms)
        if sequence is not None:
            _check_resume(sample_time_s, sequence)
        with self._guard():
            when = _utc_text(self._clock())
            rows = [_row(conveyor, e, when, by) for e in entries]
            out = []
            with self._db.transaction():
                for row in rows:
                    out.append(Inserted(row["alarm_id"], self._insert(row)))
                if sequence is not None:
                    self._write_resume(conveyor, float(sample_time_s), int(sequence), when)
            return out

    def _insert(self, row: dict[str, Any]) -> bool:
        cols = ", ".join(_NAMES)
        marks = ", ".join("?" * len(_NAMES))
        cur = self._db.run(f"INSERT INTO cw_alarms ({cols}) VALUES ({marks}) "
                           "ON CONFLICT (alarm_id) DO NOTHING", [row[n] for n in _NAMES])
        if cur.rowcount != 1:
            return False
        self._outbox(_stored(row), "raised", row["raised_at"], row["raised_by"], None)
        return True

    def _outbox(self, alarm: StoredAlarm, event: str, when: str, by: str,
                note: str | None) -> None:
        payload = {"event": event, "at": when, "by": by, "note": note, "alarm": alarm.as_json()}
        self._db.run("INSERT INTO cw_outbox (alarm_id, conveyor, event, payload, created_at) "
                     "VALUES (?, ?, ?, ?, ?)",
                     (alarm.alarm_id, alarm.conveyor, event, strict_json(payload), when))

    def _write_resume(self, conveyor: str, time_s: float, sequence: int, when: str) -> None:
        old = self._db.run("SELECT sequence FROM cw_resume WHERE conveyor = ?",
                           (conveyor,)).fetchone()
        if old is not None and sequence < old[0]:
            raise StoreError(f"store '{self.name}': conveyor {conveyor!r}: resume sequence "
                             f"{sequence} is before the stored {old[0]} (is another monitor "
                             "writing this conveyor?); nothing of this step was written")
        self._db.run("INSERT INTO cw_resume (conveyor, sample_time_s, sequence, updated_at) "
                     "VALUES (?, ?, ?, ?) ON CONFLICT (conveyor) DO UPDATE SET "
                     "sample_time_s = excluded.sample_time_s, sequence = excluded.sequence, "
                     "updated_at = excluded.updated_at", (conveyor, time_s, sequence, when))

    def acknowledge(self, alarm_id: str, *, by: str, note: str | None = None) -> StoredAlarm:
        """Acknowledge a raised alarm (``by`` whom, with an optional ``note``); returns it
        as it is now.

        Raises
        ------
        UnknownAlarmError
            If no alarm has this id.
        TransitionError
            If the alarm is not raised (already acknowledged, or cleared).
        """
        return self._change(alarm_id, "acknowledged", by, note)

    def clear(self, alarm_id: str, *, by: str, note: str | None = None) -> StoredAlarm:
        """Clear an acknowledged alarm, as :meth:`acknowledge` acknowledges a raised one; a
        :class:`TransitionError` if it is still raised, or cleared already."""
        return self._change(alarm_id, "cleared", by, note)

    def _change(self, alarm_id: str, to: str, by: str, note: str | None) -> StoredAlarm:
        by = _who(by, "by")
        if note is not None and not isinstance(note, str):
            raise ConfigError(f"note: must be text (got {type(note).__name__})")
        with self._guard():
            with self._db.transaction():
                now = self._get(alarm_id)
                if now.state != _FROM[to]:
                    raise TransitionError(_refusal(now, to))
                when = _utc_text(self._clock())
                self._db.run(f"UPDATE cw_alarms SET state = ?, {to}_at = ?, {to}_by = ?, "
                             f"{to}_note = ? WHERE alarm_id = ? AND state = ?",
                             (to, when, by, note, alarm_id, now.state))
                new = replace(now, state=to, **{f"{to}_at": when, f"{to}_by": by,
                                                f"{to}_note": note})
                self._outbox(new, to, when, by, note)
            return new

    def mark_sent(self, outbox_ids: Iterable[int]) -> int:
        """Mark outbox rows sent (call once the broker acknowledged them); returns how many
        were pending before (rows already sent keep their first time)."""
        ids = [int(i) for i in outbox_ids]
        done = 0
        with self._guard():
            when = _utc_text(self._clock())
            with self._db.transaction():
                for k in range(0, len(ids), _CHUNK):
                    part = ids[k:k + _CHUNK]
                    cur = self._db.run(
                        f"UPDATE cw_outbox SET sent_at = ? WHERE sent_at IS NULL AND outbox_id "
                        f"IN ({', '.join('?' * len(part))})", (when, *part))
                    done += cur.rowcount
        return done

    # --- reading -------------------------------------------------------------------------

    def _select(self, where: str = "", params: Sequence[Any] = (), tail: str = "") -> list[
            StoredAlarm]:
        cur = self._db.run(f"SELECT {', '.join(_NAMES)} FROM cw_alarms {where} {tail}", params)
        return [_stored(dict(zip(_NAMES, r, strict=True))) for r in cur.fetchall()]

    def _get(self, alarm_id: str) -> StoredAlarm:
        found = self._select("WHERE alarm_id = ?", (alarm_id,))
        if not found:
            raise UnknownAlarmError(f"store '{self.name}': no alarm with id {alarm_id!r}")
        return found[0]

    def get(self, alarm_id: str) -> StoredAlarm:
        """The stored alarm of this id.

        Raises
        ------
        UnknownAlarmError
            If no alarm has this id.
        """
        with self._guard():
            return self._get(alarm_id)

    def resolve(self, text: str) -> str:
        """The id of the one alarm whose id is ``text`` or starts with it (at least 4 hex
        digits), as typed by a user.

        Raises
        ------
        UnknownAlarmError
            If no alarm, or several, match.
        """
        key = str(text).strip().lower()
        with self._guard():
            if len(key) < 4 or any(c not in "0123456789abcdef" for c in key):
                hits: list[str] = []
            else:
                hits = [r[0] for r in self._db.run(
                    "SELECT alarm_id FROM cw_alarms WHERE alarm_id LIKE ? ORDER BY alarm_id "
                    "LIMIT 3", (key + "%",)).fetchall()]
        if len(hits) == 1:
            return hits[0]
        if not hits:
            raise UnknownAlarmError(f"store '{self.name}': no alarm with id {text!r} (an id "
                                    "is 16 hex digits; its first 4 or more will do)")
        raise UnknownAlarmError(f"store '{self.name}': id {text!r} is the start of several "
                                f"alarms' ({', '.join(hits[:2])}, ...): give more digits")

    def alarms(self, *, conveyor: str | None = None, state: str | None = None,
               since: str | datetime | None = None) -> list[StoredAlarm]:
        """The stored alarms, oldest first (by ``time_iso``, or when stored for an alarm
        without one), optionally of one conveyor, in one state, at or after ``since``
        (ISO-8601, no zone meaning UTC).

        Raises
        ------
        ConfigError
            If ``state`` is not a state or ``since`` not an ISO-8601 time.
        """
        where, params = [], []
        if conveyor is not None:
            where.append("conveyor = ?")
            params.append(conveyor)
        if state is not None:
            if state not in STATES:
                raise ConfigError(f"state {state!r}: must be one of {', '.join(STATES)}")
            where.append("state = ?")
            params.append(state)
        if since is not None:
            where.append("event_utc >= ?")
            params.append(parse_utc(since))
        clause = ("WHERE " + " AND ".join(where)) if where else ""
        with self._guard():
            return self._select(clause, params, "ORDER BY event_utc, alarm_id")

    def pending(self, limit: int | None = 100) -> list[OutboxRow]:
        """The outbox rows not yet marked sent, in the order they were written (at most
        ``limit``; None: all)."""
        return self.outbox(pending_only=True, limit=limit)

    def outbox(self, *, pending_only: bool = False, after_id: int = 0,
               limit: int | None = None) -> list[OutboxRow]:
        """Outbox rows with an id above ``after_id``, in the order they were written (only
        the pending ones if ``pending_only``; at most ``limit``)."""
        sql = (f"SELECT {', '.join(_OUTBOX_COLUMNS)} FROM cw_outbox WHERE outbox_id > ?"
               + (" AND sent_at IS NULL" if pending_only else "") + " ORDER BY outbox_id")
        params: list[Any] = [int(after_id)]
        if limit is not None:
            sql += " LIMIT ?"
            params.append(int(limit))
        with self._guard():
            rows = self._db.run(sql, params).fetchall()
        return [OutboxRow(outbox_id=r[0], alarm_id=r[1], conveyor=r[2], event=r[3],
                          payload=json.loads(r[4]), created_at=r[5], sent_at=r[6])
                for r in rows]

    def resume(self, conveyor: str) -> Resume | None:
        """Where the monitor of ``conveyor`` was (None before its first step)."""
        with self._guard():
            r = self._db.run("SELECT conveyor, sample_time_s, sequence, updated_at FROM "
                             "cw_resume WHERE conveyor = ?", (conveyor,)).fetchone()
        return None if r is None else Resume(*r)


def _check_resume(sample_time_s: float | None, sequence: int) -> None:
    if isinstance(sequence, bool) or not isinstance(sequence, int) or sequence < 0:
        raise ConfigError(f"sequence {sequence!r}: must be an integer >= 0 (the last sample's "
                          "sequence number)")
    if (sample_time_s is None or isinstance(sample_time_s, bool)
            or not isinstance(sample_time_s, int | float) or not math.isfinite(sample_time_s)):
        raise ConfigError(f"sample_time_s {sample_time_s!r}: must be a finite time (s) with "
                          "the sequence number")


def _refusal(alarm: StoredAlarm, to: str) -> str:
    """Why an alarm cannot go to state ``to`` from its own."""
    state, when, who, _ = alarm.history()[-1]
    last = f"{state} by {who} at {when}"
    verb = {"acknowledged": "acknowledge", "cleared": "clear"}[to]
    if alarm.state == to:
        return f"alarm {alarm.alarm_id} is already {to} ({last})"
    if alarm.state == "cleared":
        return f"cannot {verb} alarm {alarm.alarm_id}: it is cleared ({last})"
    return (f"cannot clear alarm {alarm.alarm_id}: it is raised ({last}), not acknowledged; "
            "acknowledge it first")
