"""``chainwatch import``: a logger's CSV (ISO-8601 times with a zone, a 200 ms gap, a stuck
channel, load pins in mV/V, speeds in rpm) built from a prototype recording becomes a recording
that estimates and detects; every refusal is one line naming the column, row or field."""

from __future__ import annotations

import json
import math
import tomllib
from datetime import datetime, timedelta, timezone

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from _shared import TINY_TOML
from chainwatch.cli import cli
from chainwatch.conveyor import Conveyor
from chainwatch.ingest import UNITS, place_on_loop, unit_factor
from chainwatch.recording import read_recording

pytestmark = pytest.mark.xdist_group("ingest")

GAIN_KN_PER_MV_V = 50.0   # a load pin's calibration: kN per mV/V
OFFSET_KN = 0.5
RAW_DECIMALS = 6          # the logger writes mV/V to 1e-6: 0.05 N of tension
GAP = (5.0, 5.2)          # rows strictly inside are dropped: a 200 ms gap
STUCK = (7.0, 8.0)        # lc_2 holds its value over this span
ZONE = timezone(timedelta(hours=2))
START = datetime(2024, 5, 1, 6, 0, 0, tzinfo=ZONE)

MAP = """
[time]
column = "timestamp"
form = "iso8601"

[speed_head]
column = "n_head"
unit = "rpm"

[speed_tail]
column = "w_tail"
unit = "rad/s"

[torque_head]
column = "M_head"
unit = "kN m"

[torque_tail]
column = "M_tail"
unit = "N m"

[[tension]]
column = "lc_1"
point = 2
unit = "kN"
gain = 50.0
offset = 0.5

[[tension]]
column = "lc_2"
position_m = 13.9
unit = "kN"
gain = 50.0
offset = 0.5
"""


@pytest.fixture(scope="module")
def logger(tmp_path_factory):
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate

    d = tmp_path_factory.mktemp("ingest")
    conv_path = d / "tiny.toml"
    conv_path.write_text(TINY_TOML)
    conv = load_conveyor(conv_path)
    rec = simulate(conv, 10.0, 500.0, 1)
    t = rec.time
    keep = ~((t > GAP[0] + 1e-9) & (t < GAP[1] - 1e-9))
    pts, y = rec.measured("left")
    assert pts == [2, 6]
    raw = np.round((y / 1e3 - OFFSET_KN) / GAIN_KN_PER_MV_V, RAW_DECIMALS)
    stuck = (t >= STUCK[0] - 1e-9) & (t <= STUCK[1] + 1e-9)
    raw[stuck, 1] = raw[np.flatnonzero(stuck)[0], 1]
    stamps = [(START + timedelta(microseconds=round(s * 1e6))).isoformat(timespec="microseconds")
              for s in t]
    cols = {
        "timestamp": pa.array([s for s, k in zip(stamps, keep, strict=True) if k]),
        "n_head": rec.drive["speed_head"][keep] * 60 / (2 * math.pi),
        "w_tail": rec.drive["speed_tail"][keep],
        "M_head": rec.drive["torque_head"][keep] / 1e3,
        "M_tail": rec.drive["torque_tail"][keep],
        "lc_1": raw[keep, 0],
        "lc_2": raw[keep, 1],
        "comment": pa.array(["ok"] * int(keep.sum())),
    }
    src = d / "logger.csv"
    pcsv.write_csv(pa.table(cols), src)
    mp = d / "map.toml"
    mp.write_text(MAP)
    return {"dir": d, "conv": conv_path, "src": src, "map": mp, "rec": rec, "keep": keep,
            "raw": raw, "stuck": stuck}


def _run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _refused(r, *parts):
    assert r.exit_code == 2, r.output
    err = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "Traceback" not in r.output, r.output
    for p in parts:
        assert p in err[0], err[0]
    return err[0]


def test_gap_is_refused_by_default_with_its_row_and_time(logger):
    r = _run("import", logger["conv"], logger["src"], "--map", logger["map"],
             "--out", logger["dir"] / "x.parquet")
    k = int(np.flatnonzero(logger["rec"].time >= GAP[1] - 1e-9)[0])
    row = int(logger["keep"][:k].sum())  # the row of 5.2 s in the logger's file
    _refused(r, f"row {row} (t = 5.200000 s): a gap of 0.2 s", "--on-gap split")
    assert not (logger["dir"] / "x.parquet").exists()
    # the stuck channel is reported with its span before the refusal
    assert "warning: column 'lc_2' (tension_left_6) is constant" in r.output
    assert "t = 7.000..8.000 s" in r.output


def test_split_writes_segments_that_estimate_with_the_source_tensions(logger):
    d = logger["dir"]
    r = _run("import", logger["conv"], logger["src"], "--map", logger["map"],
             "--out", d / "rec.parquet", "--on-gap", "split")
    assert r.exit_code == 0, r.output
    assert "column 'lc_2' at 13.9 m: contact point 6 (at 13.750 m, 0.150 m off)" in r.output
    assert "t = 7.000..8.000 s" in r.output
    assert not (d / "rec.parquet").exists()
    a, b = read_recording(d / "rec_1.parquet"), read_recording(d / "rec_2.parquet")
    src = logger["rec"]
    assert a.time[-1] == pytest.approx(5.0, abs=1e-9) and b.time[0] == pytest.approx(5.2)
    assert a.metadata["start_time"] == "2024-05-01T04:00:00Z"
    assert not a.has_truth and a.sensor_points["left"] == [2, 6]
    k0 = int(np.argmin(np.abs(src.time - b.time[0])))
    for rec, rows in ((a, slice(0, a.time.size)), (b, slice(k0, k0 + b.time.size))):
        np.testing.assert_allclose(rec.time, src.time[rows], atol=1e-6)
        for k in ("speed_head", "speed_tail", "torque_head", "torque_tail"):
            np.testing.assert_allclose(rec.drive[k], src.drive[k][rows], rtol=1e-12, atol=1e-9)
        ok = ~logger["stuck"][rows]
        # within the logger's rounding of mV/V: 0.5e-6 x 50 kN = 0.025 N
        np.testing.assert_allclose(rec.measured_tension["left"][ok],
                                   src.measured_tension["left"][rows][ok], rtol=0, atol=0.026)
    r = _run("estimate", logger["conv"], d / "rec_1.parquet", "--out", d / "e1.parquet")
    assert r.exit_code == 0, r.output
    r = _run("estimate", logger["conv"], d / "rec_2.parquet", "--out", d / "e2.parquet")
    assert r.exit_code == 0, r.output


def test_resample_bridges_a_gap_within_the_stated_tolerance_only(logger):
    d = logger["dir"]
    base = ["import", logger["conv"], logger["src"], "--map", logger["map"]]
    _refused(_run(*base, "--out", d / "r.parquet", "--on-gap", "resample", "--max-gap-s", "0.1"),
             "a gap of 0.2 s", "longer than --max-gap-s 0.1 s")
    _refused(_run(*base, "--out", d / "r.parquet", "--on-gap", "resample"), "--max-gap-s")
    r = _run(*base, "--out", d / "r.parquet", "--on-gap", "resample", "--max-gap-s", "0.25")
    assert r.exit_code == 0, r.output
    assert "resampled" in r.output and "1 gap(s) bridged (longest 0.2 s" in r.output
    rec, src = read_recording(d / "r.parquet"), logger["rec"]
    assert rec.time.size == src.time.size and rec.rate_hz == pytest.approx(500.0)
    assert rec.metadata["import"]["resampled"]["samples_in_gaps"] == 99
    np.testing.assert_allclose(rec.time, src.time, atol=1e-6)
    inside = ~logger["keep"]
    assert np.isnan(rec.measured_tension["left"][inside]).all()
    ok = logger["keep"] & ~logger["stuck"]
    np.testing.assert_allclose(rec.measured_tension["left"][ok],
                               src.measured_tension["left"][ok], rtol=0, atol=0.026)
    # the drives across the gap: a straight line between its ends
    k = np.flatnonzero(inside)
    w = src.drive["speed_tail"]
    line = np.interp(src.time[k], src.time[[k[0] - 1, k[-1] + 1]], w[[k[0] - 1, k[-1] + 1]])
    np.testing.assert_allclose(rec.drive["speed_tail"][k], line, rtol=1e-9)
    r = _run("estimate", logger["conv"], d / "r.parquet", "--out", d / "er.parquet")
    assert r.exit_code == 0, r.output


def test_imports_detect(logger, tmp_path):
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate
    from chainwatch.recording import write_recording

    base = ["import", logger["conv"], logger["src"], "--map", logger["map"], "--out"]
    assert _run(*base, tmp_path / "r.parquet", "--on-gap", "resample",
                "--max-gap-s", "0.25").exit_code == 0
    assert _run(*base, tmp_path / "s.parquet", "--on-gap", "split").exit_code == 0
    conv = load_conveyor(logger["conv"])
    noms = [write_recording(simulate(conv, 12.0, 500.0, s), tmp_path / f"n{s}.parquet")
            for s in (11, 12)]
    cal = tmp_path / "cal.json"
    r = _run("calibrate", logger["conv"], *noms, "--out", cal)
    assert r.exit_code == 0, r.output

    def detect(rec):
        r = _run("detect", logger["conv"], rec, "--calibration", cal,
                 "--out", tmp_path / "a.jsonl", "--no-baselines")
        assert r.exit_code == 0, r.output
        return [json.loads(x) for x in (tmp_path / "a.jsonl").read_text().splitlines()]

    # the second segment: the stuck load pin (point 6 from 7.0 s) is what the detector sees
    alarms = detect(tmp_path / "s_2.parquet")
    assert [(a["type"], a["point"]) for a in alarms] == [("sensor", 6)], alarms
    assert STUCK[0] < alarms[0]["time"] < STUCK[0] + 0.5
    # resampled: the tensions missing across the gap are sensor dropouts, no chain alarm
    alarms = detect(tmp_path / "r.parquet")
    assert alarms and all(a["type"] == "sensor" for a in alarms), alarms
    assert all(GAP[0] <= a["time"] <= GAP[1] for a in alarms), alarms


# ------------------------------------------------------------------ units and places
def test_unit_factors_are_the_defined_ones():
    lb, g0, ft = 0.45359237, 9.80665, 0.3048  # exact by definition
    assert unit_factor("rpm", "angular speed") == pytest.approx(2 * math.pi / 60, rel=1e-15)
    assert unit_factor("kgf", "force") == g0
    assert unit_factor("lbf", "force") == pytest.approx(lb * g0, rel=1e-14)
    assert unit_factor("lbf ft", "torque") == pytest.approx(lb * g0 * ft, rel=1e-14)
    assert unit_factor("kNm", "torque") == 1e3 and unit_factor("kN·m", "torque") == 1e3
    assert unit_factor("kW", "power") == 1e3
    assert all(v > 0 for t in UNITS.values() for v in t.values())
    with pytest.raises(ValueError, match="a unit of force, not of torque 'kN'"):
        unit_factor("kN", "torque")
    with pytest.raises(ValueError, match="unknown unit 'furlong'"):
        unit_factor("furlong", "force")


def test_place_along_the_loop_maps_to_the_nearest_contact_point(tmp_path):
    # contact point i at (i - 1/2) x 2.5 m on a 12-element, 30 m loop; with 5 m sprocket
    # wraps (elements 1 and 7) the strand elements are 2 m and the points move
    uniform = Conveyor.from_dict(tomllib.loads(TINY_TOML))
    assert [place_on_loop(uniform, x) for x in (0.0, 1.25, 2.49, 2.51, 13.9, 29.99)] == \
        [1, 1, 1, 2, 6, 12]
    d = tomllib.loads(TINY_TOML)
    d["geometry"]["sprocket_element_length_m"] = 5.0
    wraps = Conveyor.from_dict(d)
    pos = wraps.contact_point_positions_m
    assert pos[0] == pytest.approx(2.5) and pos[1] == pytest.approx(4.5)
    assert [place_on_loop(wraps, x) for x in (2.4, 3.6, 15.5)] == [1, 2, 7]
    for bad in (-0.1, 30.0, float("nan")):
        with pytest.raises(ValueError, match="must be a place on the loop"):
            place_on_loop(uniform, bad)


def _tiny_source(tmp_path, logger, rows=slice(1000, 1600), **over):
    """A running slice of the prototype run, seconds time, with the given columns."""
    rec = logger["rec"]
    cols = {"t": rec.time[rows], "n_head": rec.drive["speed_head"][rows],
            "w_tail": rec.drive["speed_tail"][rows],
            "M_head": rec.drive["torque_head"][rows], "M_tail": rec.drive["torque_tail"][rows],
            "lc_1": rec.measured_tension["left"][rows, 0]}
    cols.update(over)
    src = tmp_path / "s.parquet"
    pq.write_table(pa.table(cols), src)
    return src


SIMPLE = """
[time]
column = "t"
[speed_head]
column = "n_head"
unit = "rad/s"
[speed_tail]
column = "w_tail"
unit = "rad/s"
[torque_head]
column = "M_head"
unit = "N m"
[torque_tail]
column = "M_tail"
unit = "N m"
[[tension]]
column = "lc_1"
point = 2
unit = "N"
"""


def test_torque_from_power_and_units_of_force(tmp_path, logger):
    rec = logger["rec"]
    rows = slice(1000, 1600)  # running: 2.0-3.2 s
    p_kw = rec.drive["torque_tail"][rows] * rec.drive["speed_tail"][rows] / 1e3 / 0.9
    src = _tiny_source(tmp_path, logger, P_tail=p_kw,
                       lc_1=rec.measured_tension["left"][rows, 0] / 9.80665)
    mp = tmp_path / "m.toml"
    mp.write_text(SIMPLE.replace('column = "M_tail"\nunit = "N m"',
                                 'power_column = "P_tail"\nunit = "kW"\nefficiency = 0.9')
                  .replace('unit = "N"\n', 'unit = "kgf"\n'))
    r = _run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o.parquet")
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "o.parquet")
    np.testing.assert_allclose(got.drive["torque_tail"], rec.drive["torque_tail"][rows],
                               rtol=1e-12)
    np.testing.assert_allclose(got.measured_tension["left"][:, 0],
                               rec.measured_tension["left"][rows, 0], rtol=1e-12)
    # at standstill the power says nothing about the torque: refused with its row
    src0 = _tiny_source(tmp_path, logger, rows=slice(0, 600),
                        P_tail=np.ones(600))
    _refused(_run("import", logger["conv"], src0, "--map", mp, "--out", tmp_path / "o0.parquet"),
             "torque_tail from power column 'P_tail'", "row 0 (t = 0.000000 s)")


@pytest.mark.parametrize("edit, parts", [
    (('column = "lc_1"', 'column = "lc_9"'), ["column 'lc_9' named by the map is missing"]),
    (('unit = "N"\n', 'unit = "newton"\n'), ["field 'tension.0'", "unknown unit 'newton'"]),
    (('unit = "N"\n', 'unit = "kN m"\n'), ["field 'tension.0'", "a unit of torque, not of force"]),
    (("point = 2", "position_m = 30.0"), ["tension.0", "column 'lc_1'",
                                          "must be a place on the loop", "< 30 m"]),
    (("point = 2", "point = 13"), ["tension.0", "contact point 13: must be in 1..12"]),
    (("point = 2", "point = 2\nposition_m = 3.0"), ["field 'tension.0'", "exactly one of point"]),
    (('[time]\ncolumn = "t"', '[time]\ncolumn = "t"\nzone = 1'), ["field 'time.zone'",
                                                                 "unknown field"]),
    (('column = "M_tail"', 'column = "M_tail"\npower_column = "P"'),
     ["field 'torque_tail'", "exactly one of column"]),
    (('[time]\ncolumn = "t"', '[time]\ncolumn = "t"\nform = "hours"'), ["field 'time.form'"]),
    (('column = "lc_1"', 'column = "t"'), ["column 't' is the map's time column and a channel's"]),
])
def test_map_and_source_errors_are_one_line_naming_the_field(tmp_path, logger, edit, parts):
    src = _tiny_source(tmp_path, logger)
    mp = tmp_path / "m.toml"
    assert edit[0] in SIMPLE
    mp.write_text(SIMPLE.replace(edit[0], edit[1], 1))
    _refused(_run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o.parquet"),
             *parts)
    assert not (tmp_path / "o.parquet").exists()


def test_bad_cells_times_and_outputs_are_refused_naming_them(tmp_path, logger):
    mp = tmp_path / "m.toml"
    mp.write_text(SIMPLE)
    src = tmp_path / "s.csv"
    rows = ["t,n_head,w_tail,M_head,M_tail,lc_1"] + [
        f"{k * 0.002},2.5,2.5,1000,500,{20000 + k}" for k in range(5)]
    rows[3] = rows[3].replace(",20002", ",12k")
    src.write_text("\n".join(rows) + "\n")
    _refused(_run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o.parquet"),
             "column 'lc_1' row 2: value '12k' is not a number")
    rows[3] = rows[3].replace(",12k", ",20002").replace(",1000,", ",,")
    src.write_text("\n".join(rows) + "\n")
    _refused(_run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o.parquet"),
             "column 'M_head' (torque_head) row 2: value nan (empty")
    # ISO-8601 without a zone
    iso = tmp_path / "iso.csv"
    iso.write_text("t,n_head,w_tail,M_head,M_tail,lc_1\n" + "".join(
        f"2024-05-01T06:00:00.00{k}{'+02:00' if k != 3 else ''},2.5,2.5,1,1,1\n"
        for k in range(5)))
    mi = tmp_path / "mi.toml"
    mi.write_text(SIMPLE.replace('column = "t"', 'column = "t"\nform = "iso8601"'))
    _refused(_run("import", logger["conv"], iso, "--map", mi, "--out", tmp_path / "o.parquet"),
             "column 't' row 3: value '2024-05-01T06:00:00.003' has no zone")
    # never the input
    _refused(_run("import", logger["conv"], logger["src"], "--map", logger["map"],
                  "--out", logger["src"]), "is an input of this command")
    _refused(_run("import", logger["conv"], logger["src"], "--map", logger["map"],
                  "--out", tmp_path / "o.txt"), "must end in .parquet")


def test_epoch_seconds_give_the_start_time(tmp_path, logger):
    rec = logger["rec"]
    rows = slice(1000, 1600)
    t0 = 1714536000.0  # 2024-05-01T04:00:00Z
    src = _tiny_source(tmp_path, logger, t=t0 + rec.time[rows])
    mp = tmp_path / "m.toml"
    mp.write_text(SIMPLE.replace('column = "t"', 'column = "t"\nform = "epoch_s"'))
    r = _run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o.parquet")
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "o.parquet")
    assert got.metadata["start_time"] == "2024-05-01T04:00:02Z"
    assert got.time[0] == 0.0
    np.testing.assert_allclose(got.time, rec.time[rows] - rec.time[1000], atol=1e-6)


def test_repeated_rows_and_short_stretches(tmp_path, logger):
    rec = logger["rec"]
    rows = np.r_[1000:1300, 1299, 1300:1600]  # row 300 repeats row 299 exactly
    cols = {"t": rec.time[rows], "n_head": rec.drive["speed_head"][rows],
            "w_tail": rec.drive["speed_tail"][rows], "M_head": rec.drive["torque_head"][rows],
            "M_tail": rec.drive["torque_tail"][rows],
            "lc_1": rec.measured_tension["left"][rows, 0]}
    mp = tmp_path / "m.toml"
    mp.write_text(SIMPLE)
    src = tmp_path / "rep.parquet"
    pq.write_table(pa.table(cols), src)
    base = ["import", logger["conv"], src, "--map", mp]
    _refused(_run(*base, "--out", tmp_path / "o.parquet"), "row 300 (t = 2.598000 s): a "
             "repeated time")
    r = _run(*base, "--out", tmp_path / "o.parquet", "--on-gap", "resample", "--max-gap-s",
             "0.01")
    assert r.exit_code == 0 and "1 repeated row(s) dropped" in r.output, r.output
    got = read_recording(tmp_path / "o.parquet")
    np.testing.assert_array_equal(got.measured_tension["left"][:, 0],
                                  rec.measured_tension["left"][1000:1600, 0])
    cols["lc_1"] = cols["lc_1"].copy()
    cols["lc_1"][300] += 1000.0  # the same time, another value: which one is right?
    pq.write_table(pa.table(cols), src)
    _refused(_run(*base, "--out", tmp_path / "o2.parquet", "--on-gap", "resample",
                  "--max-gap-s", "0.01"), "with other values (tension_left_2")
    # split: the two rows between two repeats are too few for a recording, and said
    rows = np.r_[1000:1300, 1299, 1300, 1300:1600]
    pq.write_table(pa.table({"t": rec.time[rows], "n_head": rec.drive["speed_head"][rows],
                             "w_tail": rec.drive["speed_tail"][rows],
                             "M_head": rec.drive["torque_head"][rows],
                             "M_tail": rec.drive["torque_tail"][rows],
                             "lc_1": rec.measured_tension["left"][rows, 0]}), src)
    r = _run(*base, "--out", tmp_path / "s.parquet", "--on-gap", "split")
    assert r.exit_code == 0, r.output
    assert "rows 300-301 (t = 2.598000 s): 2 row(s) between irregularities, fewer than 3: not " \
           "written" in r.output
    assert (tmp_path / "s_1.parquet").is_file() and (tmp_path / "s_2.parquet").is_file()
    assert not (tmp_path / "s_3.parquet").exists()


# ------------------------------------------------------------------ fuzz
_MAP_EDITS = [
    ('unit = "N"\n', 'unit = "kN"\n'), ('unit = "N"\n', 'unit = 5\n'),
    ('unit = "rad/s"', 'unit = "rpm"'), ("point = 2", "point = 0"), ("point = 2", "point = 2.5"),
    ("point = 2", "position_m = -1.0"), ("point = 2", "position_m = 29.999"),
    ('column = "lc_1"', 'column = "t"'), ('column = "M_head"', 'column = "lc_1"'),
    ('[time]\ncolumn = "t"', '[time]\ncolumn = "t"\nform = "iso8601"'),
    ('[time]\ncolumn = "t"', '[time]\ncolumn = "t"\nform = "epoch_s"'),
    ('[time]\ncolumn = "t"', '[time]\ncolumn = "t"\nform = "milliseconds"'),
    ('unit = "N m"\n[[tension]]', 'unit = "N m"\ngain = 0.0\n[[tension]]'),
    ('unit = "N m"\n[[tension]]', 'unit = "N m"\noffset = nan\n[[tension]]'),
    ('column = "M_tail"', 'power_column = "M_tail"'), ("[speed_tail]", "[speed_tails]"),
    ("[[tension]]", "[[tension]]\nside = \"right\""), ("point = 2", ""),
]


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzz_import_refuses_cleanly(tmp_path_factory, logger, data):
    """Mutated maps and sources, any --on-gap: exit 0 or 2, no traceback, the inputs
    unchanged, nothing written but the named outputs (complete), nothing at all on a
    refusal."""
    d = tmp_path_factory.mktemp("fz")
    rec = logger["rec"]
    rows = np.arange(1000, 1400)
    if data.draw(st.booleans(), "cut rows"):
        drop = data.draw(st.lists(st.integers(1, 398), max_size=4), "dropped rows")
        rows = np.delete(rows, drop)
    if data.draw(st.booleans(), "repeat a row"):
        k = data.draw(st.integers(1, rows.size - 1), "repeated row")
        rows = np.insert(rows, k, rows[k - 1])
    cols = {"t": rec.time[rows], "n_head": rec.drive["speed_head"][rows],
            "w_tail": rec.drive["speed_tail"][rows], "M_head": rec.drive["torque_head"][rows],
            "M_tail": rec.drive["torque_tail"][rows],
            "lc_1": rec.measured_tension["left"][rows, 0].copy()}
    name = data.draw(st.sampled_from(sorted(cols)), "mutated column")
    how = data.draw(st.sampled_from(["none", "nan", "inf", "scale", "const", "drop", "reverse"]),
                    "mutation")
    v = np.asarray(cols[name], dtype=float).copy()
    if how == "nan":
        v[data.draw(st.integers(0, v.size - 1), "row")] = np.nan
    elif how == "inf":
        v[data.draw(st.integers(0, v.size - 1), "row")] = np.inf
    elif how == "scale":
        v = v * data.draw(st.sampled_from([1e-3, 1e3, -1.0, 9.55]), "factor")
    elif how == "const":
        v[:] = 1.0
    elif how == "reverse":
        v = v[::-1].copy()
    cols[name] = v
    if how == "drop":
        del cols[name]
    suffix = data.draw(st.sampled_from([".parquet", ".csv"]), "source format")
    src = d / f"src{suffix}"
    table = pa.table(cols)
    if suffix == ".csv":
        pcsv.write_csv(table, src)
    else:
        pq.write_table(table, src)
    mp = d / "m.toml"
    text = SIMPLE
    for e in data.draw(st.lists(st.sampled_from(_MAP_EDITS), max_size=2), "map edits"):
        text = text.replace(e[0], e[1], 1)
    mp.write_text(text)
    out = d / data.draw(st.sampled_from(["o.parquet", "o.csv"]), "out")
    on_gap = data.draw(st.sampled_from(["refuse", "split", "resample"]), "on-gap")
    args = ["import", logger["conv"], src, "--map", mp, "--out", out, "--on-gap", on_gap]
    if on_gap == "resample" and data.draw(st.booleans(), "max gap"):
        args += ["--max-gap-s", data.draw(st.sampled_from(["0.001", "0.01", "1", "-1"]), "S")]
    before = {p: p.read_bytes() for p in d.iterdir()}
    r = _run(*args)
    event(f"exit {r.exit_code}")
    assert "Traceback" not in r.output and r.exit_code in (0, 2), r.output
    assert {p: p.read_bytes() for p in before} == before
    new = sorted(p.name for p in d.iterdir() if p not in before)
    if r.exit_code == 2:
        assert new == [], (new, r.output)
        assert [line for line in r.output.splitlines() if line.startswith("error:")]
        return
    stem, sfx = out.stem, out.suffix
    allowed = {out.name, f"{stem}_1{sfx}", f"{stem}_2{sfx}", f"{stem}_3{sfx}",
               f"{stem}_4{sfx}", f"{stem}_5{sfx}", f"{stem}_6{sfx}"}
    allowed |= {f"{a}.json" for a in allowed}
    assert new and set(new) <= allowed, new
    for p in new:
        if not p.endswith(".json"):
            got = read_recording(d / p)
            assert not got.has_truth and got.n == 12


def test_parquet_timestamps_with_a_zone_are_iso_times(tmp_path, logger):
    rec = logger["rec"]
    rows = slice(1000, 1600)
    ms = np.round((1714536000.0 + rec.time[rows]) * 1e3).astype(np.int64)
    stamps = pa.array(ms, pa.timestamp("ms", "Europe/Berlin"))
    src = _tiny_source(tmp_path, logger, t=stamps)
    mp = tmp_path / "m.toml"
    mp.write_text(SIMPLE.replace('column = "t"', 'column = "t"\nform = "iso8601"'))
    r = _run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o.parquet")
    assert r.exit_code == 0, r.output
    got = read_recording(tmp_path / "o.parquet")
    assert got.metadata["start_time"] == "2024-05-01T04:00:02Z"
    np.testing.assert_allclose(got.time, rec.time[rows] - rec.time[1000], atol=1e-9)
    # a zone-less timestamp column, and an empty time cell
    src = _tiny_source(tmp_path, logger, t=pa.array(ms, pa.timestamp("ms")))
    _refused(_run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o2.parquet"),
             "timestamps without a zone")
    t = pa.array([None if k == 7 else f"2024-05-01T06:00:{k:02d}+02:00" for k in range(600)])
    src = _tiny_source(tmp_path, logger, t=t)
    _refused(_run("import", logger["conv"], src, "--map", mp, "--out", tmp_path / "o2.parquet"),
             "column 't' row 7: empty")
