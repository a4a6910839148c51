"""The estimators against bad samples: non-finite readings are missing, implausible ones are
refused by the outlier gate and counted; batch and streaming stay bit-identical; the TDEA
pipeline says which sensors delivered data."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from _observer_helpers import simulate_linear, spread_points, uniform_ring
from chainwatch.errors import ConfigError, DataError
from chainwatch.estimation import Estimator, compiled_observer, estimate
from chainwatch.observer import design_observer

GATE = 1e6  # N: a physical limit of the test ring (its tension is ~250 kN)


@pytest.fixture(scope="module")
def ring():
    model = uniform_ring(24)
    obs, _ = design_observer(model, 1e-3, spread_points(model.n, 4))
    comp = compiled_observer(obs)
    y, u, _ = simulate_linear(obs, model, 300, seed=5)
    return comp, y, u, model.steady_state(u[0], 250e3)


def _stream(comp, y, u, z0, gate_n=None):
    est = Estimator(comp, z0=z0, gate_n=gate_n)
    out = np.array([est.step(y[k], u[k]).copy() for k in range(y.shape[0])])
    return out, est


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan, 1e300, -1e12, 1e12])
def test_a_bad_sample_is_skipped_as_if_missing_and_counted(ring, bad):
    comp, y, u, z0 = ring
    yy, ref = y.copy(), y.copy()
    yy[40, 1] = bad
    ref[40, 1] = np.nan
    want = estimate(comp, ref, u, z0=z0).tensions[140]
    res = estimate(comp, yy, u, z0=z0, gate_n=GATE)
    np.testing.assert_allclose(res.tensions[140], want, rtol=1e-9)
    assert res.skipped.tolist() == [0, 1, 0, 0]
    assert res.gated.tolist() == [0, int(np.isfinite(bad)), 0, 0]
    assert np.isnan(res.innovations[40, 1]) and np.isfinite(res.innovations[40, 0])
    out, est = _stream(comp, yy, u, z0, GATE)
    np.testing.assert_allclose(out[140], want, rtol=1e-9)
    assert est.skipped.tolist() == [0, 1, 0, 0]
    assert est.gated.tolist() == res.gated.tolist()
    assert np.array_equal(out, res.tensions)
    est.reset(z0)
    assert est.skipped.tolist() == [0, 0, 0, 0] and est.gate_n == GATE


def test_without_the_gate_an_absurd_sample_swamps_the_estimate_and_inf_does_not(ring):
    comp, y, u, z0 = ring
    yy = y.copy()
    yy[40, 1] = 1e300
    assert np.abs(estimate(comp, yy, u, z0=z0).tensions[140]).max() > 1e200
    yy[40, 1] = np.inf  # a non-finite reading is missing, gate or none: no NaN forever
    out, est = _stream(comp, yy, u, z0)
    assert np.all(np.isfinite(out)) and est.skipped.tolist() == [0, 1, 0, 0]
    assert est.gated.tolist() == [0, 0, 0, 0]


def test_every_reading_of_a_sample_refused_is_a_pure_prediction(ring):
    comp, y, u, z0 = ring
    yy, ref = y.copy(), y.copy()
    yy[40] = [1e12, np.inf, np.nan, -1e300]
    ref[40] = np.nan
    res = estimate(comp, yy, u, z0=z0, gate_n=GATE)
    assert np.array_equal(res.tensions, estimate(comp, ref, u, z0=z0).tensions)
    assert res.skipped.tolist() == [1, 1, 1, 1] and res.gated.tolist() == [1, 0, 0, 1]


def test_the_gate_and_the_inputs_are_checked(ring):
    comp, y, u, _ = ring
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(DataError, match="gate_n: the outlier gate must be a finite force"):
            estimate(comp, y, u, gate_n=bad)
        with pytest.raises(DataError, match="gate_n"):
            Estimator(comp, gate_n=bad)
    uu = u.copy()
    uu[7, 1] = np.inf
    with pytest.raises(DataError, match=r"u: contains NaN or inf values \(time index 7\)"):
        estimate(comp, y, uu, gate_n=GATE)
    with pytest.raises(DataError, match="u: inputs must be finite"):
        Estimator(comp, gate_n=GATE).step(y[0], uu[7])


_OUTLIERS = st.sampled_from([1e12, -1e12, 1e300, -1e300, 3e6, 2e5, np.nan, np.inf])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_bad=st.integers(0, 6),
       gated=st.booleans(), values=st.lists(_OUTLIERS, min_size=6, max_size=6),
       noise=st.floats(1.0, 5e4))
def test_streaming_equals_batch_bit_for_bit_with_and_without_the_gate(ring, seed, n_bad, gated,
                                                                      values, noise):
    comp, y, u, z0 = ring
    rng = np.random.default_rng(seed)
    t_len = 60
    yy = y[:t_len] + rng.normal(0.0, noise, (t_len, 4))
    for v, k, j in zip(values[:n_bad], rng.integers(0, t_len, n_bad), rng.integers(0, 4, n_bad),
                       strict=True):
        yy[k, j] = v
    gate = GATE if gated else None
    res = estimate(comp, yy, u[:t_len], z0=z0, gate_n=gate)
    out, est = _stream(comp, yy, u[:t_len], z0, gate)
    assert out.tobytes() == res.tensions.tobytes()
    assert np.array_equal(est.skipped, res.skipped) and np.array_equal(est.gated, res.gated)
    assert est.state.tobytes() == res.final_state.tobytes()
    # and a batch of series, in lockstep and one by one, is each series alone
    yb = np.stack([yy, y[:t_len], yy[::-1].copy(), yy, y[:t_len], yy, yy, y[:t_len], yy])
    for lockstep in (True, False):
        rb = estimate(comp, yb, u[:t_len], z0=z0, gate_n=gate, lockstep=lockstep)
        assert rb.tensions[0].tobytes() == res.tensions.tobytes()
        assert np.array_equal(rb.skipped[3], res.skipped)
        alone = estimate(comp, yb[2], u[:t_len], z0=z0, gate_n=gate)
        assert rb.tensions[2].tobytes() == alone.tensions.tobytes()


# ------------------------------------------------------------------ the TDEA pipeline
@pytest.fixture(scope="module")
def lab_run():
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate

    conv = load_conveyor("paper_lab")
    sensors = {"left": [10, 60, 110], "right": [10, 60, 110]}
    return conv, simulate(conv, 0.3, 1000.0, 3, sensors=sensors)


def _with_left(rec, change):
    from chainwatch.recording import Recording

    mt = dict(rec.measured_tension)
    mt["left"] = mt["left"].copy()
    change(mt["left"])
    return Recording(rec.time, rec.drive, rec.sensor_points, mt, rec.true_tension, rec.metadata)


def test_a_side_with_no_working_sensor_is_refused(lab_run):
    from chainwatch.tdea import estimate_recording

    conv, rec = lab_run
    dead = _with_left(rec, lambda m: m.fill(np.nan))
    msg = (r"left chain: no tension sensor delivered a sample \(tension_left_10, "
           r"tension_left_60, tension_left_110: all 301 samples missing\): nothing to estimate")
    with pytest.raises(ConfigError, match=msg):
        estimate_recording(conv, dead)
    from chainwatch.tdea import _listing

    names = [f"tension_left_{p}" for p in (10, 60, 85, 110)]
    assert _listing(names) == "tension_left_10 ... tension_left_110, 4 sensors"


def test_a_sensor_with_no_sample_is_left_out_with_a_warning_and_counts_are_kept(lab_run):
    from chainwatch.tdea import estimate_recording, outlier_gate_n

    conv, rec = lab_run

    def change(m):
        m[:, 1] = np.nan  # tension_left_60 never delivers
        m[5:9, 0] = np.nan
        m[20, 0] = np.inf
        m[30, 2] = 1e12

    est = estimate_recording(conv, _with_left(rec, change))
    left = est.metadata["sides"]["left"]
    assert left["sensors"] == [10, 110] and left["sensors_without_data"] == [60]
    assert left["samples"] == 301
    assert left["missing_samples"] == {"tension_left_10": 4, "tension_left_110": 0}
    assert left["non_finite_samples"] == {"tension_left_10": 1, "tension_left_110": 0}
    assert left["gated_samples"] == {"tension_left_10": 0, "tension_left_110": 1}
    assert est.metadata["gate_n"] == outlier_gate_n(conv) == 2 * conv.spec.chain.mbf_n
    right = est.metadata["sides"]["right"]
    assert right["sensors"] == [10, 60, 110] and right["sensors_without_data"] == []
    warned = est.metadata["warnings"]
    assert warned[0] == ("left chain: tension_left_60 delivered no sample (all 301 missing): "
                         "left out of the estimate; check that sensor")
    assert any("tension_left_10 has 1 infinite reading(s)" in w for w in warned)
    assert any("1 reading(s) of tension_left_110 refused as implausible" in w for w in warned)
    assert len(warned) == 3
    assert np.all(np.isfinite(est.tensions["left"]))
    clean = estimate_recording(conv, rec)
    assert clean.metadata["warnings"] == []


def test_estimate_command_prints_the_warnings_and_refuses_a_dead_side(lab_run, tmp_path):
    from chainwatch.cli import cli
    from chainwatch.recording import write_recording

    _, rec = lab_run

    def one_dead(m):
        m[:, 1] = np.nan

    src = write_recording(_with_left(rec, one_dead), tmp_path / "r.parquet")
    r = CliRunner().invoke(cli, ["estimate", "paper_lab", str(src), "--out",
                                 str(tmp_path / "e.parquet")])
    assert r.exit_code == 0, r.output
    assert ("warning: left chain: tension_left_60 delivered no sample (all 301 missing): left "
            "out of the estimate; check that sensor") in r.output
    assert "left: 2 sensors" in r.output and "right: 3 sensors" in r.output
    dead = write_recording(_with_left(rec, lambda m: m.fill(np.nan)), tmp_path / "d.parquet")
    r = CliRunner().invoke(cli, ["estimate", "paper_lab", str(dead), "--out",
                                 str(tmp_path / "d_est.parquet")])
    assert r.exit_code == 2
    assert "error: left chain: no tension sensor delivered a sample" in r.output
    assert not (tmp_path / "d_est.parquet").exists()


@pytest.mark.parametrize("chunk", [1, 7, 64, 300])
def test_a_series_run_at_once_is_the_step_by_step_run_bit_for_bit(ring, chunk):
    """Estimator.run over chunks of samples with a dropout of one sensor (one pattern, then
    another), a reading refused by the gate and an inf: the innovations, tensions, final
    state and counts of stepping each sample."""
    comp, y, u, z0 = ring
    yy = y.copy()
    yy[50:120, 2] = np.nan  # a sensor out for a while
    yy[90:95, 0] = np.nan  # a second one on top (another pattern)
    yy[150, 1] = 1e12  # refused by the gate
    yy[200, 3] = np.inf
    out, ref = _stream(comp, yy, u, z0, GATE)
    want_r = np.array([_stream(comp, yy[:k + 1], u[:k + 1], z0, GATE)[1].innovation
                       for k in (49, 50, 92, 150, 200)])
    est = Estimator(comp, z0=z0, gate_n=GATE)
    innov = np.empty(yy.shape)
    tens = np.empty(out.shape)
    for a in range(0, yy.shape[0], chunk):
        est.run(yy[a:a + chunk], u[a:a + chunk], innov[a:a + chunk], tens[a:a + chunk])
    assert np.array_equal(tens, out)
    assert np.array_equal(innov[[49, 50, 92, 150, 200]], want_r, equal_nan=True)
    assert np.array_equal(est.state, ref.state)
    assert est.skipped.tolist() == ref.skipped.tolist() == [5, 1, 70, 1]
    assert est.gated.tolist() == ref.gated.tolist() == [0, 1, 0, 0]
    with pytest.raises(DataError, match="finite"):
        est.run(yy[:3], np.full((3, 2), np.nan), innov[:3])
