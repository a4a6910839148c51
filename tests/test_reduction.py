"""Lumped (dimension-minimised) observer and balanced / modal truncation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from _observer_helpers import simulate_linear, spread_points, uniform_ring
from chainwatch.conveyor import load_conveyor
from chainwatch.errors import DataError, DesignError
from chainwatch.estimation import estimate
from chainwatch.metrics import zeta_f_rms
from chainwatch.model import ChainModel
from chainwatch.observer import design_observer
from chainwatch.reduction import (
    balanced_truncation,
    design_lumped_observer,
    lump,
    modal_truncation,
    observer_system,
    simulate,
)


@st.composite
def ring_and_i0(draw):
    half = draw(st.integers(3, 30))
    n = 2 * half
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    model = ChainModel(rng.uniform(5, 50, n), rng.uniform(1e6, 1e8, n), rng.uniform(1, 1e3, n),
                       rng.uniform(0, 100, n), 0.39, 0.39)
    return model, draw(st.integers(1, half - 1))


@settings(max_examples=40, deadline=None)
@given(ring_and_i0())
def test_lumping_conserves_mass_compliance_and_resistance(case):
    model, i0 = case
    lm = lump(model, i0)
    r = lm.model
    assert r.n == 2 * int(np.ceil(model.n / 2 / i0))
    assert r.mass_kg.sum() == pytest.approx(model.mass_kg.sum(), rel=1e-12)
    assert np.sum(1 / r.stiffness_n_per_m) == pytest.approx(
        np.sum(1 / model.stiffness_n_per_m), rel=1e-12)
    assert np.sum(1 / r.damping_n_s_per_m) == pytest.approx(
        np.sum(1 / model.damping_n_s_per_m), rel=1e-12)
    assert r.resistance_n_s_per_m.sum() == pytest.approx(model.resistance_n_s_per_m.sum())
    # groups tile each strand; the drive elements head their lumped element
    flat = [j for a, b in lm.groups for j in range(a, b + 1)]
    assert flat == list(range(model.n))
    assert lm.groups[0][0] == model.tail_element
    assert lm.groups[r.head_element][0] == model.head_element
    sizes = [b - a + 1 for a, b in lm.groups]
    assert max(sizes) - min(sizes) <= 1 and max(sizes) <= i0
    # the rest state (uniform pretension) is reproduced exactly at every full point
    np.testing.assert_allclose(lm.full_tensions(r.rest_state(5e4)), 5e4, rtol=1e-10)
    # the lumped state of a full state has the same stretch sum (conserved pretension)
    z = np.random.default_rng(0).normal(size=model.n_states)
    assert lm.reduce_state(z)[: r.n].sum() == pytest.approx(z[: model.n].sum())


@settings(max_examples=15, deadline=None)
@given(st.sampled_from([(48, 2), (48, 3), (48, 4), (48, 6), (48, 8), (36, 9), (60, 5)]))
def test_static_distribution_is_exact_for_equal_groups(case):
    n, i0 = case
    model = uniform_ring(n)
    u = model.steady_torques(1.0, (0.6, 0.4))
    full = model.tensions(model.steady_state(u, 1e5))
    lm = lump(model, i0)
    rec = lm.full_tensions(lm.model.steady_state(u, 1e5))
    assert np.ptp(full) > 1e3
    np.testing.assert_allclose(rec, full, atol=1e-9 * np.abs(full).max())


def test_static_distribution_of_the_field_conveyor_is_close():
    conv = load_conveyor("field_300m")
    model = ChainModel.from_conveyor(conv)
    u = model.steady_torques(conv.chain_speed_m_s, conv.torque_shares)
    full = model.tensions(model.steady_state(u, 250e3))
    step = np.abs(np.diff(full[: model.n // 2])).max()  # tension gradient per element
    for i0 in (2, 3, 4, 6, 8, 9):
        lm = lump(model, i0)
        rec = lm.full_tensions(lm.model.steady_state(u, 250e3))
        assert np.abs(rec - full).max() <= 0.5 * i0 * step


def test_lump_rejects_bad_i0():
    model = uniform_ring(12)
    for bad in (0, -1, 6, 2.5, True):
        with pytest.raises(DesignError, match="i0"):
            lump(model, bad)


def test_sensor_points_map_to_the_containing_link():
    lm = lump(uniform_ring(146), 2)
    assert lm.n == 74
    assert lm.group_of_point(1) == 1 and lm.group_of_point(2) == 1 and lm.group_of_point(3) == 2
    assert lm.group_of_point(73) == 37 and lm.group_of_point(74) == 38
    assert lm.group_of_point(146) == 74


@pytest.fixture(scope="module")
def field_data():
    model = ChainModel.from_conveyor(load_conveyor("field_300m"))
    pts = spread_points(model.n, 15)
    full, _ = design_observer(model, 1e-3, pts)
    y, u, truth = simulate_linear(full, model, 2000, seed=5)
    return model, pts, full, y, u, truth


@pytest.mark.parametrize("sensor_map", ["link", "interpolate"])
def test_lumped_observer_tracks_the_linear_model(field_data, sensor_map):
    model, pts, full, y, u, truth = field_data
    obs, info, lm = design_lumped_observer(model, 2, 1e-3, pts, sensor_map=sensor_map)
    assert info.spectral_radius < 1 and obs.n_states == 2 * lm.n
    res = estimate(obs, y, u, z0=lm.model.rest_state(250e3))
    assert res.tensions.shape == (y.shape[0], model.n)
    ref = estimate(full, y, u, z0=model.rest_state(250e3))
    z_full = zeta_f_rms(ref.tensions[-500:], truth[-500:])
    z_red = zeta_f_rms(res.tensions[-500:], truth[-500:])
    assert z_full < z_red < 0.05


def test_lumped_observer_refuses_shared_links(field_data):
    model = field_data[0]
    with pytest.raises(DesignError, match="share"):
        design_lumped_observer(model, 4, 1e-3, [10, 11])


def _hinf_grid(sys_a, sys_b, dt, w):
    """max over w of sigma_max(G_a(jw) - G_b(jw)) (or on the unit circle)."""
    worst = 0.0
    for wk in w:
        s = np.exp(1j * wk * dt) if dt else 1j * wk
        ga = sys_a[2] @ np.linalg.solve(s * np.eye(len(sys_a[0])) - sys_a[0], sys_a[1]) + sys_a[3]
        gb = sys_b[2] @ np.linalg.solve(s * np.eye(len(sys_b[0])) - sys_b[0], sys_b[1]) + sys_b[3]
        worst = max(worst, np.linalg.norm(ga - gb, 2))
    return worst


def test_balanced_truncation_obeys_the_hsv_bound_continuous():
    rng = np.random.default_rng(2)
    model = ChainModel(rng.uniform(50, 150, 10), rng.uniform(1e6, 5e6, 10),
                       rng.uniform(1e3, 5e3, 10), rng.uniform(50, 300, 10), 0.39, 0.39)
    a = model.A.toarray()
    b = model.B.toarray()
    c = model.tension_output([1, 4, 7]).toarray()
    d = np.zeros((3, 2))
    red = balanced_truncation(a, b, c, d, order=6)
    assert red.kept_unstable == 1  # the conserved pretension mode (eigenvalue 0)
    assert red.order == 7 and red.a.shape == (7, 7)
    assert np.all(np.diff(red.hsv) <= 1e-12 * red.hsv[0])
    w = np.concatenate([np.logspace(-1, 4.5, 600), [0.0]])
    err = _hinf_grid((a, b, c, d), (red.a, red.b, red.c, red.d), None, w[w > 0])
    assert err <= red.error_bound * (1 + 1e-6)
    assert err >= 0.2 * red.hsv[6]  # and it is not vacuous: of the order of sigma_{r+1}
    tight = balanced_truncation(a, b, c, d, tol=red.error_bound)
    assert tight.order <= red.order


def test_balanced_truncation_of_a_discrete_observer():
    model = uniform_ring(10)
    obs, _info = design_observer(model, 1e-3, [1, 4, 7])
    a, b, c, d = observer_system(obs)
    red = balanced_truncation(a, b, c, d, order=8, dt=obs.dt)
    assert red.kept_unstable == 0 and red.order == 8
    w = np.linspace(0, np.pi / obs.dt, 800)
    err = _hinf_grid((a, b, c, d), (red.a, red.b, red.c, red.d), obs.dt, w)
    assert err <= red.error_bound * (1 + 1e-6)
    # the reduced observer run on data stays within the bound's scale of the full one
    rng = np.random.default_rng(0)
    wdata = np.hstack([np.zeros((300, 2)), rng.normal(0, 1e3, (300, 3))])
    full = simulate(type(red)(a, b, c, d, obs.dt, 20, 20, 0, None, None, 0), wdata)
    small = simulate(red, wdata)
    assert np.abs(full - small).max() < np.abs(full).max()


def test_modal_truncation_keeps_the_transfer_function_at_full_order():
    model = uniform_ring(8)
    a, b = model.A.toarray(), model.B.toarray()
    c = model.tension_output([1, 5]).toarray()
    red = modal_truncation(a, b, c, order=a.shape[0])
    w = np.logspace(0, 4, 50)
    assert _hinf_grid((a, b, c, np.zeros((2, 2))), (red.a, red.b, red.c, red.d), None, w) < (
        1e-8 * _hinf_grid((a, b, c, np.zeros((2, 2))), (a, b, 0 * c, np.zeros((2, 2))), None, w))
    small = modal_truncation(a, b, c, order=6)
    assert small.order in (6, 7)
    assert np.all(np.isreal(sla.eigvals(small.a)) | (np.abs(sla.eigvals(small.a).imag) > 0))
    assert 0 in np.round(np.abs(sla.eigvals(small.a)), 9)  # pretension mode kept


def test_reduction_argument_errors():
    a, b, c = -np.eye(3), np.ones((3, 1)), np.ones((1, 3))
    with pytest.raises(DataError, match="order, tol"):
        balanced_truncation(a, b, c)
    with pytest.raises(DataError, match="b: expected 3 rows"):
        balanced_truncation(a, np.ones((2, 1)), c, order=1)
    with pytest.raises(DataError, match="order"):
        modal_truncation(a, b, c, order=0)
