"""Arming after the start-up transient, onset checks and resuming of the evaluation campaign."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chainwatch.conveyor import load_conveyor
from chainwatch.detection import campaign as cp
from chainwatch.detection.calibration import measure_arming, settling_estimate_s
from chainwatch.detection.detector import DetectorSettings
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
        measure_arming(det, _runs(50.0, 8.0, seed=6, duration=14.0))


def test_conveyor_settling_estimate_grows_with_the_loop():
    # 5 % damping of the slowest mode: 1 / (zeta omega_1) is 2 s for the 602 m loop
    lab, field = (settling_estimate_s(load_conveyor(c)) for c in ("paper_lab", "field_300m"))
    assert lab < 1.5
    assert 6.0 < field < 8.0


def test_arming_on_field_300m_is_after_the_startup_transient():
    """The measured arming time of the 602 m loop is after its start-up oscillation (true
    tension at mid-face) has decayed into the band of steady running."""
    from chainwatch.detection.calibration import nominal_recordings
    from chainwatch.detection.detector import Detector

    conv = load_conveyor("field_300m")
    pts = cp.layout(conv.n, 3)
    det = Detector(conv, {"left": pts, "right": pts}, 1e-3)
    recs = list(nominal_recordings(conv, det.sensors, 2, 24.0, seed=11,
                                   coal_kg_per_m=(500.0, 801.0), swing_period_s=100.0))
    arm = measure_arming(det, [(r.time, det.whitened_stack(r)) for r in recs])
    assert arm["arm_time_s"] > det.arm_floor_s + 1.0
    mid = conv.n // 2
    for r in recs:
        x = r.true_tension["left"][:, mid - 1]
        m = np.convolve(x, np.ones(1000) / 1000, mode="valid")  # 1 s means
        t = r.time[999:]
        steady = m[t >= 12.0]
        lo, hi = steady.min(), steady.max()
        band = hi - lo
        after = m[t >= arm["arm_time_s"]]
        assert after.max() <= hi + band and after.min() >= lo - band
        # ... while the start-up swing before it is well outside that band
        before = m[(t > 1.0) & (t < arm["arm_time_s"])]
        assert before.max() - before.min() > 3 * band


def test_config_with_onsets_before_arming_is_refused(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('conveyor = "field_300m"\nonset_s = [1.2, 1.5]\n')
    with pytest.raises(ConfigError, match=r"onset_s: onsets from 1.2 s are before"):
        cp.load_config(cfg)
    cfg.write_text('conveyor = "field_300m"\nonset_s = [3.0, 4.0]\n')
    c = cp.load_config(cfg)
    with pytest.raises(ConfigError, match=r"before setup q15_me\+0.00's measured arming at 5.20"):
        cp.check_onsets(c, "q15_me+0.00", 5.2)
    cfg.write_text('conveyor = "field_300m"\nonset_s = [3.0, 4.0]\nonset_after_arm_s = [0, 1]\n')
    with pytest.raises(ConfigError, match="not both"):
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
    a = {"point": 10, "point_low": 8, "point_high": 14}
    assert cp.is_located(a, 7) and not cp.is_located(a, 6)
    assert not cp.is_located({"point": None, "point_low": None, "point_high": None}, 7)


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

    def nominal_task(cfg, q, me, sdir, tid, index, out_path):
        return fault_task(cfg, q, me, sdir, tid, "nominal", index, out_path)

    monkeypatch.setattr(cp, "setup_task", setup_task)
    monkeypatch.setattr(cp, "fault_task", fault_task)
    monkeypatch.setattr(cp, "nominal_task", nominal_task)
    monkeypatch.setattr(cp, "summarise", lambda out, cfg: {"groups": {}})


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
