"""Recordings: sampled drive signals and chain tensions, in Parquet (primary) or CSV files.

A :class:`Recording` holds one run, real or simulated, sampled at a fixed rate.  It is the exchange
format between the virtual prototype (:mod:`chainwatch.prototype`), the observer and the
estimation code; this module imports nothing from either.

File format
-----------
One row per sample, SI units, columns (``<i>`` is a 1-based contact point of the conveyor's
numbering, see :mod:`chainwatch.points`):

=============================  ==========================================================  =====
column                         meaning                                                     unit
=============================  ==========================================================  =====
``time``                       sample time from the start of the run                       s
``torque_head``                measured shaft torque of the head (maingate) drive          N m
``torque_tail``                measured shaft torque of the tail (tailgate) drive          N m
``speed_head``                 measured angular speed of the head sprocket                 rad/s
``speed_tail``                 measured angular speed of the tail sprocket                 rad/s
``speed_setpoint``             optional: the drives' speed set point (reference), head     rad/s
``tension_left_<i>``           measured tension at sensor point i, left chain              N
``tension_right_<i>``          measured tension at sensor point i, right chain             N
``true_tension_left_<i>``      ground-truth tension at contact point i, every i = 1..n     N
``true_tension_right_<i>``     ground-truth tension at contact point i, every i = 1..n     N
``true_torque_head`` ...       optional ground truth of the four drive signals             SI
=============================  ==========================================================  =====

``time`` and the four drive columns are required.  The ``true_`` columns are the ground truth
of a simulated run, optional: a measured recording has none, and only a score against the truth
(zeta_F, errors) needs them; when present they cover every contact point 1..n of every chain.
Measured columns exist only at sensor points (there may be none); a measured value may be NaN
(sensor dropout).
``speed_setpoint`` is what the drive control asks the head sprocket for (the start-up ramp and
any speed change; the tail follows the same set point); the detector uses it to tell a commanded
speed change from a fault (:func:`chainwatch.detection.streams.drive_columns`).  Any other
column name is an error, as is a gap in ``1..n``.

Metadata (a JSON object): Parquet keeps it in the schema metadata under the key ``chainwatch``;
CSV keeps it in a sidecar file named ``<file>.json`` next to it (``run.csv`` -> ``run.csv.json``).
Keys written by the prototype: ``format`` (``"chainwatch-recording"``), ``format_version`` (1),
``n_points`` (n), ``num_chains``, ``rate_hz``, ``seed``, ``conveyor`` (the full validated
description), ``conveyor_name``, ``scenario`` (duration, drive mode, discretisation, step, faults,
sensor model, ...).  ``n_points`` and ``num_chains`` are the only keys the reader needs; without
them it takes n from the ``true_tension_left_<i>`` columns, else from the conveyor the caller
gives (:func:`read_recording` ``n=``, ``num_chains=``).

Time axis: ``time`` is the recording's own time, seconds from the start of the run as the
prototype writes it, or any strictly increasing seconds (real timestamps, Unix epoch seconds).
The detector and its calibration measure arming, onsets and windows from the first sample
(:meth:`Recording.rebased`) and report alarms in the recording's own time.  Optional metadata
key ``start_time``: the absolute time of ``time = 0`` as an ISO-8601 string with a zone
(``"2024-05-01T06:00:00+02:00"``, ``"2024-05-01T04:00:00Z"``); alarms then also carry their
times in ISO-8601 (UTC).  Without it, a time column of Unix epoch seconds (first sample at or
after :data:`EPOCH_MIN_S`, 2001-09-09) is taken as absolute time itself
(:attr:`Recording.start_epoch_s`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.errors import ConfigError
from chainwatch.fileio import atomic_path, atomic_paths, json_default, sha256_file, strict_json

__all__ = [
    "DRIVE_COLUMNS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Recording",
    "check_metadata",
    "json_default",
    "read_recording",
    "sidecar_path",
    "write_recording",
]

FORMAT_NAME = "chainwatch-recording"
FORMAT_VERSION = 1
#: The drive-signal columns, all required.
DRIVE_COLUMNS = ("torque_head", "torque_tail", "speed_head", "speed_tail")
_TRUE_DRIVE = tuple(f"true_{c}" for c in DRIVE_COLUMNS)
#: The optional column of the drives' speed set point (rad/s).
SETPOINT_COLUMN = "speed_setpoint"
#: A time column whose first sample is at least this (s) holds Unix epoch seconds
#: (1e9 s is 2001-09-09T01:46:40Z; a run's own clock never gets there, 31.7 years).
EPOCH_MIN_S = 1e9
_SIDES = ("left", "right")
_META_KEY = b"chainwatch"
_COLUMN_RE = re.compile(r"^(true_)?tension_(left|right)_([1-9][0-9]*)$")


@dataclass
class Recording:
    """One sampled run.

    Attributes
    ----------
    time : (T,) sample times (s), strictly increasing.
    drive : measured drive signals, keys ``torque_head``, ``torque_tail`` (N m), ``speed_head``,
        ``speed_tail`` (rad/s); each (T,).
    sensor_points : 1-based contact points with a tension sensor, per side (``left``/``right``).
    measured_tension : (T, q) measured tensions (N) per side, columns in ``sensor_points`` order.
    true_tension : (T, n) ground-truth tensions (N) at every contact point 1..n, per side (one
        side per chain; ``right`` absent for a single-chain conveyor); empty (``{}``) for a
        measured recording, which then needs metadata ``n_points``.
    metadata : JSON-serialisable description of the run (configuration, scenario, seed).
        ``n_points`` and ``num_chains`` are set to the recording's n (from the truth's shape,
        else the metadata's own ``n_points``) and number of chains (the truth's sides, else
        ``num_chains``, else 2 if there are right-chain sensors, else 1).
    true_drive : optional ground truth of the drive signals, same keys as ``drive``.
    speed_setpoint : optional (T,) speed set point of the drives (rad/s, head sprocket).
    """

    time: np.ndarray
    drive: dict[str, np.ndarray]
    sensor_points: dict[str, list[int]]
    measured_tension: dict[str, np.ndarray]
    true_tension: dict[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)
    true_drive: dict[str, np.ndarray] | None = None
    speed_setpoint: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=float)
        t = self.time.size
        if self.time.ndim != 1 or t == 0:
            raise ConfigError("recording.time: must be a non-empty 1-D array")
        if t > 1 and not np.all(np.diff(self.time) > 0):
            raise ConfigError("recording.time: must be strictly increasing")
        for key in DRIVE_COLUMNS:
            if key not in self.drive:
                raise ConfigError(f"recording.drive: missing signal '{key}'")
        self.drive = {k: _vector(self.drive[k], t, f"drive.{k}") for k in DRIVE_COLUMNS}
        if self.true_drive is not None:
            self.true_drive = {
                k: _vector(self.true_drive[k], t, f"true_drive.{k}") for k in DRIVE_COLUMNS
            }
        if self.speed_setpoint is not None:
            self.speed_setpoint = _vector(self.speed_setpoint, t, SETPOINT_COLUMN)
            if not (np.all(np.isfinite(self.speed_setpoint)) and np.all(self.speed_setpoint >= 0)):
                raise ConfigError(f"recording.{SETPOINT_COLUMN}: must be finite and >= 0 (rad/s)")
        n = None
        for side, arr in list(self.true_tension.items()):
            _check_side(side, "true_tension")
            a = np.asarray(arr, dtype=float)
            if a.ndim != 2 or a.shape[0] != t:
                raise ConfigError(f"recording.true_tension[{side}]: shape must be (T={t}, n)")
            if n is None:
                n = a.shape[1]
            elif a.shape[1] != n:
                raise ConfigError("recording.true_tension: both sides must have the same n")
            self.true_tension[side] = a
        if self.true_tension and "left" not in self.true_tension:
            raise ConfigError("recording.true_tension: the left chain is required")
        meta = dict(self.metadata)
        check_metadata(meta, "recording")
        if n is None:
            n = meta.get("n_points")
            if n is None:
                raise ConfigError(
                    "recording: the number of contact points per chain is unknown (no "
                    "true_tension_<side>_<i> columns and no metadata 'n_points'): give the "
                    "conveyor's, e.g. read_recording(path, n=conveyor.n)")
            n = int(n)
        if n < 4 or n % 2:
            raise ConfigError(f"recording.true_tension: n must be even and >= 4 (got {n})")
        if self.true_tension:
            nc = len(self.true_tension)
        elif meta.get("num_chains") is not None:
            nc = int(meta["num_chains"])
        else:
            nc = 2 if len(self.sensor_points.get("right", [])) else 1
        meta["n_points"], meta["num_chains"] = n, nc
        self.metadata = meta
        self.sensor_points = {s: [int(p) for p in v] for s, v in self.sensor_points.items()}
        for side in _SIDES:
            pts = self.sensor_points.setdefault(side, [])
            for p in pts:
                if not 1 <= p <= n:
                    raise ConfigError(f"recording.sensor_points[{side}]: {p} not in 1..{n}")
            if len(set(pts)) != len(pts):
                raise ConfigError(f"recording.sensor_points[{side}]: a point is listed twice")
            if pts and side not in self.sides:
                raise ConfigError(f"recording.sensor_points[{side}]: no {side} chain recorded")
            arr = np.asarray(self.measured_tension.get(side, np.empty((t, 0))), dtype=float)
            if arr.ndim != 2 or arr.shape != (t, len(pts)):
                raise ConfigError(
                    f"recording.measured_tension[{side}]: shape must be (T={t}, q={len(pts)})"
                )
            self.measured_tension[side] = arr

    # ----------------------------------------------------------------- accessors
    @property
    def n(self) -> int:
        """Number of contact points per chain."""
        return int(self.metadata["n_points"])

    @property
    def num_chains(self) -> int:
        """Number of chains (1 or 2)."""
        return int(self.metadata["num_chains"])

    @property
    def sides(self) -> list[str]:
        """The chains' sides, ``["left"]`` or ``["left", "right"]``."""
        return list(_SIDES[: self.num_chains])

    @property
    def has_truth(self) -> bool:
        """Whether the recording holds the ground-truth tensions (a simulated run); a measured
        recording does not, and nothing but scoring against the truth needs them."""
        return bool(self.true_tension)

    @property
    def rate_hz(self) -> float:
        """Sample rate (Hz), from the mean sample spacing."""
        if self.time.size < 2:
            rate = self.metadata.get("rate_hz")
            return float(rate) if isinstance(rate, int | float) else float("nan")
        return float((self.time.size - 1) / (self.time[-1] - self.time[0]))

    def rebased(self) -> Recording:
        """A copy whose time starts at 0: ``time - time[0]`` (s), the shift kept in
        :attr:`time_offset_s` (so that ``time + time_offset_s`` is the recording's own time).
        The signals are shared with this recording, not copied."""
        t0 = float(self.time[0])
        out = Recording(
            self.time - t0, dict(self.drive), {s: list(p) for s, p in self.sensor_points.items()},
            dict(self.measured_tension), dict(self.true_tension), dict(self.metadata),
            None if self.true_drive is None else dict(self.true_drive), self.speed_setpoint)
        out._time_offset_s = self.time_offset_s + t0
        out._start_epoch = self.start_epoch_s
        return out

    @property
    def time_offset_s(self) -> float:
        """What :meth:`rebased` took off the time axis (s): the recording's own time of a
        sample is ``time + time_offset_s`` (0 for a recording as read or built)."""
        return float(self.__dict__.get("_time_offset_s", 0.0))

    @property
    def start_epoch_s(self) -> float | None:
        """Absolute time (Unix seconds, UTC) of the recording's own time 0, or None without
        one: metadata ``start_time`` (ISO-8601 with a zone), else 0.0 when the time column
        holds Unix epoch seconds (first sample >= :data:`EPOCH_MIN_S`).  The absolute time of
        a sample is ``start_epoch_s + time_offset_s + time``.

        Raises
        ------
        ConfigError
            If ``start_time`` is not an ISO-8601 time with a zone.
        """
        if "_start_epoch" in self.__dict__:
            return self.__dict__["_start_epoch"]
        text = self.metadata.get("start_time")
        if text is None:
            return 0.0 if self.time[0] + self.time_offset_s >= EPOCH_MIN_S else None
        from datetime import datetime

        try:
            start = datetime.fromisoformat(text) if isinstance(text, str) else None
        except ValueError:
            start = None
        if start is None or start.tzinfo is None:
            shown = repr(text) if len(repr(text)) <= 60 else repr(text)[:57] + "..."
            raise ConfigError(f"recording: metadata 'start_time' must be an ISO-8601 time with "
                              f"a zone, the absolute time of time = 0, e.g. "
                              f"'2024-05-01T06:00:00+02:00' (got {shown})")
        return start.timestamp()

    def measured(self, side: str = "left") -> tuple[list[int], np.ndarray]:
        """``(points, tensions)``: 1-based sensor points and their (T, q) measured tensions (N)."""
        _check_side(side, "measured")
        return list(self.sensor_points.get(side, [])), self.measured_tension[side]

    def true_tensions(self, side: str = "left") -> np.ndarray:
        """(T, n) ground-truth tensions (N) at contact points 1..n of one chain."""
        _check_side(side, "true_tensions")
        if not self.true_tension:
            raise ConfigError(
                "recording has no ground truth (no true_tension_<side>_<i> columns: measured "
                "data): a score against the truth (zeta_F, errors) needs a simulated recording")
        if side not in self.true_tension:
            raise ConfigError(f"true_tensions: side '{side}' is not in this recording")
        return self.true_tension[side]

    def true_at(self, points: list[int], side: str = "left") -> np.ndarray:
        """(T, len(points)) ground-truth tensions at 1-based contact points."""
        arr = self.true_tensions(side)
        for p in points:
            if not 1 <= int(p) <= self.n:
                raise ConfigError(f"true_at: contact point {p} must be in 1..{self.n}")
        return arr[:, [int(p) - 1 for p in points]]

    # ----------------------------------------------------------------- table form
    def columns(self) -> dict[str, np.ndarray]:
        """The file's columns in order, name -> (T,) array."""
        cols: dict[str, np.ndarray] = {"time": self.time}
        cols.update(self.drive)
        if self.speed_setpoint is not None:
            cols[SETPOINT_COLUMN] = self.speed_setpoint
        for side in _SIDES:
            for k, p in enumerate(self.sensor_points.get(side, [])):
                cols[f"tension_{side}_{p}"] = self.measured_tension[side][:, k]
        for side in (s for s in _SIDES if s in self.true_tension):
            arr = self.true_tension[side]
            for i in range(arr.shape[1]):
                cols[f"true_tension_{side}_{i + 1}"] = arr[:, i]
        if self.true_drive is not None:
            for k in DRIVE_COLUMNS:
                cols[f"true_{k}"] = self.true_drive[k]
        return cols

    def full_metadata(self) -> dict[str, Any]:
        meta = dict(self.metadata)
        meta.setdefault("format", FORMAT_NAME)
        meta.setdefault("format_version", FORMAT_VERSION)
        meta["n_points"] = self.n
        meta["num_chains"] = self.num_chains
        return meta

    @classmethod
    def from_columns(cls, cols: Mapping[str, np.ndarray], metadata: dict[str, Any],
                     source: str = "<columns>", *, n_points: int | None = None,
                     num_chains: int | None = None) -> Recording:
        """Build from named columns, validating every name (see the module docstring).

        ``n_points`` and ``num_chains`` (the conveyor's n and number of chains) are used when
        neither the metadata nor the truth columns say them: a measured recording.
        """
        where = f"recording {source}"
        for req in ("time", *DRIVE_COLUMNS):
            if req not in cols:
                raise ConfigError(f"{where}: required column '{req}' is missing")
        measured: dict[str, dict[int, np.ndarray]] = {"left": {}, "right": {}}
        true: dict[str, dict[int, np.ndarray]] = {"left": {}, "right": {}}
        true_drive: dict[str, np.ndarray] = {}
        for name, values in cols.items():
            if name in ("time", SETPOINT_COLUMN, *DRIVE_COLUMNS):
                continue
            if name in _TRUE_DRIVE:
                true_drive[name[5:]] = np.asarray(values, dtype=float)
                continue
            m = _COLUMN_RE.match(name)
            if m is None:
                raise ConfigError(
                    f"{where}: column '{name}' is not a recording column (expected time, "
                    f"{', '.join(DRIVE_COLUMNS)}, {SETPOINT_COLUMN}, tension_<side>_<i>, "
                    f"true_tension_<side>_<i>, true_<drive signal>)"
                )
            target = true if m.group(1) else measured
            target[m.group(2)][int(m.group(3))] = np.asarray(values, dtype=float)
        if not isinstance(metadata, Mapping):
            raise ConfigError(f"{where}: metadata must be a JSON object (got "
                              f"{type(metadata).__name__})")
        check_metadata(metadata, where)
        has_truth = bool(true["left"] or true["right"])
        n = metadata.get("n_points")
        if n is None:
            n = max(true["left"]) if true["left"] else n_points
        if n is None:
            raise ConfigError(
                f"{where}: the number of contact points per chain is unknown: no metadata "
                "'n_points' and no true_tension_left_<i> columns; give the conveyor "
                "(CONVEYOR on the command line, n= to read_recording)")
        n = int(n)
        nc = metadata.get("num_chains")
        if nc is None and has_truth:
            nc = 2 if true["right"] else 1
        if nc is None:
            nc = num_chains if num_chains is not None else (2 if measured["right"] else 1)
        nc = int(nc)
        sides = list(_SIDES[:nc])
        if has_truth:
            for side in sides:
                for i in range(1, n + 1):
                    if i not in true[side]:
                        raise ConfigError(
                            f"{where}: required column 'true_tension_{side}_{i}' is missing "
                            "(the truth is all contact points 1..n of every chain, or none)"
                        )
        for side in _SIDES:
            for i in sorted(true[side]):
                if i > n or side not in sides:
                    raise ConfigError(
                        f"{where}: column 'true_tension_{side}_{i}' is outside the conveyor "
                        f"(n = {n}, {nc} chain(s))"
                    )
            for i in sorted(measured[side]):
                if i > n or side not in sides:
                    raise ConfigError(
                        f"{where}: column 'tension_{side}_{i}' is outside the conveyor "
                        f"(n = {n}, {nc} chain(s))"
                    )
        if true_drive and set(true_drive) != set(DRIVE_COLUMNS):
            missing = sorted(set(DRIVE_COLUMNS) - set(true_drive))
            raise ConfigError(f"{where}: required column 'true_{missing[0]}' is missing")
        t = np.asarray(cols["time"], dtype=float)
        points = {s: sorted(measured[s]) for s in _SIDES}
        meas = {
            s: (np.column_stack([measured[s][p] for p in points[s]]) if points[s]
                else np.empty((t.size, 0)))
            for s in _SIDES
        }
        truth = ({s: np.column_stack([true[s][i] for i in range(1, n + 1)]) for s in sides}
                 if has_truth else {})
        try:
            return cls(
                time=t,
                drive={k: np.asarray(cols[k], dtype=float) for k in DRIVE_COLUMNS},
                sensor_points=points,
                measured_tension=meas,
                true_tension=truth,
                metadata={**metadata, "n_points": n, "num_chains": nc},
                true_drive=true_drive or None,
                speed_setpoint=(np.asarray(cols[SETPOINT_COLUMN], dtype=float)
                                if SETPOINT_COLUMN in cols else None),
            )
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None


def _is_integer(value: Any) -> bool:
    """An integer, or a float with an integral value (as JSON may hold it); never a bool."""
    if isinstance(value, bool):
        return False
    if isinstance(value, int | np.integer):
        return True
    return isinstance(value, float | np.floating) and bool(np.isfinite(value)) and (
        float(value).is_integer())


def check_metadata(metadata: Mapping[str, Any], where: str = "recording") -> None:
    """Check the types of the metadata keys a reader relies on; absent (or null) keys pass.

    ``n_points``: an even integer >= 4; ``num_chains``: 1 or 2; ``rate_hz``: a positive
    finite number (Hz); ``conveyor``: a JSON object (the description); ``conveyor_name``: a
    string.

    Raises
    ------
    ConfigError
        Naming the key, its value and the rule.
    """
    def bad(key: str, rule: str) -> ConfigError:
        shown = repr(metadata[key])
        if len(shown) > 60:
            shown = shown[:57] + "..."
        return ConfigError(f"{where}: metadata '{key}' must be {rule} (got {shown})")

    n = metadata.get("n_points")
    if n is not None and not (_is_integer(n) and int(n) >= 4 and int(n) % 2 == 0):
        raise bad("n_points", "an even integer >= 4, the contact points per chain")
    nc = metadata.get("num_chains")
    if nc is not None and not (_is_integer(nc) and int(nc) in (1, 2)):
        raise bad("num_chains", "1 or 2")
    rate = metadata.get("rate_hz")
    if rate is not None and not (
            isinstance(rate, int | float | np.integer | np.floating)
            and not isinstance(rate, bool) and np.isfinite(rate) and rate > 0):
        raise bad("rate_hz", "a positive number, the sample rate in Hz")
    conv = metadata.get("conveyor")
    if conv is not None and not isinstance(conv, Mapping):
        raise bad("conveyor", "a JSON object, the conveyor description")
    name = metadata.get("conveyor_name")
    if name is not None and not isinstance(name, str):
        raise bad("conveyor_name", "a string")


def _vector(values: Any, t: int, what: str) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.shape != (t,):
        raise ConfigError(f"recording.{what}: shape must be (T={t},), got {a.shape}")
    return a


def _check_side(side: str, what: str) -> None:
    if side not in _SIDES:
        raise ConfigError(f"{what}: side must be 'left' or 'right' (got {side!r})")


def sidecar_path(path: str | Path) -> Path:
    """The JSON metadata sidecar of a CSV recording: ``run.csv`` -> ``run.csv.json``."""
    p = Path(path)
    return p.with_name(p.name + ".json")


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "parquet"
    if suffix == ".csv":
        return "csv"
    raise ConfigError(
        f"recording file '{path}': suffix must be .parquet (or .pq) or .csv (got '{suffix}')"
    )


#: Key of the sidecar of a CSV file (recording or estimates) holding the SHA-256 of the CSV's
#: bytes: a sidecar is read only with the CSV it was written with.
CSV_FINGERPRINT_KEY = "csv_sha256"


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` to ``path``: Parquet for ``.parquet``/``.pq``, CSV (+ sidecar) for ``.csv``.

    The file (for CSV: the CSV and its sidecar, as one unit; the sidecar holds the CSV's
    SHA-256 under ``csv_sha256``) is written beside the target and renamed into place when
    complete (:mod:`chainwatch.fileio`): an interrupted or failed write leaves the old file
    as it was.  The metadata is strict JSON (NaN written as null).  Returns the path written.
    Files are deterministic: the same recording gives the same bytes.

    Raises
    ------
    ConfigError
        If the suffix is not .parquet, .pq or .csv.
    chainwatch.fileio.OutputError
        If the file cannot be written (the message names it; the old file is kept).
    """
    import pyarrow as pa

    path = Path(path)
    kind = _format_of(path)
    meta = rec.full_metadata()
    meta.pop(CSV_FINGERPRINT_KEY, None)
    cols = rec.columns()
    table = pa.table({k: arrow_float64(v) for k, v in cols.items()})
    if kind == "parquet":
        import pyarrow.parquet as pq

        meta_text = strict_json(meta, sort_keys=True)
        table = table.replace_schema_metadata({_META_KEY: meta_text.encode("utf-8")})
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp, compression="zstd")
    else:
        write_csv_pair(table, meta, path)
    return path


def arrow_float64(values: Any) -> Any:
    """A float64 ``pyarrow.Array`` of the 1-D ``values`` (NaN stays NaN, no nulls).

    Built from the array's buffer: ``pyarrow.array`` of a numpy array imports pandas
    (0.3-0.7 s) to check for pandas types.
    """
    import pyarrow as pa

    a = np.ascontiguousarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"expected a 1-D column, got shape {a.shape}")
    return pa.Array.from_buffers(pa.float64(), a.size, [None, pa.py_buffer(a)])


def _float64_values(col: Any) -> np.ndarray:
    """A column (``pyarrow.ChunkedArray``) as a new float64 numpy array; nulls become NaN.

    A float64 column without nulls is read from its buffers (``to_numpy`` imports pandas);
    the values are the same bits either way.
    """
    import pyarrow as pa

    if pa.types.is_float64(col.type) and col.null_count == 0:
        parts = [np.frombuffer(c.buffers()[1], dtype=np.float64, count=len(c), offset=c.offset * 8)
                 for c in col.chunks if len(c)]
        return np.concatenate(parts) if parts else np.empty(0)
    return col.to_numpy(zero_copy_only=False).astype(float)


def write_csv_pair(table: Any, meta: dict[str, Any], path: Path) -> None:
    """Write a pyarrow table as CSV at ``path`` and ``meta`` (plus the CSV's SHA-256 under
    ``csv_sha256``) as its JSON sidecar ``<path>.json``, both as one unit."""
    import pyarrow.csv as pcsv

    with atomic_paths([path, sidecar_path(path)]) as (tmp_csv, tmp_meta):
        pcsv.write_csv(table, tmp_csv)
        side = {**meta, CSV_FINGERPRINT_KEY: sha256_file(tmp_csv)}
        tmp_meta.write_text(strict_json(side, sort_keys=True) + "\n", encoding="utf-8")


def check_sidecar(path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` of the sidecar of CSV file ``path`` without its fingerprint, once the
    fingerprint (``csv_sha256``, if the sidecar has one: a hand-made sidecar need not) is
    that of the CSV's bytes.

    Raises
    ------
    ConfigError
        If the sidecar was written with another version of the CSV.
    """
    meta = dict(meta)
    want = meta.pop(CSV_FINGERPRINT_KEY, None)
    if want is None:
        return meta
    got = sha256_file(path)
    if want != got:
        side = sidecar_path(path)
        raise ConfigError(
            f"sidecar '{side}' belongs to another version of '{path}' (its {CSV_FINGERPRINT_KEY} "
            f"{str(want)[:12]}... is not the CSV's {got[:12]}...; the CSV was changed or "
            "replaced after the pair was written): re-export the pair, or delete the "
            "sidecar's csv_sha256 if its metadata is right for this CSV")
    return meta


def read_recording(path: str | Path, *, n: int | None = None,
                   num_chains: int | None = None) -> Recording:
    """Read a recording written by :func:`write_recording` (or by hand in the same format).

    ``n`` and ``num_chains``, the conveyor's contact points per chain and number of chains,
    are used only when the file says neither (no metadata ``n_points`` / ``num_chains``, no
    ``true_tension_<side>_<i>`` columns: measured data from another writer); pass the
    description's (``conveyor.n``, ``conveyor.spec.num_chains``).

    Raises
    ------
    ConfigError
        If the file cannot be read, the suffix is unknown, or a column is missing or misnamed
        (the message names the column).
    """
    import pyarrow as pa

    path = Path(path)
    kind = _format_of(path)
    if not path.is_file():
        raise ConfigError(f"recording file '{path}': no such file")
    try:
        if kind == "parquet":
            import pyarrow.parquet as pq

            with pq.ParquetFile(path) as pf:  # not read_table: it imports pandas (0.7 s)
                table = pf.read()
            raw = (table.schema.metadata or {}).get(_META_KEY)
            meta = json.loads(raw.decode("utf-8")) if raw else {}
        else:
            import pyarrow.csv as pcsv

            table = pcsv.read_csv(path)
            side = sidecar_path(path)
            meta = json.loads(side.read_text(encoding="utf-8")) if side.is_file() else {}
    except (pa.ArrowException, OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"recording file '{path}': cannot be read: {exc}") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"recording file '{path}': metadata must be a JSON object")
    if kind == "csv":
        meta = check_sidecar(path, meta)
    names = table.column_names
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ConfigError(f"recording file '{path}': column '{dup}' appears twice")
    cols = {}
    for name in names:
        col = table.column(name)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)
                or pa.types.is_null(col.type)):
            raise ConfigError(
                f"recording file '{path}': column '{name}' must be numeric (got {col.type})"
            )
        cols[name] = _float64_values(col)
    return Recording.from_columns(cols, meta, source=f"'{path}'", n_points=n,
                                  num_chains=num_chains)


def recording_inputs(*paths: str | Path) -> list[Path]:
    """The files recordings bring into a command: each file and, for a CSV, its sidecar."""
    out: list[Path] = []
    for p in paths:
        out.append(Path(p))
        if Path(p).suffix.lower() == ".csv":
            out.append(sidecar_path(p))
    return out
