"""The detector on odd recordings: time axes that do not start at 0, absolute start times,
recordings too short to arm on, simultaneous sensor dropouts, implausible samples.

One module-scoped detector (paper_lab, three sensors a chain, calibrated on 2 x 8 s of nominal
running with a coarse bank: cheap, and enough to find a breakage) is shared by the tests.
"""

from __future__ import annotations

import copy
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.alarms import iso_time
from chainwatch.detection.calibration import calibrate
from chainwatch.detection.campaign import layout
from chainwatch.detection.detector import Detector
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.training import TrainingConfig, build_bank, nominal_recordings
from chainwatch.errors import ConfigError
from chainwatch.prototype import simulate
from chainwatch.recording import Recording

SENSORS = {"left": layout(146, 3), "right": layout(146, 3)}


@pytest.fixture(scope="module")
def nominal():
    conv = load_conveyor("paper_lab")
    assert conv.n == 146
    return list(nominal_recordings(conv, SENSORS, 2, 8.0, coal_kg_per_m=(0.0, 150.0)))


@pytest.fixture(scope="module")
def det(nominal):
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):  # the observer designs: a shared machine's BLAS threads thrash
        d = Detector(load_conveyor("paper_lab"), SENSORS, 1e-3)
        calibrate(d, nominal, bank=lambda d: build_bank(d, step=8, window=40,
                                                        training=TrainingConfig(phases=1)))
    return d


@pytest.fixture(scope="module")
def broken(det):
    """A run with a breakage of the right chain at point 60, 0.3 s after arming."""
    return simulate(det.conveyor, 2.6, 1000.0, 5, sensors=det.sensors,
                    faults=["breakage:right:60@2.0"])


def _copy(rec: Recording, *, offset: float = 0.0, rows: int | None = None,
          metadata: dict | None = None) -> Recording:
    """``rec`` with its time shifted by ``offset`` (s), cut to its first ``rows`` samples."""
    k = slice(None, rows)
    return Recording(rec.time[k] + offset, {c: v[k] for c, v in rec.drive.items()},
                     rec.sensor_points, {s: v[k] for s, v in rec.measured_tension.items()},
                     {s: v[k] for s, v in rec.true_tension.items()},
                     dict(rec.metadata) if metadata is None else metadata,
                     None if rec.true_drive is None else {c: v[k] for c, v in
                                                          rec.true_drive.items()},
                     None if rec.speed_setpoint is None else rec.speed_setpoint[k])


# ------------------------------------------------------------------ the recording's own time
def test_rebased_starts_at_zero_and_remembers_the_offset(broken):
    rec = _copy(broken, offset=1000.0)
    r0 = rec.rebased()
    assert r0.time[0] == 0.0 and r0.time_offset_s == 1000.0 and rec.time_offset_s == 0.0
    assert np.array_equal(r0.time + r0.time_offset_s, rec.time)
    assert r0.measured_tension["left"] is rec.measured_tension["left"]  # shared, not copied
    assert r0.rebased().time_offset_s == 1000.0
    assert rec.start_epoch_s is None and r0.start_epoch_s is None


def test_the_absolute_start_comes_from_start_time_or_an_epoch_time_column(broken):
    rec = _copy(broken, metadata={**broken.metadata, "start_time": "2024-05-01T06:00:00+02:00"})
    assert rec.start_epoch_s == datetime(2024, 5, 1, 4, tzinfo=UTC).timestamp()
    assert _copy(broken, offset=1.7e9).start_epoch_s == 0.0
    assert _copy(broken, offset=1.7e9).rebased().start_epoch_s == 0.0
    z = _copy(broken, metadata={**broken.metadata, "start_time": "2024-05-01T04:00:00Z"})
    assert z.rebased().start_epoch_s == rec.start_epoch_s
    for bad in ("2024-05-01T06:00:00", "yesterday", 17):
        odd = _copy(broken, metadata={**broken.metadata, "start_time": bad})
        with pytest.raises(ConfigError, match="metadata 'start_time' must be an ISO-8601 time "
                                              "with a zone"):
            _ = odd.start_epoch_s
    assert iso_time(1.7e9 + 2.0215) == "2023-11-14T22:13:22.022+00:00"  # rounded to the ms


def _key(a):
    return (a.type, a.subtype, a.side, a.point, a.point_low, a.point_high)


@pytest.mark.parametrize("offset", [1000.0, -10.0])
def test_a_shifted_recording_gives_the_same_alarms_shifted(det, broken, offset):
    base = det.run(broken)
    assert base.alarms and base.alarms[0].type == "breakage" and base.alarms[0].side == "right"
    res = det.run(_copy(broken, offset=offset))
    assert res.arm_index == base.arm_index  # armed from the recording's start, not from t = 0
    assert np.array_equal(res.energy_stat, base.energy_stat)
    assert np.array_equal(res.time, broken.time + offset)
    assert [_key(a) for a in res.alarms] == [_key(a) for a in base.alarms]
    for a, b in zip(res.alarms, base.alarms, strict=True):
        assert a.time == pytest.approx(b.time + offset, abs=1e-9)
        assert a.onset == pytest.approx(b.onset + offset, abs=1e-9)
        assert a.extra["detected_at"] == pytest.approx(b.extra["detected_at"] + offset, abs=1e-9)
        assert a.time in res.time and a.onset in res.time  # exactly the recording's samples
        assert a.time_iso is None and "time_iso" not in a.as_json()
    assert [a.severity for a in res.alarms] == [a.severity for a in base.alarms]
    assert [a.extra["lambda"] for a in res.alarms] == [a.extra["lambda"] for a in base.alarms]


def test_alarms_carry_iso_times_from_an_epoch_time_column_or_start_time(det, broken):
    base = det.run(broken).alarms[0]
    epoch = 1.7e9  # 2023-11-14T22:13:20Z
    a = det.run(_copy(broken, offset=epoch)).alarms[0]
    assert _key(a) == _key(base)
    assert a.time == pytest.approx(epoch + base.time, abs=1e-6)
    t0 = datetime(2023, 11, 14, 22, 13, 20, tzinfo=UTC)
    assert a.time_iso == (t0 + timedelta(seconds=round(base.time, 3))).isoformat(
        timespec="milliseconds")
    assert a.onset_iso == (t0 + timedelta(seconds=round(base.onset, 3))).isoformat(
        timespec="milliseconds")
    assert a.as_json()["time_iso"] == a.time_iso and f"({a.time_iso})" in a.line()
    meta = {**broken.metadata, "start_time": "2024-05-01T06:00:00+02:00"}
    s = det.run(_copy(broken, metadata=meta)).alarms[0]
    assert (s.time, s.onset) == (base.time, base.onset)
    ms = round(base.time * 1000)
    assert s.time_iso == f"2024-05-01T04:00:0{ms // 1000}.{ms % 1000:03d}+00:00"


def test_an_ordinary_recording_gets_no_iso_fields(det, broken):
    a = det.run(broken).alarms[0]
    assert a.time_iso is None and a.onset_iso is None
    assert set(a.as_json()) == {"time", "type", "side", "point", "point_low", "point_high",
                                "severity", "severity_unit", "confidence", "statistic",
                                "onset", "subtype", "detector", "extra"}


# ------------------------------------------------------------------ too short to arm on
@pytest.mark.parametrize(("rows", "offset", "text"), [
    (1, 0.0, "0.001 s long (1 sample)"), (2, 0.0, "0.002 s long (2 samples)"),
    (50, 0.0, "0.05 s long (50 samples)"), (50, -10.0, "0.05 s long (50 samples)"),
    (1700, 0.0, "1.7 s long (1700 samples)")])
def test_a_recording_that_ends_before_arming_is_refused_in_one_line(det, broken, rows, offset,
                                                                    text):
    from chainwatch.detection.service import detect_recording

    rec = _copy(broken, offset=offset, rows=rows)
    msg = (f"recording: {text}, ends before the detector arms at 1.70 s after its start: "
           "record longer runs")
    with pytest.raises(ConfigError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        detect_recording(det, rec)
    with pytest.raises(ConfigError, match="ends before the detector arms"):
        det.nominal_paths(rec)


def test_a_recording_armed_for_a_few_samples_runs_with_its_baselines(det, broken):
    from chainwatch.detection.service import detect_recording

    for rows in (1701, 1705, 1800):  # shorter than the trend baseline's 0.2 s reference
        res, base = detect_recording(det, _copy(broken, rows=rows, offset=-10.0))
        assert res.alarms == [] and res.arm_index == 1700
        assert base == {"trend": [], "zero_speed": [], "overload": []}


def test_calibration_refuses_a_short_nominal_recording_before_any_work(det, broken):
    d = copy.copy(det)

    def no_work(*args, **kwargs):
        raise AssertionError("the residuals of a nominal recording were computed")

    d.residuals = no_work
    long_enough = _copy(broken)  # 2.6 s: too short as well, but the list is checked in order
    with pytest.raises(ConfigError, match=r"nominal recording 1: 2.6 s long \(2601 samples\), "
                                          r"too short to calibrate on: .* needs 8.00 s from its "
                                          r"first sample"):
        calibrate(d, [long_enough, _copy(broken, rows=50)])
    with pytest.raises(ConfigError, match=r"nominal recording 1: 0.05 s long \(50 samples\)"):
        calibrate(d, iter([_copy(broken, rows=50, offset=-10.0)]))
    assert det.calibration is not None  # the shared detector is untouched


def test_calibration_refuses_runs_armed_too_briefly_before_building_the_bank(det, nominal):
    from threadpoolctl import threadpool_limits

    def no_bank(_):
        raise AssertionError("the bank was built")

    with threadpool_limits(1):
        late = Detector(det.conveyor, SENSORS, 1e-3, settings=DetectorSettings(arm_time_s=7.95))
    with pytest.raises(ConfigError, match=r"nominal recording 1: 8 s long, only 51 samples after "
                                          r"the detector arms at 7.95 s after its start \(100 "
                                          r"needed\): record longer runs"):
        calibrate(late, nominal, bank=no_bank)


# ------------------------------------------------------------------ sensor health
def test_every_sensor_dropping_out_at_the_same_instant_is_reported(det):
    left, right = det.sensors["left"], det.sensors["right"]
    drops = [f"sensor-dropout:left:{left[0]}@2.0", f"sensor-dropout:left:{left[2]}@2.0",
             f"sensor-dropout:right:{right[1]}@2.0"]
    rec = simulate(det.conveyor, 2.3, 1000.0, 8, sensors=det.sensors, faults=drops)
    res = det.run(rec)
    got = [(a.side, a.point, a.subtype) for a in res.alarms]
    assert got == [("left", left[0], "sensor-dropout"), ("left", left[2], "sensor-dropout"),
                   ("right", right[1], "sensor-dropout")]
    assert len({a.time for a in res.alarms}) == 1
    assert res.info["masked"] == {f"left:{left[0]}": 2000, f"left:{left[2]}": 2000,
                                  f"right:{right[1]}": 2000}


def test_a_sensor_reading_inf_or_an_absurd_value_is_a_dropout_not_silently_ignored(det):
    rec = simulate(det.conveyor, 2.3, 1000.0, 9, sensors=det.sensors)
    mt = {s: v.copy() for s, v in rec.measured_tension.items()}
    mt["left"][2000:, 1] = np.inf
    mt["right"][2000:, 2] = 1e12  # N: the wrong unit, far beyond the chain's strength
    odd = Recording(rec.time, rec.drive, rec.sensor_points, mt, rec.true_tension, rec.metadata,
                    rec.true_drive, rec.speed_setpoint)
    res = det.run(odd)
    assert [(a.side, a.point, a.subtype, a.time) for a in res.alarms] == [
        ("left", det.sensors["left"][1], "sensor-dropout", rec.time[2002]),
        ("right", det.sensors["right"][2], "sensor-dropout", rec.time[2002])]


def test_an_implausible_sample_is_refused_by_the_observers_not_believed(det, broken):
    from chainwatch.detection.residuals import side_residuals

    mt = {s: v.copy() for s, v in broken.measured_tension.items()}
    mt["left"][1900, 1] = 1e12  # one sample in the wrong unit
    odd = Recording(broken.time, broken.drive, broken.sensor_points, mt, broken.true_tension,
                    broken.metadata)
    obs = det.observers["left"]
    res = side_residuals(obs, det.conveyor, odd, "left")
    ref = side_residuals(obs, det.conveyor, broken, "left")
    assert np.isnan(res.innovations[1900, 1]) and np.isfinite(res.innovations[1900, 0])
    assert res.whitened[1900, 1] == 0.0
    assert np.abs(res.tensions[1950] - ref.tensions[1950]).max() < 0.05 * np.abs(
        ref.tensions[1950]).max()


def test_a_trend_tail_too_thin_to_fit_leaves_that_baseline_off_and_says_why():
    from chainwatch.detection.baselines import calibrate_baselines

    dt, rng = 1e-3, np.random.default_rng(5)
    # one long excursion downwards (a drifting trend), many small ones upwards
    down = np.cumsum(np.abs(rng.normal(size=4000)))
    up = np.maximum(rng.normal(size=4000), 0.0)
    paths = [{"trend_down": down, "trend_up": up, "slip": np.zeros(4000),
              "torque_head": np.ones(4000), "torque_tail": np.ones(4000)}]
    cal = calibrate_baselines(paths, dt, 3600.0)
    assert cal["trend_down_threshold"] is None
    assert "1 CUSUM excursions" in cal["trend_down_tail"]["not_calibrated"]
    assert cal["trend_up_threshold"] > 0 and "not_calibrated" not in cal["trend_up_tail"]
