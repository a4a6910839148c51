"""Recording files: round trips, metadata, and errors naming the bad column."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.errors import ConfigError
from chainwatch.recording import Recording, read_recording, sidecar_path, write_recording


def _rec(t=5, n=6, left=(1, 4), right=(2,), chains=2, seed=0, true_drive=True):
    rng = np.random.default_rng(seed)
    time = np.arange(t) * 1e-3
    sides = ["left", "right"][:chains]
    pts = {"left": list(left), "right": list(right) if chains == 2 else []}
    drive = {k: rng.normal(size=t) for k in
             ("torque_head", "torque_tail", "speed_head", "speed_tail")}
    return Recording(
        time=time, drive=drive, sensor_points=pts,
        measured_tension={s: rng.normal(size=(t, len(pts[s]))) for s in ("left", "right")},
        true_tension={s: rng.normal(size=(t, n)) for s in sides},
        metadata={"seed": seed, "scenario": {"faults": ["breakage:left:3@0.001"]}},
        true_drive={k: v + 1 for k, v in drive.items()} if true_drive else None,
    )


def _same(a: Recording, b: Recording) -> None:
    np.testing.assert_array_equal(a.time, b.time)
    for k in a.drive:
        np.testing.assert_array_equal(a.drive[k], b.drive[k])
    if a.speed_setpoint is None:
        assert b.speed_setpoint is None
    else:
        np.testing.assert_array_equal(a.speed_setpoint, b.speed_setpoint)
    for s in a.sides:
        np.testing.assert_array_equal(a.true_tensions(s), b.true_tensions(s))
        pa_, ma = a.measured(s)
        pb, mb = b.measured(s)
        assert pa_ == pb
        np.testing.assert_array_equal(ma, mb)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_round_trip(tmp_path, suffix):
    rec = _rec()
    path = write_recording(rec, tmp_path / f"run{suffix}")
    back = read_recording(path)
    _same(rec, back)
    assert back.metadata["seed"] == 0
    assert back.metadata["n_points"] == 6 and back.metadata["num_chains"] == 2
    assert back.metadata["scenario"]["faults"] == ["breakage:left:3@0.001"]
    if suffix == ".csv":
        assert json.loads(sidecar_path(path).read_text())["seed"] == 0
    cols = list(rec.columns())
    assert cols[:5] == ["time", "torque_head", "torque_tail", "speed_head", "speed_tail"]
    assert "tension_left_4" in cols and "true_tension_right_6" in cols


@settings(max_examples=15, deadline=None)
@given(t=st.integers(1, 20), half=st.integers(2, 6), chains=st.sampled_from([1, 2]),
       seed=st.integers(0, 100), suffix=st.sampled_from([".parquet", ".csv"]))
def test_round_trip_any_shape(tmp_path_factory, t, half, chains, seed, suffix):
    n = 2 * half
    rec = _rec(t=t, n=n, left=(1, n), right=(n // 2,), chains=chains, seed=seed,
               true_drive=seed % 2 == 0)
    path = tmp_path_factory.mktemp("r") / f"x{suffix}"
    _same(rec, read_recording(write_recording(rec, path)))


def test_nan_dropout_survives(tmp_path):
    rec = _rec()
    rec.measured_tension["left"][2:, 0] = np.nan
    for suffix in (".parquet", ".csv"):
        back = read_recording(write_recording(rec, tmp_path / f"d{suffix}"))
        assert np.isnan(back.measured("left")[1][2:, 0]).all()


def _rewrite(tmp_path, drop=None, rename=None):
    rec = _rec()
    path = write_recording(rec, tmp_path / "a.parquet")
    table = pq.read_table(path)
    if drop:
        table = table.drop_columns([drop])
    if rename:
        names = [rename[1] if c == rename[0] else c for c in table.column_names]
        table = table.rename_columns(names)
    out = tmp_path / "b.parquet"
    pq.write_table(table, out)
    return out


@pytest.mark.parametrize("col", ["time", "speed_tail", "true_tension_left_3",
                                 "true_tension_right_6", "true_torque_head"])
def test_missing_column_is_named(tmp_path, col):
    with pytest.raises(ConfigError, match=f"'{col}' is missing"):
        read_recording(_rewrite(tmp_path, drop=col))


@pytest.mark.parametrize("bad", ["tension_lft_1", "true_tension_left_x", "Torque_head",
                                 "tension_left_0"])
def test_misnamed_column_is_named(tmp_path, bad):
    with pytest.raises(ConfigError, match=bad):
        read_recording(_rewrite(tmp_path, rename=("tension_left_1", bad)))


def test_column_beyond_n_is_named(tmp_path):
    with pytest.raises(ConfigError, match="tension_left_9"):
        read_recording(_rewrite(tmp_path, rename=("tension_left_1", "tension_left_9")))


def test_csv_without_sidecar_infers_n(tmp_path):
    rec = _rec(chains=1)
    path = write_recording(rec, tmp_path / "c.csv")
    sidecar_path(path).unlink()
    back = read_recording(path)
    assert back.n == 6 and back.num_chains == 1


def test_bad_suffix_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="suffix"):
        write_recording(_rec(), tmp_path / "x.txt")
    with pytest.raises(ConfigError, match="no such file"):
        read_recording(tmp_path / "nope.parquet")


def test_non_numeric_column(tmp_path):
    path = tmp_path / "s.parquet"
    pq.write_table(pa.table({"time": ["a", "b"]}), path)
    with pytest.raises(ConfigError, match="'time' must be numeric"):
        read_recording(path)


def test_accessors_and_validation():
    rec = _rec()
    assert rec.true_at([2, 5], "right").shape == (5, 2)
    with pytest.raises(ConfigError, match="side"):
        rec.measured("middle")
    with pytest.raises(ConfigError, match=r"1\.\.6"):
        rec.true_at([7])
    with pytest.raises(ConfigError, match="strictly increasing"):
        Recording(time=[0, 0], drive=rec.drive, sensor_points={}, measured_tension={},
                  true_tension={"left": np.zeros((2, 4))})


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_speed_setpoint_round_trips_and_is_checked(tmp_path, suffix):
    rec = _rec(t=6)
    rec.speed_setpoint = np.linspace(0.0, 2.5, 6)
    back = read_recording(write_recording(Recording(**{**rec.__dict__}), tmp_path / f"a{suffix}"))
    _same(rec, back)
    assert back.speed_setpoint is not None
    with pytest.raises(ConfigError, match="speed_setpoint: must be finite and >= 0"):
        Recording(**{**rec.__dict__, "speed_setpoint": np.full(6, -1.0)})
    with pytest.raises(ConfigError, match=r"speed_setpoint: shape must be \(T=6,\)"):
        Recording(**{**rec.__dict__, "speed_setpoint": np.zeros(5)})
