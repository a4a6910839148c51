"""Alarm events: one JSON object a line, and a readable text line each.

Fields of an alarm (SI units; points are 1-based contact points):

=================  =======================================================================
``time``           when the alarm is raised (s, in the recording's own time axis: its
                   ``time`` column, whatever its first sample)
``onset``          estimated fault onset (s, the same axis)
``time_iso``       ``time`` as ISO-8601 UTC with milliseconds, e.g.
                   ``2024-05-01T04:00:03.010+00:00``, where the recording has an absolute
                   start (metadata ``start_time``, or a time column of Unix epoch seconds,
                   see :mod:`chainwatch.recording`); omitted otherwise
``onset_iso``      ``onset`` likewise
``type``           ``breakage``, ``jam``, ``stuck`` or ``sensor``
``subtype``        finer class (``sensor-bias``, ``sensor-drift``, ``sensor-stuck``,
                   ``sensor-dropout``, ``sensor-noise``; equals ``type`` for chain faults)
``side``           ``left`` / ``right`` (``null`` when a baseline cannot tell)
``point``          most likely contact point (``null`` when unknown) at ``onset``: the
                   faulty link or scraper moves on with the chain (a jam found 0.5 s after
                   it began is about 3 points further on by then on paper_lab)
``point_low``      first point of the likely range (inclusive)
``point_high``     last point of the likely range (inclusive); the range is an arc of the
                   ring read upwards from ``point_low``, so ``point_low > point_high`` means
                   it wraps past point n to point 1 (e.g. 140..4); (1, n) is the whole ring
``severity``       breakage: tension released (N); stuck: holding force (N); jam: stiffness
                   factor; sensor-bias: bias (N); sensor-drift: rate (N/s); else null
``severity_unit``  ``N``, ``factor``, ``N/s`` or null
``confidence``     posterior weight of the reported type and side in the hypothesis bank (0-1)
``statistic``      the detector statistic that fired and its value / threshold
``detector``       ``chainwatch`` or the baseline's name
``extra``          details of the detector's (omitted when empty); among them
                   ``low_tension``: the stretch of low estimated tension (``side``,
                   ``start_s``, ``end_s``, ``point``, ``min_n``) the alarm's onset came in or
                   at most 1 s after: the chain may have been slack, outside the linear
                   model, and the alarm is uncertain (the readable line says so)
=================  =======================================================================
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from chainwatch.fileio import sanitize_json, strict_json, write_text
from chainwatch.points import arc_covers, arc_width

__all__ = [
    "LOCATED_MAX_WIDTH",
    "Alarm",
    "is_located",
    "iso_time",
    "range_covers",
    "range_width",
    "read_alarms",
    "write_alarms",
]

ALARM_TYPES = ("breakage", "jam", "stuck", "sensor")
#: Widest point range (point_high - point_low round the ring, so at most 14 contact points) of an
#: alarm that counts as *located*: about one scraper spacing (8 points on paper_lab; a breakage
#: anywhere between two scrapers leaves the same static tension pattern) plus the bank's point
#: spacing and the detector's widening of the range by ``range_widen`` (1) each way.  A wider
#: range is the detector saying it cannot tell the place.
LOCATED_MAX_WIDTH = 13


def _field(alarm: Alarm | dict[str, Any], name: str) -> Any:
    return alarm.get(name) if isinstance(alarm, dict) else getattr(alarm, name)


def range_width(alarm: Alarm | dict[str, Any], n: int) -> int | None:
    """Width point_high - point_low of an alarm's point range, read round the ring of n points
    (0 for a single point; None without a range)."""
    lo, hi = _field(alarm, "point_low"), _field(alarm, "point_high")
    return None if lo is None or hi is None else arc_width(lo, hi, n)


def range_covers(alarm: Alarm | dict[str, Any], point: int, n: int) -> bool | None:
    """Whether the alarm's point range (an arc of the ring, see the module docstring) holds
    ``point`` (None without a range)."""
    lo, hi = _field(alarm, "point_low"), _field(alarm, "point_high")
    return None if lo is None or hi is None else arc_covers(lo, hi, point)


def is_located(alarm: Alarm | dict[str, Any], n: int,
               max_width: int = LOCATED_MAX_WIDTH) -> bool:
    """An alarm is *located* when it has a point and a range no wider than ``max_width``."""
    w = range_width(alarm, n)
    return _field(alarm, "point") is not None and w is not None and w <= max_width


@dataclass
class Alarm:
    """One alarm event (see the module docstring for the fields)."""

    time: float
    type: str
    side: str | None
    point: int | None
    point_low: int | None
    point_high: int | None
    severity: float | None
    severity_unit: str | None
    confidence: float
    statistic: dict[str, Any]
    onset: float | None = None
    subtype: str | None = None
    detector: str = "chainwatch"
    extra: dict[str, Any] = field(default_factory=dict)
    time_iso: str | None = None
    onset_iso: str | None = None

    def as_json(self) -> dict[str, Any]:
        """The alarm as a JSON-safe dict: Python values only, a non-finite number (a
        statistic's NaN) as None, ``extra`` omitted when empty, ``time_iso`` and
        ``onset_iso`` when None."""
        d = sanitize_json(asdict(self))
        if not d["extra"]:
            d.pop("extra")
        for key in ("time_iso", "onset_iso"):
            if d[key] is None:
                d.pop(key)
        return d

    def line(self) -> str:
        """Readable one-line form."""
        where = "" if self.point is None else (
            f" at point {self.point} ({self.point_low}-{self.point_high})")
        if where and self.onset is not None and self.type != "sensor":
            where += f" at onset {self.onset:.3f} s"  # the link or scraper moves on with the chain
        side = f" {self.side} chain" if self.side else ""
        sev = ""
        if self.severity is not None:
            if self.severity_unit == "N":
                sev = f", severity {self.severity / 1e3:.1f} kN"
            elif self.severity_unit == "N/s":
                sev = f", severity {self.severity / 1e3:.1f} kN/s"
            else:
                sev = f", stiffness x{self.severity:.2f}"
        sub = f" [{self.subtype}]" if self.subtype and self.subtype != self.type else ""
        stat = self.statistic
        low = self.extra.get("low_tension")
        note = "" if not low else (
            f"; tension low before its onset ({low['min_n'] / 1e3:.1f} kN at {low['side']} "
            f"point {low['point']}, {low['start_s']:.2f}-{low['end_s']:.2f} s): the chain may "
            "have been slack, alarm uncertain")
        when = f" ({self.time_iso})" if self.time_iso else ""
        return (f"ALARM t = {self.time:.3f} s{when}: {self.type.upper()}{sub}{side}{where}{sev}, "
                f"confidence {self.confidence:.2f} ({self.detector}; {stat.get('name')} "
                f"{stat.get('value', float('nan')):.1f} >= "
                f"{stat.get('threshold', float('nan')):.1f}){note}")


def write_alarms(alarms: list[Alarm], path: str | Path) -> Path:
    """Write alarms as JSON lines of strict JSON (an empty file when there is none), beside
    the target and renamed into place when complete (:mod:`chainwatch.fileio`)."""
    text = "".join(strict_json(a.as_json()) + "\n" for a in alarms)
    return write_text(path, text)


def read_alarms(path: str | Path) -> list[dict[str, Any]]:
    """Read a JSON-lines alarm file."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def iso_time(epoch_s: float) -> str:
    """A Unix time (s) as ISO-8601 UTC with milliseconds (rounded), e.g.
    ``2024-05-01T04:00:03.010+00:00``."""
    return (_EPOCH + timedelta(milliseconds=round(float(epoch_s) * 1000.0))).isoformat(
        timespec="milliseconds")
