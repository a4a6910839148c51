"""Detection on conveyors other than the shipped presets: the simulation-based start (``detect``
without ``--calibration``) on any valid description, its plan and cache, and the arming
measured on the nominal recordings (not the conveyor model's settling estimate), also on the
oracle plant (``../shared/plants/oracle``, a simulator chainwatch did not write)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from chainwatch.cli import cli
from chainwatch.conveyor import load_conveyor
from chainwatch.detection import default_calibration as dc
from chainwatch.detection.calibration import (
    ARM_WINDOW_S,
    calibrate,
    measure_arming,
    settling_estimate_s,
)
from chainwatch.detection.detector import Detector
from chainwatch.detection.model_bank import model_settings
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.training import bank_step_within, build_bank, training_cost_body_s
from chainwatch.errors import ConfigError
from chainwatch.prototype import simulate
from chainwatch.recording import Recording, read_recording, write_recording

HERE = Path(__file__).parent
PLANTS = HERE / "plants"
TINY = PLANTS / "tiny_loop.toml"  # 16 elements of 2.736 m, one chain
SHORT = PLANTS / "tiny_short_elements.toml"  # 24 elements of 0.3 m, one chain
DATASHEET = PLANTS / "oracle_datasheet.toml"  # 146 elements, 399.5 m, one chain


def _oracle_dir() -> Path:
    """$CHAINWATCH_ORACLE, else ``shared/plants/oracle`` beside the checkout, else under /work."""
    if "CHAINWATCH_ORACLE" in os.environ:
        return Path(os.environ["CHAINWATCH_ORACLE"])
    for base in (HERE.resolve().parents[1], Path("/work")):
        if (base / "shared" / "plants" / "oracle" / "record.py").is_file():
            return base / "shared" / "plants" / "oracle"
    return HERE.resolve().parents[1] / "shared" / "plants" / "oracle"


ORACLE = _oracle_dir()
#: the oracle's scatter seeds: calibration 301-303, held out 311-313 (never tuned on either)
CAL_SCATTER = (301, 302, 303)
HELD_SCATTER = (311, 312, 313)

needs_oracle = pytest.mark.skipif(
    not (ORACLE / "record.py").is_file(),
    reason=f"the oracle plant is not at {ORACLE} (set CHAINWATCH_ORACLE to its folder)")


def _fake_detector(conveyor, **settings):
    conv = load_conveyor(conveyor)
    st = DetectorSettings(**settings)
    return SimpleNamespace(dt=1e-3, settings=st, conveyor=conv,
                           arm_floor_s=conv.startup_ramp_s + st.arm_delay_s)


def _runs(late_s: list[float], seed: int, duration: float = 20.0, channels: int = 4):
    """White unit innovations with a start-up excess (x30 energy) up to ``late_s`` per run."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1e-3)
    out = []
    for late in late_s:
        w = rng.standard_normal((t.size, channels))
        w[t < late] *= np.sqrt(30.0)
        out.append((t, w))
    return out


# ------------------------------------------------------------------ arming on the data
def test_arming_follows_the_measurement_not_the_model_estimate():
    # the oracle datasheet's model estimate (ramp + 3 slowest-mode time constants) is 25.7 s;
    # runs whose transient ends at 3-4 s arm at the latest measured settling + the spacing of
    # the settling instants, never waiting for the model
    det = _fake_detector(DATASHEET)
    assert settling_estimate_s(det.conveyor) > 25.0
    arm = measure_arming(det, _runs([3.0, 3.5, 4.0], seed=1))
    assert arm["source"] == "measured" and arm["runs_with_excess"] == 3
    s = sorted(arm["settled_s"])
    # each run's settling is the end of its last 2 s window above the envelope: within a
    # window after its transient ends
    for got, late in zip(s, (3.0, 3.5, 4.0), strict=True):
        assert late <= got <= late + ARM_WINDOW_S + 0.25
    assert arm["margin_s"] == pytest.approx(max((s[-1] - s[0]) / 2, 0.25))
    assert arm["arm_time_s"] == pytest.approx(s[-1] + arm["margin_s"])
    assert arm["arm_time_s"] < 8.0 < arm["conveyor_estimate_s"]


def test_arming_margin_one_run_and_runs_without_excess():
    det = _fake_detector(TINY)
    one = measure_arming(det, _runs([4.0], seed=2))
    assert one["margin_s"] == pytest.approx(ARM_WINDOW_S)  # no spread seen: one window
    assert one["arm_time_s"] == pytest.approx(one["measured_s"] + ARM_WINDOW_S)
    calm = measure_arming(det, _runs([0.0, 0.0], seed=3))  # never above the envelope
    assert calm["runs_with_excess"] == 0 and calm["margin_s"] == 0.0
    assert calm["arm_time_s"] == pytest.approx(det.arm_floor_s)


def test_model_estimate_is_a_fallback_or_an_opt_in_floor():
    det = _fake_detector(DATASHEET)
    t = np.arange(0.0, 20.0, 1e-3)
    flat = [(t, np.zeros((t.size, 3)))] * 2  # no signal: nothing to measure against
    arm = measure_arming(det, flat)
    assert arm["source"] == "conveyor estimate" and arm["measured_s"] is None
    assert arm["arm_time_s"] == pytest.approx(settling_estimate_s(det.conveyor))
    floor = _fake_detector(TINY, arm_time_constants=3.0)
    got = measure_arming(floor, _runs([0.0, 0.0], seed=4))
    assert got["arm_time_s"] == pytest.approx(max(floor.arm_floor_s,
                                                  settling_estimate_s(floor.conveyor)))
    with pytest.raises(ConfigError, match="arm_time_constants"):
        DetectorSettings(arm_time_constants=-1.0)


@pytest.fixture(scope="module")
def tiny_nominal():
    conv = load_conveyor(TINY)
    sensors = {"left": [3, 8, 12]}
    return conv, sensors, [simulate(conv, 12.0, 1000.0, 40 + i, sensors=sensors)
                           for i in range(2)]


def test_given_arming_time_is_used_and_the_measurement_kept(tiny_nominal):
    conv, sensors, recs = tiny_nominal
    det = Detector(conv, sensors, 1e-3, settings=DetectorSettings(arm_time_s=4.5))
    cal = calibrate(det, recs)
    assert det.arm_time_s == 4.5 and cal.settings["arm_time_s"] == 4.5
    assert cal.arming["given_s"] == 4.5
    assert cal.arming["measured_arm_time_s"] < 4.5  # the tiny loop settles within ~2 s
    det_early = Detector(conv, sensors, 1e-3, settings=DetectorSettings(arm_time_s=1.0))
    with pytest.raises(ConfigError, match="before the end of the start-up ramp"):
        calibrate(det_early, recs)


def test_calibrate_cli_takes_the_arming_time(tmp_path, tiny_nominal):
    _, _, recs = tiny_nominal
    paths = []
    for i, r in enumerate(recs):
        paths.append(str(tmp_path / f"n{i}.parquet"))
        write_recording(r, paths[-1])
    out = tmp_path / "cal.json"
    r = CliRunner().invoke(cli, ["calibrate", str(TINY), *paths, "--out", str(out),
                                 "--setting", "arm_time_s=3.25"])
    assert r.exit_code == 0, r.output
    assert "armed at 3.25 s after start-up (given by settings.arm_time_s" in r.output
    assert json.loads(out.read_text())["settings"]["arm_time_s"] == 3.25


# ------------------------------------------------------------------ the plan and the bank budget
def test_default_plan_follows_the_settling_estimate():
    for name in (DATASHEET, TINY, SHORT, "paper_lab", "field_300m"):
        conv = load_conveyor(name)
        plan = dc.default_plan(conv)
        need = 2 * (settling_estimate_s(conv) + 2 * ARM_WINDOW_S)
        # the model's settling (late: it ignores the drives' damping) lies in the first half
        assert plan.run_s >= min(dc.MAX_RUN_S, need) and plan.run_s >= dc.MIN_RUN_S
        assert plan.run_s <= max(dc.MIN_RUN_S, need + 1)
    assert dc.default_plan(load_conveyor(DATASHEET)).run_s == 60.0
    assert dc.default_plan(load_conveyor("paper_lab")).run_s == 20.0  # as before


def test_bank_step_keeps_the_training_within_its_budget():
    for name, arm in ((DATASHEET, 3.4), ("paper_lab", 1.7), ("field_300m", 8.0)):
        conv = load_conveyor(name)
        sensors = {"left": [19, 68, 117], "right": [19, 68, 117]} if conv.spec.num_chains == 2 \
            else {"left": [19, 68, 117]}
        budget = dc.TRAINING_BUDGET_BODY_S
        step = bank_step_within(conv, sensors, 1000.0, arm, budget, least=3)
        costs = [training_cost_body_s(conv, sensors, 1000.0, arm, s) for s in (3, step, step + 1)]
        assert costs[1] <= budget or step == conv.n // 2
        assert step == 3 or training_cost_body_s(conv, sensors, 1000.0, arm, step - 1) > budget
        assert costs[0] >= costs[1] >= costs[2]
    assert bank_step_within(load_conveyor("paper_lab"), {"left": [19], "right": [19]}, 1000.0,
                            1.7, dc.TRAINING_BUDGET_BODY_S) == 3  # paper_lab's bank as before


def test_bank_is_the_same_on_one_or_two_threads(tiny_nominal):
    conv, sensors, recs = tiny_nominal
    det = Detector(conv, sensors, 1e-3)
    calibrate(det, recs)
    b1 = build_bank(det, step=5, workers=1)
    b2 = build_bank(det, step=5, workers=2)
    assert np.array_equal(b1.signatures, b2.signatures)
    assert list(b1.kind) == list(b2.kind) and list(b1.point) == list(b2.point)


# ------------------------------------------------------------------ detect without --calibration
def _env(tmp_path: Path) -> dict[str, str]:
    return {dc.CACHE_ENV: str(tmp_path / "cache")}


@pytest.mark.parametrize("conveyor", [TINY, SHORT], ids=["tiny_loop", "short_elements"])
def test_detect_without_calibration_on_any_description(tmp_path, conveyor):
    """The simulation-based start on a 16-element loop and on a loop of 0.3 m elements: says
    what it is on stderr, no false alarm on a nominal run, the breakage found after its onset
    and placed within +-3 points; cached (the second call reads it, same alarms); a recording
    that ends within the baselines' reference after arming does not fail."""
    conv = load_conveyor(conveyor)
    n = conv.n
    pts = list(conv.spec.sensors.left)
    env = _env(tmp_path)
    nominal = simulate(conv, 8.0, 1000.0, 7, sensors={"left": pts})
    point = n // 4
    broken = simulate(conv, 8.0, 1000.0, 8, sensors={"left": pts},
                      faults=[f"breakage:left:{point}@5.01"])
    write_recording(nominal, tmp_path / "nom.parquet")
    write_recording(broken, tmp_path / "brk.parquet")
    runner = CliRunner()
    r = runner.invoke(cli, ["detect", str(conveyor), str(tmp_path / "nom.parquet"),
                            "--out", str(tmp_path / "a.jsonl")], env=env)
    assert r.exit_code == 0, (r.output, r.exception)
    assert "simulation-based start, not a deployment calibration" in r.stderr
    assert "chainwatch calibrate CONVEYOR nominal*.parquet" in r.stderr
    assert "no fault detected by chainwatch" in r.stdout
    cached = list((tmp_path / "cache" / "default-calibrations").glob("*.json"))
    assert len(cached) == 1 and not list(cached[0].parent.glob(".*tmp"))
    r2 = runner.invoke(cli, ["detect", str(conveyor), str(tmp_path / "brk.parquet"),
                             "--out", str(tmp_path / "b.jsonl"), "--no-baselines"], env=env)
    assert r2.exit_code == 0, (r2.output, r2.exception)
    assert "read from the cache" in r2.stderr
    alarms = [json.loads(x) for x in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert alarms and alarms[0]["type"] == "breakage", alarms
    assert 5.01 < alarms[0]["time"] < 5.2
    d = abs(alarms[0]["point"] - point)
    assert min(d, n - d) <= 3, alarms[0]
    # a recording that ends 0.1 s after the detector arms (inside the trend reference)
    arm = json.loads(cached[0].read_text())["settings"]["arm_time_s"]
    m = int(np.count_nonzero(nominal.time <= arm + 0.1))
    cut = Recording.from_columns({k: v[:m] for k, v in nominal.columns().items()},
                                 nominal.full_metadata())
    write_recording(cut, tmp_path / "short.parquet")
    r3 = runner.invoke(cli, ["detect", str(conveyor), str(tmp_path / "short.parquet"),
                             "--out", str(tmp_path / "c.jsonl")], env=env)
    assert r3.exit_code == 0, (r3.output, r3.exception)
    assert "no fault detected by chainwatch" in r3.stdout


def test_a_damaged_cache_entry_is_recomputed(tmp_path, monkeypatch):
    conv = load_conveyor(TINY)
    sensors = {"left": [3, 8, 12]}
    monkeypatch.setenv(dc.CACHE_ENV, str(tmp_path / "cache"))
    notes: list[str] = []
    det = dc.default_detector(conv, sensors, 1e-3, note=notes.append, progress=False)
    path = next((tmp_path / "cache" / "default-calibrations").glob("*.json"))
    assert any("not a deployment calibration" in x for x in notes)
    first = json.loads(path.read_text())
    text = path.read_text().replace('"energy"', '"energy_"', 1)
    path.write_text(text)
    notes.clear()
    again = dc.default_detector(conv, sensors, 1e-3, note=notes.append, progress=False)
    assert any("is not usable" in x for x in notes), notes
    assert json.loads(path.read_text()) == first  # recomputed, the same (deterministic)
    assert again.arm_time_s == det.arm_time_s
    # the key: another layout, rate, setting or description is another entry
    plan = dc.default_plan(conv)
    # a single chain: the model bank's settings (model_settings) are the start's
    key = dc.cache_key(conv, sensors, 1e-3, DetectorSettings(**model_settings(conv, sensors)),
                       plan)
    assert key == first["extra"]["default_calibration_key"]
    other = load_conveyor(SHORT)
    assert len({key, dc.cache_key(conv, {"left": [3, 12]}, 1e-3, DetectorSettings(), plan),
                dc.cache_key(conv, sensors, 5e-4, DetectorSettings(), plan),
                dc.cache_key(conv, sensors, 1e-3, DetectorSettings(channel_drift=1.5), plan),
                dc.cache_key(other, sensors, 1e-3, DetectorSettings(), plan)}) == 5


# ------------------------------------------------------------------ the oracle plant
def _record(out: Path, *args: str) -> Path:
    subprocess.run([sys.executable, str(ORACLE / "record.py"), "--out", str(out), *args],
                   check=True, capture_output=True, timeout=900)
    return out


@needs_oracle
def test_oracle_arms_on_its_measured_settling(tmp_path):
    """Three 12 s nominal runs of the oracle plant (scatter seeds 301-303), described from
    its datasheet: the detector arms within 5 s of the end of the start-up ramp, on the
    measured settling (the model estimate, 25.7 s, would not even fit in the runs)."""
    conv = load_conveyor(DATASHEET)
    recs = [read_recording(_record(tmp_path / f"n{s}.parquet", "--duration", "12", "--seed",
                                   str(s - 300), "--scatter", str(s), "--sensors", "19,68,117"))
            for s in CAL_SCATTER]
    det = Detector(conv, {"left": [19, 68, 117]}, 1e-3)
    cal = calibrate(det, recs)
    a = cal.arming
    assert a["conveyor_estimate_s"] > 25.0
    assert det.arm_time_s <= conv.startup_ramp_s + 5.0
    drive = a["drive"]
    assert det.arm_time_s == pytest.approx(max(a["tension_arm_time_s"], drive["arm_time_s"]))
    assert drive["arm_time_s"] >= drive["measured_s"] + drive["margin_s"] - 1e-9
