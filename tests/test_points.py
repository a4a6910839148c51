"""Contact-point numbering and sensor SPEC parsing."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from chainwatch.errors import PointError
from chainwatch.points import (
    carrying_points,
    parse_points,
    return_points,
    strand_of,
    to_index,
    to_indices,
    to_point,
    to_points,
)


@given(half=st.integers(2, 500), data=st.data())
def test_round_trip(half, data):
    n = 2 * half
    p = data.draw(st.integers(1, n))
    assert to_point(to_index(p, n)) == p
    assert to_points(to_indices([p, 1, n], n)) == [p, 1, n]


@given(half=st.integers(2, 300))
def test_strands_partition_the_ring(half):
    n = 2 * half
    c, r = carrying_points(n), return_points(n)
    assert c + r == list(range(1, n + 1))
    assert strand_of(half, n) == "carrying" and strand_of(half + 1, n) == "return"


@given(half=st.integers(2, 300), step=st.integers(1, 50))
def test_every_spec(half, step):
    n = 2 * half
    if step > n:
        with pytest.raises(PointError):
            parse_points(f"every:{step}", n)
        return
    side, pts = parse_points(f"every:{step}", n)
    assert side == "left"
    assert pts == list(range(step, n + 1, step))


def test_explicit_and_prefixed():
    assert parse_points("2,4,6", 146) == ("left", [2, 4, 6])
    assert parse_points("right:1,73", 146) == ("right", [1, 73])
    assert parse_points("left:every:9@1", 146)[1][:3] == [1, 10, 19]


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("0,4", "contact point 0: must be in 1..146"),
        ("2,147", "contact point 147"),
        ("a,b", "expected '2,4,6'"),
        ("every:x", "expected '2,4,6'"),
        ("every:0", "spacing must be >= 1"),
        ("right:", "empty"),
        ("3,3", "twice"),
    ],
)
def test_bad_specs(spec, match):
    with pytest.raises(PointError, match=match):
        parse_points(spec, 146)


def test_index_validation():
    with pytest.raises(PointError, match=r"must be in 1\.\.10"):
        to_index(11, 10)
    with pytest.raises(PointError, match="integer"):
        to_index(1.5, 10)
    with pytest.raises(PointError, match="even"):
        to_index(1, 9)


def test_parse_layout():
    from chainwatch.points import parse_layout

    assert parse_layout([], 146) is None
    assert parse_layout(["2,4", "right:every:73"], 146) == {"left": [2, 4], "right": [73, 146]}
    with pytest.raises(PointError, match="given twice"):
        parse_layout(["2,4", "left:6"], 146)


def test_point_after_travel_wraps_and_rounds():
    from chainwatch.points import point_after_travel

    assert point_after_travel(10, 0.0, 0.152, 146) == 10
    assert point_after_travel(10, 0.152 * 3.4, 0.152, 146) == 13
    assert point_after_travel(145, 0.152 * 3, 0.152, 146) == 2
    assert point_after_travel(2, -0.152 * 3, 0.152, 146) == 145
    with pytest.raises(PointError, match="spacing_m"):
        point_after_travel(2, 1.0, 0.0, 146)
    with pytest.raises(PointError):
        point_after_travel(147, 1.0, 0.152, 146)
