"""Faults of the prototype: SPEC parsing, chain-fault physics, sensor faults."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from chainwatch.conveyor import load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.prototype import (
    ChainFault,
    SensorFault,
    contact_point_positions,
    parse_fault,
    simulate,
)
from chainwatch.prototype.reference import tiny_conveyor


@pytest.fixture(scope="module")
def field():
    return load_conveyor("field_300m")


def _after(rec, side="left", t0=3.2):
    sel = rec.time >= t0
    return rec.true_tensions(side)[sel].mean(0), {k: v[sel].mean() for k, v in
                                                  rec.true_drive.items()}


@pytest.fixture(scope="module")
def baseline(field):
    return simulate(field, 4.1, 100, 0)


def test_parse_examples():
    assert parse_fault("breakage:left:37@3.01", 146) == ChainFault("breakage", "left", 37, 3.01)
    assert parse_fault("jam:left:19@3.01:x1.5").factor == 1.5
    f = parse_fault("stuck:right:1@3.01:50kN")
    assert (f.side, f.level_n, f.rise_s) == ("right", 50e3, 0.1)
    assert parse_fault("sensor-stuck:left:24@2.0") == SensorFault("sensor-stuck", "left", 24, 2.0)
    assert parse_fault("sensor-drift:left:24@2:5kN/s:0.5s").value == 5e3
    assert parse_fault("sensor-noise:right:2@1:2MN").value == 2e6


@pytest.mark.parametrize("bad", [
    "breakage", "breakage:up:3@1", "melt:left:3@1", "breakage:left:3", "jam:left:3@1",
    "jam:left:3@1:1.5", "stuck:left:3@1", "stuck:left:3@1:50 tonnes", "sensor-bias:left:3@1",
    "breakage:left:3@1:x2", "sensor-drift:left:3@1:5kN",
])
def test_bad_spec_shows_expected_form(bad):
    with pytest.raises(ConfigError, match=r"expected .*breakage:SIDE:POINT@TIME"):
        parse_fault(bad, 146)


def test_out_of_range_point_and_values():
    with pytest.raises(ConfigError, match=r"1\.\.146"):
        parse_fault("breakage:left:147@3", 146)
    with pytest.raises(ConfigError, match="factor"):
        parse_fault("jam:left:3@1:x0", 146)
    with pytest.raises(ConfigError, match="no right chain"):
        parse_fault("breakage:right:3@1", 146, num_chains=1)


@given(kind=st.sampled_from(["breakage", "jam", "stuck", "sensor-stuck", "sensor-bias",
                             "sensor-drift", "sensor-dropout", "sensor-noise"]),
       side=st.sampled_from(["left", "right"]), point=st.integers(1, 146),
       t=st.floats(0, 100, allow_nan=False).map(lambda x: round(x, 3)),
       val=st.floats(0.01, 1e6).map(lambda x: float(f"{x:.4g}")))
def test_spec_round_trip(kind, side, point, t, val):
    if kind == "breakage":
        f = ChainFault(kind, side, point, t)
    elif kind == "jam":
        f = ChainFault(kind, side, point, t, factor=val)
    elif kind == "stuck":
        f = ChainFault(kind, side, point, t, level_n=val, rise_s=0.2)
    else:
        f = SensorFault(kind, side, point, t, value=val, duration_s=0.5)
        if kind in ("sensor-stuck", "sensor-dropout"):
            f = SensorFault(kind, side, point, t, duration_s=0.5)
    assert parse_fault(f.to_spec(), 146) == f


def test_breakage_at_the_head_end_point_drops_its_tension(field, baseline):
    """Double chain: the broken left link at n/2 carries nothing; the right chain takes it up."""
    n = field.n
    rec = simulate(field, 4.1, 100, 0, faults=[f"breakage:left:{n // 2}@3.01"])
    b0, _ = _after(baseline)
    b1, _ = _after(rec)
    r1, _ = _after(rec, "right")
    assert b1[n // 2 - 1] < 0.5 * b0[n // 2 - 1]
    assert r1[n // 2 - 1] > 1.5 * b0[n // 2 - 1]
    assert rec.metadata["scenario"]["faults"][0]["triggered"]


def test_breakage_upstream_lowers_the_head_end_tension(field, baseline):
    n = field.n
    rec = simulate(field, 4.1, 100, 0, faults=["breakage:left:37@3.01"])
    assert _after(rec)[0][n // 2 - 1] < _after(baseline)[0][n // 2 - 1]


def test_single_chain_breakage_closed_form():
    """One chain broken at p: the head end then pulls only the chain from the break to the head,
    T(n/2) = carrying resistance x distance (the break moves on with the chain); the head torque
    falls.  Heavier damping (ratio 0.5) lets the recoil of the freed end settle quickly."""
    field = load_conveyor("field_300m")
    sensors = {"left": [10, 30], "right": [], "noise_n": 2000.0, "sample_rate_hz": 1000.0}
    cv = field.replace(num_chains=1, n_elements=60, sensors=sensors, damping={"ratio": 0.5})
    base = simulate(cv, 5.0, 100, 0)
    rec = simulate(cv, 5.0, 100, 0, faults=["breakage:left:15@3.01"])
    n = cv.n
    pos = contact_point_positions(cv)
    t0 = 4.0
    b, d = _after(rec, t0=t0)
    _, d0 = _after(base, t0=t0)
    moved = cv.chain_speed_m_s * ((t0 + 5.0) / 2 - 3.01)
    expected = cv.carrying_resistance_n_per_m * (pos[n // 2 - 1] - pos[14] - moved)
    assert b[n // 2 - 1] == pytest.approx(expected, rel=0.1)
    assert d["torque_head"] < d0["torque_head"]


@pytest.mark.parametrize("side", ["left", "right"])
def test_stuck_scraper_raises_tension_ahead_and_the_torques(field, baseline, side):
    n = field.n
    rec = simulate(field, 4.1, 100, 0, faults=[f"stuck:{side}:37@3.01:50kN"])
    b0, d0 = _after(baseline)
    b1, d1 = _after(rec)
    assert b1[45] > b0[45] + 5e3        # ahead (towards the head): higher
    assert b1[n // 2 - 1] > b0[n // 2 - 1] + 5e3
    assert b1[29] < b0[29] - 5e3        # behind: lower
    assert d1["torque_head"] > d0["torque_head"]
    assert d1["torque_tail"] > d0["torque_tail"]
    # the extra drive force is about the holding force (50 kN) times R
    extra = (d1["torque_head"] + d1["torque_tail"] - d0["torque_head"] - d0["torque_tail"])
    assert extra / field.pitch_radius_m == pytest.approx(50e3, rel=0.35)


def test_jam_scales_the_link_stiffness(field):
    rec = simulate(field, 3.2, 100, 0, faults=["jam:left:19@3.01:x2"])
    f = rec.metadata["scenario"]["faults"][0]
    assert f["triggered"] and f["factor"] == 2.0
    assert 0 <= f["link_index_0based"] < 2 * field.n


def test_sensor_faults_leave_the_chain_alone():
    cv = tiny_conveyor(n=12, loop_length_m=30.0)
    base = simulate(cv, 0.6, 200, 5, sensors={"left": [3, 6], "right": [6]})
    rec = simulate(cv, 0.6, 200, 5, sensors={"left": [3, 6], "right": [6]}, faults=[
        "sensor-stuck:left:3@0.3", "sensor-bias:left:6@0.2:10kN:0.1s",
        "sensor-dropout:right:6@0.5",
    ])
    np.testing.assert_array_equal(rec.true_tensions("left"), base.true_tensions("left"))
    _, m0 = base.measured("left")
    _, m1 = rec.measured("left")
    t = rec.time
    stuck = t >= 0.3
    assert np.all(m1[stuck, 0] == m1[np.argmax(stuck) - 1, 0])
    bias = (t >= 0.2) & (t < 0.2 + 0.1)
    np.testing.assert_allclose(m1[bias, 1] - m0[bias, 1], 10e3, atol=cv.spec.chain.mbf_n / 2**15)
    np.testing.assert_array_equal(m1[~bias, 1], m0[~bias, 1])
    _, r1 = rec.measured("right")
    assert np.all(np.isnan(r1[t >= 0.5])) and not np.any(np.isnan(r1[t < 0.5]))


def test_sensor_fault_needs_a_sensor():
    cv = tiny_conveyor(n=12, loop_length_m=30.0)
    with pytest.raises(ConfigError, match="no left tension sensor at point 5"):
        simulate(cv, 0.1, 100, 0, sensors={"left": [3]}, faults=["sensor-stuck:left:5@0.05"])
