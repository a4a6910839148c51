"""Import a logger's CSV or Parquet file as a chainwatch recording (``chainwatch import``).

A *map* (TOML, :class:`ImportMap`) names, for every channel of a recording, the logger's column,
its unit and a linear calibration; the import converts each to SI, finds the sampling's
irregularities and the stuck channels, and builds :class:`chainwatch.recording.Recording`\\ s
without ground truth (measured data).

Map (``MAP.toml``)::

    [time]
    column = "timestamp"
    form = "iso8601"          # seconds | milliseconds | epoch_s | iso8601 (with a zone)

    [speed_head]              # also speed_tail; the optional speed_setpoint
    column = "v_head"
    unit = "rpm"              # see UNITS
    gain = 1.0                # value in `unit` = gain x logged value + offset
    offset = 0.0

    [torque_head]             # also torque_tail: a shaft torque column ...
    column = "M_head"
    unit = "kN m"
    [torque_tail]             # ... or the motor power, torque = efficiency x P / omega
    power_column = "P_tail"
    unit = "kW"
    efficiency = 0.95

    [[tension]]
    column = "lc_1"
    side = "left"             # left | right
    point = 19                # a contact point 1..n, or:
    # position_m = 52.3       # metres along the loop from the tail sprocket
    unit = "kN"
    gain = 50.0               # e.g. kN per mV/V of a strain-gauge load pin

The speed channels are the sprockets' speeds: a motor-side speed takes the gearbox ratio in its
``gain`` (``1 / ratio``); a power-derived torque is then the sprocket shaft's.

Sampling: an interval outside :data:`chainwatch.checks.SAMPLING_TOLERANCE` of the median
(a gap, a repeated time, a short interval, time going back) is an *irregularity*, reported with
its row (0 = the first data row) and time.  :func:`build_recordings` refuses them (``refuse``),
cuts the run at each (``split``), or puts it on an even grid at the median interval
(``resample``, only where no gap is longer than ``max_gap_s``: the drive signals are
interpolated linearly, tension samples inside a gap are left missing, NaN, so the observer
predicts through the gap on its model instead of a straight line).  The sample rate is always
the source's median rate.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator, model_validator

from chainwatch.checks import SAMPLING_TOLERANCE
from chainwatch.conveyor import Conveyor, _format_validation_error
from chainwatch.errors import ConfigError
from chainwatch.points import to_index
from chainwatch.recording import DRIVE_COLUMNS, FORMAT_NAME, FORMAT_VERSION, Recording

__all__ = [
    "UNITS",
    "Analysis",
    "ImportMap",
    "analyse",
    "build_recordings",
    "load_map",
    "read_source",
    "segment_paths",
    "unit_factor",
]

#: SI factor of every unit a channel may be logged in, by quantity.
UNITS: dict[str, dict[str, float]] = {
    "force": {"N": 1.0, "kN": 1e3, "MN": 1e6, "kgf": 9.80665, "tf": 9806.65,
              "lbf": 4.4482216152605},
    "torque": {"N m": 1.0, "kN m": 1e3, "MN m": 1e6, "kgf m": 9.80665,
               "lbf ft": 1.3558179483314004},
    "angular speed": {"rad/s": 1.0, "rpm": 2 * math.pi / 60, "rev/s": 2 * math.pi,
                      "deg/s": math.pi / 180},
    "power": {"W": 1.0, "kW": 1e3, "MW": 1e6},
}
_ALIASES = {"Nm": "N m", "N*m": "N m", "N.m": "N m", "N·m": "N m", "kNm": "kN m",
            "kN*m": "kN m", "kN.m": "kN m", "kN·m": "kN m", "r/min": "rpm", "1/min": "rpm"}
#: Time forms of the map's ``[time] form``.
TIME_FORMS = ("seconds", "milliseconds", "epoch_s", "iso8601")
#: A power-derived torque needs the sprocket turning at least this share of the drive speed.
MIN_POWER_SPEED_FRACTION = 0.05
#: Default shortest constant run (s) reported as a stuck channel.
STUCK_S = 0.5


def unit_factor(unit: str, quantity: str) -> float:
    """SI factor of ``unit`` for ``quantity`` (a key of :data:`UNITS`).

    Raises
    ------
    ValueError
        If the unit is not one of that quantity's (the message lists them).
    """
    name = _ALIASES.get(unit.strip(), unit.strip())
    table = UNITS[quantity]
    if name not in table:
        known = ", ".join(f"'{u}'" for u in table)
        other = [q for q, t in UNITS.items() if name in t]
        why = f"a unit of {other[0]}, not of {quantity}" if other else "unknown unit"
        raise ValueError(f"{why} '{unit}': a {quantity} unit is one of {known}")
    return table[name]


# --------------------------------------------------------------------- the map
class _Channel(BaseModel):
    """One logged column: value (SI) = factor(unit) x (gain x logged + offset)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    quantity: ClassVar[str] = "force"

    column: str
    unit: str
    gain: float = 1.0
    offset: float = 0.0

    @field_validator("gain", "offset")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @field_validator("gain")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0:
            raise ValueError("must not be 0 (a channel of constant value)")
        return v

    @model_validator(mode="after")
    def _unit(self) -> _Channel:
        unit_factor(self.unit, self._quantity())
        return self

    def _quantity(self) -> str:
        return self.quantity

    def factor(self) -> float:
        """SI factor of the channel's unit."""
        return unit_factor(self.unit, self._quantity())


class SpeedChannel(_Channel):
    """A sprocket speed column (angular speed units)."""

    quantity: ClassVar[str] = "angular speed"


class TorqueChannel(_Channel):
    """A drive's shaft torque: ``column`` (torque units) or ``power_column`` (power units,
    torque = ``efficiency`` x P / omega of the same drive's speed channel)."""

    quantity: ClassVar[str] = "torque"
    column: str | None = None  # type: ignore[assignment]
    power_column: str | None = None
    efficiency: float = 1.0

    @model_validator(mode="before")
    @classmethod
    def _one_source(cls, data: Any) -> Any:
        if isinstance(data, dict) and ("column" in data) == ("power_column" in data):
            raise ValueError("give exactly one of column (a shaft torque) and power_column "
                             "(the motor power)")
        return data

    @field_validator("efficiency")
    @classmethod
    def _efficiency(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 < v <= 1):
            raise ValueError("must be in (0, 1]")
        return v

    def _quantity(self) -> str:
        return "power" if self.power_column is not None else "torque"

    @property
    def source_column(self) -> str:
        return self.power_column if self.power_column is not None else str(self.column)


class TensionChannel(_Channel):
    """A tension sensor: its column, chain side and place (a contact point 1..n, or metres
    along the loop from the tail sprocket)."""

    side: Literal["left", "right"] = "left"
    point: int | None = None
    position_m: float | None = None

    @model_validator(mode="after")
    def _place(self) -> TensionChannel:
        if (self.point is None) == (self.position_m is None):
            raise ValueError("give exactly one of point (a contact point 1..n) and position_m "
                             "(metres along the loop from the tail sprocket)")
        return self


class TimeSpec(BaseModel):
    """The time column and its form."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    column: str
    form: Literal["seconds", "milliseconds", "epoch_s", "iso8601"] = "seconds"


class ImportMap(BaseModel):
    """How a logger's columns become a recording's channels (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    time: TimeSpec
    speed_head: SpeedChannel
    speed_tail: SpeedChannel
    torque_head: TorqueChannel
    torque_tail: TorqueChannel
    speed_setpoint: SpeedChannel | None = None
    tension: list[TensionChannel] = []

    def channels(self) -> dict[str, _Channel]:
        """Recording channel name (drives, set point) -> its map entry."""
        out: dict[str, _Channel] = {k: getattr(self, k) for k in DRIVE_COLUMNS}
        if self.speed_setpoint is not None:
            out["speed_setpoint"] = self.speed_setpoint
        return out

    def source_columns(self) -> list[str]:
        """Every logged column the map reads, time first."""
        cols = [self.time.column]
        for ch in self.channels().values():
            cols.append(ch.source_column if isinstance(ch, TorqueChannel) else ch.column)
        cols += [t.column for t in self.tension]
        return cols


def load_map(path: str | Path) -> ImportMap:
    """Read and validate a map file (TOML).

    Raises
    ------
    ConfigError
        One line ``map '<path>': field '<a.b>': <rule> (got <value>)``.
    """
    import tomllib

    p = Path(path)
    head = f"map '{p}'"
    if not p.is_file():
        raise ConfigError(f"{head}: no such file")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{head}: cannot be read as TOML: {exc}") from None
    try:
        return ImportMap.model_validate(data)
    except ValidationError as exc:
        text = _format_validation_error(exc, "").removeprefix("conveyor : ")
        raise ConfigError(f"{head}: {text}") from None


# --------------------------------------------------------------------- reading
def read_source(path: str | Path, imap: ImportMap) -> dict[str, Any]:
    """The map's columns of a logger file (``.csv`` or ``.parquet``/``.pq``): name -> array
    (the time column as read, others float with NaN for empty cells).

    Raises
    ------
    ConfigError
        Naming a missing column (with the file's columns), a column read twice, or the first
        cell that is not a number (column, row, value).
    """
    import pyarrow as pa

    p = Path(path)
    head = f"source '{p}'"
    if not p.is_file():
        raise ConfigError(f"{head}: no such file")
    suffix = p.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            table = pq.read_table(p)
        elif suffix == ".csv":
            import pyarrow.csv as pcsv

            table = pcsv.read_csv(p, convert_options=pcsv.ConvertOptions(
                column_types={imap.time.column: pa.string()} if imap.time.form == "iso8601"
                else {}))
        else:
            raise ConfigError(f"{head}: suffix must be .csv, .parquet or .pq (got "
                              f"'{suffix or 'no suffix'}')")
    except (pa.ArrowException, OSError) as exc:
        raise ConfigError(f"{head}: cannot be read: {' '.join(str(exc).split())}") from None
    names = table.column_names
    out: dict[str, Any] = {}
    if imap.time.column in imap.source_columns()[1:]:
        raise ConfigError(f"{head}: column '{imap.time.column}' is the map's time column and "
                          "a channel's: give each channel its own column")
    for col in imap.source_columns():
        if col not in names:
            shown = ", ".join(f"'{c}'" for c in names[:12]) + (", ..." if len(names) > 12
                                                                else "")
            raise ConfigError(f"{head}: column '{col}' named by the map is missing (the file "
                              f"has {shown})")
        if names.count(col) > 1:
            raise ConfigError(f"{head}: column '{col}' appears twice")
        if col in out:
            continue
        arr = table.column(col)
        if col == imap.time.column and imap.time.form == "iso8601":
            out[col] = arr
            continue
        hint = (f" (is the time column in another form? set [time] form, now "
                f"'{imap.time.form}')" if col == imap.time.column else "")
        out[col] = _floats(arr, col, head, hint)
    return out


def _floats(arr: Any, col: str, head: str, hint: str = "") -> np.ndarray:
    import pyarrow as pa

    t = arr.type
    if pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_null(t):
        return arr.to_numpy(zero_copy_only=False).astype(float)
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        vals = arr.to_pylist()
        out = np.empty(len(vals))
        for k, v in enumerate(vals):
            if v is None or v.strip() == "":
                out[k] = np.nan
                continue
            try:
                out[k] = float(v)
            except ValueError:
                raise ConfigError(f"{head}: column '{col}' row {k}: value {v!r} is not a "
                                  f"number{hint}") from None
        return out
    raise ConfigError(f"{head}: column '{col}' must be numeric (got {t}){hint}")


def _time(values: Any, spec: TimeSpec, head: str) -> tuple[np.ndarray, str | None]:
    """``(time (s), start_time)``: seconds of the recording and, for an absolute form, the
    ISO-8601 UTC time of ``time = 0`` (then the first sample is at 0)."""
    col = spec.column
    if spec.form == "iso8601":
        import pyarrow as pa

        if values.null_count:
            k = int(np.flatnonzero(values.is_null().to_numpy(zero_copy_only=False))[0])
            raise ConfigError(f"{head}: column '{col}' row {k}: empty: every row needs its "
                              "time")
        if pa.types.is_timestamp(values.type):
            if values.type.tz is None:
                raise ConfigError(f"{head}: column '{col}': timestamps without a zone; "
                                  "ISO-8601 times need one (e.g. +02:00 or Z)")
            ns = values.cast(pa.timestamp("ns", values.type.tz)).cast(pa.int64()).to_numpy(
                zero_copy_only=False)
            stamps = None
        else:
            try:  # Arrow parses ISO-8601 with a zone; the rows are read one by one only to
                # name the first bad one
                ns = values.cast(pa.timestamp("ns", "UTC")).cast(pa.int64()).to_numpy(
                    zero_copy_only=False)
                stamps = None
            except pa.ArrowException:
                stamps = values.to_pylist()
        if stamps is not None:
            us = np.empty(len(stamps), dtype=np.int64)
            epoch = datetime(1970, 1, 1, tzinfo=UTC)
            for k, s in enumerate(stamps):
                try:
                    d = datetime.fromisoformat(s) if isinstance(s, str) else None
                except ValueError:
                    d = None
                if d is None or d.tzinfo is None:
                    why = "has no zone" if d is not None else "is not an ISO-8601 time"
                    raise ConfigError(f"{head}: column '{col}' row {k}: value {s!r} {why}: "
                                      "give ISO-8601 times with a zone, e.g. "
                                      "'2024-05-01T06:00:00.001+02:00'")
                us[k] = (d - epoch) // _US
            ns = us * 1000
        if ns.size == 0:
            raise ConfigError(f"{head}: has no rows")
        rel = (ns - ns[0]).astype(float) * 1e-9
        start = datetime.fromtimestamp(0, UTC) + _ns_delta(int(ns[0]))
        return rel, start.isoformat().replace("+00:00", "Z")
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        raise ConfigError(f"{head}: has no rows")
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        k = int(bad[0])
        raise ConfigError(f"{head}: column '{col}' row {k}: value {float(v[k])} (empty or not "
                          "a number): every time must be a number")
    if spec.form == "milliseconds":
        return v * 1e-3, None
    if spec.form == "seconds":
        return v, None
    start = datetime.fromtimestamp(0, UTC) + _ns_delta(round(float(v[0]) * 1e9))
    return v - v[0], start.isoformat().replace("+00:00", "Z")


_US = timedelta(microseconds=1)


def _ns_delta(ns: int) -> timedelta:
    return timedelta(microseconds=ns // 1000)


# --------------------------------------------------------------------- analysis
@dataclass(frozen=True)
class Irregularity:
    """One sample interval outside the tolerance: ``row`` is the later row (0-based data
    row), ``time_s`` its time, ``interval_s`` the interval before it, ``kind`` one of
    ``gap``, ``repeated``, ``short``, ``back``."""

    row: int
    time_s: float
    interval_s: float
    kind: str

    def text(self, median_s: float) -> str:
        what = {"gap": f"a gap of {self.interval_s:.6g} s",
                "repeated": "a repeated time",
                "short": f"an interval of {self.interval_s:.6g} s",
                "back": f"time going back {-self.interval_s:.6g} s"}[self.kind]
        return (f"row {self.row} (t = {self.time_s:.6f} s): {what} (median interval "
                f"{median_s:.6g} s)")


@dataclass(frozen=True)
class StuckRun:
    """A channel constant (the same logged value) from ``row0`` to ``row1`` (inclusive)."""

    column: str
    channel: str
    value: float
    row0: int
    row1: int
    t0_s: float
    t1_s: float

    def text(self) -> str:
        return (f"column '{self.column}' ({self.channel}) is constant at {self.value:.6g} for "
                f"{self.t1_s - self.t0_s:.3f} s, rows {self.row0}-{self.row1} (t = "
                f"{self.t0_s:.3f}..{self.t1_s:.3f} s): a stuck sensor or a logger holding its "
                "last value; check the channel (the detector may call it a sensor fault)")


@dataclass
class Analysis:
    """A source converted to SI channels, with its sampling irregularities and stuck runs."""

    time: np.ndarray
    start_time: str | None
    drive: dict[str, np.ndarray]
    setpoint: np.ndarray | None
    sensors: list[tuple[str, int, str, np.ndarray]]  # (side, point, column, tensions N)
    median_s: float
    irregular: list[Irregularity]
    stuck: list[StuckRun]
    notes: list[str] = field(default_factory=list)
    source: str = ""

    def report_lines(self, show: int = 10) -> list[str]:
        """The sampling report: one line per irregularity (the first ``show``), and a
        count."""
        start = (f" from {self.start_time} (times t in s after it)" if self.start_time
                 else "")
        if not self.irregular:
            return [f"{self.source}: {self.time.size} rows evenly sampled at "
                    f"{1 / self.median_s:.6g} Hz{start}"]
        kinds: dict[str, int] = {}
        for r in self.irregular:
            kinds[r.kind] = kinds.get(r.kind, 0) + 1
        counts = ", ".join(f"{v} {k}" for k, v in kinds.items())
        lines = [f"{self.source}: {self.time.size} rows at a median {1 / self.median_s:.6g} Hz"
                 f"{start}, {len(self.irregular)} irregular interval(s) ({counts}):"]
        lines += [f"  {r.text(self.median_s)}" for r in self.irregular[:show]]
        if len(self.irregular) > show:
            lines.append(f"  ... and {len(self.irregular) - show} more")
        return lines


def place_on_loop(conveyor: Conveyor, position_m: float) -> int:
    """The contact point (1..n) nearest ``position_m`` (m along the loop from the tail
    sprocket, in the direction of travel), the element lengths of ``conveyor`` included.

    Raises
    ------
    ConfigError
        If ``position_m`` is not a finite number in ``[0, loop length)``.
    """
    loop = conveyor.loop_length_m
    if isinstance(position_m, bool) or not math.isfinite(position_m) or not 0 <= position_m < loop:
        raise ConfigError(f"position_m {position_m!r} m: must be a place on the loop, 0 <= "
                          f"position < {loop:.6g} m from the tail sprocket")
    return conveyor.nearest_point(position_m)


def analyse(conveyor: Conveyor, source: str | Path, imap: ImportMap, *,
            tolerance: float | None = None, stuck_s: float = STUCK_S) -> Analysis:
    """Read ``source`` with ``imap``, convert every channel to SI and find the sampling's
    irregularities and the stuck channels.

    Raises
    ------
    ConfigError
        Naming the column, row and value of the first refusal: a missing or non-numeric
        column, a time without a zone, a drive sample that is not a number, a power-derived
        torque at standstill, a sensor place outside the conveyor, two sensors at one place.
    """
    tol = SAMPLING_TOLERANCE if tolerance is None else tolerance
    if not (math.isfinite(stuck_s) and stuck_s > 0):
        raise ConfigError(f"--stuck-s: must be a positive number of seconds (got {stuck_s!r})")
    head = f"source '{source}'"
    raw = read_source(source, imap)
    t, start = _time(raw[imap.time.column], imap.time, head)
    if t.size < 3:
        raise ConfigError(f"{head}: has {t.size} row(s); at least 3 samples are needed")
    dt = np.diff(t)
    pos = dt[dt > 0]
    if not pos.size:
        raise ConfigError(f"{head}: column '{imap.time.column}': the time never increases")
    med = float(np.median(pos))
    irregular = _irregular(t, dt, med, tol)
    n = conveyor.n
    notes: list[str] = []
    drive: dict[str, np.ndarray] = {}
    channels = imap.channels()
    for name in ("speed_head", "speed_tail", "speed_setpoint"):
        if name in channels:
            drive[name] = _si(raw, channels[name], head, name, drive=True)
    w0 = conveyor.spec.drives.head.speed_rad_s
    for name in ("torque_head", "torque_tail"):
        ch = channels[name]
        assert isinstance(ch, TorqueChannel)
        if ch.power_column is None:
            drive[name] = _si(raw, ch, head, name, drive=True)
            continue
        power = _si(raw, ch, head, name, drive=True)
        speed_name = name.replace("torque", "speed")
        omega = drive[speed_name]
        slow = np.flatnonzero(np.abs(omega) < MIN_POWER_SPEED_FRACTION * w0)
        if slow.size:
            k = int(slow[0])
            raise ConfigError(
                f"{head}: {name} from power column '{ch.power_column}': {speed_name} is "
                f"{omega[k]:.4g} rad/s at row {k} (t = {t[k]:.6f} s), below "
                f"{MIN_POWER_SPEED_FRACTION * 100:g} % of the drive speed ({w0:g} rad/s): "
                "torque = P / omega is undefined near standstill; import the running part "
                "only, or log the shaft torque")
        drive[name] = ch.efficiency * power / omega
        notes.append(f"{name} = {ch.efficiency:g} x power '{ch.power_column}' / {speed_name}")
    sensors: list[tuple[str, int, str, np.ndarray]] = []
    seen: dict[tuple[str, int], str] = {}
    for j, ch in enumerate(imap.tension):
        where = f"map field 'tension.{j}'"
        if ch.side == "right" and conveyor.spec.num_chains < 2:
            raise ConfigError(f"{where} (column '{ch.column}'): side 'right' but CONVEYOR "
                              f"'{conveyor.name}' has one chain")
        try:
            if ch.point is not None:
                to_index(ch.point, n)
                p = int(ch.point)
            else:
                assert ch.position_m is not None
                p = place_on_loop(conveyor, ch.position_m)
                at = conveyor.point_position_m(p)
                notes.append(f"column '{ch.column}' at {ch.position_m:g} m: contact point {p} "
                             f"(at {at:.3f} m, {abs(at - ch.position_m):.3f} m off)")
        except ConfigError as exc:
            raise ConfigError(f"{where} (column '{ch.column}'): {exc} of CONVEYOR "
                              f"'{conveyor.name}'") from None
        if (ch.side, p) in seen:
            raise ConfigError(f"{where} (column '{ch.column}'): {ch.side} contact point {p} "
                              f"is also column '{seen[(ch.side, p)]}'s: one sensor a place")
        seen[(ch.side, p)] = ch.column
        sensors.append((ch.side, p, ch.column, _si(raw, ch, head, f"tension_{ch.side}_{p}")))
    stuck = []
    names = {imap.time.column: "time"}
    for name, ch in channels.items():
        names[ch.source_column if isinstance(ch, TorqueChannel) else ch.column] = name
    for side, p, col, _ in sensors:
        names[col] = f"tension_{side}_{p}"
    for col, chan in names.items():
        if chan == "time":
            continue
        stuck += _stuck_runs(np.asarray(raw[col], dtype=float), t, col, chan, stuck_s)
    setpoint = drive.pop("speed_setpoint", None)
    return Analysis(t, start, drive, setpoint, sensors, med, irregular, stuck, notes,
                    source=str(source))


def _si(raw: dict[str, Any], ch: _Channel, head: str, name: str, *,
        drive: bool = False) -> np.ndarray:
    col = ch.source_column if isinstance(ch, TorqueChannel) else ch.column
    v = np.asarray(raw[col], dtype=float)
    if drive:
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            k = int(bad[0])
            raise ConfigError(f"{head}: column '{col}' ({name}) row {k}: value {float(v[k])} "
                              "(empty or not a number): every drive sample must be a number "
                              "(the observer needs each input)")
    return ch.factor() * (ch.gain * v + ch.offset)


def _irregular(t: np.ndarray, dt: np.ndarray, med: float, tol: float) -> list[Irregularity]:
    out = []
    for k in np.flatnonzero(np.abs(dt - med) > tol * med):
        d = float(dt[k])
        kind = "back" if d < 0 else "repeated" if d == 0 else "gap" if d > med else "short"
        out.append(Irregularity(int(k) + 1, float(t[k + 1]), d, kind))
    return out


def _stuck_runs(v: np.ndarray, t: np.ndarray, col: str, chan: str,
                min_s: float) -> list[StuckRun]:
    same = np.concatenate([[False], v[1:] == v[:-1], [False]])
    starts = np.flatnonzero(~same[:-1] & same[1:])  # row before the first repeat
    ends = np.flatnonzero(same[:-1] & ~same[1:]) - 1  # last repeated row
    out = []
    for a, b in zip(starts, ends + 1, strict=True):
        a, b = int(a), int(b)
        if t[b] - t[a] >= min_s:
            out.append(StuckRun(col, chan, float(v[a]), a, b, float(t[a]), float(t[b])))
    return out


# --------------------------------------------------------------------- building
def build_recordings(an: Analysis, conveyor: Conveyor, *, on_gap: str = "refuse",
                     max_gap_s: float | None = None,
                     extra_metadata: dict[str, Any] | None = None,
                     ) -> tuple[list[Recording], list[str]]:
    """The recording(s) of an analysed source, and what was done (one line each).

    Parameters
    ----------
    on_gap : ``refuse`` (any irregular interval is an error), ``split`` (a recording per
        stretch between irregularities; stretches under 3 rows are dropped, and said) or
        ``resample`` (one recording on an even grid at the median interval; every gap at most
        ``max_gap_s``).
    max_gap_s : the longest gap (s) ``resample`` may bridge; required for it.

    Raises
    ------
    ConfigError
        Naming the row, time and interval of the irregularity refused.
    """
    head = f"source '{an.source}'"
    if on_gap not in ("refuse", "split", "resample"):
        raise ConfigError(f"--on-gap: must be refuse, split or resample (got {on_gap!r})")
    done: list[str] = []
    if on_gap == "refuse" and an.irregular:
        r = an.irregular[0]
        raise ConfigError(f"{head}: time column: {r.text(an.median_s)}, {len(an.irregular)} "
                          "irregular interval(s) in all: choose --on-gap split (a recording "
                          "per even stretch) or --on-gap resample --max-gap-s S (an even grid)")
    if on_gap == "split" or not an.irregular:
        cuts = [0] + [r.row for r in an.irregular] + [an.time.size]
        pieces = []
        for a, b in itertools.pairwise(cuts):
            if b - a < 3:
                done.append(f"rows {a}-{b - 1} (t = {an.time[a]:.6f} s): {b - a} row(s) "
                            "between irregularities, fewer than 3: not written")
                continue
            pieces.append((a, b))
        if not pieces:
            raise ConfigError(f"{head}: no stretch of 3 or more evenly sampled rows")
        recs = [_recording(an, conveyor, slice(a, b), extra_metadata,
                           segment=(i + 1, len(pieces)) if an.irregular else None)
                for i, (a, b) in enumerate(pieces)]
        if an.irregular:
            done += [f"segment {i + 1}: rows {a}-{b - 1}, t = {an.time[a]:.6f}.."
                     f"{an.time[b - 1]:.6f} s ({b - a} samples)"
                     for i, (a, b) in enumerate(pieces)]
        return recs, done
    if max_gap_s is None or not (math.isfinite(max_gap_s) and max_gap_s > 0):
        raise ConfigError("--max-gap-s: --on-gap resample needs the longest gap (s) it may "
                          f"interpolate across (got {max_gap_s!r})")
    t = an.time
    keep = np.ones(t.size, dtype=bool)
    for r in an.irregular:
        if r.kind == "back":
            raise ConfigError(f"{head}: time column: {r.text(an.median_s)}: resample needs "
                              "time to increase; sort the source or use --on-gap split")
        if r.kind == "gap" and r.interval_s > max_gap_s:
            raise ConfigError(f"{head}: time column: {r.text(an.median_s)}, longer than "
                              f"--max-gap-s {max_gap_s:g} s: use --on-gap split, or a larger "
                              "--max-gap-s if interpolating the drives across it is right")
        if r.kind == "repeated":
            k = r.row
            differ = [name for name, v in _all_channels(an).items()
                      if not (v[k] == v[k - 1] or (np.isnan(v[k]) and np.isnan(v[k - 1])))]
            if differ:
                raise ConfigError(f"{head}: time column: {r.text(an.median_s)} with other "
                                  f"values ({differ[0]} {_all_channels(an)[differ[0]][k - 1]:.6g} "
                                  f"then {_all_channels(an)[differ[0]][k]:.6g}): which is "
                                  "right is unknown; fix the source or use --on-gap split")
            keep[k] = False
    dropped = int((~keep).sum())
    ts = t[keep]
    grid = ts[0] + an.median_s * np.arange(int(np.floor((ts[-1] - ts[0]) / an.median_s
                                                        + 1e-6)) + 1)
    # each grid sample's nearest source sample: at a source time (within 1e-6 of the
    # interval) the source's value is kept as it is; farther than half an interval from every
    # source sample, the grid sample is inside a gap
    hi = np.clip(np.searchsorted(ts, grid), 0, ts.size - 1)
    lo = np.clip(hi - 1, 0, ts.size - 1)
    nearest = np.where(np.abs(ts[hi] - grid) <= np.abs(ts[lo] - grid), hi, lo)
    dist = np.abs(ts[nearest] - grid)
    inside = dist > 0.5 * an.median_s
    exact = dist <= 1e-6 * an.median_s

    def onto(v: np.ndarray) -> np.ndarray:
        out = np.interp(grid, ts, v)
        out[exact] = v[nearest[exact]]
        return out

    resampled = Analysis(
        grid, an.start_time,
        {k: onto(v[keep]) for k, v in an.drive.items()},
        None if an.setpoint is None else onto(an.setpoint[keep]),
        [(s, p, c, np.where(inside, np.nan, onto(v[keep]))) for s, p, c, v in an.sensors],
        an.median_s, [], [], an.notes, an.source)
    gaps = [r for r in an.irregular if r.kind == "gap"]
    longest = max((r.interval_s for r in gaps), default=0.0)
    done.append(f"resampled {t.size} rows onto an even grid of {an.median_s:.6g} s "
                f"({1 / an.median_s:.6g} Hz, the median interval), t = {grid[0]:.6f}.."
                f"{grid[-1]:.6f} s, {grid.size} samples: {len(gaps)} gap(s) bridged (longest "
                f"{longest:.6g} s, --max-gap-s {max_gap_s:g}), {int(inside.sum())} samples "
                f"inside gaps with the drives interpolated linearly and the tensions missing "
                f"(NaN), {dropped} repeated row(s) dropped, "
                f"{sum(r.kind == 'short' for r in an.irregular)} short interval(s) "
                "interpolated")
    meta = {**(extra_metadata or {})}
    meta.setdefault("import", {})
    meta["import"] = {**meta["import"], "resampled": {
        "interval_s": an.median_s, "gaps_bridged": len(gaps), "longest_gap_s": longest,
        "samples_in_gaps": int(inside.sum()), "repeated_rows_dropped": dropped,
        "max_gap_s": max_gap_s}}
    return [_recording(resampled, conveyor, slice(0, grid.size), meta)], done


def _all_channels(an: Analysis) -> dict[str, np.ndarray]:
    out = dict(an.drive)
    if an.setpoint is not None:
        out["speed_setpoint"] = an.setpoint
    out.update({f"tension_{s}_{p}": v for s, p, _, v in an.sensors})
    return out


def _recording(an: Analysis, conveyor: Conveyor, rows: slice,
               extra: dict[str, Any] | None, segment: tuple[int, int] | None = None,
               ) -> Recording:
    pts: dict[str, list[int]] = {"left": [], "right": []}
    cols: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    for side, p, _c, v in sorted(an.sensors, key=lambda s: (s[0], s[1])):
        pts[side].append(p)
        cols[side].append(v[rows])
    t = an.time[rows]
    meas = {s: (np.column_stack(cols[s]) if cols[s] else np.empty((t.size, 0)))
            for s in ("left", "right")}
    meta: dict[str, Any] = {
        "format": FORMAT_NAME, "format_version": FORMAT_VERSION,
        "n_points": conveyor.n, "num_chains": conveyor.spec.num_chains,
        "rate_hz": 1.0 / an.median_s, "conveyor_name": conveyor.name,
        **(extra or {}),
    }
    if an.start_time is not None:
        meta["start_time"] = an.start_time
    if segment is not None:
        meta["import"] = {**meta.get("import", {}), "segment": segment[0],
                          "segments": segment[1]}
    return Recording(time=t, drive={k: an.drive[k][rows] for k in DRIVE_COLUMNS},
                     sensor_points=pts, measured_tension=meas, true_tension={}, metadata=meta,
                     speed_setpoint=None if an.setpoint is None else an.setpoint[rows])


def segment_paths(out: str | Path, count: int) -> list[Path]:
    """The files of ``count`` segments of ``out``: ``REC_1.parquet``, ``REC_2.parquet``, ...
    (``out`` itself for one recording without a split)."""
    p = Path(out)
    return [p.with_name(f"{p.stem}_{i}{p.suffix}") for i in range(1, count + 1)]
