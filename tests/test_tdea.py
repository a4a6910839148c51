"""The TDEA pipeline on virtual-prototype recordings: accuracy, Table 1 protocol, CLI."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from chainwatch.cli import cli
from chainwatch.conveyor import load_conveyor
from chainwatch.coulomb_update import CoulombUpdate
from chainwatch.errors import ConfigError
from chainwatch.metrics import zeta_f
from chainwatch.prototype import simulate
from chainwatch.recording import read_recording, write_recording
from chainwatch.reproduce import PAPER_DELTA_F, PAPER_TABLE1, carrying_layout, table1
from chainwatch.tdea import build_observer, estimate_recording, observer_model


@pytest.fixture(scope="module")
def field_run():
    conv = load_conveyor("field_300m")
    rec = simulate(conv, 3.5, 1000.0, seed=3, sensors={"left": [10, 30, 50, 70], "right": []})
    return conv, rec


def test_estimates_match_prototype_with_model_error(field_run):
    conv, rec = field_run
    truth = rec.true_tensions("left")
    k = int(np.argmin(np.abs(rec.time - 3.0)))
    for kf, mf in [(1.1, 0.9), (0.9, 1.1)]:
        est = estimate_recording(conv, rec, {"left": [10, 30, 50, 70]}, stiffness_factor=kf,
                                 mass_factor=mf)
        assert est.tensions["left"].shape == truth.shape
        # the paper's best row is 0.0487 with 15 sensors; we use 4 and a wrong model
        assert zeta_f(est.tensions["left"][k], truth[k]) < 0.02


def test_lumped_observer_order_and_accuracy(field_run):
    conv, rec = field_run
    est = estimate_recording(conv, rec, {"left": [10, 30, 50, 70]}, i0=4)
    setup = est.setups["left"]
    assert setup.order < conv.n  # 2 n / I0 states, about
    k = int(np.argmin(np.abs(rec.time - 3.0)))
    assert zeta_f(est.tensions["left"][k], rec.true_tensions("left")[k]) < 0.03


def test_wrong_observer_is_worse(field_run):
    # the accuracy figure can fail: an observer with a grossly wrong resistance model misses
    conv, rec = field_run
    bad = conv.replace(friction={"chain_trough": 0.35, "coal_trough": 0.1})
    k = int(np.argmin(np.abs(rec.time - 3.0)))
    good = estimate_recording(conv, rec).tensions["left"][k]
    worse = estimate_recording(bad, rec).tensions["left"][k]
    truth = rec.true_tensions("left")[k]
    assert zeta_f(worse, truth) > 2 * zeta_f(good, truth)


def test_missing_sensor_column_named(field_run):
    conv, rec = field_run
    with pytest.raises(ConfigError, match="tension_left_11"):
        estimate_recording(conv, rec, {"left": [11]})
    with pytest.raises(ConfigError, match="i0"):
        build_observer(conv, [10], 1e-3, i0=0)
    with pytest.raises(ConfigError, match="stiffness_factor"):
        observer_model(conv, stiffness_factor=-1)


def test_table1_protocol_beats_paper():
    conv = load_conveyor("paper_lab")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = table1(conv, seed=2)
    assert [(r["I0"], r["q"]) for r in res.rows] == [(i, q) for i, q, _ in PAPER_TABLE1]
    for r in res.rows:
        assert r["zeta_F"] < r["paper_zeta_F"], r
        assert r["stiffness_factor"] != 1.0  # the reported row carries the model error
    q3 = next(r for r in res.rows if r["q"] == 3)
    assert q3["zeta_F"] < 0.02
    # with no coal the tension hardly changes after start-up, so the ARMA forecast of the
    # 1-2 s mean is already close: far below the paper's figure on its own plant
    assert 0 < res.delta_f < 0.2 * PAPER_DELTA_F


def test_carrying_layout():
    for q in (3, 4, 5, 7, 10, 15):
        pts = carrying_layout(146, q)
        assert len(pts) == q and min(pts) > 1 and max(pts) < 73


def test_estimate_cli_round_trip(tmp_path, field_run):
    _, rec = field_run
    path = write_recording(rec, tmp_path / "run.parquet")
    out = tmp_path / "est.csv"
    res = CliRunner().invoke(cli, ["estimate", "field_300m", str(path), "--sensors", "10,50",
                                   "--out", str(out), "--plot", str(tmp_path / "d.png")])
    assert res.exit_code == 0, res.output
    import pyarrow.csv as pcsv

    table = pcsv.read_csv(out)
    names = table.column_names
    assert names[0] == "time" and names[1:] == [f"tension_left_{i}" for i in range(1, 147)]
    meta = json.loads((tmp_path / "est.csv.json").read_text())
    assert meta["sides"]["left"]["sensors"] == [10, 50]
    assert (tmp_path / "d.png").is_file()
    bad = CliRunner().invoke(cli, ["estimate", "field_300m", str(path), "--sensors", "12",
                                   "--out", str(out)])
    assert bad.exit_code == 2 and "tension_left_12" in bad.output
    assert "Traceback" not in bad.output
    assert read_recording(path).n == 146


# --------------------------------------------------------------------- the coulomb time update
def test_coulomb_update_holds_the_steady_state():
    """A ring running uniformly at v0 under the steady torques stays so under the update: each
    element's Coulomb force F_j tanh(v0 / v_eps) is the linear model's f_j v0."""
    conv = load_conveyor("field_300m")
    model = observer_model(conv)
    v0 = conv.chain_speed_m_s
    u = model.steady_torques(v0, conv.torque_shares)
    z = model.steady_state(u, conv.spec.tension.pretension_n)
    assert model.tensions(z).min() > 0
    nxt = CoulombUpdate.from_model(model, v0, 1e-3, 0.01).step(z, u, v0)
    scale = np.abs(model.tensions(z)).max()
    np.testing.assert_allclose(model.tensions(nxt), model.tensions(z), rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(nxt[model.n:], v0, rtol=1e-9)


def test_coulomb_update_links_carry_no_compression():
    """The update's forces turn the linear tensions' forces into those of max(T, 0): a
    compressed link pushes neither of its elements, and the other elements feel nothing."""
    conv = load_conveyor("field_300m")
    model = observer_model(conv)
    k = model.stiffness_n_per_m
    z = model.rest_state(conv.spec.tension.pretension_n)
    z[[2, 39]] = -0.5 * conv.spec.tension.pretension_n / k[[2, 39]]  # links 3 and 40 compressed
    t_lin = model.tensions(z)
    assert np.sum(t_lin < 0) == 2
    force = CoulombUpdate.from_model(model, conv.chain_speed_m_s, 1e-3, 0.01).forces(z, 0.0)
    d = model.D
    np.testing.assert_allclose(-(d.T @ t_lin) + force, -(d.T @ np.maximum(t_lin, 0.0)),
                               rtol=0, atol=1e-9 * np.abs(t_lin).max())
    assert set(np.flatnonzero(force)) == {2, 3, 39, 40}


def test_coulomb_time_update_on_the_prototype(field_run):
    """chainwatch's prototype (smoothed Coulomb friction per body, tension-only links) is
    estimated better by the ``coulomb`` update through the start-up and after it, where the
    linear update misses (its carrying strand goes slack at the tail after the ramp)."""
    conv, rec = field_run
    truth = rec.true_tensions("left")
    t = rec.time - rec.time[0]
    assert (truth[:, 0] <= 1.0).any()  # the slack the linear model cannot follow
    z = {}
    for mode in ("linear", "coulomb"):
        est = estimate_recording(conv.replace(estimator={"time_update": mode}), rec,
                                 {"left": [10, 30, 50, 70]})
        assert est.metadata["time_update"] == mode
        z[mode] = zeta_f(est.tensions["left"], truth)
    ramp, after = (t >= 0.2) & (t < 0.9), t >= 1.5
    assert est.tensions["left"].min() >= 0.0  # the coulomb update's links carry no compression
    assert z["coulomb"][ramp].max() < 0.04 < z["linear"][ramp].max()
    assert z["coulomb"][after].max() < 0.045 < z["linear"][after].max()


def test_coulomb_time_update_refusals(field_run):
    """The ``coulomb`` update runs the full observer only and needs the drive speeds."""
    conv, rec = field_run
    cc = conv.replace(estimator={"time_update": "coulomb"})
    with pytest.raises(ConfigError, match="full observer only"):
        estimate_recording(cc, rec, {"left": [10, 30, 50, 70]}, i0=2)
    drive = dict(rec.drive)
    drive["speed_tail"] = drive["speed_tail"].copy()
    drive["speed_tail"][5] = np.nan
    with pytest.raises(ConfigError, match="not finite at row 5"):
        estimate_recording(cc, dataclasses.replace(rec, drive=drive), {"left": [10, 30, 50, 70]})
    with pytest.raises(ConfigError, match="time_update"):
        conv.replace(estimator={"time_update": "coulomb-ish"})
