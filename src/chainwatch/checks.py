"""Checks at the edge: inputs against the conveyor description, before any work is done.

Each check either passes, returns warnings (one line each, saying what to do; the CLI prints
them as ``warning: ...``) or raises :class:`~chainwatch.errors.ConfigError` with a one-line
message naming the field, column or row and what to do.

* :func:`check_running_tension` - the description's pretension keeps the model's steady
  running tension positive everywhere.
* :func:`check_recording_conveyor` - the recording's own conveyor (its metadata ``conveyor``
  or ``conveyor_name``) is the description it is to be read with.
* :func:`check_sampling` - even sampling, the metadata rate against the time column, the time
  unit, enough rows.
* :func:`check_channels` - units and plausibility of every channel against the description,
  over the running part of the recording; implausible tension samples become dropouts.
* :func:`screen_recording` - all of the above in order; returns the screened copy.
* :func:`check_simulation` and :func:`check_size` - simulation arguments and the memory a run
  needs.

All values SI; contact points are 1-based in messages (:mod:`chainwatch.points`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.model import ChainModel
from chainwatch.points import to_index, to_point
from chainwatch.recording import Recording, read_recording

__all__ = [
    "MAX_RATE_HZ",
    "MIN_RATE_HZ",
    "MIN_ROWS",
    "SAMPLING_TOLERANCE",
    "available_memory_bytes",
    "check_channels",
    "check_recording_conveyor",
    "check_running_tension",
    "check_same_rate",
    "check_sampling",
    "check_simulation",
    "check_size",
    "read_screened",
    "running_tension_problem",
    "screen_recording",
    "steady_running_tension",
    "steady_running_torques",
]

#: Relative tolerance of even sampling: every sample interval within this fraction of the
#: median interval, and the metadata ``rate_hz`` within it of the time column's rate.
SAMPLING_TOLERANCE = 0.01
#: Lowest sample rate (Hz) accepted without a metadata ``rate_hz`` confirming it.
MIN_RATE_HZ = 50.0
#: Highest sample rate (Hz) accepted for a recording or a simulation.
MAX_RATE_HZ = 20_000.0
#: Fewest rows (samples) of a usable recording.
MIN_ROWS = 3
#: A tension sample beyond this multiple of the chain's breaking force (either sign) is not a
#: measurement: it is treated as missing.
TENSION_SAMPLE_LIMIT = 2.0
#: A drive speed sample beyond this multiple of the drive speed is not a measurement.
SPEED_SAMPLE_LIMIT = 5.0
#: A torque sample beyond this multiple of the torque that breaks every chain at the sprocket
#: (num_chains x breaking force x pitch radius) is not a measurement.
TORQUE_SAMPLE_LIMIT = 2.0
#: Running-part median over the model's steady value: refused outside these bands.
TENSION_BAND = (0.05, 20.0)
TORQUE_BAND = (0.05, 20.0)
#: Running-part median head and tail speed over the drive speed: refused outside this band
#: (a speed change goes to at most 2 x the steady speed).
SPEED_BAND = (0.5, 2.5)
#: Running-part median over the model's steady value: warned outside these bands.
TENSION_WARN_BAND = (0.2, 5.0)
TORQUE_WARN_BAND = (0.2, 5.0)
#: Share of the running part (its start) over which the torque and tension units are
#: checked: a wrong unit holds from the start, a fault that begins later is the detector's.
EARLY_FRACTION = 0.25
#: ... and at least this long (s), the start-up transient's length.
EARLY_MIN_S = 2.0
#: Memory a simulation needs per recorded value: 8 bytes times the working copies (the
#: integrator's output, the measured signals, the file's table and its encoder).
SIM_BYTES_PER_VALUE = 8 * 6
#: Largest number of integrator steps of one simulation (samples x steps per sample).
MAX_INTEGRATOR_STEPS = 1e8

_KN = 1e3
_RPM = 60 / (2 * math.pi)
#: Likely units of a channel from its ratio to the SI value: (factor, what it suggests).
_TENSION_UNITS = (
    (1e-3, "are the tensions in kN? the columns must be in N"),
    (1e-6, "are the tensions in MN? the columns must be in N"),
    (1e3, "are the tensions in mN, or the description's forces in kN? both must be in N"),
    (1 / 9.80665, "are the tensions in kgf? the columns must be in N"),
    (1 / 9806.65, "are the tensions in tonnes-force? the columns must be in N"),
    (0.224809, "are the tensions in lbf? the columns must be in N"),
)
_TORQUE_UNITS = (
    (1e-3, "are the torques in kN m? the columns must be in N m"),
    (1e-6, "are the torques in MN m? the columns must be in N m"),
    (1e3, "are the torques in N mm? the columns must be in N m"),
)
_SPEED_UNITS = (
    (_RPM, "are the speeds in rpm? the columns must be in rad/s"),
    (180 / math.pi, "are the speeds in deg/s? the columns must be in rad/s"),
)


def _unit_hint(ratio: float, table: Sequence[tuple[float, str]], within: float) -> str:
    """The hint of the unit whose factor is nearest ``ratio`` (within a factor ``within``)."""
    if not (np.isfinite(ratio) and ratio > 0):
        return ""
    best = min(table, key=lambda fw: abs(math.log(ratio / fw[0])))
    if abs(math.log(ratio / best[0])) <= math.log(within):
        return best[1]
    return ""


def _kn(x: float) -> str:
    return f"{x / _KN:.3g} kN"


def _nm(x: float) -> str:
    return f"{x:.4g} N m"


def _check_median(med: float, model: float, *, name: str, col: str, span: str,
                  show: Callable[[float], str], model_desc: str,
                  bands: tuple[tuple[float, float], tuple[float, float]],
                  units: Sequence[tuple[float, str]], sign_hint: str, error_hint: str,
                  warn_hint: str, warnings: list[str]) -> None:
    """Compare a column's running median with the model's (positive) value: a reversed
    sign or a ratio outside ``bands[0]`` is an error naming the likely unit, a ratio outside
    ``bands[1]`` a warning."""
    ratio = med / model
    if ratio < 0:
        raise ConfigError(
            f"{name}: column '{col}': median {show(med)} {span}, where {model_desc} is "
            f"+{show(model)}: is its sign reversed? {sign_hint}")
    if not bands[0][0] <= ratio <= bands[0][1]:
        hint = _unit_hint(ratio, units, 2.5) or error_hint
        raise ConfigError(
            f"{name}: column '{col}': median {med:.4g} {span}, {ratio:.3g} x {model_desc} "
            f"({show(model)}): {hint}")
    if not bands[1][0] <= ratio <= bands[1][1]:
        hint = _unit_hint(ratio, units, 1.15) or warn_hint
        warnings.append(
            f"{name}: column '{col}': median {show(med)} {span}, {ratio:.3g} x {model_desc} "
            f"({show(model)}): {hint}")


# --------------------------------------------------------------------- description
def steady_running_tension(conveyor: Conveyor) -> np.ndarray:
    """(n,) the linear model's steady running tension (N) at contact points 1..n.

    At the description's chain speed, coal load and torque split, with the pretension as the
    stiffness-weighted mean tension (:meth:`chainwatch.model.ChainModel.steady_state`).
    """
    model = ChainModel.from_conveyor(conveyor)
    u = model.steady_torques(conveyor.chain_speed_m_s, conveyor.torque_shares)
    return model.tensions(model.steady_state(u, conveyor.spec.tension.pretension_n))


def steady_running_torques(conveyor: Conveyor) -> np.ndarray:
    """(2,) the model's steady shaft torques [head, tail] (N m) of the whole conveyor.

    The model's per-chain torques times the number of chains: what the recording's
    ``torque_head`` and ``torque_tail`` columns hold in steady running.
    """
    model = ChainModel.from_conveyor(conveyor)
    u = model.steady_torques(conveyor.chain_speed_m_s, conveyor.torque_shares)
    return u * conveyor.spec.num_chains


def running_tension_problem(conveyor: Conveyor,
                            tension: np.ndarray | None = None) -> str | None:
    """Why the pretension does not carry the steady running tension, or ``None`` if it does.

    Parameters
    ----------
    conveyor : the description.
    tension : (n,) its steady running tension (N), if already computed
        (:func:`steady_running_tension`).

    Returns
    -------
    str or None
        A one-line message naming ``tension.pretension_n``, the lowest steady tension and
        its contact point, and the pretension that lifts it above zero; ``None`` when the
        tension is positive at every intact link (a link of stiffness 0, a broken link,
        carries nothing and is not counted).
    """
    t = steady_running_tension(conveyor) if tension is None else np.asarray(tension, float)
    intact = conveyor.element_arrays().stiffness_n_per_m > 0
    if not intact.any():
        return None
    low = np.where(intact, t, np.inf)
    i = int(np.argmin(low))
    t_min = float(low[i])
    if t_min > 0:
        return None
    p0 = conveyor.spec.tension.pretension_n
    need = p0 - t_min
    return (f"tension.pretension_n = {p0:g} N leaves the model's steady running tension at "
            f"{_kn(t_min)} at contact point {to_point(i)} (the lowest, at "
            f"{conveyor.chain_speed_m_s:.3g} m/s with the description's load): the chain "
            f"runs slack there, outside the linear model; raise tension.pretension_n above "
            f"{_kn(need)} (every tension rises one for one with it), with a margin for load "
            "swings")


def check_running_tension(conveyor: Conveyor) -> None:
    """Refuse a description whose steady running tension is <= 0 somewhere.

    Raises
    ------
    ConfigError
        Naming ``tension.pretension_n``, the lowest steady tension, its contact point and
        roughly the pretension needed (see :func:`running_tension_problem`).
    """
    problem = running_tension_problem(conveyor)
    if problem is not None:
        raise ConfigError(f"conveyor {conveyor.source}: {problem}")


# --------------------------------------------------------------------- recording vs conveyor
_IGNORED = ("name", "description", "sources", "estimator")


def _canonical(data: Mapping[str, Any]) -> dict[str, Any]:
    """Flat ``{dotted.field: value}`` of a description, with the derived values filled in.

    The name, free text, sources and estimator settings are left out, as is the sensor
    layout (a recording carries its own sensor points); alternative fields (loop or element
    length, the element lengths, default stiffness, breaking force, pitch radius and
    per-strand friction) are compared by their derived values.
    """
    try:
        conv = Conveyor.from_dict(dict(data))
    except ConfigError:
        conv = None
    if conv is not None:
        d = conv.spec.model_dump(mode="json")
        d["geometry"] = {"loop_length_m": conv.loop_length_m,
                         "element_length_m": conv.element_length_m}
        if not conv.uniform_lengths:
            d["geometry"]["element_lengths_m"] = {
                str(j + 1): float(v) for j, v in enumerate(conv.element_lengths_m)}
        fr = conv.spec.friction  # a strand's own coefficient only where it differs
        d["friction"]["chain_trough_carrying"] = (
            None if fr.carrying == fr.chain_trough else fr.carrying)
        d["friction"]["chain_trough_return"] = (
            None if fr.returning == fr.chain_trough else fr.returning)
        d["chain"]["axial_stiffness_n"] = conv.spec.chain.ea_n
        d["chain"]["breaking_force_n"] = conv.spec.chain.mbf_n
        d["sprocket"]["pitch_radius_m"] = conv.pitch_radius_m
    else:
        d = dict(data)
    for key in _IGNORED:
        d.pop(key, None)
    if isinstance(d.get("sensors"), Mapping):
        d["sensors"] = {k: v for k, v in d["sensors"].items() if k not in ("left", "right")}
    flat: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
            for k, v in enumerate(value):
                walk(f"{prefix}[{k}]", v)
        else:
            flat[prefix] = value

    walk("", d)
    return flat


def _same(a: Any, b: Any) -> bool:
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0)
    return a == b


def _shown(v: Any) -> str:
    if v is None:
        return "absent"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, str):
        return repr(v)
    return str(v)


def description_differences(recorded: Mapping[str, Any],
                            conveyor: Conveyor) -> list[tuple[str, Any, Any]]:
    """``(field, recorded value, conveyor value)`` of every field in which the recorded
    description differs from ``conveyor``, in the description's field order."""
    a = _canonical(recorded)
    b = _canonical(conveyor.spec.model_dump(mode="json"))
    keys = list(a) + [k for k in b if k not in a]
    return [(k, a.get(k), b.get(k)) for k in keys if not _same(a.get(k), b.get(k))]


def check_recording_conveyor(rec: Recording, conveyor: Conveyor, allow_other: bool = False,
                             *, name: str = "recording", show: int = 3) -> list[str]:
    """Compare the recording's own conveyor with ``conveyor``.

    The recording's conveyor is its metadata ``conveyor`` (the full description, as the
    prototype writes it; for CSV in the sidecar), else its ``conveyor_name``; a recording
    with neither passes.

    Parameters
    ----------
    rec : the recording.
    conveyor : the description it is to be read with (CONVEYOR).
    allow_other : a differing description is then a warning, not an error (a description
        fitted to this face, say).
    name : how messages name the recording (e.g. ``"recording 'run.parquet'"``).
    show : how many differing fields a message names.

    Returns
    -------
    list of str
        Warnings (one line each).

    Raises
    ------
    ConfigError
        If the number of contact points or chains differs (always), or the description
        differs and ``allow_other`` is false; the message names the recording's conveyor and
        the first differing fields with both values.
    """
    cname = conveyor.name
    if rec.n != conveyor.n:
        raise ConfigError(
            f"{name}: has n = {rec.n} contact points per chain, CONVEYOR '{cname}' has n = "
            f"{conveyor.n}: pass the recording's own description")
    if rec.num_chains != conveyor.spec.num_chains:
        raise ConfigError(
            f"{name}: has {rec.num_chains} chain(s), CONVEYOR '{cname}' has "
            f"{conveyor.spec.num_chains}: pass the recording's own description")
    meta = rec.metadata
    recorded = meta.get("conveyor")
    rec_name = meta.get("conveyor_name")
    if not isinstance(rec_name, str) and isinstance(recorded, Mapping):
        rec_name = recorded.get("name") if isinstance(recorded.get("name"), str) else None
    if isinstance(recorded, Mapping):
        diffs = description_differences(recorded, conveyor)
        if not diffs:
            return []
        listed = ", ".join(f"{k} {_shown(a)} vs {_shown(b)}" for k, a, b in diffs[:show])
        more = f", and {len(diffs) - show} more" if len(diffs) > show else ""
        what = (f"{name} was made on conveyor '{rec_name or '?'}', a description different "
                f"from CONVEYOR '{cname}' ({listed}{more}; recording vs CONVEYOR)")
        if allow_other:
            return [f"{what}: using CONVEYOR as --allow-other-conveyor asks; the estimates "
                    "are as good as CONVEYOR describes this face"]
        raise ConfigError(f"{what}: pass the recording's own description, or "
                          "--allow-other-conveyor to use CONVEYOR anyway, e.g. a description "
                          "fitted to this face")
    if isinstance(rec_name, str) and rec_name != cname:
        return [f"{name} was made on conveyor '{rec_name}' (its metadata conveyor_name; "
                f"no description recorded), CONVEYOR is '{cname}': check that it describes "
                "this face"]
    return []


# --------------------------------------------------------------------- sampling
def check_sampling(rec: Recording, tolerance: float = SAMPLING_TOLERANCE, *,
                   name: str = "recording") -> list[str]:
    """Check the recording's sampling: rows, evenness, rate and the time unit.

    Every sample interval must lie within ``tolerance`` (relative) of the median interval
    (the jitter of a real logger passes; a gap or a changed rate does not); the metadata
    ``rate_hz``, when given, must match the time column's rate within ``tolerance``; without
    it the rate must lie in :data:`MIN_RATE_HZ` .. :data:`MAX_RATE_HZ` (a time column in ms
    read as s gives 1 Hz).

    Returns
    -------
    list of str
        Warnings (a slow rate confirmed by the metadata).

    Raises
    ------
    ConfigError
        Naming the row count, the first uneven row with its time and interval, or the two
        rates, and what to do.
    """
    if not (math.isfinite(tolerance) and 0 < tolerance < 1):
        raise ConfigError(f"sampling tolerance: must be in (0, 1) (got {tolerance!r})")
    t = rec.time
    if t.size < MIN_ROWS:
        raise ConfigError(f"{name}: has {t.size} row(s); at least {MIN_ROWS} samples are "
                          "needed")
    if not np.all(np.isfinite(t)):
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ConfigError(f"{name}: time column row {k} is {t[k]}: every time must be finite")
    dt = np.diff(t)
    med = float(np.median(dt))
    bad = np.flatnonzero(np.abs(dt - med) > tolerance * med)
    if bad.size:
        k = int(bad[0]) + 1
        raise ConfigError(
            f"{name}: time column: row {k} (t = {t[k]:.9g} s) comes {dt[k - 1]:.6g} s after "
            f"the previous row, the median interval is {med:.6g} s ({1 / med:.6g} Hz): the "
            f"sampling must be even within {tolerance * 100:g} % ({bad.size} uneven "
            "interval(s)); resample the recording to one rate, or split it at the gap")
    rate = 1.0 / med
    meta_rate = rec.metadata.get("rate_hz")
    if meta_rate is not None:
        meta_rate = float(meta_rate)
        if abs(rate - meta_rate) > tolerance * meta_rate:
            ratio = meta_rate / rate
            hint = ""
            if abs(math.log(ratio / 1e3)) < math.log(1.1):
                hint = ": is the time in ms? it must be in s"
            elif abs(math.log(ratio / 1e6)) < math.log(1.1):
                hint = ": is the time in us? it must be in s"
            elif abs(math.log(ratio / 1e-3)) < math.log(1.1):
                hint = ": is the metadata rate_hz in kHz? it must be in Hz"
            raise ConfigError(
                f"{name}: metadata rate_hz = {meta_rate:g} Hz, but the time column's samples "
                f"are {med:.6g} s apart ({rate:.6g} Hz){hint or ': fix the metadata or the time'}")
    if rate > MAX_RATE_HZ:
        hint = "is the time in ms? it must be in s; " if meta_rate is None else ""
        raise ConfigError(
            f"{name}: time column: samples {med:.6g} s apart ({rate:.6g} Hz): {hint}chainwatch "
            f"handles up to {MAX_RATE_HZ:g} Hz; decimate the recording")
    if rate < MIN_RATE_HZ:
        if meta_rate is None:
            unit = "ms" if med >= 0.5 else "a unit other than s"
            raise ConfigError(
                f"{name}: time column: samples {med:.6g} s apart ({rate:.6g} Hz): is the time "
                f"in {unit}? it must be in s (a rate below {MIN_RATE_HZ:g} Hz needs the "
                "metadata rate_hz to confirm it)")
        return [f"{name}: sampled at {rate:.6g} Hz, below {MIN_RATE_HZ:g} Hz: the observer "
                "cannot follow the chain's faster dynamics; record at a higher rate"]
    return []


def check_same_rate(recs: Sequence[Recording], names: Sequence[str],
                    tolerance: float = SAMPLING_TOLERANCE) -> None:
    """Refuse recordings sampled at different rates (one detector design serves them all).

    Raises
    ------
    ConfigError
        Naming the first recording whose rate differs from the first one's.
    """
    if not recs:
        return
    r0 = recs[0].rate_hz
    for rec, nm in zip(recs[1:], names[1:], strict=False):
        if abs(rec.rate_hz - r0) > tolerance * r0:
            raise ConfigError(f"{nm}: sampled at {rec.rate_hz:.6g} Hz, {names[0]} at "
                              f"{r0:.6g} Hz: give recordings of one rate (resample them)")


# --------------------------------------------------------------------- channels
def _row(rec: Recording, k: int) -> str:
    return f"row {k} (t = {rec.time[k]:.6g} s)"


def _first_bad(values: np.ndarray, limit: float) -> int | None:
    bad = ~np.isfinite(values) | (np.abs(values) > limit)
    idx = np.flatnonzero(bad)
    return int(idx[0]) if idx.size else None


def _running_rows(rec: Recording, conveyor: Conveyor, name: str,
                  warnings: list[str]) -> np.ndarray | None:
    """Rows where the head sprocket runs above half the drive speed; ``None`` (with a warning)
    if it never does; an error if the speed's level suggests a wrong unit or sign."""
    w0 = conveyor.spec.drives.head.speed_rad_s
    head = rec.drive["speed_head"]
    run = head > 0.5 * w0
    if run.any():
        return run
    mag = np.abs(head)
    level = float(np.percentile(mag, 90))
    steady = level > 0 and np.mean(np.abs(mag - level) <= 0.1 * level) >= 0.3
    if steady and level > 0.5 * w0:
        raise ConfigError(
            f"{name}: column 'speed_head' runs at {-level:.4g} rad/s (negative) where "
            f"drives.head.speed_rad_s is {w0:g}: is its sign reversed? the direction of "
            "chain travel is positive")
    ratio = level / w0
    hints = ((1 / (2 * math.pi), "are the speeds in rev/s? the columns must be in rad/s"),
             (conveyor.pitch_radius_m, "are the speeds the chain speed in m/s? the columns "
                                       "must be the sprocket speed in rad/s"),
             (1 / _RPM, "is drives.head.speed_rad_s given in rpm? it must be in rad/s"))
    hint = _unit_hint(ratio, hints, 1.1) if steady else ""
    if hint:
        raise ConfigError(
            f"{name}: column 'speed_head' runs at {level:.4g} rad/s, {ratio:.4g} x "
            f"drives.head.speed_rad_s ({w0:g} rad/s): {hint}")
    warnings.append(
        f"{name}: the head sprocket never runs above half its drive speed (highest "
        f"{float(mag.max()):.4g} rad/s, drives.head.speed_rad_s = {w0:g}): the unit checks of "
        "the tensions and torques are skipped, and a stopped conveyor shows no chain fault; "
        "check the speed columns (rad/s)")
    return None


def check_channels(rec: Recording, conveyor: Conveyor, *,
                   name: str = "recording") -> tuple[Recording, list[str]]:
    """Check the units and plausibility of every channel against the description.

    Over the running part (head speed above half the drive speed): the median head and tail
    speed against ``drives.head.speed_rad_s`` (:data:`SPEED_BAND`); over its first
    :data:`EARLY_FRACTION`, at least :data:`EARLY_MIN_S` (a wrong unit holds from the start,
    a chain or sensor fault that begins later is left to the detector), the median torques
    against the model's steady torques (:func:`steady_running_torques`, :data:`TORQUE_BAND`)
    and each tension column's median against the model's steady tension at its point
    (:func:`steady_running_tension`, :data:`TENSION_BAND`; negative where the model is
    tensile is a reversed sign).  A ratio near a unit factor (1e-3 for kN or kN m, 9.55 for
    rpm, ...) names the likely unit.
    Rows are numbered from 0 (the first sample) in messages.

    Single samples: a drive sample that is not finite or implausible (speed beyond
    :data:`SPEED_SAMPLE_LIMIT` x the drive speed, torque beyond :data:`TORQUE_SAMPLE_LIMIT`
    x num_chains x breaking force x pitch radius) is an error (the observer needs every
    drive sample); a tension sample that is infinite or beyond +-:data:`TENSION_SAMPLE_LIMIT`
    x the breaking force is set to NaN (a dropout), with a warning.

    Returns
    -------
    (Recording, list of str)
        The screened copy (``rec`` itself is not changed) and the warnings.

    Raises
    ------
    ConfigError
        Naming the column (and row), the values compared and the likely unit or sign.
    """
    warnings: list[str] = []
    spec = conveyor.spec
    w0 = spec.drives.head.speed_rad_s
    mbf = spec.chain.mbf_n
    r = conveyor.pitch_radius_m
    limits = {"speed_head": SPEED_SAMPLE_LIMIT * w0, "speed_tail": SPEED_SAMPLE_LIMIT * w0,
              "torque_head": TORQUE_SAMPLE_LIMIT * spec.num_chains * mbf * r,
              "torque_tail": TORQUE_SAMPLE_LIMIT * spec.num_chains * mbf * r}
    for col in ("speed_head", "speed_tail", "torque_head", "torque_tail"):
        k = _first_bad(rec.drive[col], math.inf)
        if k is not None:
            raise ConfigError(
                f"{name}: column '{col}' {_row(rec, k)} is {rec.drive[col][k]}: the observer "
                "needs every drive sample; fill the gap (interpolate) or cut the recording "
                "there")

    run = _running_rows(rec, conveyor, name, warnings)
    early = None
    if run is not None:
        rows = np.flatnonzero(run)
        per_s = (rec.time.size - 1) / (rec.time[-1] - rec.time[0])
        early = rows[: max(MIN_ROWS, math.ceil(EARLY_FRACTION * rows.size),
                           math.ceil(EARLY_MIN_S * per_s))]
        span = (f"in the first running stretch (t = {rec.time[early[0]]:.4g}-"
                f"{rec.time[early[-1]]:.4g} s)")
        for col in ("speed_head", "speed_tail"):
            ratio = float(np.median(rec.drive[col][run])) / w0
            if not SPEED_BAND[0] <= ratio <= SPEED_BAND[1]:
                hint = _unit_hint(ratio, _SPEED_UNITS, 1.15) or (
                    "check the column's unit (rad/s) and drives.head.speed_rad_s")
                raise ConfigError(
                    f"{name}: column '{col}': median {ratio * w0:.4g} while running, "
                    f"{ratio:.4g} x drives.head.speed_rad_s ({w0:g} rad/s): {hint}")
        u = steady_running_torques(conveyor)
        for col, u_i in zip(("torque_head", "torque_tail"), u, strict=True):
            if not u_i > 0:
                continue
            _check_median(
                float(np.median(rec.drive[col][early])), u_i, name=name, col=col, span=span,
                show=_nm, model_desc="the model's steady torque",
                bands=(TORQUE_BAND, TORQUE_WARN_BAND), units=_TORQUE_UNITS,
                sign_hint="a driving torque is positive",
                error_hint=("check the column's unit (N m, the whole drive) and the "
                            "description's load and friction"),
                warn_hint="check its unit (N m) and the description's load and friction",
                warnings=warnings)
    for col in ("speed_head", "speed_tail", "torque_head", "torque_tail"):
        k = _first_bad(rec.drive[col], limits[col])
        if k is not None:
            unit = "rad/s" if col.startswith("speed") else "N m"
            raise ConfigError(
                f"{name}: column '{col}' {_row(rec, k)} is {rec.drive[col][k]:.4g} {unit}, "
                f"beyond the plausible +-{limits[col]:.4g} {unit}: the observer needs every "
                "drive sample; fix or cut that stretch of the recording")

    tension = steady_running_tension(conveyor)
    bound = TENSION_SAMPLE_LIMIT * mbf
    screened: dict[str, np.ndarray] = {}
    for side in ("left", "right"):
        points, y = rec.measured(side)
        y = np.array(y, dtype=float, copy=True)
        for j, p in enumerate(points):
            col = f"tension_{side}_{p}"
            v = y[:, j]
            bad = np.isinf(v) | (np.isfinite(v) & (np.abs(v) > bound))
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                warnings.append(
                    f"{name}: column '{col}': {int(bad.sum())} sample(s) infinite or beyond "
                    f"+-{TENSION_SAMPLE_LIMIT:g} x the breaking force ({_kn(bound)}), first at "
                    f"{_row(rec, k)}: treated as missing (dropouts); check the sensor")
                v[bad] = np.nan
            if early is None:
                continue
            model_t = float(tension[to_index(p, conveyor.n)])
            vals = v[early]
            vals = vals[np.isfinite(vals)]
            if not vals.size or not model_t > 0:
                continue
            _check_median(
                float(np.median(vals)), model_t, name=name, col=col, span=span, show=_kn,
                model_desc=f"the model's steady tension at point {p}",
                bands=(TENSION_BAND, TENSION_WARN_BAND), units=_TENSION_UNITS,
                sign_hint="a chain in tension reads positive (N)",
                error_hint="check the column's unit (N) and the description's pretension",
                warn_hint="check its unit (N) and the description's tension.pretension_n",
                warnings=warnings)
        screened[side] = y
    out = dataclasses.replace(
        rec, drive=dict(rec.drive), sensor_points={s: list(p) for s, p in
                                                   rec.sensor_points.items()},
        measured_tension=screened, true_tension=dict(rec.true_tension),
        metadata=dict(rec.metadata),
        true_drive=dict(rec.true_drive) if rec.true_drive is not None else None)
    for key, value in vars(rec).items():  # state beyond the fields (e.g. a rebased time)
        if key.startswith("_") and key not in vars(out):
            setattr(out, key, value)
    return out, warnings


def screen_recording(rec: Recording, conveyor: Conveyor, *, allow_other: bool = False,
                     tolerance: float = SAMPLING_TOLERANCE,
                     name: str = "recording") -> tuple[Recording, list[str]]:
    """Every edge check of a recording against its description, in order.

    :func:`check_running_tension` (of ``conveyor`` alone), :func:`check_sampling`,
    :func:`check_recording_conveyor` (``allow_other``) and :func:`check_channels`.

    Returns
    -------
    (Recording, list of str)
        The screened copy to work on and all warnings.

    Raises
    ------
    ConfigError
        From the first check that refuses.
    """
    check_running_tension(conveyor)
    warnings = check_sampling(rec, tolerance, name=name)
    warnings += check_recording_conveyor(rec, conveyor, allow_other, name=name)
    screened, more = check_channels(rec, conveyor, name=name)
    return screened, warnings + more


# --------------------------------------------------------------------- memory and size
def available_memory_bytes() -> int | None:
    """Memory available to this process (bytes): the lower of the machine's available
    memory (``/proc/meminfo`` MemAvailable, else ``os.sysconf``) and the headroom of a
    cgroup memory limit; ``None`` if neither can be read."""
    found: list[int] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
                break
    except (OSError, ValueError, IndexError):
        pass
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            found.append(max(0, int(limit) - used))
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def read_screened(path: str | Path, conveyor: Conveyor, *, allow_other: bool = False
                  ) -> tuple[Recording, list[str]]:
    """Read the recording at ``path`` for ``conveyor`` (its contact count and chains, which
    a measured file does not carry) and :func:`screen_recording` it, named by its path."""
    rec = read_recording(path, n=conveyor.n, num_chains=conveyor.spec.num_chains)
    return screen_recording(rec, conveyor, allow_other=allow_other, name=f"recording '{path}'")


def check_size(n_values: float, *, what: str, options: str,
               bytes_per_value: float = SIM_BYTES_PER_VALUE,
               available_bytes: float | None = None, fraction: float = 0.5) -> None:
    """Refuse a run whose memory need exceeds ``fraction`` of the available memory.

    Parameters
    ----------
    n_values : number of recorded values (samples x columns).
    what : how the message names the run (e.g. ``"simulate"``).
    options : the options that set the size, for the message (e.g. ``"--rate or --duration"``).
    bytes_per_value : bytes needed per value, working copies included.
    available_bytes : memory available (bytes); default :func:`available_memory_bytes` (no
        check when unknown).
    fraction : share of the available memory a run may take.

    Raises
    ------
    ConfigError
        Naming the options and the GiB needed and available.
    """
    avail = available_memory_bytes() if available_bytes is None else available_bytes
    need = float(n_values) * bytes_per_value
    if avail is None or need <= fraction * avail:
        return
    gib = 2.0**30
    raise ConfigError(
        f"{what}: {n_values:.3g} recorded values need about {need / gib:.1f} GiB of memory, "
        f"more than {fraction * 100:g} % of the {avail / gib:.1f} GiB available: lower "
        f"{options}, or split the run into shorter ones")


def check_simulation(conveyor: Conveyor, duration_s: float, rate_hz: float, max_step_s: float,
                     *, sensors: Mapping[str, Sequence[int]] | None = None,
                     available_bytes: float | None = None) -> None:
    """Check ``chainwatch simulate``'s ``--duration``, ``--rate`` and ``--step`` and the
    memory and integrator steps the run needs.

    Raises
    ------
    ConfigError
        Naming the option: not a positive finite number, a rate above :data:`MAX_RATE_HZ`,
        more than :data:`MAX_INTEGRATOR_STEPS` integrator steps, or more memory than half
        the available (:func:`check_size`).
    """
    for opt, v, unit in (("--duration", duration_s, "s"), ("--rate", rate_hz, "Hz"),
                         ("--step", max_step_s, "s")):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                or v <= 0:
            raise ConfigError(f"{opt}: must be a positive number of {unit} (got {v!r})")
    if rate_hz > MAX_RATE_HZ:
        raise ConfigError(
            f"--rate: {rate_hz:g} Hz is above {MAX_RATE_HZ:g} Hz, the highest rate chainwatch "
            "handles (tension sensors and drive signals are sampled at about 1 kHz)")
    if duration_s * rate_hz < 1:
        raise ConfigError(f"--duration: {duration_s:g} s is shorter than one sample interval "
                          f"at --rate {rate_hz:g} Hz")
    if not math.isfinite(duration_s * rate_hz):
        raise ConfigError(f"--duration: {duration_s:g} s at --rate {rate_hz:g} Hz is more "
                          "samples than any machine holds: give a shorter --duration")
    n_samples = math.floor(duration_s * rate_hz + 1e-9) + 1
    if sensors is None:
        q = len(conveyor.spec.sensors.left) + len(conveyor.spec.sensors.right)
    else:
        q = sum(len(p) for p in sensors.values())
    columns = 1 + 4 + 4 + 1 + q + conveyor.spec.num_chains * conveyor.n
    check_size(float(n_samples) * columns, what=f"simulate ({n_samples:.3g} samples x "
               f"{columns} columns)", options="--rate or --duration",
               available_bytes=available_bytes)
    steps = (n_samples - 1) * max(1, math.ceil(1.0 / (rate_hz * max_step_s) - 1e-9))
    if steps > MAX_INTEGRATOR_STEPS:
        raise ConfigError(
            f"--step: {max_step_s:g} s makes {steps:.3g} integrator steps over --duration "
            f"{duration_s:g} s, more than {MAX_INTEGRATOR_STEPS:.0e} (hours of computing): "
            "use a larger --step or a shorter --duration")
