"""Chain and sensor faults of the prototype, and their command-line SPEC form.

A fault sits at a 1-based contact point of the observer's numbering, on one chain side, from a
time on.  The contact point is a *spatial* place (see :func:`physics.contact_point_positions`):

* ``breakage`` - the link passing that place at the fault time breaks (stiffness and damping zero,
  it carries no force from then on) and moves on with the chain.
* ``jam`` - the paper's chain jam: the stiffness of the link passing that place at the fault time
  is multiplied by ``factor`` (1.1, 1.5, 2.0 in the paper); its unstretched length is kept.
* ``stuck`` - a physical jam: the body nearest that place at the fault time, on that chain (one
  of the prototype's lumped pieces of chain; the scrapers are fixed to some of them and couple
  the chains), is held by a resisting force -F(t) tanh(v / v_eps) that grows linearly from 0
  to ``level_n`` in ``rise_s``.
* sensor faults on the tension sensor at that point (it must be a sensor point): ``sensor-stuck``
  (holds the value read at the fault time), ``sensor-bias`` (adds ``value``, N),
  ``sensor-drift`` (adds ``value`` x (t - t_f), value in N/s), ``sensor-dropout`` (NaN),
  ``sensor-noise`` (adds Gaussian noise of standard deviation ``value``, N).  ``duration_s``
  limits a sensor fault in time (default: to the end of the run).

SPEC form (``KIND:SIDE:POINT@TIME[:ARG[:ARG]]``)::

    breakage:left:37@3.01
    jam:left:19@3.01:x1.5
    stuck:right:1@3.01:50kN[:0.2s]
    sensor-stuck:left:24@2.0[:0.5s]
    sensor-bias:left:24@2.0:10kN[:0.5s]
    sensor-drift:left:24@2.0:5kN/s[:0.5s]
    sensor-dropout:left:24@2.0[:0.5s]
    sensor-noise:left:24@2.0:20kN[:0.5s]

Forces need a unit, N, kN or MN (a plain number is refused: ``50`` could mean 50 N or 50 kN);
durations are in s (the unit may be left out).  A fault at or after the end of a run is refused
by :func:`chainwatch.prototype.simulate`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from chainwatch.errors import ConfigError
from chainwatch.points import to_index

__all__ = [
    "CHAIN_FAULTS",
    "SENSOR_FAULTS",
    "ChainFault",
    "FaultSpecError",
    "SensorFault",
    "parse_fault",
]

CHAIN_FAULTS = ("breakage", "jam", "stuck")
SENSOR_FAULTS = (
    "sensor-stuck", "sensor-bias", "sensor-drift", "sensor-dropout", "sensor-noise"
)
_SIDES = ("left", "right")
_FORMS = (
    "breakage:SIDE:POINT@TIME, jam:SIDE:POINT@TIME:xFACTOR, stuck:SIDE:POINT@TIME:FORCE[:RISE], "
    "sensor-stuck|sensor-dropout:SIDE:POINT@TIME[:DURATION], "
    "sensor-bias|sensor-noise:SIDE:POINT@TIME:FORCE[:DURATION], "
    "sensor-drift:SIDE:POINT@TIME:FORCE/s[:DURATION] "
    "(e.g. 'breakage:left:37@3.01', 'jam:left:19@3.01:x1.5', 'stuck:right:1@3.01:50kN')"
)
_FORCE_UNITS = {"n": 1.0, "kn": 1e3, "mn": 1e6}
_NUM = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"


class FaultSpecError(ConfigError):
    """A fault SPEC cannot be parsed; the message shows the expected forms."""


@dataclass(frozen=True)
class ChainFault:
    """A chain fault (see the module docstring).

    Attributes
    ----------
    kind : ``"breakage"``, ``"jam"`` or ``"stuck"``.
    side : ``"left"`` or ``"right"``.
    point : 1-based contact point (a spatial place).
    time_s : onset (s).
    factor : stiffness factor of a jam (> 0).
    level_n : final holding force of a stuck scraper (N, > 0).
    rise_s : time for a stuck scraper's force to grow to ``level_n`` (s, >= 0).
    """

    kind: str
    side: str
    point: int
    time_s: float
    factor: float | None = None
    level_n: float | None = None
    rise_s: float = 0.1

    def __post_init__(self) -> None:
        _check_common(self.kind, CHAIN_FAULTS, self.side, self.point, self.time_s)
        if self.kind == "jam" and not _positive(self.factor):
            raise ConfigError(f"fault jam: factor must be a positive number (got {self.factor!r})")
        if self.kind == "stuck" and not _positive(self.level_n):
            raise ConfigError(f"fault stuck: level_n must be a positive force in N "
                              f"(got {self.level_n!r})")
        if not (math.isfinite(self.rise_s) and self.rise_s >= 0):
            raise ConfigError(f"fault {self.kind}: rise_s must be >= 0 (got {self.rise_s!r})")

    def check(self, n: int, num_chains: int) -> None:
        """Raise :class:`ConfigError` if the point or side does not exist on the conveyor."""
        to_index(self.point, n, what=f"fault {self.to_spec()!r}: contact point")
        if self.side == "right" and num_chains < 2:
            raise ConfigError(f"fault {self.to_spec()!r}: the conveyor has no right chain")

    def to_spec(self) -> str:
        head = f"{self.kind}:{self.side}:{self.point}@{self.time_s:g}"
        if self.kind == "jam":
            return f"{head}:x{self.factor:g}"
        if self.kind == "stuck":
            return f"{head}:{self.level_n:g}N:{self.rise_s:g}s"
        return head


@dataclass(frozen=True)
class SensorFault:
    """A tension-sensor fault (see the module docstring).

    Attributes
    ----------
    kind : one of :data:`SENSOR_FAULTS`.
    side, point, time_s : the sensor and the onset (s).
    value : bias (N), drift rate (N/s) or burst noise standard deviation (N); unused otherwise.
    duration_s : how long the fault lasts (s); ``None`` to the end of the run.
    """

    kind: str
    side: str
    point: int
    time_s: float
    value: float = 0.0
    duration_s: float | None = None

    def __post_init__(self) -> None:
        _check_common(self.kind, SENSOR_FAULTS, self.side, self.point, self.time_s)
        if not math.isfinite(self.value):
            raise ConfigError(f"fault {self.kind}: value must be finite")
        if self.kind == "sensor-noise" and self.value <= 0:
            raise ConfigError("fault sensor-noise: the noise level must be a positive force")
        if self.duration_s is not None and not _positive(self.duration_s):
            raise ConfigError(f"fault {self.kind}: duration must be > 0 s")

    def check(self, n: int, num_chains: int) -> None:
        to_index(self.point, n, what=f"fault {self.to_spec()!r}: contact point")
        if self.side == "right" and num_chains < 2:
            raise ConfigError(f"fault {self.to_spec()!r}: the conveyor has no right chain")

    def active(self, t: float) -> bool:
        end = math.inf if self.duration_s is None else self.time_s + self.duration_s
        return self.time_s <= t < end

    def to_spec(self) -> str:
        head = f"{self.kind}:{self.side}:{self.point}@{self.time_s:g}"
        if self.kind in ("sensor-bias", "sensor-noise"):
            head += f":{self.value:g}N"
        elif self.kind == "sensor-drift":
            head += f":{self.value:g}N/s"
        if self.duration_s is not None:
            head += f":{self.duration_s:g}s"
        return head


def _positive(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def _check_common(kind: str, kinds: tuple[str, ...], side: str, point: int, t: float) -> None:
    if kind not in kinds:
        raise ConfigError(f"fault kind {kind!r}: must be one of {', '.join(kinds)}")
    if side not in _SIDES:
        raise ConfigError(f"fault {kind}: side must be 'left' or 'right' (got {side!r})")
    if isinstance(point, bool) or not isinstance(point, int) or point < 1:
        raise ConfigError(f"fault {kind}: point must be a 1-based contact point (got {point!r})")
    if not (isinstance(t, int | float) and math.isfinite(t) and t >= 0):
        raise ConfigError(f"fault {kind}: time must be >= 0 s (got {t!r})")


def _fail(spec: str, why: str) -> FaultSpecError:
    return FaultSpecError(f"fault SPEC {spec!r}: {why}; expected {_FORMS}")


def _force(spec: str, text: str, per_second: bool = False) -> float:
    t = text.strip().lower()
    if per_second:
        if not t.endswith("/s"):
            raise _fail(spec, f"drift rate {text!r} must end in '/s' (e.g. 5kN/s)")
        t = t[:-2]
    m = re.fullmatch(rf"({_NUM})\s*(n|kn|mn)?", t)
    if m is None:
        raise _fail(spec, f"{text!r} is not a force (e.g. 50kN, 2000N)")
    if m.group(2) is None:
        x = float(m.group(1))
        rate = "/s" if per_second else ""
        raise FaultSpecError(
            f"fault SPEC {spec!r}: the force {text!r} has no unit: write it with N, kN or MN, "
            f"e.g. '{x:g}kN{rate}' or '{x * 1e3:g}N{rate}'")
    return float(m.group(1)) * _FORCE_UNITS[m.group(2)]


def _seconds(spec: str, text: str) -> float:
    m = re.fullmatch(rf"({_NUM})\s*s?", text.strip().lower())
    if m is None:
        raise _fail(spec, f"{text!r} is not a duration (e.g. 0.2s)")
    return float(m.group(1))


def parse_fault(spec: str, n: int | None = None,
                num_chains: int = 2) -> ChainFault | SensorFault:
    """Parse a fault SPEC (see the module docstring).

    ``n`` (and ``num_chains``), when given, check the point and side against the conveyor.

    Raises
    ------
    FaultSpecError
        If the SPEC does not follow the expected form (the message shows the forms).
    ConfigError, PointError
        If a value breaks a rule (point outside 1..n, non-positive factor, ...).
    """
    text = spec.strip()
    parts = text.split(":")
    if len(parts) < 3:
        raise _fail(spec, "too few ':'-separated fields")
    kind, side = parts[0].strip().lower(), parts[1].strip().lower()
    if kind not in CHAIN_FAULTS + SENSOR_FAULTS:
        raise _fail(spec, f"unknown fault kind {parts[0]!r}")
    if side not in _SIDES:
        raise _fail(spec, f"side must be 'left' or 'right' (got {parts[1]!r})")
    m = re.fullmatch(rf"\s*(\d+)\s*@\s*({_NUM})\s*s?\s*", parts[2])
    if m is None:
        raise _fail(spec, f"{parts[2]!r} is not POINT@TIME (e.g. 37@3.01)")
    point, t = int(m.group(1)), float(m.group(2))
    args = [a.strip() for a in parts[3:]]
    fault: ChainFault | SensorFault
    if kind == "breakage":
        if args:
            raise _fail(spec, "breakage takes no argument")
        fault = ChainFault("breakage", side, point, t)
    elif kind == "jam":
        if len(args) != 1 or not re.fullmatch(rf"[xX]({_NUM})", args[0]):
            raise _fail(spec, "jam needs one stiffness factor like x1.5")
        fault = ChainFault("jam", side, point, t, factor=float(args[0][1:]))
    elif kind == "stuck":
        if len(args) not in (1, 2):
            raise _fail(spec, "stuck needs a holding force like 50kN and optionally a rise time")
        rise = _seconds(spec, args[1]) if len(args) == 2 else 0.1
        fault = ChainFault("stuck", side, point, t, level_n=_force(spec, args[0]), rise_s=rise)
    else:
        needs_value = kind in ("sensor-bias", "sensor-noise", "sensor-drift")
        n_max = 2 if needs_value else 1
        if len(args) > n_max or (needs_value and not args):
            raise _fail(spec, f"wrong number of arguments for {kind}")
        value = 0.0
        if needs_value:
            value = _force(spec, args[0], per_second=kind == "sensor-drift")
            args = args[1:]
        duration = _seconds(spec, args[0]) if args else None
        fault = SensorFault(kind, side, point, t, value=value, duration_s=duration)
    if n is not None:
        fault.check(n, num_chains)
    return fault
