"""The work of the detection commands, one module per command (``calibrate``, ``detect``,
``limits``, ``campaign``, ``reproduce faults``): each function takes its command's parameters
(declared in :mod:`chainwatch.detection.cli`), calls the service layer
(:mod:`chainwatch.detection.service`) and prints the result.  A command imports its own
module only, so it loads only what it needs."""

from __future__ import annotations

from chainwatch.errors import ConfigError
from chainwatch.points import parse_layout

__all__ = ["sensors_from"]


def sensors_from(specs: tuple[str, ...], n: int, rec_points: dict[str, list[int]] | None):
    """The sensor layout of ``--sensors`` ``specs`` on a ring of ``n`` points, or without
    them every recorded sensor (``rec_points``, side -> 1-based points)."""
    layout = parse_layout(specs, n)
    if layout is not None:
        return layout
    if rec_points is None:
        raise ConfigError("--sensors: give the sensor layout, e.g. --sensors 5,15,25 "
                          "--sensors right:5,15,25")
    return {s: list(p) for s, p in rec_points.items() if p}
