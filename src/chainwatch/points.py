"""Contact-point numbering: the one place where 1-based user numbers meet 0-based arrays.

Convention, used at every user-facing edge (CLI, files, reports), as in the paper:

* elements are numbered ``1..n`` in the direction of chain travel; the tail sprocket drives
  element 1 and the head sprocket element ``n/2 + 1``;
* contact point ``i`` joins element ``i`` and element ``i + 1``; contact point ``n`` closes the
  ring (it joins element ``n`` and element 1), so the tension carried by link ``i`` is the
  contact force at point ``i``;
* the carrying (upper, loaded) strand is contact points ``1..n/2``, running from the tail sprocket
  to the head sprocket; the return strand is ``n/2 + 1..n``.

Inside the package arrays are 0-based: contact point ``i`` is array index ``i - 1``.  Only the
functions in this module convert between the two.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from chainwatch.errors import PointError

__all__ = [
    "carrying_points",
    "parse_layout",
    "parse_points",
    "point_after_travel",
    "return_points",
    "strand_of",
    "to_index",
    "to_indices",
    "to_point",
    "to_points",
]


def _check_n(n: int) -> None:
    if n < 4 or n % 2:
        raise PointError(f"n: number of elements must be even and >= 4 (got {n})")


def to_index(point: int, n: int, *, what: str = "contact point") -> int:
    """Return the 0-based array index of a 1-based contact point (or element) number.

    Raises
    ------
    PointError
        If ``point`` is not an integer in ``1..n``.
    """
    _check_n(n)
    if isinstance(point, bool) or not isinstance(point, int | np.integer):
        raise PointError(f"{what} {point!r}: must be an integer in 1..{n}")
    if not 1 <= point <= n:
        raise PointError(f"{what} {point}: must be in 1..{n}")
    return int(point) - 1


def to_indices(points: Iterable[int], n: int, *, what: str = "contact point") -> np.ndarray:
    """Vectorised :func:`to_index`; returns an ``int64`` array, order preserved."""
    return np.array([to_index(p, n, what=what) for p in points], dtype=np.int64)


def to_point(index: int) -> int:
    """Return the 1-based number of a 0-based array index."""
    return int(index) + 1


def to_points(indices: Iterable[int]) -> list[int]:
    """Vectorised :func:`to_point`."""
    return [int(i) + 1 for i in indices]


def point_after_travel(point: int, distance_m: float, spacing_m: float, n: int) -> int:
    """Contact point (1..n) nearest the place a chain link at contact point ``point`` reaches
    after travelling ``distance_m`` (m; negative: before) along the loop, the contact points
    being ``spacing_m`` (m) apart: the ring's numbering runs in the direction of travel."""
    _check_n(n)
    if not spacing_m > 0:
        raise PointError(f"spacing_m: must be > 0 (got {spacing_m})")
    to_index(point, n)
    return (int(point) - 1 + round(distance_m / spacing_m)) % n + 1


def carrying_points(n: int) -> list[int]:
    """Contact points of the carrying (upper) strand, tail to head: ``1..n/2``."""
    _check_n(n)
    return list(range(1, n // 2 + 1))


def return_points(n: int) -> list[int]:
    """Contact points of the return (lower) strand, head to tail: ``n/2+1..n``."""
    _check_n(n)
    return list(range(n // 2 + 1, n + 1))


def strand_of(point: int, n: int) -> str:
    """``"carrying"`` or ``"return"`` for a 1-based contact point."""
    to_index(point, n)
    return "carrying" if point <= n // 2 else "return"


def parse_points(spec: str, n: int) -> tuple[str, list[int]]:
    """Parse a sensor-layout SPEC into ``(side, points)``.

    Forms accepted: ``"2,4,6"`` (explicit contact points), ``"every:2"`` (2, 4, 6, ... up to n),
    ``"every:9@1"`` (spacing 9 starting at point 1), each optionally prefixed ``left:`` or
    ``right:`` (default left).  Points are 1-based; duplicates are an error.

    Raises
    ------
    PointError
        With the expected form, if ``spec`` cannot be parsed or names a point outside ``1..n``.
    """
    form = "expected '2,4,6', 'every:2' or 'every:9@1', optionally prefixed 'left:' or 'right:'"
    text = spec.strip()
    side = "left"
    for prefix in ("left:", "right:"):
        if text.startswith(prefix):
            side = prefix[:-1]
            text = text[len(prefix):]
    if not text:
        raise PointError(f"sensors SPEC {spec!r}: empty; {form}")
    try:
        if text.startswith("every:"):
            step_s, _, start_s = text[len("every:"):].partition("@")
            step = int(step_s)
            start = int(start_s) if start_s else step
            points = None
        else:
            points = [int(p) for p in text.split(",")]
    except ValueError:
        raise PointError(f"sensors SPEC {spec!r}: not understood; {form}") from None
    if points is None:
        if step < 1:
            raise PointError(f"sensors SPEC {spec!r}: spacing must be >= 1; {form}")
        points = list(range(start, n + 1, step))
    if not points:
        raise PointError(f"sensors SPEC {spec!r}: selects no contact point in 1..{n}")
    for p in points:
        to_index(p, n)
    if len(set(points)) != len(points):
        raise PointError(f"sensors SPEC {spec!r}: a contact point is listed twice")
    return side, points


def parse_layout(specs: Sequence[str], n: int) -> dict[str, list[int]] | None:
    """Several sensor SPECs (one per chain side, see :func:`parse_points`) to {side: points}.

    Returns None when ``specs`` is empty (use the default layout).

    Raises
    ------
    PointError
        If a SPEC is malformed or a side is given twice.
    """
    if not specs:
        return None
    out: dict[str, list[int]] = {}
    for spec in specs:
        side, points = parse_points(spec, n)
        if side in out:
            raise PointError(f"--sensors {spec!r}: the {side} chain is given twice")
        out[side] = points
    return out


def check_points(points: Sequence[int], n: int, *, field: str) -> list[int]:
    """Validate a list of 1-based contact points for a configuration ``field``."""
    out = []
    for p in points:
        try:
            to_index(p, n)
        except PointError as exc:
            raise PointError(f"{field}: {exc}") from None
        out.append(int(p))
    if len(set(out)) != len(out):
        raise PointError(f"{field}: a contact point is listed twice")
    return out
