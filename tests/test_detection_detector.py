"""Behaviour of the chain-fault detector on the virtual prototype (paper_lab, q = 15 a side).

One module-scoped calibrated detector (nominal prototype runs with coal swings, a coarse
hypothesis bank) is shared by the tests; every test simulates a fresh recording with its own
noise seed.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from _golden import bank_kw
from _shared import nominal_runs, shared_bank
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.bank import Bank
from chainwatch.detection.calibration import calibrate, load_calibration
from chainwatch.detection.campaign import layout, poisson_upper
from chainwatch.detection.detector import Detector
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.training import nominal_recordings
from chainwatch.errors import ConfigError
from chainwatch.points import arc_centre, ring_distance
from chainwatch.prototype import simulate


@pytest.fixture(scope="module")
def det(paper_lab_det15):
    """paper_lab, 15 sensors a chain (the session's detector of the golden alarms)."""
    return paper_lab_det15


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
    assert ring_distance(a.point, 60, det.conveyor.n) <= 3
    assert a.point_low <= a.point <= a.point_high
    assert a.point_low <= 60 <= a.point_high, "the point range must cover the truth"


def test_nominal_paths_are_the_paths_the_calibration_fitted(det):
    # on the calibration's own runs the paths' maxima are the calibration's nominal maxima:
    # the held-out tail check (campaign summary) measures the statistics the thresholds are for
    recs = nominal_runs(det.conveyor, det.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0))
    paths = [det.nominal_paths(r) for r in recs]
    cal = det.calibration
    assert set(paths[0]) == {"energy", "channel", "jam"}
    for name in ("energy", "channel", "jam"):
        top = max(float(p[name].max()) for p in paths)
        assert top == pytest.approx(getattr(cal, name).max_nominal, rel=1e-9), name


def test_range_widen_widens_the_point_range_and_keeps_the_point(det):
    # range_widen adds points to both ends of the range; the point and the type stay

    rec = simulate(det.conveyor, 2.35, 1000.0, 21, sensors=det.sensors,
                   faults=["breakage:right:60@2.0"])
    keep = det.settings
    try:
        got = {}
        for widen in (0, 2):
            det.settings = keep.replace(range_widen=widen)
            got[widen] = det.run(rec).alarms[0]
    finally:
        det.settings = keep
    a, b = got[0], got[2]
    assert (a.type, a.side, a.point) == (b.type, b.side, b.point)
    assert (b.point_low, b.point_high) == (a.point_low - 2, a.point_high + 2)
    with pytest.raises(ConfigError, match="range_widen"):
        keep.replace(range_widen=-1)


def test_breakage_between_scrapers_with_no_sensor_is_a_chain_fault(det):
    # a breakage at 27 (two points past the sensor at 25, in a scraper segment without a
    # sensor) hardly moves the other chain or the drives; it used to be reported as a noisy
    # sensor.  The bank's own evidence (no single sensor, whatever its signal, explains the
    # pattern) makes it a breakage.
    res = _run(det, ["breakage:right:27@1.996"], seed=100, duration=2.3)
    assert res.alarms
    a = res.alarms[0]
    assert a.type == "breakage" and a.side == "right", a
    assert a.time - 1.996 < 0.02
    assert a.point_low <= 27 <= a.point_high
    assert a.extra["lambda_chain"] > a.extra["lambda_any_sensor"]


def test_noise_burst_next_to_a_sprocket_is_a_sensor_fault_at_its_sensor(det):
    # a noise burst at the sensor next to the tail sprocket fits a stuck scraper better than
    # the bias/drift templates; the any-sensor hypothesis explains it better still
    p = det.sensors["left"][0]
    res = _run(det, [f"sensor-noise:left:{p}@2.014:9940N"], seed=7)
    assert res.alarms
    assert all(a.type == "sensor" for a in res.alarms), res.alarms[0]
    assert res.alarms[0].point == p and res.alarms[0].side == "left"


def test_no_alarm_on_nominal_recording(det):
    res = _run(det, [], seed=77, duration=8.0)
    assert res.alarms == []
    assert res.channel_stat.max() < det.calibration.channel.threshold
    assert res.info["low_tension"] == []  # paper_lab's chain stays taut


def test_low_tension_spans_are_the_armed_stretches_below_the_level():
    # two sides of 4 contact points; the right side dips twice 0.2 s apart (one stretch) and
    # once more later, the left side only before arming
    from chainwatch.detection.classify import low_tension_spans
    from chainwatch.detection.notes import low_tension_lines

    time = np.arange(0.0, 5.0, 0.01)
    left = np.full((time.size, 4), 50e3)
    right = left.copy()
    left[10:20, 2] = 1e3  # before arming (k_arm = 50)
    right[100:110, 3] = 8e3
    right[130:140, 1] = 2e3  # 0.2 s after: the same stretch, its lowest at point 2
    right[300:305, 0] = 9e3
    spans = low_tension_spans({"left": left, "right": right}, time, 50, 10e3)
    assert [(e["side"], e["point"], e["min_n"]) for e in spans] == [("right", 2, 2e3),
                                                                    ("right", 1, 9e3)]
    assert [(e["start_s"], e["end_s"]) for e in spans] == [pytest.approx((1.0, 1.39)),
                                                           pytest.approx((3.0, 3.04))]
    assert low_tension_spans({"left": left, "right": right}, time, 0, 10e3)[0]["side"] == "left"
    assert low_tension_spans({"left": left, "right": right}, time, 50, 0.0) == []
    assert low_tension_spans({"left": left, "right": right}, time, 50, 1e3) == []
    det = Detector(load_conveyor("paper_lab"), {"left": [10], "right": [10]}, 1e-2)
    lines = low_tension_lines(spans, det, show=1)
    assert lines[0].startswith("note: the estimated tension falls below 1.5 kN (5 % of")
    assert "in 2 stretch(es) while armed" in lines[0]
    assert lines[1] == "note: right chain 1.00-1.39 s, lowest 2.0 kN at point 2"
    assert lines[2] == "note: ... and 1 more"
    with pytest.raises(ConfigError, match="low_tension_fraction"):
        DetectorSettings(low_tension_fraction=1.0)


def test_an_alarm_after_low_estimated_tension_carries_the_stretch():
    from chainwatch.detection.alarms import Alarm
    from chainwatch.detection.classify import LOW_TENSION_HOLD_S, slack_before

    spans = [{"side": "left", "start_s": 10.0, "end_s": 12.0, "point": 1, "min_n": 3e3},
             {"side": "right", "start_s": 11.0, "end_s": 11.5, "point": 2, "min_n": 1e3},
             {"side": "left", "start_s": 20.0, "end_s": 21.0, "point": 5, "min_n": 0.0}]
    assert slack_before(spans, 9.9) is None
    assert slack_before(spans, 11.2)["min_n"] == 1e3  # in both: the lowest
    assert slack_before(spans, 12.6)["point"] == 1  # the right stretch ended > 1 s before
    assert slack_before(spans, 12.0 + LOW_TENSION_HOLD_S)["point"] == 1
    assert slack_before(spans, 12.01 + LOW_TENSION_HOLD_S) is None
    assert slack_before(spans, 20.0) is None  # begun at the onset: the fault's own fall
    a = Alarm(time=11.3, type="jam", side="left", point=4, point_low=2, point_high=6,
              severity=1.5, severity_unit="factor", confidence=0.9,
              statistic={"name": "jam-glr", "value": 50.0, "threshold": 40.0}, onset=11.2,
              extra={"low_tension": slack_before(spans, 11.2)})
    assert a.line().endswith("; tension low before its onset (1.0 kN at right point 2, "
                             "11.00-11.50 s): the chain may have been slack, alarm uncertain")
    assert a.as_json()["extra"]["low_tension"]["min_n"] == 1e3


def test_calibration_counts_its_runs_of_low_estimated_tension(det):
    from chainwatch.detection.calibration import low_tension_summary
    from chainwatch.detection.notes import calibration_low_tension_lines

    lt = det.calibration.extra["low_tension"]  # paper_lab's nominal chain stays taut
    assert lt["runs"] == 0 and lt["of"] == det.calibration.n_recordings
    assert lt["lowest_n"] > lt["level_n"] == pytest.approx(
        0.05 * det.conveyor.spec.tension.pretension_n)
    assert calibration_low_tension_lines(det.calibration) == []
    # two runs of 4 s at 1 ms armed from det.arm_time_s: one dips below the level for 30
    # armed samples (and before arming, not counted), the other stays above it
    time = np.arange(0.0, det.arm_time_s + 4.0, 1e-3)
    k = det.arm_index(time)
    level = lt["level_n"]
    a = np.full(time.size, 3 * level)
    a[k - 50:k] = 0.0
    a[k + 100:k + 130] = 0.5 * level
    b = np.full(time.size, 2 * level)
    got = low_tension_summary([(time, a), (time, b)], det)
    assert got == {"level_n": level, "runs": 1, "of": 2, "seconds": pytest.approx(0.03),
                   "lowest_n": 0.5 * level}
    cal = SimpleNamespace(extra={"low_tension": got})
    (line,) = calibration_low_tension_lines(cal)
    assert line.startswith(f"warning: in 1 of 2 nominal recordings the estimated tension falls "
                           f"below {level / 1e3:.1f} kN while armed (0.03 s in all, lowest")


def test_stuck_scraper_is_classified_stuck_with_force(det):
    res = _run(det, ["stuck:left:30@2.0:50kN"], seed=22)
    assert res.alarms
    a = res.alarms[0]
    assert a.type == "stuck"
    assert a.side == "left"
    assert a.severity_unit == "N" and a.severity > 0


def test_a_slowly_rising_stuck_scraper_is_dated_and_placed_from_its_onset(det):
    # a stuck scraper's force rises over 0.1 s, so the CUSUM leaves zero 10-15 ms after the
    # onset; searched only from there the fit dated it late and placed it 4 points off (the
    # 45 and 47 below at 49); settings.cusum_search_s searches 40 ms back from the detection
    # (here also with a reach of 5 ms, where the onsets come late again)
    near = _with_settings(det, cusum_search_s=0.0, search_s=0.005)
    cases = [("left", 45, 2.0, "30kN", 53), ("left", 47, 2.0, "25kN", 55),
             ("left", 66, 2.1, "30kN", 51), ("right", 69, 2.1, "28kN", 52)]
    late = []
    for side, p, t0, force, seed in cases:
        spec = f"stuck:{side}:{p}@{t0}:{force}"
        a = _run(det, [spec], seed=seed, duration=2.3).alarms[0]
        assert (a.type, a.side) == ("stuck", side), (spec, a.line())
        assert abs(a.onset - t0) <= 0.005, (spec, a.line())
        assert ring_distance(a.point, p, det.conveyor.n) <= 3, (spec, a.line())
        late.append(_run(near, [spec], seed=seed, duration=2.3).alarms[0].onset - t0)
    assert max(late) > 0.010, late


def test_cusum_search_s_must_be_a_duration():
    with pytest.raises(ConfigError, match=r"settings\.cusum_search_s"):
        DetectorSettings(cusum_search_s=-0.01)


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


def test_point_range_width_and_cover_read_round_the_ring():
    from chainwatch.detection.alarms import is_located, range_covers, range_width

    a = {"point": 2, "point_low": 140, "point_high": 4}  # wraps past point 146
    assert range_width(a, 146) == 10 and is_located(a, 146)
    assert range_covers(a, 145, 146) and range_covers(a, 3, 146)
    assert not range_covers(a, 5, 146) and not range_covers(a, 139, 146)
    wide = {"point": 60, "point_low": 40, "point_high": 74}
    assert range_width(wide, 146) == 34 and not is_located(wide, 146)
    assert range_width({"point": 1, "point_low": 1, "point_high": 146}, 146) == 145
    assert range_width({"point": None, "point_low": None, "point_high": None}, 146) is None


def test_poisson_upper_bound():
    # zero events: the 95 % upper bound of the mean is -ln(0.05) = 3.0
    assert poisson_upper(0) == pytest.approx(-np.log(0.05), rel=1e-6)
    assert poisson_upper(5) > 5


# ---------------------------------------------------------------- both-sides test (issue 5)
def test_sensor_drift_and_noise_burst_are_never_chain_faults(det):
    # campaign cases that used to be reported as stuck scrapers: a fast drift and a noise
    # burst in one channel; the other chain's observer does not see them at all
    for spec, seed in ((f"sensor-drift:left:{det.sensors['left'][3]}@2.0:-100000N/s", 31),
                       (f"sensor-noise:right:{det.sensors['right'][2]}@2.0:4400N", 32)):
        res = _run(det, [spec], seed=seed)
        assert res.alarms, spec
        assert all(a.type == "sensor" for a in res.alarms), (spec, res.alarms[0])
        side = spec.split(":")[1]
        z = res.alarms[0].extra["side_excess_z"]
        other = "right" if side == "left" else "left"
        assert z[other] < det.settings.both_sides_z <= z[side]


def test_stuck_scraper_next_to_a_sensor_is_a_chain_fault(det):
    # a stuck scraper two points from a sensor used to be taken for that sensor's bias
    p = det.sensors["left"][0] + 2
    res = _run(det, [f"stuck:left:{p}@2.0:33kN"], seed=33)
    assert res.alarms
    a = res.alarms[0]
    assert a.type == "stuck", a
    # the evidence that it is the chain: the other chain's innovations or the drives moved,
    # or no single sensor, whatever its signal, explains the pattern as well
    assert (min(a.extra["side_excess_z"].values()) >= det.settings.both_sides_z
            or a.extra["drive_z"] >= a.extra["drive_z_threshold"]
            or (a.extra["chain_by_glr"]
                and a.extra["lambda_chain"] > a.extra["lambda_any_sensor"]))
    assert a.time - 2.0 <= 0.1


def test_side_excess_z_is_confined_to_the_disturbed_side(det):
    rng = np.random.default_rng(5)
    c = det.n_channels
    mu = np.sqrt(np.asarray(det.calibration.norm["channel_mean"])[:c])  # tension channels
    w = rng.standard_normal((200, c)) * mu
    w[100:140, 2] += 8.0  # a left channel only
    z = det.side_excess_z(w, 100, 139)
    assert z["left"] > 20 and abs(z["right"]) < det.settings.both_sides_z


def test_drive_shift_sees_a_step_and_not_its_absence():
    from chainwatch.detection.streams import DRIVE_GAP, DRIVE_REF, drive_shift

    rng = np.random.default_rng(3)
    d = rng.standard_normal((1000, 4)) * 0.1
    d[600:, 1] += 5.0  # tail torque steps at sample 600
    s = drive_shift(d, np.array([600, 300]), np.array([640, 340]))
    assert s[0, 1] == pytest.approx(5.0, abs=0.2)
    assert np.all(np.abs(s[1]) < 0.2) and np.all(np.abs(s[0, [0, 2, 3]]) < 0.2)
    # the reference is the mean of the DRIVE_REF samples ending DRIVE_GAP before the onset: a
    # level over exactly those samples is all of it, one over the samples before them none
    z = np.zeros((1000, 4))
    k0 = 700
    z[k0 - DRIVE_GAP - DRIVE_REF:k0 - DRIVE_GAP, 0] = 1.0
    z[k0 - DRIVE_GAP - 2 * DRIVE_REF:k0 - DRIVE_GAP - DRIVE_REF, 1] = 1.0
    z[k0 - DRIVE_GAP:k0, 2] = 1.0  # the gap itself counts for neither
    s = drive_shift(z, k0, k0 + 40)
    assert s[0] == pytest.approx([-1.0, 0.0, 0.0, 0.0], abs=1e-12)


def test_held_out_nominal_run_with_other_noise_and_coal_has_no_alarm(det):
    # a nominal run unlike the calibration runs (more sensor noise, heavier coal swings): the
    # per-channel thresholds and the noise-scaled standardisation must not alarm
    rec = next(nominal_recordings(det.conveyor, det.sensors, 1, 12.0, seed=4321,
                                  coal_kg_per_m=(50.0, 200.0), noise_n=(900.0, 1000.0)))
    res = det.run(rec)
    assert res.alarms == []
    cal = det.calibration
    assert len(cal.norm["channel_weight"]) == det.n_channels + 4  # tension, then drive channels
    assert res.energy_stat.max() < cal.energy.threshold


# ---------------------------------------------------------------- drive residual channels
@pytest.fixture(scope="module")
def det3(paper_lab_det3):
    """paper_lab, 3 sensors a chain (the session's detector of the golden alarms)."""
    return paper_lab_det3


def test_breakage_far_from_three_sensors_is_caught_by_the_drive_channels(det3):
    # a break at 143, 24 points from the nearest of three sensors per chain: the scrapers hand
    # the broken chain's load to the other chain within metres, so no tension sensor sees it
    # within tens of ms, but the tail sprocket (element 1, three points on) does: the drive
    # residual channels trigger the channel test, and the bank's GLR (tension and drive
    # channels) names a breakage at the tail.  Not the side: the drives are shared by both
    # chains and the tension sensors hardly see it (the campaign's q = 3 side accuracy).
    onset = det3.arm_time_s + 0.25
    rec = simulate(det3.conveyor, onset + 0.3, 1000.0, 3, sensors=det3.sensors,
                   faults=[f"breakage:right:143@{onset:.3f}"])
    res = det3.run(rec)
    assert res.alarms
    a = res.alarms[0]
    assert a.statistic["name"] == "cusum-drive", a
    assert a.type == "breakage", a
    assert a.time - onset <= 0.02
    assert ring_distance(a.point, 143, det3.conveyor.n) <= 4
    # the tension channels alone had not crossed the energy threshold by then
    k = int(np.searchsorted(res.time, a.extra["detected_at"]))
    assert res.energy_stat[:k + 1].max() < det3.calibration.energy.threshold


def test_chain_alarm_waits_for_its_side_to_settle_but_no_longer_than_side_defer_s(det3):

    onset = det3.arm_time_s + 0.25
    rec = simulate(det3.conveyor, onset + 0.3, 1000.0, 3, sensors=det3.sensors,
                   faults=[f"breakage:right:143@{onset:.3f}"])
    base = det3.settings
    try:
        det3.settings = base.replace(side_confidence=1e-9)  # always settled
        a0 = det3.run(rec).alarms[0]
        det3.settings = base.replace(side_confidence=1.0)  # never settled
        a1 = det3.run(rec).alarms[0]
    finally:
        det3.settings = base
    assert a0.type == a1.type == "breakage"
    k0 = np.searchsorted(rec.time, [a0.onset, a0.extra["detected_at"]])
    # not waiting: raised classify_s after the fitted onset (or at detection, if later)
    assert a0.time == pytest.approx(max(rec.time[k0[0] + round(base.classify_s / det3.dt)],
                                        rec.time[k0[1]]))
    # waiting for a side that never settles: until side_defer_s after that onset, no longer
    assert a1.time == pytest.approx(a0.onset + base.side_defer_s, abs=1.5 * det3.dt)
    assert a1.time - onset <= 0.020


def test_side_share_is_the_likelihood_weight_of_the_best_side():
    from chainwatch.detection.classify import _side_share

    bank = Bank(np.array(["breakage", "breakage", "breakage", "stuck", "sensor-bias"]),
                np.array(["left", "right", "right", "left", "left"]), np.array([1, 2, 3, 4, 5]),
                np.array([-1, -1, -1, -1, 0]), np.zeros((5, 1, 1)), np.ones(5), 1e-3, {})
    chain = np.array([True, True, True, True, False])
    lam = np.array([10.0, 9.0, 8.0, 9.5, 50.0])  # the sensor and the stuck do not count
    w = np.exp(0.5 * (lam[:3] - 10.0))
    assert _side_share(bank, lam, chain) == pytest.approx(w[0] / w.sum())
    lam = np.array([10.0, -np.inf, -np.inf, 30.0, 0.0])  # best type stuck: one side only
    assert _side_share(bank, lam, chain) == 1.0


def test_drive_stream_is_the_signal_minus_its_recent_mean_and_skips_missing_samples():
    from chainwatch.detection.streams import DRIVE_GAP, DRIVE_REF, drive_stream

    rng = np.random.default_rng(8)
    d = rng.standard_normal((600, 4))
    x = drive_stream(d)
    k = 400
    ref = d[k - DRIVE_GAP + 1 - DRIVE_REF:k - DRIVE_GAP + 1].mean(axis=0)
    np.testing.assert_allclose(x[k], d[k] - ref, rtol=1e-12)
    # a missing sample gives residual 0 and does not poison the later ones: it is held at the
    # last finite value inside their references
    dn = d.copy()
    dn[300, 1] = np.nan
    xn = drive_stream(dn)
    assert np.all(np.isfinite(xn)) and xn[300, 1] == 0.0
    held = d.copy()
    held[300, 1] = d[299, 1]
    np.testing.assert_allclose(xn[301:, 1], drive_stream(held)[301:, 1], rtol=1e-12)
    np.testing.assert_array_equal(xn[:, [0, 2, 3]], x[:, [0, 2, 3]])


# ---------------------------------------------------------------- jam test
def test_stiffer_jam_is_found_by_the_jam_test_and_named_a_jam(det):
    # a x2 stiffness jam changes the tensions by a few kN over tens of ms, below what the
    # CUSUMs need; the matched filter over the bank's jam hypotheses finds it
    onset = det.arm_time_s + 0.3
    rec = simulate(det.conveyor, onset + 0.4, 1000.0, 4, sensors=det.sensors,
                   faults=[f"jam:left:111@{onset:.3f}:x2"])
    res = det.run(rec)
    assert res.alarms, "the jam test must fire"
    a = res.alarms[0]
    assert a.statistic["name"] == "glr-jam", a
    assert a.type == "jam" and a.side == "left", a
    assert ring_distance(a.point, 111, det.conveyor.n) <= 6
    assert 1.3 <= a.severity <= 3.0  # the stiffness factor, from the fitted magnitude
    assert det.calibration.jam is not None


def test_weak_jam_at_a_sensor_pair_is_a_jam_and_a_bias_as_small_is_a_sensor(det):
    # a x1.5 jam next to the sensors at 35 moves the tension there by ~0.5 kN, about half the
    # sensor noise: up on its own chain, down on the other.  Decided on the bank's 40 ms it
    # was called a sensor fault; on 0.25 s the other chain shows it by itself, which one
    # failed sensor never does (its side's observer alone sees it)
    on = det.arm_time_s + 0.3
    rec = simulate(det.conveyor, on + 0.6, 1000.0, 4, sensors=det.sensors,
                   faults=[f"jam:right:34@{on:.3f}:x1.5"])
    alarms = det.run(rec).alarms
    assert alarms, "the jam test must fire"
    a = alarms[0]
    assert a.statistic["name"] == "glr-jam", a
    assert a.type == "jam" and a.side == "right", a
    assert a.point_low <= 34 <= a.point_high, a
    # a jam is placed at the centre of its range (its scraper segment's hypotheses fit alike)
    assert a.point == arc_centre(a.point_low, a.point_high, det.conveyor.n)
    assert a.extra["lambda_jam_other_side"] >= a.extra["jam_other_side_threshold"]
    assert 1.2 <= a.severity <= 2.0, a  # the stiffness factor
    # a bias of the jam's size on the left sensor at 35 reaches the same decision: a sensor
    rec = simulate(det.conveyor, on + 0.6, 1000.0, 4, sensors=det.sensors,
                   faults=[f"sensor-bias:left:35@{on:.3f}:800N"])
    alarms = det.run(rec).alarms
    assert alarms and all(b.type == "sensor" for b in alarms), alarms
    b = alarms[0]
    assert b.statistic["name"] == "glr-jam" and (b.side, b.point) == ("left", 35), b
    assert b.extra["lambda_jam_other_side"] < b.extra["jam_other_side_threshold"]


def test_jam_side_kappa_on_white_innovations_is_the_baselines_share(det):
    # on white innovations the one-side GLR of a jam hypothesis with the baseline removed is
    # (1 + sum_c (sum_k s_kc)^2 / (R |s|^2)) chi2(1): the baseline's own noise, R samples
    from chainwatch.detection.bank import jam_path_nodes, signature_tail
    from chainwatch.detection.calibration import _jam_side_kappa
    from chainwatch.detection.detector import JAM_BASELINE_GAP

    rng = np.random.default_rng(8)
    norm = det.calibration.norm
    bank = det.glr_bank(norm)
    c_all = bank.signatures.shape[2]
    full, drive_x = [], []
    for _ in range(3):
        w = rng.standard_normal((12000, det.n_channels))
        full.append((w, 1000, (200, 1000)))
        drive_x.append(rng.standard_normal((12000, c_all - det.n_channels))
                       / det.settings.drive_glr_weight)
    # over 1 s (the long jam test's span), in which the link moves on 6.6 points
    kappa, moved = _jam_side_kappa(det, full, drive_x, norm, span_s=1.0)
    span = round(1.0 / det.dt)
    r = round(det.settings.jam_baseline_s / det.dt)
    jam = np.flatnonzero(bank.kind == "jam")
    level, slope, _ = signature_tail(bank, jam)
    s = bank.signatures[jam]
    total = s.sum(axis=1) + (span - bank.window) * level  # sum over the span, per channel
    expect = []
    for side in det.sides:
        cols = det.jam_side_columns(side, c_all)
        e = (np.einsum("hkc,hkc->h", s[:, :, cols], s[:, :, cols])
             + (span - bank.window) * np.einsum("hc,hc->h", level[:, cols], level[:, cols]))
        expect.append(1.0 + (total[:, cols] ** 2).sum(axis=1) / (r * e))
    expect = float(np.mean(expect))
    assert 1.0 < expect <= 1.0 + span / r + 1e-9
    assert not np.any(slope)  # jam tails are levels
    assert kappa == pytest.approx(expect, rel=0.15)
    # the travelling template (the link at the hypothesis' place at tau, before it in the
    # baseline): the same law with the template's per-sample level where the link is, minus
    # its own baseline mean (the per-sample path, not the fit's 10-sample blocks)
    lag = np.arange(-JAM_BASELINE_GAP - r, span, dtype=float)
    _, idx = jam_path_nodes(bank, lag, det.jam_travel(), det.conveyor.n)
    u = level[idx]  # (J, lags, C)
    u = u - u[:, :r].mean(axis=1, keepdims=True)
    u = u[:, -span:]
    expect_t = []
    for side in det.sides:
        cols = det.jam_side_columns(side, c_all)
        uc = u[:, :, cols]
        expect_t.append(1.0 + (uc.sum(axis=1) ** 2).sum(axis=1)
                        / (r * np.einsum("hkc,hkc->h", uc, uc)))
    # (paper_lab: 2.3 against the static template's 3.0 here)
    assert moved == pytest.approx(float(np.mean(expect_t)), rel=0.1)


def test_jam_statistic_is_the_best_jam_glr_of_the_window(det):
    # J(t) against the direct sum over every jam hypothesis of the bank (the low-rank filter
    # keeps 99.5 % of the signature energy, so J may fall short of the exact GLR a little)
    rng = np.random.default_rng(12)
    bank = det.bank
    jam = np.flatnonzero(bank.kind == "jam")
    win = bank.window
    w = rng.standard_normal((300, det.n_channels))
    h0 = jam[len(jam) // 2]
    s0 = bank.signatures[h0]
    w[100:100 + win] += np.sqrt(200.0 / float((s0 * s0).sum())) * s0  # a GLR of ~200
    t, j = det.jam_statistic(w)
    s = bank.signatures[jam]
    exact = []
    for end in t:
        num = np.einsum("hkc,kc->h", s, w[end - win + 1:end + 1])
        exact.append(float((np.maximum(num, 0) ** 2 / np.einsum("hkc,hkc->h", s, s)).max()))
    exact = np.array(exact)
    k = int(np.argmax(j))
    assert exact[k] == pytest.approx(exact.max()) and exact.max() > 50
    # the rank kept holds 99.5 % of all jam signature energy, >= ~80 % of each one's
    assert 0.8 * exact[k] <= j[k] <= 1.05 * exact[k]
    assert np.all(j >= 0) and np.abs(j - exact).max() <= 0.2 * exact.max()
    assert t[k] - win + 1 == pytest.approx(100, abs=det.windows.jam_stride)


def _with_settings(d: Detector, **changes) -> Detector:
    """A copy of ``d`` (same observers, calibration and bank) with ``changes`` to its
    settings (and its own matched-filter cache)."""
    import copy

    out = copy.copy(d)
    out.__dict__["_filter_cache"] = {}
    out.settings = d.settings.replace(**changes)
    return out


def _with_span(d: Detector, span_s: float) -> Detector:
    """A copy of ``d`` whose jam test spans ``span_s``."""
    return _with_settings(d, jam_span_s=span_s)


def test_long_jam_statistic_is_the_best_glr_of_its_span_with_the_baseline_removed(det):
    # J(t) over a span L > W against the direct sum over every jam hypothesis: the signature's
    # W samples then its lasting level, on the innovations minus their mean over the baseline
    # before the span; a constant offset of the innovations (a slow nuisance) changes nothing
    from chainwatch.detection.bank import signature_tail
    from chainwatch.detection.detector import JAM_BASELINE_GAP

    d = _with_span(det, 0.2)
    span, win = d.jam_span(), d.bank.window
    assert span == 200 > win
    rng = np.random.default_rng(21)
    bank = d.bank
    jam = np.flatnonzero(bank.kind == "jam")
    s = bank.signatures[jam]
    level = signature_tail(bank, jam)[0]
    w = rng.standard_normal((2400, d.n_channels))
    h0 = len(jam) // 3
    tpl = np.concatenate([s[h0], np.repeat(level[h0][None], span - win, axis=0)])
    tau0 = 1500
    w[tau0:tau0 + span] += np.sqrt(300.0 / float((tpl * tpl).sum())) * tpl  # a GLR of ~300
    k_floor, n_base = 100, round(d.settings.jam_baseline_s / d.dt)
    t, j = d.jam_statistic(w, 900, None, k_floor)
    assert t[0] == 900 + span - 1 and np.all(np.diff(t) == d.windows.jam_stride)
    den = np.einsum("hkc,hkc->h", s, s) + (span - win) * np.einsum("hc,hc->h", level, level)
    exact = []
    for end in t:
        tau = end - span + 1
        hi = tau - JAM_BASELINE_GAP
        x = w[tau:end + 1] - w[max(k_floor, hi - n_base):hi].mean(axis=0)
        num = np.einsum("hkc,kc->h", s, x[:win]) + level @ x[win:].sum(axis=0)
        exact.append(float((np.maximum(num, 0) ** 2 / den).max()))
    exact = np.array(exact)
    k = int(np.argmax(j))
    assert exact.max() > 150 and exact[k] == pytest.approx(exact.max())
    assert t[k] - span + 1 == pytest.approx(tau0, abs=d.windows.jam_stride)
    # the low-rank filter keeps 99.5 % of the jam signatures' energy (>= ~80 % of each one's)
    assert 0.8 * exact[k] <= j[k] <= 1.05 * exact[k]
    assert np.all(j >= 0) and np.abs(j - exact).max() <= 0.2 * exact.max()
    # baseline removed: an offset of every sample leaves J as it was
    t2, j2 = d.jam_statistic(w + rng.normal(0, 5.0, d.n_channels), 900, None, k_floor)
    assert np.array_equal(t2, t) and np.allclose(j2, j, rtol=1e-7, atol=1e-7)
    # the first span waits for half a baseline of usable data; a span below W is refused
    t3, _ = d.jam_statistic(w, 0, None, 0)
    assert t3[0] == JAM_BASELINE_GAP + n_base // 2 + span - 1
    with pytest.raises(ConfigError, match=r"settings\.jam_span_s"):
        _with_span(det, 0.01).jam_span()
    with pytest.raises(ConfigError, match=r"settings\.jam_span_s"):
        DetectorSettings(jam_span_s=-0.1)


@pytest.fixture(scope="module")
def det_long(det):
    """``det`` calibrated again (its bank, 4 x 20 s nominal runs) with the long jam test
    over 1 s (``settings.jam_long_span_s``, opt-in)."""
    d = Detector(det.conveyor, det.sensors, det.dt,
                 settings=DetectorSettings(jam_long_span_s=1.0))
    bank = det.raw_bank
    calibrate(d, nominal_runs(d.conveyor, d.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0)),
              bank=lambda _: bank)
    return d


def test_the_long_jam_test_is_the_jam_glr_over_its_span_with_its_own_threshold(det, det_long,
                                                                                  tmp_path):
    # q = 15: the bank sees a x1.1 jam over 1 s at >= 10 % of the positions, so the long jam
    # test runs beside the 60 ms one, calibrated on its own paths, with its own one-side kappa
    # (the default detector has none)
    assert det.calibration.jam_long is None and det.jam_long_span() == 0
    assert "long jam test" not in det.calibration.extra["jam_test"]
    det = det_long
    cal = det.calibration
    assert cal.jam is not None and cal.jam_long is not None
    assert "the long jam test on" in cal.extra["jam_test"], cal.extra["jam_test"]
    assert cal.settings["jam_long_span_s"] == 1.0
    assert det.jam_long_span() == 1000
    for key in ("jam_long_base", "jam_long_side_kappa"):
        assert key in cal.norm, key
    # the travelling template's kappa, on which a travelled fit's alarm is decided: less of
    # the slow offsets projects on a template that changes as the link passes the sensors
    for suffix in ("", "_deferred"):
        k_moved = cal.norm[f"jam_long_side_kappa_travelled{suffix}"]
        assert 1.0 < k_moved < cal.norm[f"jam_long_side_kappa{suffix}"], suffix
    # its statistic is the jam test's GLR over that span (checked against the direct sum in
    # the test above), on the same grid of span ends
    rng = np.random.default_rng(8)
    w = rng.normal(size=(3000, det.n_channels))
    k_floor = 200
    t, j = det.jam_long_statistic(w, 900, None, k_floor)
    t1, j1 = _with_span(det, 1.0).jam_statistic(w, 900, None, k_floor)
    assert t.size > 100 and np.array_equal(t, t1) and np.allclose(j, j1)
    assert t[0] == det.jam_first_start(k_floor) + 1000 - 1 or t[0] == 900 + 1000 - 1
    # and its threshold is its own, above its nominal maximum's base
    assert cal.jam_long.threshold > 0 and cal.jam_long.threshold != cal.jam.threshold
    # its nominal paths are those it was calibrated on, and a held-out run's tail record
    # counts every test over the run's armed time (the jam tests' paths are every jam_stride
    # samples, the long one's begin a span after arming)
    from chainwatch.detection.campaign import _tail_record

    recs = list(nominal_runs(det.conveyor, det.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0)))
    top = max(float(det.nominal_paths(r)["jam_long"].max()) for r in recs)
    assert top == pytest.approx(cal.jam_long.max_nominal, rel=1e-9)
    rec = recs[0]
    armed = rec.time[-1] - rec.time[det.arm_index(rec.time)]
    tails = _tail_record(det, rec)
    for name in ("energy", "channel"):
        assert tails[name]["seconds"] == pytest.approx(armed, abs=0.01), name
    assert armed - 0.1 < tails["jam"]["seconds"] <= armed, tails["jam"]
    assert armed - 1.6 < tails["jam_long"]["seconds"] <= armed - 0.9, tails["jam_long"]
    # a span not longer than the jam test's, or out of range, is refused by name
    with pytest.raises(ConfigError, match=r"settings\.jam_long_span_s"):
        DetectorSettings(jam_long_span_s=-1.0)
    short = _with_settings(det, jam_span_s=0.25, jam_long_span_s=0.2)
    with pytest.raises(ConfigError, match=r"settings\.jam_long_span_s: 0\.2 s is not longer"):
        short.jam_long_span()
    # a calibration made before the travelling template's kappa decides as then, on the
    # static template's, and says so
    path = cal.save(tmp_path / "cal.json")
    raw = json.loads(path.read_text())
    keys = [f"{key}{suffix}" for key in ("jam_side_kappa", "jam_long_side_kappa")
            for suffix in ("", "_deferred")]
    for key in keys:
        del raw["norm"][key.replace("kappa", "kappa_travelled")]
    path.write_text(json.dumps(raw))
    old = load_calibration(path)
    for key in keys:
        assert old.norm[key.replace("kappa", "kappa_travelled")] == cal.norm[key], key
    assert "older calibration" in old.extra["jam_long_side_kappa_travelled"]
    assert "older calibration" in old.extra["jam_side_kappa_travelled"]


def test_a_faint_jam_is_found_by_the_long_jam_test_and_named_a_jam(det_long):
    det = det_long
    # a faint jam changes the tensions at the nearest sensors by a fraction of their noise:
    # the 60 ms jam test does not see it, the long one its lasting change over 1 s (x1.25
    # here: on the fixture's 80 s of calibration the long test's threshold is 83, four times
    # its nominal maximum, the bound of so short a calibration; on an hour it finds some
    # x1.1 jams, but types them sensor faults: docs/fault-detection.md)
    on = det.arm_time_s + 0.3
    rec = simulate(det.conveyor, on + 1.8, 1000.0, 6, sensors=det.sensors,
                   faults=[f"jam:left:99@{on:.3f}:x1.25"])
    res = det.run(rec)
    assert res.alarms, "the long jam test must fire"
    a = res.alarms[0]
    assert a.statistic["name"] == "glr-jam-long", a.line()
    assert a.type == "jam" and a.side == "left", a.line()
    assert 1.1 < a.severity < 1.5, a.line()  # the stiffness factor
    assert on < a.onset < a.time < on + 1.8, a.line()
    # placed near where the jammed link was at the fitted onset (it moves on with the chain)
    moved = (a.onset - on) * det.conveyor.chain_speed_m_s / det.conveyor.element_length_m
    assert ring_distance(a.point, round(99 + moved), det.conveyor.n) <= 6, a.line()
    # without it the same recording raises nothing
    assert _with_settings(det, jam_long_span_s=0.0).run(rec).alarms == []


def test_a_jam_the_other_chain_shows_too_late_is_decided_again_on_more_data(det, tmp_path):
    # a jam-test alarm is a jam only once the chain side without the best-fitting sensor shows
    # the jam by itself; a faint jam may not within jam_classify_s.  Where the jam fits better
    # than every sensor template the decision is made once more on jam_defer_s more data,
    # against kappa measured over that longer span (x1.25 at left:101: the other chain's GLR
    # 5.0 against 10.6 at first, 32 against 22 on 0.5 s more); without it the same recording
    # gives a sensor alarm that would drop a healthy sensor
    norm = det.calibration.norm
    assert det.settings.jam_defer_s == 0.5
    assert norm["jam_side_kappa_deferred"] > norm["jam_side_kappa"]  # slow offsets: longer span
    on = det.arm_time_s + 0.3
    rec = simulate(det.conveyor, on + 1.2, 1000.0, 101, sensors=det.sensors,
                   faults=[f"jam:left:101@{on:.3f}:x1.25"])
    a = det.run(rec).alarms[0]
    assert a.statistic["name"] == "glr-jam", a.line()
    assert a.type == "jam" and a.side == "left", a.line()
    first = a.extra["jam_first_decision"]
    assert first["lambda_jam_other_side"] < first["jam_other_side_threshold"], first
    assert a.extra["lambda_jam_other_side"] >= a.extra["jam_other_side_threshold"], a.extra
    assert a.extra["jam_other_side_threshold"] > first["jam_other_side_threshold"]
    b = _with_settings(det, jam_defer_s=0.0).run(rec).alarms[0]
    assert b.type == "sensor" and "jam_first_decision" not in b.extra, b.line()
    assert b.time < a.time
    # a calibration made before the setting has no deferred kappa: it decides at once
    path = det.calibration.save(tmp_path / "cal.json")
    raw = json.loads(path.read_text())
    del raw["settings"]["jam_defer_s"], raw["norm"]["jam_side_kappa_deferred"]
    path.write_text(json.dumps(raw))
    assert load_calibration(path).settings["jam_defer_s"] == 0.0


def test_a_jam_the_jam_test_finds_late_is_named_by_the_travelling_fit(det, monkeypatch):
    # the jam test finds some jams long after their onset, as the link passes a sensor, with
    # the jam's pattern already in the baseline (x1.25 at right:37, found 1.8 s late): the
    # static templates read the change as a failed sensor on the other chain (left:75), the
    # travelling fits as the jam, on its chain, near where the link was at the fitted onset
    assert "jam_side_kappa_travelled_deferred" in det.calibration.norm
    on = det.arm_time_s + 0.3
    rec = simulate(det.conveyor, on + 2.0, 1000.0, 924373, sensors=det.sensors,
                   faults=[f"jam:right:37@{on:.3f}:x1.25"])
    a = det.run(rec).alarms[0]
    assert a.statistic["name"] == "glr-jam" and a.time - on > 1.0, a.line()
    assert a.type == "jam" and a.side == "right" and a.extra["jam_travelled"], a.line()
    assert a.extra["lambda_jam_other_side"] >= a.extra["jam_other_side_threshold"], a.extra
    moved = (a.onset - on) * det.conveyor.chain_speed_m_s / det.conveyor.element_length_m
    assert ring_distance(a.point, round(37 + moved), det.conveyor.n) <= 6, a.line()
    # with the static fits alone: a sensor fault of a healthy sensor
    orig = Detector._jam_fit
    monkeypatch.setattr(Detector, "_jam_fit",
                        lambda self, *args, **kw: orig(self, *args, **({"travel": False} | kw)))
    b = det.run(rec).alarms[0]
    assert b.type == "sensor" and (b.side, b.point) == ("left", 75), b.line()


def test_at_fifteen_sensors_the_jam_test_runs_over_the_banks_window(det):
    # With 15 sensors the 60 ms test is on and the quarter-second rule of three sensors
    # (the next test) does not apply.
    assert det.calibration.extra["jam_test"].startswith("on: ")
    assert det.settings.jam_span_s == 0 and det.settings.jam_nuisance_rank == 0


def test_at_three_sensors_the_jam_test_runs_over_a_quarter_second_and_keeps_sensor_faults(
        det3, monkeypatch):
    # With three sensors per chain a x2 jam is invisible over the bank's window but not over
    # 0.25 s next to a sensor pair with the coal load's direction out of the test: the
    # default calibration (settings.jam_auto_span) runs the test so and says so, names the
    # jam and its side, and a bias as large as the jam's change stays a sensor fault.
    from chainwatch.detection.bank import signature_tail

    cal = det3.calibration
    note = cal.extra["jam_test"]
    assert cal.jam is not None and note.startswith("on (settings.jam_auto_span)"), note
    assert "jam_nuisance_rank = 1" in note, note
    d = det3
    assert d.settings.jam_span_s == 0.25 and d.settings.jam_nuisance_rank == 1
    assert cal.settings["jam_span_s"] == 0.25 and cal.settings["jam_nuisance_rank"] == 1
    assert d.jam_proj is not None and d.jam_span() == 250
    assert cal.jam_long is None and cal.settings["jam_long_span_s"] == 0, note
    conv = d.conveyor
    # without the rule the test is off and the calibration says how to run it
    off = Detector(conv, d.sensors, d.dt, settings=DetectorSettings(jam_auto_span=False))
    bank = d.raw_bank
    cal_off = calibrate(off, nominal_runs(conv, d.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0)),
                        bank=lambda _: bank)
    note = cal_off.extra["jam_test"]
    assert cal_off.jam is None and note.startswith("off"), note
    assert "settings.jam_span_s = 0.25 runs the test" in note, note  # the hint
    assert "settings.jam_nuisance_rank = 1" in note, note
    assert off.jam_proj is None and off.settings.jam_span_s == 0
    # where the quarter second with the direction out does not see enough either, the rule
    # leaves the test off and nothing of its try behind (field_300m q = 3: 2 % of the
    # positions; here the share the test runs from raised above det3's 20 %)
    from chainwatch.detection import calibration as calmod

    monkeypatch.setattr(calmod, "JAM_TEST_MIN_SHARE", 0.5)
    tried = Detector(conv, d.sensors, d.dt)
    cal_t = calibrate(tried, nominal_recordings(conv, d.sensors, 2, 20.0,
                                                coal_kg_per_m=(0.0, 150.0)),
                      bank=lambda _: bank)
    note = cal_t.extra["jam_test"]
    assert cal_t.jam is None and note.startswith("off"), note
    assert "with the slowest direction projected out on the left and right side " \
           "(settings.jam_auto_span: the test stays off)" in note, note
    assert tried.jam_proj is None and "jam_nuisance" not in cal_t.norm
    assert cal_t.settings["jam_span_s"] == 0 and cal_t.settings["jam_nuisance_rank"] == 0
    monkeypatch.undo()
    # nominal running without the coal swings (paper_lab's own +-50 %, a few kg/m) has no slow
    # direction worth taking out (variance ~0.2 x white noise's in 0.1 s means): the rule
    # runs the quarter second without a projection, which would take away only jam signal
    quiet = Detector(conv, d.sensors, d.dt)
    cal_q = calibrate(quiet, nominal_recordings(conv, d.sensors, 2, 20.0), bank=lambda _: bank)
    note = cal_q.extra["jam_test"]
    assert cal_q.jam is not None and note.startswith("on (settings.jam_auto_span)"), note
    assert "with no slow direction to project out" in note, note
    assert quiet.jam_proj is None and "jam_nuisance" not in cal_q.norm
    assert cal_q.settings["jam_span_s"] == 0.25 and cal_q.settings["jam_nuisance_rank"] == 0
    p = d.sensors["left"][0]
    onset = d.arm_time_s + 1.0
    rec = simulate(conv, onset + 0.8, 1000.0, 31, sensors=d.sensors,
                   faults=[f"jam:left:{p + 2}@{onset:.3f}:x2"])
    assert not off.run(rec).alarms  # the bank's window cannot see it
    res = d.run(rec)
    assert res.alarms, "the 0.25 s jam test must fire"
    a = res.alarms[0]
    assert a.statistic["name"] == "glr-jam" and a.type == "jam" and a.side == "left", a.line()
    assert ring_distance(a.point, p + 2, conv.n) <= 8 and a.onset >= onset - 0.05
    rec = simulate(conv, onset + 0.8, 1000.0, 32, sensors=d.sensors,
                   faults=[f"sensor-bias:right:{p}@{onset:.3f}:1500N"])
    assert all(a.type == "sensor" for a in d.run(rec).alarms)
    # A dropped sensor changes the other channels' innovations from its onset on (the
    # observers run without it; in the campaigns their slow means shifted, and over 0.5 s the
    # jam test then alarmed after 20 of 75 sensor faults).  The test restarts after the drop,
    # its baseline taken after it: a lasting shift of the others at the drop, along a jam's
    # own lasting level and above the test's threshold over the span against a pre-drop
    # baseline, raises no second alarm.
    p = d.sensors["left"][1]
    rec = simulate(conv, onset + 1.5, 1000.0, 33, sensors=d.sensors,
                   faults=[f"sensor-dropout:left:{p}@{onset:.3f}"])
    jam = np.flatnonzero((d.bank.kind == "jam") & (d.bank.side == "left"))
    left = [i for i, (sd, _) in enumerate(d.channels) if sd == "left"]
    others = [j for j, i in enumerate(left) if d.channels[i][1] != p]
    level = signature_tail(d.bank, jam)[0][:, left][:, others]
    u = level[int(np.argmax(np.linalg.norm(level, axis=1)))]
    shift = u / np.linalg.norm(u)  # one sd of white noise, split over the two
    k_drop = int(np.searchsorted(rec.time, onset - 1e-9))
    plain = d.residuals

    def shifted(rec_, masked=None):
        out = plain(rec_, masked)
        if masked:
            out["left"].whitened[k_drop:, others] += shift
        return out

    monkeypatch.setattr(d, "residuals", shifted)
    res = d.run(rec)
    assert [(a.type, a.subtype, a.point) for a in res.alarms] == [
        ("sensor", "sensor-dropout", p)], [a.line() for a in res.alarms]
    # the same shift before the drop's baseline floor would have been a jam-sized change
    w = np.concatenate([shifted(rec, {("left", p): k_drop})[sd].whitened for sd in d.sides],
                       axis=1)
    w[:, d.channels.index(("left", p))] = 0.0
    floor = d.init_window(rec.time)[0]
    j_old = d.jam_statistic(w, k_drop, None, floor)[1]
    assert j_old.max() - d.calibration.norm["jam_base"] >= d.calibration.jam.threshold
    assert d.baseline_floor(rec.time, {("left", p): k_drop}) == k_drop
    t_new, _ = d.jam_statistic(w, k_drop, None, k_drop)
    assert t_new[0] - d.jam_span() + 1 == d.jam_first_start(k_drop) > k_drop


def test_the_jam_tests_own_nuisance_projection_blinds_it_to_those_directions_only(
        det3, tmp_path, monkeypatch):
    # settings.jam_nuisance_rank: the slow direction of each side's innovations (coal load)
    # is fitted at calibration and projected out of the jam test alone.  Any signal along it
    # leaves the jam statistic as it was, over 60 ms and over a longer span, while the same
    # signal moves the statistic without the projection; a jam signature off that direction
    # still counts; every other test and the classification keep the whole bank; the basis
    # survives a save and load.
    from chainwatch.detection.calibration import fit_innov_nuisance

    # (the default q = 3 calibration has it: settings.jam_auto_span)
    conv, d, cal, bank = det3.conveyor, det3, det3.calibration, det3.raw_bank
    st = d.settings
    assert st.jam_span_s == 0.25 and st.jam_nuisance_rank == 1
    assert cal.jam is not None and "jam_nuisance_rank" in cal.extra["jam_test"]
    basis = {sd: np.asarray(v) for sd, v in cal.norm["jam_nuisance"].items()}
    assert {sd: b.shape for sd, b in basis.items()} == {"left": (3, 1), "right": (3, 1)}
    # the coal swings' slow part is well above white noise's in that direction
    assert min(v[0] for v in cal.norm["jam_nuisance_var"].values()) > 3.0
    assert d.bank is bank and d.jam_bank is not bank  # only the jam test is projected
    plain = Detector(conv, det3.sensors, det3.dt, settings=st)
    plain.calibration, plain.bank = cal, bank
    plain.jam_proj = None
    u = np.zeros((d.n_channels, 2))
    for j, sd in enumerate(("left", "right")):
        cols = [i for i, (s_, _) in enumerate(d.channels) if s_ == sd]
        u[cols, j] = basis[sd][:, 0]
    jb = d.jam_bank.signatures[:, :, :d.n_channels]
    assert np.abs(jb @ u).max() <= 1e-9 * np.abs(jb).max()
    rng = np.random.default_rng(8)
    w = rng.standard_normal((3000, d.n_channels))
    tpl = bank.signatures[np.flatnonzero(bank.kind == "jam")[5], :, :d.n_channels]
    w[2000:2000 + tpl.shape[0]] += 8.0 * tpl / np.linalg.norm(tpl)
    # a coal-load-like ramp and swing along the nuisance directions
    k = np.arange(3000)[:, None]
    nuis = (np.clip((k - 1500) / 800.0, 0, 1) * [6.0, -4.0]
            + 2.0 * np.sin(2 * np.pi * k / 700.0)) @ u.T
    for span in (0.0, 0.25):
        dd, pp = _with_span(d, span), _with_span(plain, span)
        t0, j0 = dd.jam_statistic(w, 900, None, 100)
        t1, j1 = dd.jam_statistic(w + nuis, 900, None, 100)
        assert np.array_equal(t0, t1) and np.allclose(j1, j0, rtol=1e-8, atol=1e-8)
        _, p0 = pp.jam_statistic(w, 900, None, 100)
        _, p1 = pp.jam_statistic(w + nuis, 900, None, 100)
        assert np.abs(p1 - p0).max() > 10.0  # without the projection the ramp counts
        assert j0.max() > 20.0  # the jam's part off the nuisance direction still counts
    # the fault tests and the CUSUMs see the innovations whole
    assert np.allclose(d.statistics(w, cal.norm)[1], plain.statistics(w, cal.norm)[1])
    back = load_calibration(cal.save(tmp_path / "cal.json"))
    d2 = Detector(conv, det3.sensors, det3.dt, settings=DetectorSettings(**back.settings))
    d2.calibration = back
    assert np.allclose(d2.jam_proj, d.jam_proj)
    with pytest.raises(ConfigError, match=r"settings\.jam_nuisance_rank"):
        DetectorSettings(jam_nuisance_rank=-1)
    with pytest.raises(ConfigError, match=r"settings\.jam_nuisance_rank: 3 must be below"):
        fit_innov_nuisance([w], d.channels, 3, 100, "jam_nuisance_rank")
    # the limits' jam rows are of the projected bank: a projection only takes signature
    # energy away, so no jam is more detectable with it; the other rows are as they were
    from chainwatch.detection import limits

    monkeypatch.setattr(limits, "LIMIT_SPANS", {"breakage": (0.01,), "stuck": (0.02,),
                                                "jam": (0.04,)})  # the test bank's 40 ms
    norm0 = {k: v for k, v in cal.norm.items() if k != "jam_nuisance"}
    with_p = limits.calibrated_limits(bank, conv.n, cal.norm, target_mtbfa_s=3600.0)["rows"]
    without = limits.calibrated_limits(bank, conv.n, norm0, target_mtbfa_s=3600.0)["rows"]
    assert [r["kind"] for r in with_p] == [r["kind"] for r in without]
    assert sum(r["kind"] == "jam" for r in with_p) == 3
    for a, b in zip(with_p, without, strict=True):
        if a["kind"] == "jam":
            assert a["detectable_share"] <= b["detectable_share"] + 1e-12, (a, b)
        else:
            assert a == b
    assert any(a != b for a, b in zip(with_p, without, strict=True) if a["kind"] == "jam")


def test_limits_cli_prints_the_layouts_physical_limits(det, tmp_path):
    # `chainwatch limits` reads a calibration and its bank: the table of physical_limits, and
    # one-line errors for bad input
    import dataclasses

    from click.testing import CliRunner

    from chainwatch.cli import cli
    from chainwatch.detection.limits import physical_limits

    det.bank.save(tmp_path / "cal.bank.npz")
    path = dataclasses.replace(det.calibration, bank_file="cal.bank.npz").save(
        tmp_path / "cal.json")
    r = CliRunner().invoke(cli, ["limits", "paper_lab", "--calibration", str(path), "--json",
                                 "--stuck-kn", "30"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.output)
    want = physical_limits(det.bank, det.conveyor.n,
                           drive_sd=det.calibration.norm["drive_stream_sd"], stuck_n=(30e3,),
                           target_mtbfa_s=det.calibration.target_mtbfa_s)
    assert len(got["rows"]) == len(want["rows"])
    for a, b in zip(got["rows"], want["rows"], strict=True):
        assert (a["kind"], a["severity"], a["span_s"]) == (b["kind"], b["severity"], b["span_s"])
        assert a["location_error_bound"] == pytest.approx(b["location_error_bound"])
        assert a["detectable_share"] == pytest.approx(b["detectable_share"])
        assert a["side_error_bound"] == pytest.approx(b["side_error_bound"])
    assert {r["severity"] for r in got["rows"] if r["kind"] == "stuck"} == {"30kN"}
    r = CliRunner().invoke(cli, ["limits", "paper_lab", "--calibration", str(path)])
    assert r.exit_code == 0 and "| breakage | breakage | 10 |" in r.output, r.output
    r = CliRunner().invoke(cli, ["limits", "paper_lab", "--calibration", str(path),
                                 "--jam-factor", "1.5,-2"])
    assert r.exit_code == 2 and r.output.startswith("error: --jam-factor"), r.output
    r = CliRunner().invoke(cli, ["limits", "field_300m", "--calibration", str(path)])
    assert r.exit_code == 2 and r.output.startswith("error: calibration.conveyor"), r.output


def test_campaign_physical_limits_of_a_setup(det, tmp_path):
    # the summary's physical limits come from the setup's own bank with its drive channels
    from chainwatch.detection import campaign as cp
    from chainwatch.detection.bank import (
        detectability,
        location_resolvability,
        side_resolvability,
    )

    sdir = tmp_path / "setups" / cp._setup_id(15, 0.0)
    det.bank.save(sdir / "bank.npz")
    det.calibration.save(sdir / "calibration.json")
    cfg = {**cp.DEFAULTS, "faults": ["breakage", "stuck"]}
    res = cp._physical_limits(tmp_path, 15, cfg, det.conveyor.n)
    rows = {(r["kind"], r["severity"], r["span_s"]): r for r in res["rows"]}
    assert {k[0] for k in rows} == {"breakage", "stuck"}  # no jam: not in the faults
    bank = det.bank.with_drive(np.asarray(det.calibration.norm["drive_stream_sd"]))
    r = rows[("stuck", "20kN", 0.02)]
    want = location_resolvability(bank, "stuck", 20e3, n=det.conveyor.n, span_s=0.02)
    assert r["location_error_bound"] == pytest.approx(want["p_wrong_mean"])
    want = side_resolvability(bank, "stuck", 20e3, span_s=0.02)
    assert r["side_error_bound"] == pytest.approx(want["p_wrong_mean"])
    d = detectability(bank, "stuck", (20e3,), span_s=0.02)
    assert r["detectable_share"] == pytest.approx(d["20kN"]["share"])
    # more data never makes a fault harder to see or to place; a harder pull is easier
    for sev in ("20kN", "50kN"):
        for key in ("location_error_bound", "side_error_bound"):
            b = [rows[("stuck", sev, s)][key] for s in (0.02, 0.03)]
            assert b[1] <= b[0] + 1e-12
    assert (rows[("stuck", "50kN", 0.02)]["location_error_bound"]
            <= rows[("stuck", "20kN", 0.02)]["location_error_bound"] + 1e-12)
    assert (rows[("breakage", "breakage", 0.02)]["detectable_share"]
            >= rows[("breakage", "breakage", 0.01)]["detectable_share"])


def test_jam_test_alarm_on_a_held_scraper_is_a_stuck_scraper(det):
    # a scraper held mid-gap (25 kN over 0.1 s) with +10 % model error stayed below the CUSUMs'
    # thresholds for 250 ms in a campaign run and the jam test found it; a jam-test alarm is a
    # jam, a stuck scraper or a sensor fault, decided on the jam test's evidence: given that
    # alarm (the jam test's window ending 60 ms after the onset) it must be a stuck scraper
    from chainwatch.detection.streams import drive_columns

    on = det.arm_time_s + 0.3
    rec = simulate(det.conveyor, on + 0.8, 1000.0, 6, sensors=det.sensors,
                   faults=[f"stuck:right:49@{on:.3f}:25kN"])
    res = det.residuals(rec)
    w = np.concatenate([res[s].whitened for s in det.sides], axis=1)
    drive = drive_columns(rec)
    k_on = int(np.searchsorted(rec.time, on))
    k_det = k_on + det.bank.window
    a = det._classify(w, rec.time, k_det, k_det, k_det - det.bank.window + 1,
                      2 * det.bank.window, det.arm_index(rec.time),
                      {"name": "glr-jam", "value": 0.0, "threshold": 0.0}, {}, drive,
                      det.drive_residuals(drive), jam_trigger=True)
    assert a.type == "stuck" and a.side == "right", a
    assert ring_distance(a.point, 49, det.conveyor.n) <= 6, a


def test_drive_arming_waits_for_a_late_drive_transient_and_not_for_an_early_one(det):
    # the drive residuals' start-up transient: huge for a second on paper_lab, so the tension
    # arming decides there; a transient that lasts (a long conveyor) moves the arming later
    from chainwatch.detection.calibration import measure_drive_arming

    assert det.calibration.arming["drive"]["measured_s"] <= det.arm_time_s
    assert det.arm_time_s == pytest.approx(det.calibration.arming["tension_arm_time_s"])
    rng = np.random.default_rng(2)
    t = np.arange(0, 20.0, 1e-3)
    runs = []
    for late in (4.0, 6.5, 5.0):
        d = rng.standard_normal((t.size, 4)) * [100.0, 0.01, 50.0, 0.02]
        d[t < late] += 40.0 * rng.standard_normal(((t < late).sum(), 4)) * [100.0, 0.01, 50.0,
                                                                           0.02]
        runs.append((t, d))
    m = measure_drive_arming(det, runs)
    assert 6.5 <= m["measured_s"] <= 6.5 + 2 * det.settings.arm_block_s
    # a column's scale does not matter (each is over its own second-half rms)
    m2 = measure_drive_arming(det, [(tt, d * [1e4, 1.0, 1.0, 1e-3]) for tt, d in runs])
    assert m2["measured_s"] == pytest.approx(m["measured_s"])


def test_a_cusum_hit_at_the_jam_tests_instant_starts_the_alarm():
    # the jam test runs every jam_stride samples: a CUSUM hit within one stride of its hit is
    # the same instant and is classified on the CUSUMs' path; a jam hit a stride or more
    # before the CUSUMs' is first
    from chainwatch.detection.classify import first_trigger

    jam, energy, chan = (100, "jam", 31.0, 30.0), (100, "energy", None, 4.7), (103, "channel",
                                                                              None, 45.0)
    assert first_trigger([jam, energy, chan], 4)[1] == "energy"
    assert first_trigger([jam, chan], 4)[1] == "channel"
    assert first_trigger([jam, (104, "channel", None, 45.0)], 4)[1] == "jam"
    assert first_trigger([jam, chan], 0)[1] == "jam"  # stride 0 (test off) counts as 1
    assert first_trigger([jam], 4) is jam
    assert first_trigger([], 4) is None


def test_breakage_beside_a_sensor_is_a_breakage_not_a_jam(det):
    # paper_lab_full q = 15: a breakage at 142, next to the sensor at 141, moved the jam test
    # and the CUSUMs at the same sample; the tie went to the jam test and the alarm, 0.25 s
    # late, said jam.  This detector (calibrated on 80 s, higher thresholds) does not tie the
    # two on this run: the outcome is checked here, the tie rule by the test above
    from chainwatch.detection.alarms import range_covers

    res = _run(det, ["breakage:right:142@2.0"], seed=5, duration=2.4)
    assert res.alarms
    a = res.alarms[0]
    assert a.type == "breakage" and a.side == "right", a
    assert a.time - 2.0 < 0.02
    assert range_covers(a, 142, det.conveyor.n), a  # the range may wrap past point 146


def test_ring_mean_averages_across_the_join():
    from chainwatch.points import ring_mean

    assert ring_mean(np.array([10, 12]), np.array([1.0, 1.0]), 146) == 11
    assert ring_mean(np.array([10, 20]), np.array([3.0, 1.0]), 146) in (12, 13)
    assert ring_mean(np.array([145, 3]), np.array([1.0, 1.0]), 146) == 1  # 145, 146, 1, 2, 3
    with pytest.raises(ConfigError, match="ring_mean"):
        ring_mean(np.array([1, 2]), np.array([0.0, 0.0]), 146)


def test_a_commanded_speed_change_is_no_fault_and_a_breakage_during_it_is(det):
    # The drives slow to 60 % over 1.5 s.  With the recording's speed set point the drive
    # residuals stay at their nominal level and nothing alarms; without it the speed residuals
    # (a signal minus its recent mean) follow the ramp's slope far outside their nominal spread,
    # as a fault's would.  A breakage during the change is still found, typed and placed.
    from chainwatch.detection.detector import _masked_copy
    from chainwatch.detection.streams import drive_columns
    from chainwatch.prototype import DriveOptions

    drives = DriveOptions(speed_changes=((2.2, 0.6, 1.5),))
    rec = simulate(det.conveyor, 4.5, 1000.0, 61, sensors=det.sensors, drives=drives)
    assert det.run(rec).alarms == []
    ramp = (rec.time >= 2.2) & (rec.time < 3.7)
    with_sp = det.drive_residuals(drive_columns(rec))[ramp, 2:]
    assert float(np.mean(with_sp ** 2)) < 3.0
    assert _masked_copy(rec, "left", {det.sensors["left"][0]: 10}).speed_setpoint is not None
    rec.speed_setpoint = None
    without = det.drive_residuals(drive_columns(rec))[ramp, 2:]
    assert float(np.mean(without ** 2)) > 30.0

    rec = simulate(det.conveyor, 3.4, 1000.0, 62, sensors=det.sensors, drives=drives,
                   faults=["breakage:left:30@2.9"])
    res = det.run(rec)
    assert res.alarms, "a breakage during a speed change must raise an alarm"
    a = res.alarms[0]
    assert (a.type, a.side) == ("breakage", "left")
    assert 2.9 <= a.time < 2.95
    assert ring_distance(a.point, 30, det.conveyor.n) <= 3


def test_detect_cli_says_when_the_speed_leaves_the_calibrated_range(det, tmp_path):
    # A steady-speed calibration holds at the steady speed only: `chainwatch detect` on a
    # recording whose set point drops to 60 % says so (one note line), and still reports no
    # fault on that nominal recording.
    import dataclasses

    from click.testing import CliRunner

    from chainwatch.cli import cli
    from chainwatch.prototype import DriveOptions
    from chainwatch.recording import write_recording

    assert det.calibration.norm["speed_range"] == pytest.approx([1.0, 1.0])  # set points seen
    det.bank.save(tmp_path / "cal.bank.npz")
    path = dataclasses.replace(det.calibration, bank_file="cal.bank.npz").save(
        tmp_path / "cal.json")
    rec = simulate(det.conveyor, 4.0, 1000.0, 63, sensors=det.sensors,
                   drives=DriveOptions(speed_changes=((2.2, 0.6, 1.0),)))
    rp = write_recording(rec, tmp_path / "r.parquet")
    r = CliRunner().invoke(cli, ["detect", "paper_lab", str(rp), "--calibration", str(path),
                                 "--out", str(tmp_path / "a.jsonl"), "--no-baselines"])
    assert r.exit_code == 0, r.output
    notes = [ln for ln in r.output.splitlines() if "speed set point ranges" in ln]
    assert len(notes) == 1 and "0.60-1.00 x" in notes[0] and "1.00-1.00 x" in notes[0], r.output
    assert "no fault detected" in r.output


def _small_calibrated(settings):
    """paper_lab q = 3 with ``settings``, calibrated on 4 x 12 s with the golden detectors' bank
    (:func:`_shared.shared_bank`: built once a process for an arming instant; the tests that
    call this ask for ``paper_lab_det3`` so that they run where that bank is built); returns
    (detector, calibration, a function yielding the calibration's runs again)."""
    conv = load_conveyor("paper_lab")
    pts = layout(conv.n, 3)
    d = Detector(conv, {"left": pts, "right": pts}, 1e-3, settings=settings)

    def runs():
        return nominal_runs(conv, d.sensors, 4, 12.0, coal_kg_per_m=(0.0, 150.0))

    cal = calibrate(d, runs(), bank=lambda d: shared_bank(d, **bank_kw()))
    return d, cal, runs


def _transform_is_exact(d, cal, runs):
    """On the calibration's own runs the paths reach exactly the maxima the thresholds were
    fitted on, and the detector's innovations are the untransformed ones through
    :meth:`Detector.time_whiten`; returns the untransformed innovations of the first run."""
    for name in ("energy", "channel"):
        top = max(float(d.nominal_paths(r)[name].max()) for r in runs())
        assert top == pytest.approx(getattr(cal, name).max_nominal, rel=1e-9), name
    rec = next(runs())
    raw = Detector(d.conveyor, d.sensors, 1e-3).whitened_stack(rec)
    assert np.allclose(d.whitened_stack(rec), d.time_whiten(raw))
    return raw


def test_innovation_time_whitening_is_the_same_in_calibration_and_detection(paper_lab_det3):
    # settings.innov_ar_order: the calibration fits the filters on its nominal innovations;
    # the detector then filters its innovations, its bank (not the saved raw bank) and its
    # statistics alike, so on the calibration's own runs the paths reach exactly the maxima
    # the thresholds were fitted on; a breakage is still typed and sided
    from chainwatch.detection.settings import DetectorSettings

    d, cal, runs = _small_calibrated(DetectorSettings(innov_ar_order=4))
    conv = d.conveyor
    ar = np.asarray(cal.norm["innov_ar"])
    assert ar.shape == (d.n_channels, 4) and len(cal.norm["innov_ar_sd"]) == d.n_channels
    assert d.innov_ar is not None and d.bank is not d.raw_bank
    assert np.allclose(d.bank.signatures, d.raw_bank.time_whitened(*d.innov_ar).signatures)
    _transform_is_exact(d, cal, runs)
    d.calibration = None  # clears the filters with the calibration
    assert d.innov_ar is None and d.bank is d.raw_bank
    d.calibration = cal
    res = d.run(simulate(conv, 2.6, 1000.0, 71, sensors=d.sensors,
                         faults=["breakage:right:40@2.2"]))
    assert res.alarms and (res.alarms[0].type, res.alarms[0].side) == ("breakage", "right")


def test_innovation_nuisance_directions_are_fitted_and_projected_out_alike(paper_lab_det3):
    # settings.innov_nuisance_rank: slow directions of each side's innovations fitted at
    # calibration and projected out of the innovations, the bank and the statistics alike
    # (before the time-whitening filters): exact on the calibration's own runs, and a breakage
    # is still typed and sided
    from chainwatch.detection.settings import DetectorSettings
    from chainwatch.detection.streams import nuisance_projection

    with pytest.raises(ConfigError, match="innov_nuisance_window_s"):
        DetectorSettings(innov_nuisance_window_s=0.0)
    d, cal, runs = _small_calibrated(DetectorSettings(
        innov_nuisance_rank=1, innov_nuisance_window_s=0.05, innov_ar_order=4))
    conv = d.conveyor
    for side in ("left", "right"):
        u = np.asarray(cal.norm["innov_nuisance"][side])
        assert u.shape == (3, 1) and np.allclose(u.T @ u, 1.0)
        assert len(cal.norm["innov_nuisance_var"][side]) == 3  # all a side has
    p = nuisance_projection(cal.norm["innov_nuisance"], d.channels)
    assert np.allclose(d.innov_proj, p) and np.allclose(p @ p, p)
    assert np.allclose(p[:3, 3:], 0.0) and np.trace(p) == pytest.approx(4.0)
    assert np.allclose(d.bank.signatures,
                       d.raw_bank.projected(p).time_whitened(*d.innov_ar).signatures)
    # the limits of the calibrated layout are those of the bank the tests see
    from chainwatch.detection.limits import calibrated_limits, physical_limits

    kw = {"kinds": ("breakage",)}
    assert (calibrated_limits(d.raw_bank, conv.n, cal.norm, **kw)
            == physical_limits(d.bank, conv.n, drive_sd=cal.norm["drive_stream_sd"], **kw))
    raw = _transform_is_exact(d, cal, runs)
    # the projected innovations have nothing left along the fitted directions
    d_proj = Detector(conv, d.sensors, 1e-3)
    d_proj.innov_proj = p
    for side, sl in (("left", slice(0, 3)), ("right", slice(3, 6))):
        u = np.asarray(cal.norm["innov_nuisance"][side])[:, 0]
        assert np.abs(d_proj.time_whiten(raw)[:, sl] @ u).max() < 1e-9
    d.calibration = None  # clears the projection with the calibration
    assert d.innov_proj is None and d.innov_ar is None and d.bank is d.raw_bank
    d.calibration = cal
    res = d.run(simulate(conv, 2.6, 1000.0, 71, sensors=d.sensors,
                         faults=["breakage:right:40@2.2"]))
    assert res.alarms and (res.alarms[0].type, res.alarms[0].side) == ("breakage", "right")


def test_fault_tests_are_the_best_glr_of_their_kind_and_are_calibrated_with_the_others(
        det3, tmp_path):
    # settings.break_window_s / stuck_window_s: two more tests, the matched filters of the bank's
    # breakage and stuck hypotheses over their first samples (every sample), calibrated on the
    # same nominal runs with their shares of the false-alarm budget; the other tests'
    # thresholds rise with the budget shared two ways more, and nothing else about them changes

    from chainwatch.detection.settings import DetectorSettings

    for name in ("break_window_s", "stuck_window_s"):
        with pytest.raises(ConfigError, match=name):
            DetectorSettings(**{name: -1})
    conv = det3.conveyor
    d = Detector(conv, det3.sensors, 1e-3,
                 settings=DetectorSettings(break_window_s=0.015, stuck_window_s=0.040))

    def runs():
        return nominal_runs(conv, d.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0))

    cal = calibrate(d, runs(), bank=lambda _: det3.raw_bank)
    ref = det3.calibration
    assert ref.breakage is None and ref.stuck is None
    assert d.arm_time_s == det3.arm_time_s
    n_ref = 2 + (ref.jam is not None)  # energy, channel and (q = 3: jam_auto_span) the jam test
    assert (cal.jam is not None) == (ref.jam is not None)
    assert cal.energy.target_mtbfa_s == pytest.approx(ref.energy.target_mtbfa_s
                                                      * (n_ref + 2) / n_ref)
    assert cal.energy.threshold > ref.energy.threshold
    paths = [d.nominal_paths(r) for r in runs()]
    cal.save(tmp_path / "cal.json")
    back = load_calibration(tmp_path / "cal.json")
    for kind in ("breakage", "stuck"):
        fit = getattr(cal, kind)
        assert fit is not None and fit.target_mtbfa_s == pytest.approx(cal.energy.target_mtbfa_s)
        top = max(float(p[kind].max()) for p in paths)
        assert top == pytest.approx(fit.max_nominal, rel=1e-9), kind
        assert getattr(back, kind) == fit
    assert back.extrapolated_mtbfa_s() == pytest.approx(cal.extrapolated_mtbfa_s())
    # each test's tail split check is that of its nominal paths, as Detector.nominal_paths
    # recomputes them (alternate runs fitted, the others counted), and it is stored
    from chainwatch.sequential import excursion_maxima, split_check

    checks = cal.extra["split_check"]
    assert set(checks) == set(paths[0]) >= {"energy", "channel", "breakage", "stuck"}
    assert ("jam" in checks) == (cal.jam is not None)
    for name, c in checks.items():
        step = 1e-3 * (d.windows.jam_stride if name == "jam" else 1)
        assert c is not None, name  # 4 runs of 20 s: two folds of two runs each
        assert c == split_check([excursion_maxima(p[name]) for p in paths],
                                [p[name].size * step for p in paths], base_quantile=0.9), name
    assert back.extra["split_check"] == checks
    assert d.fault_spans("stuck") == (10, 20, 30, 40)
    # B(t) against the direct sum over every breakage hypothesis's first d samples, the best
    # of the spans d = 4, 8, 11, 15 (onset d - 1 samples back)
    assert d.fault_spans("breakage") == (4, 8, 11, 15)
    rng = np.random.default_rng(5)
    bank = d.bank
    sel = np.flatnonzero(bank.kind == "breakage")
    s = bank.signatures[sel]
    w = rng.standard_normal((200, d.n_channels))
    s0 = s[len(sel) // 3, :15]
    w[90:105] += np.sqrt(300.0 / float((s0 * s0).sum())) * s0
    t, b = d.fault_statistic("breakage", w)
    assert np.array_equal(t, np.arange(3, 200))

    def exact(e):
        out = 0.0
        for span in d.fault_spans("breakage"):
            if e - span + 1 >= 0:
                sd = s[:, :span]
                num = np.einsum("hkc,kc->h", sd, w[e - span + 1:e + 1])
                out = max(out, float((np.maximum(num, 0) ** 2
                                      / np.einsum("hkc,hkc->h", sd, sd)).max()))
        return out

    ex = np.array([exact(e) for e in t])
    k = int(np.argmax(b))
    assert t[k] == 104 and int(np.argmax(ex)) == k
    assert 0.8 * ex[k] <= b[k] <= 1.05 * ex[k]
    assert np.all(b >= 0) and np.abs(b - ex).max() <= 0.2 * ex.max()
    # spans so short that some hypotheses have not reached any sensor yet: no GLR, not 0 / 0
    d.settings = d.settings.replace(break_window_s=0.004)
    assert d.fault_spans("breakage") == (1, 2, 3, 4)
    assert np.all(np.isfinite(d.fault_statistic("breakage", w)[1]))
    d.settings = d.settings.replace(break_window_s=0.015)
    # a breakage is still typed and sided; a window longer than the bank's is refused
    res = d.run(simulate(conv, 2.35, 1000.0, 21, sensors=d.sensors,
                         faults=["breakage:right:60@2.0"]))
    assert res.alarms and (res.alarms[0].type, res.alarms[0].side) == ("breakage", "right")
    res = d.run(simulate(conv, 2.35, 1000.0, 22, sensors=d.sensors,
                         faults=["stuck:left:30@2.0:50kN"]))
    assert res.alarms and res.alarms[0].type == "stuck"
    d.settings = d.settings.replace(stuck_window_s=(det3.raw_bank.window + 1) * 1e-3)
    with pytest.raises(ConfigError, match="stuck_window_s"):
        calibrate(d, runs(), bank=lambda _: det3.raw_bank)
