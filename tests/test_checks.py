"""Edge checks (chainwatch.checks): conveyors, recordings against their description, sampling,
channel units and plausibility, simulation limits; and the CLI verbs that call them."""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from chainwatch.checks import (
    check_channels,
    check_recording_conveyor,
    check_running_tension,
    check_sampling,
    check_simulation,
    check_size,
    screen_recording,
    steady_running_tension,
    steady_running_torques,
)
from chainwatch.cli import cli
from chainwatch.conveyor import MAX_ELEMENTS, Conveyor, load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.prototype import simulate
from chainwatch.prototype.faults import parse_fault
from chainwatch.recording import Recording, read_recording, write_recording

RUN = 1.5  # s of the prototype runs below


@pytest.fixture(scope="module")
def lab() -> Conveyor:
    return load_conveyor("paper_lab")


@pytest.fixture(scope="module")
def field() -> Conveyor:
    return load_conveyor("field_300m")


def steady_recording(conv: Conveyor, rows: int = 300, rate: float = 1000.0, *,
                     meta: bool = True, noise: float = 0.0, seed: int = 0) -> Recording:
    """A recording of ``conv`` running steadily at its drive speed, from the linear model."""
    rng = np.random.default_rng(seed)
    t = np.arange(rows) / rate
    tension = steady_running_tension(conv)
    u = steady_running_torques(conv)
    w0 = conv.spec.drives.head.speed_rad_s
    sides = ["left", "right"][: conv.spec.num_chains]
    pts = {"left": list(conv.spec.sensors.left), "right": list(conv.spec.sensors.right)}
    measured = {s: np.tile(tension[[p - 1 for p in pts[s]]], (rows, 1))
                + noise * rng.standard_normal((rows, len(pts[s]))) for s in ("left", "right")}
    metadata = {"rate_hz": rate, "conveyor_name": conv.name,
                "conveyor": conv.spec.model_dump(mode="json")} if meta else {}
    return Recording(
        time=t,
        drive={"torque_head": np.full(rows, u[0]), "torque_tail": np.full(rows, u[1]),
               "speed_head": np.full(rows, w0), "speed_tail": np.full(rows, w0)},
        sensor_points=pts, measured_tension=measured,
        true_tension={s: np.tile(tension, (rows, 1)) for s in sides},
        metadata=metadata,
    )


def with_(rec: Recording, **changes) -> Recording:
    """A copy of ``rec`` with fields replaced (arrays copied)."""
    fields = {"time": rec.time.copy(), "drive": {k: v.copy() for k, v in rec.drive.items()},
              "sensor_points": {s: list(p) for s, p in rec.sensor_points.items()},
              "measured_tension": {s: v.copy() for s, v in rec.measured_tension.items()},
              "true_tension": {s: v.copy() for s, v in rec.true_tension.items()},
              "metadata": json.loads(json.dumps(rec.metadata))}
    fields.update(changes)
    return Recording(**fields)


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def one_line_error(res, needle: str) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    assert needle in lines[0], lines[0]
    return lines[0]


def preset_text(name: str = "paper_lab") -> str:
    return (resources.files("chainwatch.presets") / f"{name}.toml").read_text()


def low_pretension_toml(tmp_path, pretension: float) -> str:
    path = tmp_path / "slack.toml"
    path.write_text(preset_text().replace("pretension_n = 30000.0",
                                          f"pretension_n = {pretension}"))
    assert load_conveyor(path).spec.tension.pretension_n == pretension
    return str(path)


# ----------------------------------------------------------------- conveyor files
def test_binary_conveyor_is_one_line_error(tmp_path):
    path = tmp_path / "garbage.toml"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match=r"not a UTF-8 text file \(byte 0x80 at offset 128\)"):
        load_conveyor(path)
    one_line_error(run("info", path), "not a UTF-8 text file")


@pytest.mark.parametrize("n", [2000, 100_000])
def test_n_elements_capped(lab, n):
    with pytest.raises(ConfigError, match=rf"n_elements.*at most {MAX_ELEMENTS}.*n\^3"):
        lab.replace(n_elements=n)


def test_n_elements_cap_in_info(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(preset_text().replace("n_elements = 146", "n_elements = 2000"))
    one_line_error(run("info", path), f"n_elements': at most {MAX_ELEMENTS}")


def test_presets_carry_their_running_tension(lab, field):
    check_running_tension(lab)
    check_running_tension(field)


@pytest.mark.parametrize(("pretension", "lowest"), [(0.0, "-1.5 kN"), (1000.0, "-0.502 kN")])
def test_low_pretension_refused(lab, pretension, lowest):
    conv = lab.replace(tension={"pretension_n": pretension})
    with pytest.raises(ConfigError) as exc:
        check_running_tension(conv)
    msg = str(exc.value)
    assert f"tension.pretension_n = {pretension:g} N" in msg
    assert f"steady running tension at {lowest} at contact point 74" in msg
    assert "raise tension.pretension_n above 1.5 kN" in msg


def test_info_warns_on_low_pretension(tmp_path):
    path = low_pretension_toml(tmp_path, 0.0)
    res = run("info", path)
    assert res.exit_code == 0, res.output
    warn = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and "tension.pretension_n = 0 N" in warn[0]
    assert "no safety factor" in res.stdout and "safety factor 1" not in res.stdout
    res = run("info", path, "--json")
    rep = json.loads(res.stdout)
    assert rep["safety_factor"] is None and "tension.pretension_n" in rep["warnings"][0]


def test_estimate_and_simulate_refuse_low_pretension(tmp_path, lab):
    path = low_pretension_toml(tmp_path, 1000.0)
    rec_path = write_recording(steady_recording(lab, meta=False), tmp_path / "r.parquet")
    one_line_error(run("estimate", path, rec_path, "--out", tmp_path / "e.parquet"),
                   "tension.pretension_n = 1000 N")
    assert not (tmp_path / "e.parquet").exists()
    one_line_error(run("simulate", path, "--duration", "0.1", "--out", tmp_path / "s.parquet"),
                   "tension.pretension_n = 1000 N")
    one_line_error(run("detect", path, rec_path, "--out", tmp_path / "a.jsonl"),
                   "tension.pretension_n = 1000 N")


# ----------------------------------------------------------------- recording vs conveyor
def test_recording_of_the_same_conveyor_passes(lab, field):
    assert check_recording_conveyor(steady_recording(lab), lab) == []
    assert check_recording_conveyor(steady_recording(lab, meta=False), lab) == []
    renamed = lab.replace(name="my_lab", description="copied", sources={})
    assert check_recording_conveyor(steady_recording(lab), renamed) == []


def test_other_description_refused_or_allowed(lab, field):
    rec = steady_recording(lab)
    rec.metadata.update(conveyor=field.spec.model_dump(mode="json"), conveyor_name=field.name)
    with pytest.raises(ConfigError) as exc:
        check_recording_conveyor(rec, lab, name="recording 'run.parquet'")
    msg = str(exc.value)
    assert "recording 'run.parquet' was made on conveyor 'field_300m'" in msg
    assert "CONVEYOR 'paper_lab'" in msg
    assert "geometry.loop_length_m 602 vs 22.19" in msg
    assert "--allow-other-conveyor" in msg and "more" in msg
    warned = check_recording_conveyor(rec, lab, allow_other=True)
    assert len(warned) == 1 and "geometry.loop_length_m 602 vs 22.19" in warned[0]


def test_allow_other_conveyor_flag_on_csv(tmp_path, lab):
    rec = steady_recording(lab, rows=400, noise=300.0)
    rec.metadata["conveyor"]["friction"]["chain_trough"] = 0.36
    path = write_recording(rec, tmp_path / "r.csv")  # the description goes to the sidecar
    out = tmp_path / "e.parquet"
    one_line_error(run("estimate", "paper_lab", path, "--out", out),
                   "friction.chain_trough 0.36 vs 0.35; recording vs CONVEYOR")
    assert not out.exists()
    res = run("estimate", "paper_lab", path, "--out", out, "--allow-other-conveyor")
    assert res.exit_code == 0, res.output
    warn = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and "friction.chain_trough 0.36 vs 0.35" in warn[0]
    assert "--allow-other-conveyor" in warn[0] and out.is_file()


def test_calibrate_refuses_mixed_rates(tmp_path, lab):
    a = write_recording(steady_recording(lab, rows=300, rate=1000.0), tmp_path / "a.parquet")
    b = write_recording(steady_recording(lab, rows=300, rate=500.0), tmp_path / "b.parquet")
    one_line_error(run("calibrate", "paper_lab", a, b, "--out", tmp_path / "c.json"),
                   f"recording '{b}': sampled at 500 Hz, recording '{a}' at 1000 Hz")
    assert not (tmp_path / "c.json").exists()


def test_other_n_or_chains_always_refused(lab):
    small = lab.replace(n_elements=20, sensors={"left": [5], "right": []})
    with pytest.raises(ConfigError, match=r"n = 20 contact points per chain, CONVEYOR "
                                          r"'paper_lab' has n = 146"):
        check_recording_conveyor(steady_recording(small, meta=False), lab, allow_other=True)
    single = lab.replace(num_chains=1)
    with pytest.raises(ConfigError, match=r"has 1 chain\(s\), CONVEYOR 'paper_lab' has 2"):
        check_recording_conveyor(steady_recording(single, meta=False), lab, allow_other=True)


def test_name_only_metadata_warns(lab):
    rec = steady_recording(lab, meta=False)
    rec.metadata["conveyor_name"] = "face_7"
    warned = check_recording_conveyor(rec, lab)
    assert len(warned) == 1 and "'face_7'" in warned[0] and "'paper_lab'" in warned[0]


def test_readme_pair_refused_at_once(tmp_path, field_run):
    path = write_recording(field_run, tmp_path / "run.parquet")
    res = run("detect", "paper_lab", path, "--out", tmp_path / "alarms.jsonl")
    one_line_error(res, "was made on conveyor 'field_300m'")
    assert "calibrating" not in res.output and not (tmp_path / "alarms.jsonl").exists()
    res = run("estimate", "paper_lab", path, "--out", tmp_path / "e.parquet")
    one_line_error(res, "geometry.loop_length_m 602 vs 22.19")


# ----------------------------------------------------------------- prototype recordings pass
@pytest.fixture(scope="module")
def field_run(field):
    return simulate(field, RUN, 500.0, seed=3)


@pytest.fixture(scope="module")
def swings():
    """Short nominal runs of both presets with the lightest and heaviest coal loads."""
    from chainwatch.detection.training import nominal_recordings

    out = []
    for name in ("paper_lab", "field_300m"):
        conv = load_conveyor(name)
        sensors = {"left": list(conv.spec.sensors.left), "right": [5, 40]}
        out += [(conv, r) for r in nominal_recordings(conv, sensors, 2, RUN, rate_hz=500.0)]
    return out


def test_prototype_recordings_pass(swings, field_run, field):
    for conv, rec in [*swings, (field, field_run)]:
        screened, warned = screen_recording(rec, conv)
        assert warned == [], (conv.name, warned)
        for side in rec.sides:
            np.testing.assert_array_equal(screened.measured(side)[1], rec.measured(side)[1])


def test_prototype_recording_round_trip_passes_cli(tmp_path, field_run):
    path = write_recording(field_run, tmp_path / "run.csv")
    screen_recording(read_recording(path), load_conveyor("field_300m"))


# ----------------------------------------------------------------- channels
def test_tensions_in_kn(lab):
    rec = steady_recording(lab)
    rec.measured_tension["left"] /= 1e3
    with pytest.raises(ConfigError, match=r"column 'tension_left_5'.*are the tensions in kN\? "
                                          r"the columns must be in N"):
        check_channels(rec, lab)


def test_negated_tension(lab):
    rec = steady_recording(lab)
    rec.measured_tension["left"][:, 3] *= -1
    with pytest.raises(ConfigError, match=r"column 'tension_left_35'.*sign reversed"):
        check_channels(rec, lab)


def test_fault_that_begins_later_is_left_to_the_detector(lab, field):
    rec = steady_recording(lab, rows=5000)
    rec.measured_tension["left"][2500:, 3] = -40e3  # a sensor bias from half-way on
    rec.drive["torque_head"][2500:] *= 30  # a stuck scraper's torque
    _, warned = check_channels(rec, lab)
    assert warned == []


def test_speed_in_rpm(lab):
    rec = steady_recording(lab)
    rec.drive["speed_head"] *= 60 / (2 * math.pi)
    rec.drive["speed_tail"] *= 60 / (2 * math.pi)
    with pytest.raises(ConfigError, match=r"column 'speed_head'.*9\.549 x.*rpm\? the columns "
                                          r"must be in rad/s"):
        check_channels(rec, lab)


def test_speed_in_rev_per_s_and_reversed(lab):
    rec = steady_recording(lab)
    rec.drive["speed_head"] /= 2 * math.pi
    with pytest.raises(ConfigError, match=r"speed_head.*rev/s"):
        check_channels(rec, lab)
    rec = steady_recording(lab)
    rec.drive["speed_head"] *= -1
    with pytest.raises(ConfigError, match=r"speed_head.*sign reversed"):
        check_channels(rec, lab)


def test_torque_in_knm(field):
    rec = steady_recording(field)
    rec.drive["torque_tail"] /= 1e3
    with pytest.raises(ConfigError, match=r"column 'torque_tail'.*are the torques in kN m\?"):
        check_channels(rec, field)


def test_stopped_recording_warns(lab):
    rec = steady_recording(lab)
    rec.drive["speed_head"][:] = 0.01
    rec.drive["speed_tail"][:] = 0.01
    rec.measured_tension["left"] /= 1e3  # not checked without running
    _, warned = check_channels(rec, lab)
    assert len(warned) == 1 and "never runs above half its drive speed" in warned[0]


def test_outlier_tension_samples_become_dropouts(lab):
    rec = steady_recording(lab)
    y = rec.measured_tension["left"]
    y[100, 2], y[150, 2], y[200, 2] = 1e12, np.inf, -1e308
    y[120, 4] = np.nan  # a dropout stays a dropout, unreported here
    screened, warned = check_channels(rec, lab)
    assert len(warned) == 1
    assert ("column 'tension_left_25': 3 sample(s) infinite or beyond +-2 x the breaking "
            "force (5.79e+03 kN), first at row 100 (t = 0.1 s)") in warned[0]
    out = screened.measured("left")[1]
    assert np.isnan(out[[100, 150, 200], 2]).all() and np.isnan(out[120, 4])
    assert np.isfinite(np.delete(out[:, 2], [100, 150, 200])).all()
    assert y[100, 2] == 1e12  # the input is not changed


def test_screened_copy_keeps_a_rebased_time(lab):
    rec = steady_recording(lab)
    late = with_(rec, time=rec.time + 1000.0).rebased()
    screened, _ = screen_recording(late, lab)
    assert screened.time[0] == 0.0 and screened.time_offset_s == 1000.0


@pytest.mark.parametrize(("col", "value", "needle"), [
    ("torque_head", np.nan, "column 'torque_head' row 42 (t = 0.042 s) is nan"),
    ("speed_tail", np.inf, "column 'speed_tail' row 42 (t = 0.042 s) is inf"),
    ("speed_head", 1e12, "column 'speed_head' row 42 (t = 0.042 s) is 1e+12 rad/s"),
    ("torque_tail", -1e12, "column 'torque_tail' row 42 (t = 0.042 s) is -1e+12 N m"),
])
def test_bad_drive_sample_is_an_error(lab, col, value, needle):
    rec = steady_recording(lab)
    rec.drive[col][42] = value
    with pytest.raises(ConfigError) as exc:
        check_channels(rec, lab)
    assert needle in str(exc.value) and "observer needs every drive sample" in str(exc.value)


def test_estimate_uses_the_screened_recording(tmp_path, lab):
    rec = steady_recording(lab, rows=400, noise=300.0)
    rec.measured_tension["left"][200, 0] = 1e12
    path = write_recording(rec, tmp_path / "r.parquet")
    out = tmp_path / "e.parquet"
    res = run("estimate", "paper_lab", path, "--out", out)
    assert res.exit_code == 0, res.output
    assert "warning: recording" in res.stderr and "tension_left_5': 1 sample(s)" in res.stderr
    est = pq.read_table(out).column("tension_left_5").to_numpy()
    assert np.abs(est - 30e3).max() < 5e3


def test_estimate_refuses_kn_recording(tmp_path, lab):
    rec = steady_recording(lab)
    rec.measured_tension["left"] /= 1e3
    path = write_recording(rec, tmp_path / "kn.parquet")
    one_line_error(run("estimate", "paper_lab", path, "--out", tmp_path / "e.parquet"),
                   "are the tensions in kN?")


# ----------------------------------------------------------------- sampling
def test_even_sampling_with_jitter_passes(lab):
    rng = np.random.default_rng(1)
    rec = steady_recording(lab)
    rec = with_(rec, time=rec.time + rng.uniform(-2e-6, 2e-6, rec.time.size))
    assert check_sampling(rec) == []


def test_gap_is_refused(lab):
    rec = steady_recording(lab)
    t = rec.time.copy()
    t[150:] += 0.004
    with pytest.raises(ConfigError) as exc:
        check_sampling(with_(rec, time=t), name="recording 'x.csv'")
    msg = str(exc.value)
    assert "recording 'x.csv': time column: row 150 (t = 0.154 s) comes 0.005 s after" in msg
    assert "median interval is 0.001 s (1000 Hz)" in msg and "resample" in msg


def test_metadata_rate_against_time(lab):
    rec = steady_recording(lab)
    rec.metadata["rate_hz"] = 500.0
    with pytest.raises(ConfigError, match=r"metadata rate_hz = 500 Hz, but the time column's "
                                          r"samples are 0.001 s apart \(1000 Hz\)"):
        check_sampling(rec)


def test_time_in_ms(lab):
    rec = steady_recording(lab)
    ms = with_(rec, time=rec.time * 1e3)
    with pytest.raises(ConfigError, match=r"rate_hz = 1000 Hz.*\(1 Hz\): is the time in ms\? "
                                          r"it must be in s"):
        check_sampling(ms)
    ms.metadata.pop("rate_hz")
    with pytest.raises(ConfigError, match=r"time column: samples 1 s apart \(1 Hz\): is the "
                                          r"time in ms\? it must be in s"):
        check_sampling(ms)


@pytest.mark.parametrize("rows", [1, 2])
def test_too_few_rows(lab, rows):
    rec = steady_recording(lab, rows=rows)
    with pytest.raises(ConfigError, match=rf"has {rows} row\(s\); at least 3 samples"):
        check_sampling(rec)


@pytest.mark.parametrize(("key", "value"), [("n_points", "abc"), ("num_chains", "x"),
                                            ("rate_hz", "fast"), ("rate_hz", -5),
                                            ("n_points", True), ("conveyor", "paper_lab")])
def test_wrong_typed_metadata(tmp_path, lab, key, value):
    rec = steady_recording(lab, rows=10)
    path = write_recording(rec, tmp_path / "r.parquet")
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[b"chainwatch"])
    meta[key] = value
    pq.write_table(table.replace_schema_metadata({b"chainwatch": json.dumps(meta)}), path)
    with pytest.raises(ConfigError, match=rf"metadata '{key}' must be"):
        read_recording(path)
    one_line_error(run("estimate", "paper_lab", path, "--out", tmp_path / "e.parquet"),
                   f"metadata '{key}' must be")


def test_sampling_in_detect_cli(tmp_path, lab):
    rec = steady_recording(lab)
    t = rec.time.copy()
    t[10:] += 0.5
    path = write_recording(with_(rec, time=t), tmp_path / "gap.parquet")
    one_line_error(run("detect", "paper_lab", path, "--out", tmp_path / "a.jsonl"),
                   "time column: row 10")
    one_line_error(run("calibrate", "paper_lab", path, "--out", tmp_path / "c.json"),
                   "time column: row 10")


# ----------------------------------------------------------------- simulation limits
@pytest.mark.parametrize(("args", "needle"), [
    ((4.1, 1e7, 1e-3), "--rate: 1e+07 Hz is above 20000 Hz"),
    ((4.1, 0.0, 1e-3), "--rate: must be a positive number of Hz (got 0.0)"),
    ((4.1, math.nan, 1e-3), "--rate: must be a positive number of Hz (got nan)"),
    ((4.1, -1.0, 1e-3), "--rate: must be a positive number"),
    ((0.0, 1000.0, 1e-3), "--duration: must be a positive number of s"),
    ((4.1, 1000.0, 0.0), "--step: must be a positive number of s"),
    ((4.1, 1000.0, 1e-9), "--step: 1e-09 s makes"),
    ((1e9, 1000.0, 1e-3), "GiB of memory"),
])
def test_simulation_arguments(lab, args, needle):
    with pytest.raises(ConfigError) as exc:
        check_simulation(lab, *args)
    assert needle in str(exc.value)


def test_size_budget_from_memory(lab):
    check_simulation(lab, 4.1, 1000.0, 1e-3, available_bytes=8 * 2**30)
    with pytest.raises(ConfigError, match=r"need about 1.4 GiB of memory, more than 50 % of "
                                          r"the 1.0 GiB available: lower --rate or --duration"):
        check_simulation(lab, 100.0, 1000.0, 1e-3, available_bytes=2**30)
    check_size(1e6, what="x", options="y", available_bytes=None)  # machine's own memory


def test_simulate_cli_limits(tmp_path):
    out = tmp_path / "s.parquet"
    one_line_error(run("simulate", "paper_lab", "--rate", "1e7", "--out", out), "--rate")
    one_line_error(run("simulate", "paper_lab", "--duration", "1e9", "--out", out), "GiB")
    one_line_error(run("simulate", "paper_lab", "--step", "0", "--out", out), "--step")
    assert not out.exists()


# ----------------------------------------------------------------- simulation faults
def test_fault_after_end_refused(tmp_path, lab):
    with pytest.raises(ConfigError, match=r"fault 'breakage:left:73@5': at 5 s, at or after the "
                                          r"end of the run \(duration 4.1 s\)"):
        simulate(lab, 4.1, 1000.0, faults=["breakage:left:73@5.0"])
    res = run("simulate", "paper_lab", "--duration", "0.2", "--fault", "breakage:left:73@0.2",
              "--out", tmp_path / "s.parquet")
    one_line_error(res, "at or after the end of the run (duration 0.2 s)")


def test_speed_change_after_end_refused(lab):
    from chainwatch.prototype.drives import DriveOptions

    with pytest.raises(ConfigError, match=r"drives.speed_changes\[0\] \(5:0.7:1\): starts at "
                                          r"5 s, at or after the end of the run \(duration 4.1"):
        simulate(lab, 4.1, 1000.0, drives=DriveOptions(speed_changes=((5.0, 0.7, 1.0),)))


@pytest.mark.parametrize(("spec", "hint", "fixed", "value"), [
    ("stuck:left:3@1:50", "'50kN' or '50000N'", "stuck:left:3@1:50kN", 50e3),
    ("sensor-bias:left:5@1:2", "'2kN' or '2000N'", "sensor-bias:left:5@1:2000N", 2e3),
    ("sensor-drift:left:5@1:5/s", "'5kN/s' or '5000N/s'", "sensor-drift:left:5@1:5kN/s", 5e3),
])
def test_force_needs_a_unit(spec, hint, fixed, value):
    with pytest.raises(ConfigError, match="has no unit") as exc:
        parse_fault(spec, 146)
    assert hint in str(exc.value)
    f = parse_fault(fixed, 146)
    assert (f.level_n if f.kind == "stuck" else f.value) == value


def test_recording_file_written_without_rows_metadata(tmp_path, lab):
    """A hand-made recording without metadata is checked by its time column alone."""
    rec = steady_recording(lab, meta=False)
    table = pa.table({k: pa.array(v) for k, v in rec.columns().items()})
    pq.write_table(table, tmp_path / "hand.parquet")
    screened, warned = screen_recording(read_recording(tmp_path / "hand.parquet"), lab)
    assert warned == [] and screened.n == 146
