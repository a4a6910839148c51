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
functions in this module convert between the two, and the ring arithmetic (distances, arcs and
means round the ring) is here too.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from chainwatch.errors import PointError

__all__ = [
    "arc_centre",
    "arc_covers",
    "arc_width",
    "carrying_points",
    "next_point",
    "parse_layout",
    "parse_points",
    "point_after_travel",
    "return_points",
    "ring_arc",
    "ring_distance",
    "ring_mean",
    "ring_offset",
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


def ring_distance(a: ArrayLike, b: ArrayLike, n: int) -> Any:
    """Contact points between ``a`` and ``b`` the short way round the ring 1..n (also for
    0-based indices, or arrays of either, broadcast).

    >>> ring_distance(2, 145, 146), ring_distance(10, 20, 146)
    (3, 10)
    """
    d = np.abs(np.asarray(a) - np.asarray(b)) % n
    out = np.minimum(d, n - d)
    return int(out) if out.ndim == 0 else out


def ring_offset(a: ArrayLike, b: ArrayLike, n: int) -> Any:
    """Signed points from ``b`` to ``a`` the short way round the ring of n (in -n/2..n/2;
    arrays broadcast, also fractional points)."""
    return (np.asarray(a) - np.asarray(b) + n / 2) % n - n / 2


def next_point(point: int, n: int) -> int:
    """The contact point after ``point`` in the direction of travel (n is followed by 1).

    >>> next_point(1, 146), next_point(146, 146)
    (2, 1)
    """
    to_index(point, n)
    return int(point) % n + 1


def ring_arc(points: ArrayLike, n: int, widen: int = 0) -> tuple[int, int]:
    """Shortest arc of the ring 1..n covering ``points`` (1-based), widened by ``widen`` points
    each way: (low, high), inclusive, read upwards from low; low > high when the arc wraps past
    point n to point 1; (1, n) when it covers the whole ring.

    >>> ring_arc([145, 2, 146], 146), ring_arc([5, 9], 146, widen=1)
    ((145, 2), (4, 10))
    """
    p = np.unique(np.asarray(points, dtype=np.int64))
    if p.size == 0:
        raise PointError("ring_arc: no point")
    if p.size == 1:
        lo = hi = int(p[0])
    else:
        gaps = np.diff(np.concatenate([p, [p[0] + n]]))
        j = int(np.argmax(gaps))  # the arc starts after the largest gap
        lo, hi = int(p[(j + 1) % p.size]), int(p[j])
    span = (hi - lo) % n + 1 + 2 * widen
    if span >= n:
        return 1, n
    lo = (lo - 1 - widen) % n + 1
    hi = (hi - 1 + widen) % n + 1
    return lo, hi


def ring_mean(points: ArrayLike, weights: ArrayLike, n: int) -> int:
    """Weighted mean of 1-based contact points on the ring 1..n (the circular mean: a
    cluster straddling point n and point 1 averages across the join), rounded to a point."""
    p = np.asarray(points, dtype=float)
    wt = np.asarray(weights, dtype=float)
    if p.size == 0 or p.shape != wt.shape or not np.all(wt >= 0) or not wt.sum() > 0:
        raise PointError("ring_mean: needs points with non-negative weights, not all zero")
    ang = 2 * np.pi * (p - 1) / n
    z = (wt * np.exp(1j * ang)).sum()
    return round(float(np.angle(z)) / (2 * np.pi) * n) % n + 1


def arc_centre(low: int, high: int, n: int) -> int:
    """Middle point of the arc low..high of the ring 1..n (read upwards from low, wrapping
    past n; the lower of the two middle points of an even arc)."""
    width = (high - low) % n + 1
    return (low - 1 + (width - 1) // 2) % n + 1


def arc_width(low: int, high: int, n: int) -> int:
    """Points the arc low..high of the ring 1..n spans beyond its first (0 for one point;
    n - 1 for the whole ring, (1, n))."""
    if (int(low), int(high)) == (1, n):
        return n - 1
    return (int(high) - int(low)) % n


def arc_covers(low: int, high: int, point: int) -> bool:
    """Whether the arc low..high (read upwards from low, wrapping past n) holds ``point``."""
    lo, hi = int(low), int(high)
    return lo <= point <= hi if lo <= hi else (point >= lo or point <= hi)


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
