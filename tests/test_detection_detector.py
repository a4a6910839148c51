"""Behaviour of the chain-fault detector on the virtual prototype (paper_lab, q = 15 a side).

One module-scoped calibrated detector (nominal prototype runs with coal swings, a coarse
hypothesis bank) is shared by the tests; every test simulates a fresh recording with its own
noise seed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.bank import build_bank
from chainwatch.detection.calibration import (
    calibrate,
    load_calibration,
    nominal_recordings,
)
from chainwatch.detection.campaign import _ring_dist, layout, poisson_upper
from chainwatch.detection.detector import Detector
from chainwatch.errors import ConfigError
from chainwatch.prototype import simulate


@pytest.fixture(scope="module")
def det():
    conv = load_conveyor("paper_lab")
    pts = layout(conv.n, 15)
    d = Detector(conv, {"left": pts, "right": pts}, 1e-3)
    calibrate(d, nominal_recordings(conv, d.sensors, 2, 12.0, coal_kg_per_m=(0.0, 150.0)))
    d.bank = build_bank(d, step=4, window=40)
    return d


def _run(det, faults, seed, duration=2.35):
    rec = simulate(det.conveyor, duration, 1000.0, seed, sensors=det.sensors, faults=faults)
    return det.run(rec)


def test_breakage_alarm_has_type_side_and_point_range(det):
    res = _run(det, ["breakage:right:60@2.0"], seed=21)
    assert res.alarms, "a breakage must raise an alarm"
    a = res.alarms[0]
    assert a.type == "breakage"
    assert a.side == "right"
    assert a.time >= 2.0
    assert a.time - 2.0 < 0.05
    assert _ring_dist(a.point, 60, det.conveyor.n) <= 5
    assert a.point_low <= a.point <= a.point_high


def test_no_alarm_on_nominal_recording(det):
    res = _run(det, [], seed=77, duration=8.0)
    assert res.alarms == []
    assert res.channel_stat.max() < det.calibration.channel.threshold


def test_stuck_scraper_is_classified_stuck_with_force(det):
    res = _run(det, ["stuck:left:30@2.0:50kN"], seed=22)
    assert res.alarms
    a = res.alarms[0]
    assert a.type == "stuck"
    assert a.side == "left"
    assert a.severity_unit == "N" and a.severity > 0


def test_stuck_sensor_is_a_sensor_fault(det):
    p = det.sensors["left"][4]
    res = _run(det, [f"sensor-stuck:left:{p}@1.9"], seed=23)
    assert res.alarms
    assert all(a.type == "sensor" for a in res.alarms)
    assert res.alarms[0].point == p and res.alarms[0].side == "left"


def test_sensor_bias_is_a_sensor_fault_not_a_chain_fault(det):
    p = det.sensors["right"][7]
    res = _run(det, [f"sensor-bias:right:{p}@1.95:12kN"], seed=24)
    assert res.alarms
    assert res.alarms[0].type == "sensor"
    assert res.alarms[0].point == p
    assert res.alarms[0].severity == pytest.approx(12e3, rel=0.3)


def test_calibration_roundtrip_and_refuses_other_layout(det, tmp_path):
    path = det.calibration.save(tmp_path / "cal.json")
    cal = load_calibration(path)
    assert cal.energy.threshold == pytest.approx(det.calibration.energy.threshold)
    assert json.loads(path.read_text())["sensors"] == det.sensors
    cal.check(det.conveyor, det.sensors, 1e-3)
    with pytest.raises(ConfigError, match=r"calibration\.sensors"):
        cal.check(det.conveyor, {"left": det.sensors["left"][:3]}, 1e-3)
    with pytest.raises(ConfigError, match=r"calibration\.conveyor"):
        cal.check(load_conveyor("field_300m"), det.sensors, 1e-3)


def test_threshold_meets_target_by_tail_extrapolation(det):
    cal = det.calibration
    assert cal.extrapolated_mtbfa_s() >= 0.99 * cal.target_mtbfa_s
    assert cal.channel.threshold >= cal.channel.max_nominal


def test_poisson_upper_bound():
    # zero events: the 95 % upper bound of the mean is -ln(0.05) = 3.0
    assert poisson_upper(0) == pytest.approx(-np.log(0.05), rel=1e-6)
    assert poisson_upper(5) > 5
