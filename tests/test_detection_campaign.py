"""Arming after the start-up transient, onset checks and resuming of the evaluation campaign."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from _shared import install_campaign_tasks
from chainwatch.conveyor import load_conveyor
from chainwatch.detection import campaign as cp
from chainwatch.detection.calibration import measure_arming, settling_estimate_s
from chainwatch.detection.settings import DetectorSettings
from chainwatch.errors import ConfigError


def _fake_detector(conveyor: str = "paper_lab"):
    conv = load_conveyor(conveyor)
    st = DetectorSettings()
    ramp = max(conv.spec.drives.head.ramp_s, conv.spec.drives.tail.ramp_s)
    return SimpleNamespace(dt=1e-3, settings=st, conveyor=conv, arm_floor_s=ramp + st.arm_delay_s)


def _runs(excess: float, tau: float, seed: int, count: int = 3, duration: float = 20.0,
          channels: int = 6):
    """Whitened innovations with a start-up excess energy excess * exp(-(t - 1) / tau)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1e-3)
    scale = np.sqrt(1.0 + excess * np.exp(-np.clip(t - 1.0, 0.0, None) / tau))
    return [(t, rng.standard_normal((t.size, channels)) * scale[:, None]) for _ in range(count)]


def test_measured_arming_waits_for_the_transient():
    det = _fake_detector()
    arm = measure_arming(det, _runs(20.0, 0.8, seed=3))
    # the excess energy is still half the nominal level at 1 + 0.8 ln 40 = 3.95 s
    assert arm["arm_time_s"] > 1.0 + 0.8 * np.log(40.0)
    assert arm["arm_time_s"] < 9.0
    assert len(arm["settled_s"]) == 3


def test_measured_arming_of_a_stationary_run_is_the_floor():
    det = _fake_detector()
    arm = measure_arming(det, _runs(0.0, 1.0, seed=4, count=4))
    assert arm["arm_time_s"] == pytest.approx(det.arm_floor_s)


def test_arming_refuses_runs_too_short_or_unsettled():
    det = _fake_detector()
    with pytest.raises(ConfigError, match="too short to measure the arming"):
        measure_arming(det, _runs(0.0, 1.0, seed=5, duration=8.0))
    with pytest.raises(ConfigError, match="not settled by"):
        measure_arming(det, _runs(5000.0, 1.0, seed=6, duration=14.0))


def test_conveyor_settling_estimate_grows_with_the_loop():
    # 5 % damping of the slowest mode: 1 / (zeta omega_1) is 2 s for the 602 m loop
    lab, field = (settling_estimate_s(load_conveyor(c)) for c in ("paper_lab", "field_300m"))
    assert lab < 1.5
    assert 6.0 < field < 8.0


def _windowed_energy(t: np.ndarray, w: np.ndarray, window_s: float = 2.0):
    e = (np.nan_to_num(w) ** 2).mean(axis=1)
    n = round(window_s / (t[1] - t[0]))
    c = np.concatenate([[0.0], np.cumsum(e)])
    return t[n - 1:], (c[n:] - c[:-n]) / n  # (window end times, window means)


def test_arming_on_field_300m_is_after_the_startup_transient():
    """Arming measured on two nominal runs of the 602 m loop: on a held-out heavy-load run the
    innovation energy is within the nominal envelope from the arming instant on, and is not
    before it (the start-up transient was real and is excluded)."""
    from chainwatch.detection.detector import Detector
    from chainwatch.detection.training import nominal_recordings
    from chainwatch.prototype import CoalProfile, SensorModel, simulate

    conv = load_conveyor("field_300m")
    pts = cp.layout(conv.n, 3)
    det = Detector(conv, {"left": pts, "right": pts}, 1e-3)
    recs = nominal_recordings(conv, det.sensors, 2, 20.0, seed=11, coal_kg_per_m=(400.0, 801.0),
                              swing_period_s=100.0, noise_n=(2000.0, 2000.0))
    arm = measure_arming(det, [(r.time, det.whitened_stack(r)) for r in recs])
    t_arm = arm["arm_time_s"]
    # measured, not the model's estimate: the latest settling + its margin (one window when
    # only one run showed a start-up excess)
    assert det.arm_floor_s + 1.0 < arm["measured_s"] < t_arm < 10.0
    assert arm["source"] == "measured"
    assert t_arm == pytest.approx(arm["measured_s"] + arm["margin_s"])
    assert arm["conveyor_estimate_s"] == pytest.approx(settling_estimate_s(conv))
    held = simulate(conv, 14.0, 1000.0, 99, sensors=det.sensors,
                    coal=CoalProfile.uniform(780.0), sensor_model=SensorModel(noise_n=2000.0))
    t_end, m = _windowed_energy(held.time, det.whitened_stack(held))
    assert m[t_end >= t_arm].max() <= arm["envelope"]
    assert m[t_end < t_arm].max() > arm["envelope"]


def test_config_with_onsets_before_arming_is_refused(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('conveyor = "field_300m"\nonset_s = [1.2, 1.5]\n')
    with pytest.raises(ConfigError, match=r"'onset_s': onsets from 1.2 s are before"):
        cp.load_config(cfg)
    # with the model floor (settings.arm_time_constants = 3, the field_300m campaigns'),
    # field_300m's arming is never before its settling estimate (7.09 s)
    cfg.write_text('conveyor = "field_300m"\nonset_s = [3.0, 4.0]\n'
                   '[detector_settings]\narm_time_constants = 3.0\n')
    with pytest.raises(ConfigError, match=r"onsets from 3 s are before the detector can arm "
                                          r"\(7.09 s on 'field_300m'"):
        cp.load_config(cfg)
    cfg.write_text('conveyor = "field_300m"\nonset_s = [3.0, 4.0]\n')  # measured: later
    cp.load_config(cfg)
    cfg.write_text('conveyor = "field_300m"\nonset_s = [8.0, 9.0]\n')
    c = cp.load_config(cfg)
    with pytest.raises(ConfigError, match=r"before setup q15_me\+0.00's measured arming at 8.50"):
        cp.check_onsets(c, "q15_me+0.00", 8.5)
    cfg.write_text('conveyor = "field_300m"\nonset_s = [3.0, 4.0]\nonset_after_arm_s = [0, 1]\n')
    with pytest.raises(ConfigError, match="not both"):
        cp.load_config(cfg)


#: The configs a user runs (campaigns/) and the experiment configs behind the docs' figures
#: (docs/campaigns/).
_REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p for d in ("campaigns", "docs/campaigns") for p in (_REPO / d).glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_campaign_configs_are_valid(path):
    """Every config in campaigns/ and docs/campaigns/ loads (no unknown key, valid ranges) and
    names a conveyor that loads: a typo in one would otherwise show only when someone runs it."""
    c = cp.load_config(path)
    assert load_conveyor(c["conveyor"]).n == 146
    assert c["calibration_runs"] >= 1 and c["calibration_run_s"] > 0


def test_a_config_with_an_unknown_key_is_refused(tmp_path):
    assert len(SHIPPED) >= 10, "campaigns/ and docs/campaigns/ not found next to tests/"
    cfg = tmp_path / "c.toml"
    cfg.write_text('conveyor = "paper_lab"\ncalibraton_runs = 40\n')
    with pytest.raises(ConfigError, match="unknown key 'calibraton_runs'"):
        cp.load_config(cfg)


def test_relative_onsets_follow_the_measured_arming(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('conveyor = "paper_lab"\nonset_after_arm_s = [0.5, 1.0]\n')
    c = cp.load_config(cfg)
    assert cp.onset_range(c, 4.25) == (4.75, 5.25)
    rng = np.random.default_rng(1)
    for _ in range(20):
        _, truth = cp._draw(c, "breakage", rng, 146, [10, 20], 4.25)
        assert 4.75 <= truth["onset"] <= 5.25


def test_located_uses_the_point_range():
    # the campaign's located_width counts points; is_located takes the arc width (points - 1)
    a = {"point": 10, "point_low": 8, "point_high": 14}
    assert cp.is_located(a, 146, 7 - 1) and not cp.is_located(a, 146, 6 - 1)
    assert not cp.is_located({"point": None, "point_low": None, "point_high": None}, 146, 6)
    wrap = {"point": 145, "point_low": 143, "point_high": 3}  # 143..146, 1..3: 7 points
    assert cp.is_located(wrap, 146, 7 - 1) and not cp.is_located(wrap, 146, 6 - 1)


# ----------------------------------------------------------------------------- resume
def _fake_tasks(monkeypatch, log: Path, fail_after: int | None = None):
    """Replace the campaign's tasks by cheap ones writing well-formed results; every call is
    a line in ``log`` (the tasks are pickled to the workers, so a file, not a dict, counts)."""

    def count(what: str) -> int:
        with log.open("a") as f:
            f.write(what + "\n")
        return log.read_text().split().count(what)

    def setup_task(cfg, q, me, sdir):
        count("setup")
        Path(sdir).mkdir(parents=True, exist_ok=True)
        (Path(sdir) / "calibration.json").write_text("{}")
        return {}

    def fault_task(cfg, q, me, sdir, tid, kind, index, out_path):
        if fail_after is not None and count("run") > fail_after:
            raise RuntimeError("interrupted")
        if fail_after is None:
            count("run")
        cp._atomic_json(Path(out_path), {"task": tid})
        return tid

    install_campaign_tasks(monkeypatch, cp, setup_task, fault_task)


def test_interrupted_campaign_resumes_without_recomputing(tmp_path, monkeypatch):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text('conveyor = "paper_lab"\nq = [3]\nmodel_error = [0.0]\n'
                    'faults = ["breakage", "stuck"]\nruns_per_cell = 3\nnominal_runs = 2\n')
    cfg = cp.load_config(cfgp)
    out = tmp_path / "out"
    log1, log2 = tmp_path / "calls1", tmp_path / "calls2"
    _fake_tasks(monkeypatch, log1, fail_after=3)
    with pytest.raises(RuntimeError, match="interrupted"):
        cp.run_campaign(cfg, out, n_workers=1, processes=False, progress=False,
                        echo=lambda *_: None)
    done = {p.name: p.stat().st_mtime_ns for p in (out / "results").glob("*.json")}
    assert 1 <= len(done) <= 3
    assert log1.read_text().split().count("setup") == 1
    _fake_tasks(monkeypatch, log2)
    lines = []
    cp.run_campaign(cfg, out, n_workers=1, processes=False, progress=False, echo=lines.append)
    assert f"({len(done)} already done)" in lines[0]
    calls = log2.read_text().split()
    assert "setup" not in calls  # the calibrated setup is reused
    assert calls.count("run") == 8 - len(done)  # 2 x 3 fault runs + 2 nominal runs in all
    after = {p.name: p.stat().st_mtime_ns for p in (out / "results").glob("*.json")}
    assert len(after) == 8
    assert all(after[k] == v for k, v in done.items())
    assert not list((out / "results").glob("*.tmp"))
    assert json.loads((out / "config.json").read_text())["runs_per_cell"] == 3


def test_resuming_with_another_config_is_refused(tmp_path, monkeypatch):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text('conveyor = "paper_lab"\nq = [3]\nmodel_error = [0.0]\n'
                    'faults = ["breakage"]\nruns_per_cell = 1\nnominal_runs = 0\n')
    cfg = cp.load_config(cfgp)
    out = tmp_path / "out"
    _fake_tasks(monkeypatch, tmp_path / "calls")
    cp.run_campaign(cfg, out, n_workers=1, processes=False, progress=False, echo=lambda *_: None)
    with pytest.raises(ConfigError, match="runs_per_cell: 1 there, 2 now"):
        cp.run_campaign({**cfg, "runs_per_cell": 2}, out, n_workers=1, processes=False,
                        progress=False, echo=lambda *_: None)
    # a folder written before a config key existed resumes with that key's default only
    stored = json.loads((out / "config.json").read_text())
    for key in ("speed_factor", "speed_ramp_s", "speed_change_every_s"):
        del stored[key]
    (out / "config.json").write_text(json.dumps(stored))
    cp.run_campaign(cfg, out, n_workers=1, processes=False, progress=False, echo=lambda *_: None)
    with pytest.raises(ConfigError, match="speed_factor: None there"):
        cp.run_campaign({**cfg, "speed_factor": [0.5, 1.0]}, out, n_workers=1,
                        processes=False, progress=False, echo=lambda *_: None)


def test_speed_changes_are_drawn_within_the_config(tmp_path):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text('conveyor = "paper_lab"\nspeed_factor = [0.5, 1.2]\n'
                    'speed_ramp_s = [1.0, 2.0]\nspeed_change_every_s = 15.0\n')
    c = cp.load_config(cfgp)
    rng = np.random.default_rng(3)
    nominal = cp.speed_changes(c, rng, 100.0, 1.0)
    assert [t for t, _, _ in nominal] == [15.0, 30.0, 45.0, 60.0, 75.0, 90.0]
    assert all(0.5 <= f <= 1.2 and 1.0 <= r <= 2.0 for _, f, r in nominal)
    for _ in range(20):
        (t, f, r), = cp.speed_changes(c, rng, 3.5, 1.0, before_s=2.4)
        assert 1.0 <= t <= 2.4 and 0.5 <= f <= 1.2 and 1.0 <= r <= 2.0
    # without speed_factor: the steady speed, nothing drawn
    assert cp.speed_changes({**c, "speed_factor": None}, rng, 100.0, 1.0) == ()
    md = cp.summary_markdown({"conveyor": "paper_lab", "groups": {}, "speed_changes": {
        k: c[k] for k in ("speed_factor", "speed_ramp_s", "speed_change_every_s")}})
    assert "Drive speed changes: to 0.5-1.2 x the steady speed over 1-2 s, every 15 s" in md
    for text, needle in (("speed_factor = [0.5, 3.0]", "'speed_factor': must be"),
                         ("speed_factor = [0.9, 0.5]", "'speed_factor': must be"),
                         ("speed_ramp_s = [0.0, 1.0]", "'speed_ramp_s': must be"),
                         ("speed_change_every_s = 2.0", "longer than the longest")):
        cfgp.write_text(f'conveyor = "paper_lab"\n{text}\n')
        with pytest.raises(ConfigError, match=needle):
            cp.load_config(cfgp)


def _alarm(time, typ, point=None, lo=None, hi=None, side="left"):
    return {"time": time, "type": typ, "side": side, "point": point, "point_low": lo,
            "point_high": hi}


def _hand_made(tmp_path, keys: str):
    """A paper_lab q = 3 campaign config with ``keys`` (TOML lines) over it, its results
    folder and every detector's empty alarm list, for summaries of hand-made results."""
    cfgp = tmp_path / "c.toml"
    cfgp.write_text('conveyor = "paper_lab"\nq = [3]\nmodel_error = [0.0]\n' + keys)
    return cp.load_config(cfgp), tmp_path / "out" / "results", {d: [] for d in cp.DETECTORS}


def test_summary_counts_false_alarms_location_and_sensor_confusions(tmp_path):
    """Hand-made results: every number of the summary is checked against a count by hand."""
    cfg, res, none = _hand_made(tmp_path, 'faults = ["breakage", "sensor-bias"]\n'
                                'runs_per_cell = 2\n')

    def fault(i, kind, point, alarms, armed=0.5):
        cp._atomic_json(res / f"f{i}.json", {
            "q": 3, "truth": {"kind": kind, "side": "left", "point": point, "onset": 2.0},
            "alarms": {**none, **alarms}, "armed_before_onset_s": armed})

    # breakage at 10: located (range 8-12) 2 points off; breakage at 50: range 30-60, not located
    fault(0, "breakage", 10, {"chainwatch": [_alarm(2.011, "breakage", 12, 8, 12)]})
    fault(1, "breakage", 50, {"chainwatch": [_alarm(2.031, "breakage", 40, 30, 60)],
                              "overload": [_alarm(1.5, "jam")]})  # before the onset: false
    # sensor bias: first a sensor alarm, later a chain alarm in the same run -> confusion
    fault(2, "sensor-bias", 5, {"chainwatch": [_alarm(2.07, "sensor", 5, 5, 5),
                                               _alarm(2.2, "stuck", 9, 8, 10)]})
    fault(3, "sensor-bias", 5, {"chainwatch": [_alarm(2.07, "sensor", 5, 5, 5),
                                               _alarm(2.6, "sensor", 9, 9, 9)]})  # a healthy one
    cp._atomic_json(res / "n0.json", {"q": 3, "nominal": True, "armed_s": 3598.0,
                                      "alarms": {**none, "trend": [_alarm(9.0, "jam")]}})
    s = cp.summarise(tmp_path / "out", cfg)
    g = s["groups"]["3"]
    assert g["nominal_hours"] == pytest.approx(3598.0 / 3600)
    hours = (3598.0 + 4 * 0.5) / 3600
    ours = g["detectors"]["chainwatch"]
    assert ours["false_alarms"] == 0 and ours["hours_monitored"] == pytest.approx(hours)
    assert ours["false_alarms_per_hour_ucb95"] == pytest.approx(-np.log(0.05) / hours, rel=1e-6)
    assert g["detectors"]["overload"]["false_alarms"] == 1
    assert g["detectors"]["overload"]["chain_false_alarms"] == 1
    assert g["detectors"]["trend"]["false_alarm_points"] == ["left:None"]
    assert g["detectors"]["trend"]["nominal_false_alarms"] == 1
    b = ours["by_type"]["breakage"]
    assert b["detection_rate"] == 1.0 and b["classification_accuracy"] == 1.0
    assert b["delay_median_s"] == pytest.approx(0.021)
    assert b["located"] == 1 and b["located_fraction"] == 0.5
    assert b["location_within_3"] == 1.0 and b["location_within_3_all"] == 0.5
    sb = ours["by_type"]["sensor-bias"]
    assert sb["detection_rate"] == 1.0 and sb["classification_accuracy"] == 1.0
    assert sb["reported_as_chain_fault"] == 1 and ours["sensor_runs_reported_as_chain"] == 1
    assert sb["other_sensor_alarmed"] == 1 and ours["sensor_runs_other_sensor_alarmed"] == 1
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| chainwatch | breakage | 2 | 100 % | 21.0 |" in md
    for p in ("delay_ecdf_q3.png", "confusion_location_q3.png", "detectors_q3.png"):
        assert (tmp_path / "out" / "plots" / p).is_file()
    # the tail check is printed also for a campaign of nominal runs only
    g["tail_check"] = [{"test": "energy", "level": "threshold", "expected": 0.02,
                        "observed": 0, "hours": 1.0}]
    for d in cp.DETECTORS:
        g["detectors"][d]["by_type"] = {}
    assert "| energy | threshold | 0.02 | 0 |" in cp.summary_markdown(s)
    # a setup's row names the tests whose tails its calibration's runs do not pin
    row = {"arm_time_s": 1.7, "settling_conveyor_estimate_s": 1.5,
           "calibration_nominal_h": 1.0, "extrapolated_mtbfa_h": 30.0,
           "energy_threshold": 10.0, "energy_max_nominal": 5.0, "channel_threshold": 20.0,
           "channel_max_nominal": 9.0, "threshold_at_nominal_max": False,
           **{f"{k}_{v}": None for k in ("jam", "breakage", "stuck")
              for v in ("threshold", "max_nominal")}}
    for failed, cell in ((["channel", "stuck"], "| channel, stuck |"), ([], "| none |"),
                         (None, "| 30 | - |")):
        g["setups"] = {"q3_me+0.00": {**row, "split_check_failed": failed}}
        md = cp.summary_markdown(s)
        assert md.splitlines()[[ln.startswith("| q3_me+0.00") for ln in
                                md.splitlines()].index(True)].endswith(cell), failed


@given(n=st.integers(10, 200).map(lambda k: 2 * k), q=st.integers(1, 40))
def test_layout_spreads_q_sensors_and_keeps_them_off_the_sprockets(n, q):
    q = min(q, n // 3)
    pts = cp.layout(n, q)
    assert len(pts) == q and pts == sorted(set(pts))
    assert all(1 <= p <= n for p in pts)
    assert 1 not in pts and n // 2 + 1 not in pts


def test_chain_fault_truth_moves_with_the_chain_to_the_alarms_onset():
    # paper_lab: 1.0 m/s over 0.152 m points, 6.6 points a second; a jam whose alarm dates
    # its onset 0.5 s late is compared with where the link then was (3.3 points on)
    from chainwatch.conveyor import load_conveyor

    conv = load_conveyor("paper_lab")
    geo = (conv.chain_speed_m_s, conv.loop_length_m / conv.n)
    assert geo[0] / geo[1] == pytest.approx(6.58, abs=0.05)
    t = {"kind": "jam", "side": "left", "point": 145, "onset": 2.0}
    assert cp._truth_point(t, {"time": 2.6, "onset": 2.5}, conv.n, geo) == 2  # wraps past 146
    assert cp._truth_point(t, {"time": 2.6, "onset": 2.0}, conv.n, geo) == 145
    assert cp._truth_point(t, {"time": 2.6}, conv.n, geo) == 3  # no onset: the alarm's time
    sensor = {**t, "kind": "sensor-bias"}
    assert cp._truth_point(sensor, {"time": 2.6, "onset": 2.5}, conv.n, geo) == 145
    rk = [{"truth": t, "alarms": {"chainwatch": [_alarm(2.6, "jam", 3, 1, 5) | {"onset": 2.5}]}}]
    m = cp._fault_metrics("jam", rk, "chainwatch", conv.n, 14, geo)
    assert m["location_error_median"] == 1 and m["range_covers_truth"] == 1.0
    # at the set point's speed: slowed to 40 % before the onset, 0.2 m (1.3 points) in 0.5 s;
    # back to full speed over 2.25-2.75 s as well: 0.4 x 0.25 + 0.7 x 0.5 + 0.25 = 0.7 m in
    # the 1 s to an onset at 3.0 s (4.6 points; 6.6 at the steady speed)
    slow = {**t, "speed_changes": [[1.0, 0.4, 0.5]]}
    assert cp._truth_point(slow, {"time": 2.6, "onset": 2.5}, conv.n, geo) == 146
    assert cp._truth_point({**t, "point": 10}, {"time": 3.0, "onset": 3.0}, conv.n, geo) == 17
    both = {**slow, "point": 10, "speed_changes": [[1.0, 0.4, 0.5], [2.25, 1.0, 0.5]]}
    assert cp._truth_point(both, {"time": 3.0, "onset": 3.0}, conv.n, geo) == 15
    assert cp._truth_point(both, {"time": 3.0, "onset": 1.0}, conv.n, geo) == 6  # 0.55 m back


def test_alarm_line_dates_a_chain_faults_point_at_its_onset():
    from chainwatch.detection.alarms import Alarm

    kw = {"side": "left", "point": 74, "point_low": 69, "point_high": 80, "severity": 2.0,
          "severity_unit": "factor", "confidence": 0.99,
          "statistic": {"name": "glr-jam", "value": 30.0, "threshold": 29.0}}
    line = Alarm(time=3.583, type="jam", onset=2.704, **kw).line()
    assert "JAM left chain at point 74 (69-80) at onset 2.704 s, stiffness x2.00" in line
    sensor = Alarm(time=3.583, type="sensor", onset=2.704, subtype="sensor-bias",
                   **{**kw, "point_low": 74, "point_high": 74}).line()
    assert "at onset" not in sensor  # a sensor stays where it is


def test_tail_check_counts_held_out_excursions_against_the_fit():
    # one setup, one test: an exponential tail of scale 2 above 10 at 1 excursion a second
    fit = {"threshold": 30.0, "drift": 0.5, "mode": "up", "target_mtbfa_s": 1e5,
           "nominal_s": 1e4, "tail_scale": 2.0, "excursions_per_s": 1.0, "base_level": 10.0,
           "max_nominal": 25.0}
    cals = {"q3_me+0.00": {"energy": fit, "channel": None, "jam": None}}
    maxima = [10.0 + 2.0 * k for k in range(12)]  # 10, 12, ..., 32
    noms = [{"setup": "q3_me+0.00", "tails": {"energy": {"seconds": 50.0, "maxima": maxima}}},
            {"setup": "q3_me+0.00", "tails": {"energy": {"seconds": 50.0, "maxima": []}}}]
    rows = {r["level"]: r for r in cp._tail_check(noms, cals, 3)}
    # 100 s at 1 / s above 10: 10 expected above 10 + 2 ln 10 = 14.6 (seen: 16..32, 9)
    assert rows["10 expected"]["expected"] == pytest.approx(10.0)
    assert rows["10 expected"]["observed"] == 9
    assert rows["1 expected"]["observed"] == sum(v >= 10 + 2 * np.log(100) for v in maxima)
    assert rows["threshold"]["expected"] == pytest.approx(100 * np.exp(-10.0))
    assert rows["threshold"]["observed"] == 2  # 30 and 32
    assert rows["threshold"]["hours"] == pytest.approx(100 / 3600)
    assert cp._tail_check(noms, cals, 15) == []  # no setup of that layout


def test_held_out_mtbfa_from_the_held_out_tail_alone():
    # held-out maxima 10 + exponential quantiles of scale 2, 200 in 100 s: rate 2 / s above
    # 10, so at a threshold of 30 one false alarm in 1 / (2 exp(-10)) s
    fit = {"threshold": 30.0, "drift": 0.5, "mode": "up", "target_mtbfa_s": 1e5,
           "nominal_s": 1e4, "tail_scale": 1.0, "excursions_per_s": 1.0, "base_level": 10.0,
           "max_nominal": 25.0}
    u = (np.arange(200) + 0.5) / 200
    maxima = (10.0 - 2.0 * np.log(1.0 - u)).tolist()
    noms = [{"setup": "q3_me+0.00", "tails": {"energy": {"seconds": 100.0, "maxima": maxima}}}]
    cals = {"q3_me+0.00": {"energy": fit, "channel": None, "jam": None}}
    got = cp._held_out_mtbfa(noms, cals, 3)["q3_me+0.00"]
    assert got == pytest.approx(1 / (2 * np.exp(-10.0)) / 3600, rel=0.15)
    # a heavier held-out tail gives a shorter time; too few excesses give none
    heavy = (10.0 + 2.0 * ((1.0 - u) ** -0.2 - 1.0) / 0.2).tolist()
    noms_h = [{"setup": "q3_me+0.00", "tails": {"energy": {"seconds": 100.0, "maxima": heavy}}}]
    assert cp._held_out_mtbfa(noms_h, cals, 3)["q3_me+0.00"] < got / 3
    few = [{"setup": "q3_me+0.00", "tails": {"energy": {"seconds": 100.0, "maxima": maxima[:5]}}}]
    assert cp._held_out_mtbfa(few, cals, 3) == {}


def test_pooled_held_out_mtbfa_lines_the_setups_up_at_their_thresholds():
    # two setups of one layout, bases 10 and 5, thresholds 30 and 15: excesses whose share of
    # (threshold - base) is exponential of scale 0.1 in both, 2 a second, so at either threshold
    # one false alarm in 1 / (2 exp(-10)) s; the second setup alone has too few excesses for
    # its own fit, pooled they give the rate
    base = {"drift": 0.5, "mode": "up", "target_mtbfa_s": 1e5, "nominal_s": 1e4,
            "tail_scale": 1.0, "excursions_per_s": 1.0, "max_nominal": 25.0}
    fa = {**base, "threshold": 30.0, "base_level": 10.0}
    fb = {**base, "threshold": 15.0, "base_level": 5.0}
    ua = -0.1 * np.log(1.0 - (np.arange(200) + 0.5) / 200)
    ub = -0.1 * np.log(1.0 - (np.arange(15) + 0.5) / 15)
    noms = [{"setup": "q3_me+0.00", "tails": {"energy": {"seconds": 100.0,
                                                          "maxima": (10 + 20 * ua).tolist()}}},
            {"setup": "q3_me+0.10", "tails": {"energy": {"seconds": 7.5,
                                                          "maxima": (5 + 10 * ub).tolist()}}}]
    cals = {"q3_me+0.00": {"energy": fa, "channel": None, "jam": None},
            "q3_me+0.10": {"energy": fb, "channel": None, "jam": None}}
    assert set(cp._held_out_mtbfa(noms, cals, 3)) == {"q3_me+0.00"}
    got = cp._held_out_mtbfa_pooled(noms, cals, 3)
    assert got == pytest.approx(1 / (2 * np.exp(-10.0)) / 3600, rel=0.2)
    # the second setup's excesses twice as far up (relative to its span): a heavier pooled
    # tail, a shorter time
    heavy = [noms[0], {"setup": "q3_me+0.10", "tails": {"energy": {
        "seconds": 7.5, "maxima": (5 + 20 * ub).tolist()}}}]
    assert cp._held_out_mtbfa_pooled(heavy, cals, 3) < got
    # a run without its record, or no setup of the layout: no estimate
    assert cp._held_out_mtbfa_pooled([*noms, {"setup": "q3_me+0.00", "tails": {}}], cals,
                                     3) is None
    assert cp._held_out_mtbfa_pooled(noms, cals, 15) is None


def test_a_varying_speed_without_a_set_point_is_flagged():
    from chainwatch.detection.calibration import unreferenced_speed_range

    t = np.arange(0.0, 10.0, 1e-3)
    w = np.where(t < 5.0, 2.0, 1.4) + 0.01 * np.sin(50 * t)
    rec = SimpleNamespace(drive={"speed_head": w}, speed_setpoint=None)
    lo, hi = unreferenced_speed_range(rec, 2.0, 1000)
    assert lo == pytest.approx(0.7, abs=0.01) and hi == pytest.approx(1.0, abs=0.01)
    assert unreferenced_speed_range(rec, 2.0, 6000) is not None  # steady, but not at 2.0
    assert unreferenced_speed_range(SimpleNamespace(drive={"speed_head": w},
                                                    speed_setpoint=w), 2.0, 1000) is None
    steady = SimpleNamespace(drive={"speed_head": 2.0 + 0.01 * np.sin(50 * t)},
                             speed_setpoint=None)
    assert unreferenced_speed_range(steady, 2.0, 1000) is None


def test_speeds_outside_the_calibrated_range_are_flagged():
    from chainwatch.detection.calibration import uncalibrated_speed_range

    sp = np.r_[np.full(2000, 2.0), np.full(3000, 1.2)]  # 100 % then 60 % of 2 rad/s
    rec = SimpleNamespace(speed_setpoint=sp)
    assert uncalibrated_speed_range(rec, {}, 2.0, 1000) == pytest.approx((0.6, 1.0))
    assert uncalibrated_speed_range(rec, {"speed_range": [0.5, 1.0]}, 2.0, 1000) is None
    assert uncalibrated_speed_range(rec, {"speed_range": [0.62, 1.0]}, 2.0, 1000) is None
    assert uncalibrated_speed_range(rec, {"speed_range": [0.7, 1.0]}, 2.0, 1000) is not None
    assert uncalibrated_speed_range(rec, {}, 2.0, 2500) == pytest.approx((0.6, 0.6))
    assert uncalibrated_speed_range(SimpleNamespace(speed_setpoint=None), {}, 2.0, 0) is None


def test_calibration_runs_change_speed_when_asked(tmp_path):
    from chainwatch.detection.training import nominal_recordings

    conv = load_conveyor("paper_lab")
    w0 = conv.spec.drives.head.speed_rad_s
    recs = list(nominal_recordings(conv, {"left": [10], "right": [10]}, 2, 2.2,
                                   speed_changes=lambda i: ((1.2, 0.5 + 0.2 * i, 0.5),)))
    assert [r.speed_setpoint[-1] / w0 for r in recs] == [pytest.approx(0.5), pytest.approx(0.7)]
    assert recs[1].true_drive["speed_head"][-100:].mean() / w0 == pytest.approx(0.7, abs=0.02)
    cfgp = tmp_path / "c.toml"
    cfgp.write_text('conveyor = "paper_lab"\ncalibration_speed_changes = 1\n')
    with pytest.raises(ConfigError, match="'calibration_speed_changes': Input should be a valid "
                                          "boolean"):
        cp.load_config(cfgp)


def test_detector_settings_of_a_campaign_are_validated(tmp_path):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text('conveyor = "paper_lab"\n[detector_settings]\ndrive_ar_order = 4\n')
    assert cp._settings(cp.load_config(cfgp)).drive_ar_order == 4
    cfgp.write_text('conveyor = "paper_lab"\n')
    assert cp._settings(cp.load_config(cfgp)).drive_ar_order == 0
    for body, msg in (("drive_ar_order = -1", "drive_ar_order: must be an integer"),
                      ("drive_ar_orders = 4", "unknown setting 'drive_ar_orders'"),
                      ("arm_time_s = 3.0", "unknown setting 'arm_time_s'")):
        cfgp.write_text(f'conveyor = "paper_lab"\n[detector_settings]\n{body}\n')
        with pytest.raises(ConfigError, match=msg):
            cp.load_config(cfgp)


def test_slack_record_reads_the_armed_ground_truth():
    t = np.arange(0.0, 10.0, 0.01)  # 1000 samples at 10 ms
    low = np.full(t.size, 50e3)
    low[100:150] = 0.0  # 0.5 s slack during the start-up: not counted
    low[600:612] = 400.0  # 12 samples below 1 kN after arming at 2 s
    low[700] = 999.0
    r = cp._slack_record(t, low, 2.0, 1000.0)
    assert r["slack"] and r["slack_s"] == pytest.approx(0.13)
    assert r["lowest_n"] == 400.0
    taut = cp._slack_record(t, np.maximum(low, 1000.0), 2.0, 1000.0)
    assert not taut["slack"] and taut["slack_s"] == 0.0 and taut["lowest_n"] == 1000.0
    rec = SimpleNamespace(true_tension={"left": np.array([[5.0, 3.0], [2.0, 9.0]]),
                                        "right": np.array([[4.0, 8.0], [7.0, 1.0]])},
                          true_tensions=lambda s: rec.true_tension[s])
    assert cp._lowest_true_tension(rec).tolist() == [3.0, 1.0]


def test_false_alarms_are_counted_apart_in_taut_and_slack_runs(tmp_path):
    cfg, res, none = _hand_made(tmp_path, 'faults = ["breakage"]\nruns_per_cell = 0\n'
                                'slack_n = 2000.0\n')

    def nominal(i, truth, alarms):
        cp._atomic_json(res / f"n{i}.json", {"q": 3, "nominal": True, "armed_s": 900.0,
                                             "alarms": {**none, **alarms},
                                             **({} if truth is None else
                                                {"truth_tension": truth})})

    slack = {"lowest_n": 0.0, "slack_s": 3.0, "slack": True}
    taut = {"lowest_n": 30e3, "slack_s": 0.0, "slack": False}
    flagged = {**_alarm(19.0, "stuck", 5), "extra": {"low_tension": {"min_n": 900.0}}}
    nominal(0, slack, {"chainwatch": [_alarm(9.0, "jam", 4), flagged]})
    nominal(1, taut, {"trend": [_alarm(9.0, "jam")]})
    nominal(2, taut, {})
    nominal(3, None, {"chainwatch": [_alarm(3.0, "breakage", 7)]})  # made before truth
    # a breakage whose first alarm after its onset came after low tension (flagged)
    cp._atomic_json(res / "f0.json", {
        "q": 3, "truth": {"kind": "breakage", "side": "left", "point": 9, "onset": 2.0},
        "armed_before_onset_s": 0.0,
        "alarms": {**none, "chainwatch": [{**_alarm(2.01, "breakage", 9, 8, 10),
                                           "extra": {"low_tension": {"min_n": 0.0}}}]}})
    sdir = tmp_path / "out" / "setups" / "q3_me+0.00"
    sdir.mkdir(parents=True)
    cp._atomic_json(sdir / "truth.json", {"calibration_runs": [slack, taut, taut]})
    g = cp.summarise(tmp_path / "out", cfg)["groups"]["3"]
    assert g["chain_state"]["taut"] == {"runs": 2, "hours": 0.5}
    assert g["chain_state"]["slack"]["runs"] == 1 and g["chain_state"]["unknown"]["runs"] == 1
    assert g["chain_state_calibration"] == {"runs": 3, "slack_runs": 1, "lowest_n": 0.0}
    ours = g["detectors"]["chainwatch"]["by_chain_state"]
    assert ours["slack"] == {"false_alarms": 2, "runs_with_false_alarms": 1}
    assert ours["taut"] == {"false_alarms": 0, "runs_with_false_alarms": 0}
    assert ours["unknown"]["false_alarms"] == 1
    assert g["detectors"]["trend"]["by_chain_state"]["taut"]["false_alarms"] == 1
    md = (tmp_path / "out" / "summary.md").read_text()
    assert ("1 of 3 go slack (a true tension below 2 kN after arming" in md
            and "2 stay taut (0.500 h); 1 runs made before" in md)
    assert "Calibration runs: 1 of 3 go slack (lowest true tension 0.0 kN)" in md
    ucb = -np.log(0.05) / 0.5
    assert f"| chainwatch | 0 (0) | {ucb:.2f} | 2 (1) |" in md
    assert f"| trend | 1 (1) | {cp.poisson_upper(1) / 0.5:.2f} | 0 (0) |" in md
    assert ("Our detector flags 1 of its 3 false alarms and 1 of its 1 detected faults' first"
            in md)
