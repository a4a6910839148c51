"""Batch and streaming estimation against independent textbook Kalman loops."""

from __future__ import annotations

import numpy as np
import pytest

from _observer_helpers import simulate_linear, spread_points
from chainwatch._kernels import (
    _band_product,
    aligned_zeros,
    band_layouts,
    build_band,
    pad_states,
    padded_size,
    share_blocks,
    work_size,
)
from chainwatch.conveyor import load_conveyor
from chainwatch.errors import DataError
from chainwatch.estimation import Estimator, compiled_observer, estimate
from chainwatch.metrics import zeta_f, zeta_f_rms
from chainwatch.model import ChainModel
from chainwatch.observer import design_observer


@pytest.fixture(scope="module")
def setup():
    model = ChainModel.from_conveyor(load_conveyor("field_300m"))
    pts = spread_points(model.n, 15)
    obs, _info = design_observer(model, 1e-3, pts)
    y, u, truth = simulate_linear(obs, model, 2500, seed=3)
    return model, obs, y, u, truth


def textbook(obs, y, u, z0, gain_for=None):
    """Plain numpy filter-form loop with dense matrices (independent of the kernels)."""
    z = z0.copy()
    c = obs.output.toarray()
    out = np.empty((y.shape[0], c.shape[0]))
    for k in range(y.shape[0]):
        ok = ~np.isnan(y[k])
        lg = obs.gain if ok.all() else gain_for(ok)
        r = y[k][ok] - obs.h[ok] @ z
        zp = z + lg[:, ok] @ r
        out[k] = c @ zp
        z = obs.ad @ zp + obs.bd @ u[k]
    return out, z


def test_batch_equals_the_textbook_loop(setup):
    model, obs, y, u, _ = setup
    z0 = model.rest_state(240e3)
    res = estimate(obs, y[:600], u[:600], z0=z0)
    ref, zend = textbook(obs, y[:600], u[:600], z0)
    scale = np.abs(ref).max()
    assert np.abs(res.tensions - ref).max() <= 1e-8 * scale
    np.testing.assert_allclose(res.final_state, zend, rtol=1e-8, atol=1e-8 * np.abs(zend).max())
    assert res.tensions.shape == (600, model.n)
    assert res.points == tuple(range(1, model.n + 1))


def test_batch_equals_filterpy_with_the_steady_covariance(setup):
    from filterpy.kalman import KalmanFilter

    model, obs, y, u, _ = setup
    steps = 150
    kf = KalmanFilter(dim_x=obs.n_states, dim_z=obs.n_sensors, dim_u=obs.n_inputs)
    kf.F, kf.B, kf.H = obs.ad, obs.bd, obs.h
    kf.Q, kf.R = obs.process_covariance, obs.r
    z0 = model.rest_state(240e3)
    kf.x = z0.copy()
    kf.P = obs.covariance.copy()  # at the DARE fixed point the gain stays the steady one
    c = obs.output.toarray()
    ref = np.empty((steps, model.n))
    for k in range(steps):
        kf.update(y[k])
        ref[k] = c @ kf.x
        kf.predict(u=u[k])
    res = estimate(obs, y[:steps], u[:steps], z0=z0)
    assert np.abs(res.tensions - ref).max() <= 1e-8 * np.abs(ref).max()


def test_streaming_equals_batch(setup):
    model, obs, y, u, _ = setup
    comp = compiled_observer(obs)
    z0 = model.rest_state(260e3)
    res = estimate(comp, y[:400], u[:400], z0=z0)
    est = Estimator(comp, z0=z0)
    rows = np.array([est.step(y[k], u[k]) for k in range(400)])
    np.testing.assert_allclose(rows, res.tensions, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(est.state, res.final_state, rtol=1e-12, atol=1e-15)
    est.reset(z0)
    out = np.empty(model.n)
    assert est.step(y[0], u[0], out=out) is out
    np.testing.assert_allclose(out, res.tensions[0], rtol=1e-12)


def test_nan_sample_skips_that_sensor(setup):
    model, obs, y, u, _ = setup
    yy = y[:300].copy()
    yy[100, 3] = np.nan
    yy[150, [0, 9, 14]] = np.nan
    yy[200, :] = np.nan  # every sensor missing: pure prediction
    z0 = model.rest_state(250e3)
    res = estimate(obs, yy, u[:300], z0=z0)
    p, h, r = obs.covariance, obs.h, obs.r

    def subset(ok):  # independent optimal update of the steady prior for the subset
        lg = np.zeros_like(obs.gain)
        if ok.any():
            hs = h[ok]
            lg[:, ok] = p @ hs.T @ np.linalg.inv(hs @ p @ hs.T + r[np.ix_(ok, ok)])
        return lg

    ref, _ = textbook(obs, yy, u[:300], z0, gain_for=subset)
    assert np.all(np.isfinite(res.tensions))
    assert np.abs(res.tensions - ref).max() <= 1e-8 * np.abs(ref).max()
    assert np.isnan(res.innovations[100, 3]) and np.isfinite(res.innovations[100, 2])
    # the NaN changed the estimate only from that step on
    clean = estimate(obs, y[:300], u[:300], z0=z0)
    np.testing.assert_array_equal(res.tensions[:100], clean.tensions[:100])
    assert not np.allclose(res.tensions[100], clean.tensions[100])
    # streaming handles the same NaNs identically
    est = Estimator(obs, z0=z0)
    rows = np.array([est.step(yy[k], u[k]) for k in range(300)])
    np.testing.assert_allclose(rows, res.tensions, rtol=1e-12, atol=1e-9)


def test_observer_converges_to_the_true_tensions(setup):
    model, obs, y, u, truth = setup
    z0 = model.rest_state(200e3)  # 50 kN wrong pretension, at rest
    res = estimate(obs, y, u, z0=z0)
    start = zeta_f(res.tensions[0], truth[0])
    late = zeta_f_rms(res.tensions[-500:], truth[-500:])
    assert start > 0.05
    assert late < 0.01
    assert late < start / 10


def test_batch_axis_broadcasts(setup):
    model, obs, y, u, _ = setup
    ys = np.stack([y[:200], y[200:400], y[400:600]])
    res = estimate(obs, ys, u[:200], z0=model.rest_state(250e3))
    assert res.tensions.shape == (3, 200, model.n)
    one = estimate(obs, y[200:400], u[:200], z0=model.rest_state(250e3))
    np.testing.assert_array_equal(res.tensions[1], one.tensions)
    st = estimate(obs, y[:50], u[:50], return_states=True)
    assert st.states.shape == (50, model.n_states)


@pytest.mark.parametrize(
    ("y_shape", "u_shape", "match"),
    [((10, 14), (10, 2), "y: expected"), ((10, 15), (10, 3), "u: expected"),
     ((10, 15), (9, 2), "u: expected 10"), ((15,), (2,), "y: expected")],
)
def test_bad_shapes_are_named(setup, y_shape, u_shape, match):
    _, obs, _, _, _ = setup
    with pytest.raises(DataError, match=match):
        estimate(obs, np.zeros(y_shape), np.zeros(u_shape))


def test_inf_and_nan_inputs_are_errors(setup):
    _, obs, y, u, _ = setup
    yy = y[:10].copy()
    yy[3, 1] = np.inf  # a non-finite reading is a missing sample, not an error
    nan = yy.copy()
    nan[3, 1] = np.nan
    assert np.array_equal(estimate(obs, yy, u[:10]).tensions, estimate(obs, nan, u[:10]).tensions)
    uu = u[:10].copy()
    uu[2, 0] = np.nan
    with pytest.raises(DataError, match="u"):
        estimate(obs, y[:10], uu)
    est = Estimator(obs)
    with pytest.raises(DataError, match="u"):
        est.step(y[0], np.array([np.nan, 0.0]))
    with pytest.raises(DataError, match="y: expected shape"):
        est.step(y[0][:3], u[0])


def test_band_is_exact_to_round_off(setup):
    _, obs, _, _, _ = setup
    comp = compiled_observer(obs, band_tol=1e-15)
    assert comp.band_dropped <= 1e-15
    assert comp.band_width < obs.n_states // 2  # the ring's Ad is effectively banded
    default = compiled_observer(obs)  # band_tol 1e-12: narrower, dropping at most that
    assert default.band_dropped <= 1e-12 and default.band_width < comp.band_width
    with pytest.raises(DataError, match="band_tol"):
        compiled_observer(obs, band_tol=-1.0)


@pytest.mark.parametrize("band_tol", [1e-15, 1e-12])
def test_shared_band_blocks_are_snapped_within_the_tolerance(setup, band_tol):
    _, obs, _, _, _ = setup
    comp = compiled_observer(obs, band_tol=band_tol)
    n, w, npad = comp.n, comp.band_width, comp.npad
    exact, o0, _ = build_band(obs.ad, n, band_tol)
    assert o0 == comp.o0 and exact.shape == (4, w, n)
    snapped = comp.rows.transpose(2, 1, 0)  # (4, w, n): what both kernels multiply by
    norms = np.abs(exact).sum(axis=1).max(axis=1)
    for b in range(4):  # every entry moved by at most band_tol x its Ad block's inf-norm
        assert np.abs(snapped[b] - exact[b]).max() <= band_tol * norms[b]
    change = (np.abs(snapped - exact).sum(axis=1).max(axis=1) / norms).max()
    assert comp.band_snapped == pytest.approx(change, rel=1e-12, abs=1e-300)
    assert 0 < comp.band_snapped <= w * band_tol
    # the uniform strands share runs: fewer distinct runs than blocks of eight rows
    blocks = npad // 8
    assert comp.band_runs == comp.band.shape[0] < blocks
    full = np.zeros((4, w, npad))
    full[:, :, :n] = snapped
    covered = []
    for first, cnt, run, run2 in comp.band_sched.tolist():
        for j in range(abs(cnt)):
            r = run2 if cnt == -2 and j == 1 else run
            blk = first + j
            np.testing.assert_array_equal(
                comp.band[r], full[:, :, 8 * blk:8 * blk + 8].transpose(1, 0, 2))
            covered.append(blk)
    assert covered == list(range(blocks))
    assert np.any(comp.band_sched[:, 1] == 4)  # four blocks of one run in one pass


def test_share_blocks_snaps_only_within_the_tolerance():
    rng = np.random.default_rng(5)
    w, n = 9, 40
    row = rng.normal(size=(4, w, 1))
    dia = np.repeat(row, n, axis=2)
    dia[:, :, 8:16] *= 1 + 4e-16 * rng.normal(size=(4, w, 8))  # round-off: shared
    dia[:, :, 24:32] += 1e-9 * rng.normal(size=(4, w, 8))  # a real difference: kept
    dia[:, :, 36] *= 2.0  # last (padded) block differs anyway
    snapped, src, change = share_blocks(dia, 1e-15)
    np.testing.assert_array_equal(src, [0, 0, 0, 3, 4])
    np.testing.assert_array_equal(snapped[:, :, 8:16], dia[:, :, 0:8])
    np.testing.assert_array_equal(snapped[:, :, 24:40], dia[:, :, 24:40])
    assert 0 < change <= 1e-15 * w
    band, sched, rows = band_layouts(snapped, src)
    assert band.shape == (3, w, 4, 8)
    assert sched.tolist() == [[0, 2, 0, 0], [2, -2, 0, 1], [4, 1, 2, 2]]
    np.testing.assert_array_equal(rows, snapped.transpose(2, 1, 0))
    _, src0, change0 = share_blocks(dia, 0.0)  # 0: only exactly equal blocks share
    np.testing.assert_array_equal(src0, [0, 1, 0, 3, 4])
    assert change0 == 0.0


def test_band_product_passes_match_one_block_at_a_time():
    # every kind of pass (4 and 2 blocks of one run, two blocks of two runs, one block) gives
    # the bits of one block at a time, and the cyclic band product to round-off
    rng = np.random.default_rng(8)
    w, n, o0, m = 11, 60, -5, 2
    npad = padded_size(n)
    blockrows = rng.normal(size=(5, 4, w, 8))
    dia = np.concatenate([blockrows[s] for s in (0, 0, 0, 0, 1, 1, 2, 3)], axis=2)[:, :, :n]
    snapped, src, _ = share_blocks(dia, 0.0)
    band, sched, _ = band_layouts(snapped, src)
    assert sorted(sched[:, 1].tolist()) == [-2, 2, 4]
    singles = np.array([[b, 1, r, r] for b, r in enumerate(np.unique(src, return_inverse=True)[1])])
    nx = work_size(npad, w)
    x = rng.normal(size=2 * n)
    xw = aligned_zeros((2 * nx,))
    for part in range(2):
        pos = np.arange(n + w - 1)
        xw[part * nx + pos] = x[part * n + (pos + o0) % n]
    bdt = pad_states(rng.normal(size=(m, 2 * n)), n)
    u = rng.normal(size=m)
    outs = []
    for sc in (sched, singles):
        z = aligned_zeros((2 * npad,))
        _band_product(band, sc, npad, nx, bdt, u, z, xw)
        outs.append(z)
    np.testing.assert_array_equal(outs[0], outs[1])
    i = np.arange(n)
    ref = np.concatenate([bdt[:, :npad].T @ u, bdt[:, npad:].T @ u])
    for r in range(2):
        for k in range(w):
            cols = (i + o0 + k) % n
            ref[r * npad + i] += dia[2 * r, k] * x[cols] + dia[2 * r + 1, k] * x[n + cols]
    np.testing.assert_allclose(outs[0], ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_lockstep_series_are_bit_identical_to_one_at_a_time(setup):
    model, obs, y, u, _ = setup
    comp = compiled_observer(obs)
    nb, steps = 5, 120
    ys = np.stack([y[k * steps:(k + 1) * steps] for k in range(nb)])
    ys[1, 30, 4] = np.nan  # series use different subset gains at the same step
    ys[3, 30, [0, 7]] = np.nan
    ys[2, 60, :] = np.nan
    z0 = np.stack([model.rest_state(240e3 + 5e3 * k) for k in range(nb)])
    kw = dict(z0=z0, return_states=True)
    lock = estimate(comp, ys, u[:steps], lockstep=True, **kw)
    serial = estimate(comp, ys, u[:steps], lockstep=False, **kw)
    for name in ("tensions", "innovations", "final_state", "states"):
        np.testing.assert_array_equal(getattr(lock, name), getattr(serial, name), err_msg=name)
    one = estimate(comp, ys[3], u[:steps], z0=z0[3], return_states=True)
    np.testing.assert_array_equal(lock.tensions[3], one.tensions)
    np.testing.assert_array_equal(lock.states[3], one.states)
    assert np.isnan(lock.innovations[3, 30, 7]) and np.isfinite(lock.innovations[3, 30, 6])
    # and the lockstep kernel is the textbook filter too
    ref, _ = textbook(obs, ys[1], u[:steps], z0[1], gain_for=obs.subset_gain)
    assert np.abs(lock.tensions[1] - ref).max() <= 1e-8 * np.abs(ref).max()


@pytest.mark.parametrize("nb", [1, 5, 17, 64])
def test_lockstep_chunks_and_remainders_are_bit_identical(setup, nb):
    # eight series per vector: B = 1, 5 (one padded chunk), 17 (two full + one lane), 64
    model, obs, y, u, _ = setup
    comp = compiled_observer(obs)
    steps = 40
    rng = np.random.default_rng(nb)
    ys = y[:steps] + rng.normal(0.0, 2e3, (nb, steps, y.shape[1]))
    ys[nb // 2, 10, 3] = np.nan  # different missing sensors in one chunk at one step
    ys[nb - 1, 10, [1, 2]] = np.nan  # ... and in the last (partial) chunk
    ys[0, 20, :] = np.nan
    ys[:, 30, 5] = np.nan  # shared by all series
    z0 = np.stack([model.rest_state(240e3 + 1e3 * k) for k in range(nb)])
    kw = dict(z0=z0, return_states=True)
    serial = estimate(comp, ys, u[:steps], lockstep=False, **kw)
    for lockstep in (True, None):  # None: full chunks in lockstep, a small remainder serial
        got = estimate(comp, ys, u[:steps], lockstep=lockstep, **kw)
        for name in ("tensions", "innovations", "final_state", "states"):
            np.testing.assert_array_equal(getattr(got, name), getattr(serial, name),
                                          err_msg=f"{name}, lockstep={lockstep}")
    one = estimate(comp, ys[nb - 1], u[:steps], z0=z0[nb - 1])
    np.testing.assert_array_equal(serial.tensions[nb - 1], one.tensions)


@pytest.mark.parametrize("band_tol", [1e-15, 1e-12, 0.0])  # 0: the whole ring, w = n
def test_band_agrees_with_the_dense_filter_over_a_long_run(setup, band_tol):
    model, obs, _, _, _ = setup
    steps = 12000  # 12 s, ~40 closed-loop time constants: any band error has settled
    rng = np.random.default_rng(11)
    y = rng.normal(250e3, 3e3, (steps, obs.n_sensors))
    u = np.tile(model.steady_torques(1.3, (2 / 3, 1 / 3)), (steps, 1))
    z0 = model.rest_state(230e3)
    comp = compiled_observer(obs, band_tol=band_tol)
    assert comp.band_dropped <= band_tol
    res = estimate(comp, y, u, z0=z0)
    ref, zend = textbook(obs, y, u, z0)
    scale = np.abs(ref).max()
    assert np.abs(res.tensions - ref).max() <= 1e-8 * scale
    np.testing.assert_allclose(res.final_state, zend, rtol=1e-8, atol=1e-8 * np.abs(zend).max())


def test_streaming_state_round_trips_the_padded_layout(setup):
    model, obs, y, u, _ = setup
    z0 = model.rest_state(255e3)
    est = Estimator(obs, z0=z0)
    np.testing.assert_array_equal(est.state, z0)
    est.step(y[0], u[0])
    res = estimate(obs, y[:1], u[:1], z0=z0)
    np.testing.assert_array_equal(est.state, res.final_state)
    est.reset()
    np.testing.assert_array_equal(est.state, np.zeros(obs.n_states))


def test_default_band_tolerance_changes_the_estimates_by_round_off_only(setup):
    # the default band (far diagonals below 1e-12 of each block's norm dropped, near-equal
    # blocks snapped) against the whole matrix kept exactly, over a long run: the closed loop
    # does not amplify the truncation beyond ~1e-11 of the tension scale
    obs = setup[1]
    rng = np.random.default_rng(21)
    steps = 3000
    y = rng.normal(0.0, 2e3, (steps, obs.h.shape[0]))
    u = rng.normal(0.0, 1e3, (steps, obs.n_inputs))
    exact = estimate(compiled_observer(obs, band_tol=0.0), y, u).tensions
    default = estimate(compiled_observer(obs), y, u).tensions
    assert np.abs(default - exact).max() <= 1e-11 * np.abs(exact).max()
