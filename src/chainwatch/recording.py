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

``time``, the four drive columns and ``true_tension_left_1..n`` are required; the right-chain
columns are required when the metadata says ``num_chains = 2``; measured columns exist only at
sensor points (there may be none); a measured value may be NaN (sensor dropout).
``speed_setpoint`` is what the drive control asks the head sprocket for (the start-up ramp and
any speed change; the tail follows the same set point); the detector uses it to tell a commanded
speed change from a fault (:func:`chainwatch.detection.calibration.drive_columns`).  Any other
column name is an error, as is a gap in ``1..n``.

Metadata (a JSON object): Parquet keeps it in the schema metadata under the key ``chainwatch``;
CSV keeps it in a sidecar file named ``<file>.json`` next to it (``run.csv`` -> ``run.csv.json``).
Keys written by the prototype: ``format`` (``"chainwatch-recording"``), ``format_version`` (1),
``n_points`` (n), ``num_chains``, ``rate_hz``, ``seed``, ``conveyor`` (the full validated
description), ``conveyor_name``, ``scenario`` (duration, drive mode, discretisation, step, faults,
sensor model, ...).  ``n_points`` and ``num_chains`` are the only keys the reader needs; without
them it infers n from the ``true_tension_left_<i>`` columns.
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

__all__ = [
    "DRIVE_COLUMNS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Recording",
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
        side per chain; ``right`` absent for a single-chain conveyor).
    metadata : JSON-serialisable description of the run (configuration, scenario, seed).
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
        if "left" not in self.true_tension:
            raise ConfigError("recording.true_tension: the left chain is required")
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
        if n is None or n < 4 or n % 2:
            raise ConfigError(f"recording.true_tension: n must be even and >= 4 (got {n})")
        self.sensor_points = {s: [int(p) for p in v] for s, v in self.sensor_points.items()}
        for side in _SIDES:
            pts = self.sensor_points.setdefault(side, [])
            for p in pts:
                if not 1 <= p <= n:
                    raise ConfigError(f"recording.sensor_points[{side}]: {p} not in 1..{n}")
            if len(set(pts)) != len(pts):
                raise ConfigError(f"recording.sensor_points[{side}]: a point is listed twice")
            if pts and side not in self.true_tension:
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
        return int(self.true_tension["left"].shape[1])

    @property
    def num_chains(self) -> int:
        return 2 if "right" in self.true_tension else 1

    @property
    def sides(self) -> list[str]:
        return [s for s in _SIDES if s in self.true_tension]

    @property
    def rate_hz(self) -> float:
        """Sample rate (Hz), from the mean sample spacing."""
        if self.time.size < 2:
            return float(self.metadata.get("rate_hz", float("nan")))
        return float((self.time.size - 1) / (self.time[-1] - self.time[0]))

    def measured(self, side: str = "left") -> tuple[list[int], np.ndarray]:
        """``(points, tensions)``: 1-based sensor points and their (T, q) measured tensions (N)."""
        _check_side(side, "measured")
        return list(self.sensor_points.get(side, [])), self.measured_tension[side]

    def true_tensions(self, side: str = "left") -> np.ndarray:
        """(T, n) ground-truth tensions (N) at contact points 1..n of one chain."""
        _check_side(side, "true_tensions")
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
        for side in self.sides:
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
                     source: str = "<columns>") -> Recording:
        """Build from named columns, validating every name (see the module docstring)."""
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
        n = metadata.get("n_points")
        if n is None:
            if not true["left"]:
                raise ConfigError(f"{where}: required column 'true_tension_left_1' is missing")
            n = max(true["left"])
        n = int(n)
        nc = int(metadata.get("num_chains", 2 if true["right"] else 1))
        sides = list(_SIDES[:nc])
        for side in sides:
            for i in range(1, n + 1):
                if i not in true[side]:
                    raise ConfigError(
                        f"{where}: required column 'true_tension_{side}_{i}' is missing"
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
        truth = {s: np.column_stack([true[s][i] for i in range(1, n + 1)]) for s in sides}
        try:
            return cls(
                time=t,
                drive={k: np.asarray(cols[k], dtype=float) for k in DRIVE_COLUMNS},
                sensor_points=points,
                measured_tension=meas,
                true_tension=truth,
                metadata=dict(metadata),
                true_drive=true_drive or None,
                speed_setpoint=(np.asarray(cols[SETPOINT_COLUMN], dtype=float)
                                if SETPOINT_COLUMN in cols else None),
            )
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None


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


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` to ``path``: Parquet for ``.parquet``/``.pq``, CSV (+ sidecar) for ``.csv``.

    Returns the path written.  Files are deterministic: the same recording gives the same bytes.
    """
    import pyarrow as pa

    path = Path(path)
    kind = _format_of(path)
    meta = rec.full_metadata()
    meta_text = json.dumps(meta, sort_keys=True, default=json_default)
    cols = rec.columns()
    table = pa.table({k: pa.array(np.ascontiguousarray(v), type=pa.float64())
                      for k, v in cols.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "parquet":
        import pyarrow.parquet as pq

        table = table.replace_schema_metadata({_META_KEY: meta_text.encode("utf-8")})
        pq.write_table(table, path, compression="zstd")
    else:
        import pyarrow.csv as pcsv

        pcsv.write_csv(table, path)
        sidecar_path(path).write_text(meta_text + "\n", encoding="utf-8")
    return path


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :func:`write_recording` (or by hand in the same format).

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

            table = pq.read_table(path)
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
        cols[name] = col.to_numpy(zero_copy_only=False).astype(float)
    return Recording.from_columns(cols, meta, source=f"'{path}'")


def json_default(obj: Any) -> Any:
    """``json.dumps`` default for numpy scalars and arrays and paths (chainwatch files)."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
