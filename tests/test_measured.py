"""Measured recordings (no ``true_`` columns, no chainwatch metadata) are first-class: read with
the conveyor's n, estimated, calibrated on and monitored exactly as the same recordings with
their truth; only a score against the truth needs the truth, and says so."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from _shared import ORACLE, TINY_TOML
from chainwatch.cli import cli
from chainwatch.errors import ConfigError
from chainwatch.recording import Recording, read_recording, sidecar_path, write_recording

HERE = Path(__file__).parent
DATASHEET = HERE / "plants" / "oracle_datasheet.toml"

pytestmark = pytest.mark.xdist_group("measured")


def _measured(src: Path, out: Path, keep_metadata: bool = False) -> Path:
    """``src`` as a logger would give it: time, the drive columns, the set point and the
    measured tensions only; no chainwatch metadata unless asked."""
    table = pq.read_table(src)
    keep = [c for c in table.column_names if not c.startswith("true_")]
    table = table.select(keep)
    if not keep_metadata:
        table = table.replace_schema_metadata({})
    pq.write_table(table, out)
    return out


def _bare(t=5, n=6, meta=None):
    rng = np.random.default_rng(0)
    drive = {k: rng.normal(size=t) for k in
             ("torque_head", "torque_tail", "speed_head", "speed_tail")}
    return Recording(time=np.arange(t) * 1e-3, drive=drive, sensor_points={"left": [1, 5]},
                     measured_tension={"left": rng.normal(size=(t, 2))}, true_tension={},
                     metadata=dict(meta or {}))


def test_a_recording_without_truth_takes_n_from_its_metadata():
    rec = _bare(meta={"n_points": 6})
    assert (rec.n, rec.num_chains, rec.sides, rec.has_truth) == (6, 1, ["left"], False)
    with pytest.raises(ConfigError, match="no ground truth"):
        rec.true_tensions("left")
    with pytest.raises(ConfigError, match="number of contact points per chain is unknown"):
        _bare()
    with pytest.raises(ConfigError, match=r"sensor_points\[left\]: 9 not in 1..8"):
        Recording(time=[0.0, 1.0], drive={k: v[:2] for k, v in rec.drive.items()},
                  sensor_points={"left": [9]}, measured_tension={"left": np.zeros((2, 1))},
                  true_tension={}, metadata={"n_points": 8})


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_measured_file_round_trips_and_needs_n_only_without_metadata(tmp_path, suffix):
    rec = _bare(meta={"n_points": 6, "num_chains": 2})
    path = write_recording(rec, tmp_path / f"m{suffix}")
    back = read_recording(path)
    assert (back.n, back.num_chains, back.has_truth) == (6, 2, False)
    np.testing.assert_array_equal(back.measured("left")[1], rec.measured("left")[1])
    assert not [c for c in back.columns() if c.startswith("true_")]
    # a logger's file: no metadata at all
    if suffix == ".csv":
        sidecar_path(path).unlink()
    else:
        pq.write_table(pq.read_table(path).replace_schema_metadata({}), path)
    with pytest.raises(ConfigError, match="unknown: no metadata 'n_points' and no "
                                          "true_tension_left_<i> columns; give the conveyor"):
        read_recording(path)
    got = read_recording(path, n=8, num_chains=1)
    assert (got.n, got.num_chains) == (8, 1)
    with pytest.raises(ConfigError, match="'tension_left_5' is outside the conveyor"):
        read_recording(path, n=4)
    # truth is all of 1..n or nothing
    table = pq.read_table(write_recording(_bare(meta={"n_points": 6}), tmp_path / "t.parquet"))
    table = table.append_column("true_tension_left_1", table.column("time"))
    pq.write_table(table, tmp_path / "t.parquet")
    with pytest.raises(ConfigError, match="'true_tension_left_2' is missing"):
        read_recording(tmp_path / "t.parquet")


# ------------------------------------------------------------------ the CLI on the prototype
@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate

    d = tmp_path_factory.mktemp("measured")
    conv_path = d / "tiny.toml"
    conv_path.write_text(TINY_TOML)
    conv = load_conveyor(conv_path)
    runs = {}
    for name, seed, faults in (("n1", 1, []), ("n2", 2, []),
                               ("stuck", 3, ["stuck:left:3@5.0:20kN"])):
        full = write_recording(simulate(conv, 12.0 if name != "stuck" else 8.0, 500.0, seed,
                                        faults=faults), d / f"{name}.parquet")
        runs[name] = (full, _measured(full, d / f"{name}_measured.parquet"))
    return d, conv_path, runs


def _cli(*args: str) -> str:
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r.output


def test_estimate_of_a_measured_recording_equals_the_one_with_truth(tiny_runs):
    d, conv, runs = tiny_runs
    full, measured = runs["n1"]
    assert read_recording(measured, n=12).has_truth is False
    _cli("estimate", conv, full, "--out", d / "e_full.parquet")
    out = _cli("estimate", conv, measured, "--out", d / "e_meas.parquet",
               "--plot", d / "e_meas.png")
    assert "wrote" in out and (d / "e_meas.png").is_file()
    a, b = pq.read_table(d / "e_full.parquet"), pq.read_table(d / "e_meas.parquet")
    assert a.column_names == b.column_names and len(a.column_names) == 1 + 12
    for c in a.column_names:
        np.testing.assert_array_equal(a.column(c).to_numpy(), b.column(c).to_numpy())


def test_calibrate_and_detect_on_measured_recordings_as_with_truth(tiny_runs):
    d, conv, runs = tiny_runs
    outs = {}
    for kind, k in (("full", 0), ("measured", 1)):
        cal = d / f"cal_{kind}.json"
        _cli("calibrate", conv, runs["n1"][k], runs["n2"][k], "--out", cal)
        alarms = d / f"alarms_{kind}.jsonl"
        _cli("detect", conv, runs["stuck"][k], "--calibration", cal, "--out", alarms,
             "--no-baselines")
        outs[kind] = (json.loads(cal.read_text()),
                      [json.loads(line) for line in alarms.read_text().splitlines()])
    (cf, af), (cm, am) = outs["full"], outs["measured"]
    for key in ("energy", "channel"):
        assert cm[key]["threshold"] == cf[key]["threshold"]
    assert am and [(a["type"], a["side"], a["point"], a["time"]) for a in am] == \
        [(a["type"], a["side"], a["point"], a["time"]) for a in af]
    assert am[0]["type"] == "stuck" and am[0]["time"] > 5.0


# ------------------------------------------------------------------ the oracle plant
@pytest.mark.skipif(not (ORACLE / "record.py").is_file(),
                    reason=f"the oracle plant is not at {ORACLE} (set CHAINWATCH_ORACLE)")
def test_oracle_recording_without_truth_estimates(tmp_path):
    def record(out: Path, *extra: str) -> Path:
        subprocess.run([sys.executable, str(ORACLE / "record.py"), "--duration", "3.5",
                        "--seed", "31", "--scatter", "211", "--sensors", "10:146:10",
                        "--out", str(out), *extra], check=True, capture_output=True,
                       timeout=600)
        return out

    measured = record(tmp_path / "nt.parquet", "--no-truth")
    truth = read_recording(record(tmp_path / "t.parquet"))
    assert not [c for c in pq.read_table(measured).column_names if c.startswith("true_")]
    same = read_recording(measured, n=146, num_chains=1)
    np.testing.assert_array_equal(same.measured("left")[1], truth.measured("left")[1])
    out = tmp_path / "est.parquet"
    _cli("estimate", DATASHEET, measured, "--out", out)
    est = pq.read_table(out)
    k3 = int(np.argmin(np.abs(truth.time - 3.0)))
    carry = range(1, 74)
    e = np.array([est.column(f"tension_left_{i}").to_numpy()[k3] for i in carry])
    f = truth.true_at(list(carry))[k3]
    zeta = float(np.sqrt(np.mean((e - f) ** 2)) / np.sqrt(np.mean(f ** 2)))
    # the issue measured 0.009-0.03 on unseen plants; a wrong n or a lost sensor column is > 0.1
    assert zeta < 0.05, zeta
