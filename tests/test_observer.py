"""Observer design (eqs 7-8): Kalman/DARE gain, pole placement, PBH observability check."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from _observer_helpers import spread_points, uniform_ring
from chainwatch.conveyor import load_conveyor
from chainwatch.errors import DataError, DesignError, NotDetectableError, PointError
from chainwatch.model import ChainModel
from chainwatch.observer import (
    MAX_PLACE_STATES,
    NoiseModel,
    design_observer,
    measurement_matrix,
    model_observability,
    observability,
    solve_dare,
)
from chainwatch.reduction import design_lumped_observer


@pytest.fixture(scope="module")
def field():
    model = ChainModel.from_conveyor(load_conveyor("field_300m"))
    pts = spread_points(model.n, 15)
    obs, info = design_observer(model, 1e-3, pts)
    return model, pts, obs, info


def test_kalman_design_is_stable_and_solves_the_dare(field):
    model, pts, obs, info = field
    assert info.method == "kalman"
    assert info.gain.shape == (model.n_states, len(pts))
    assert info.spectral_radius < 1
    # recompute rho and the DARE residual independently
    cl = obs.ad - obs.ad @ obs.gain @ obs.h
    assert np.isclose(np.abs(np.linalg.eigvals(cl)).max(), info.spectral_radius, rtol=1e-9)
    p, h, r, q, a = obs.covariance, obs.h, obs.r, obs.process_covariance, obs.ad
    s = h @ p @ h.T + r
    ric = a @ p @ a.T - a @ p @ h.T @ np.linalg.solve(s, h @ p @ a.T) + q
    assert np.linalg.norm(ric - p) / np.linalg.norm(p) < 1e-8
    assert info.riccati_residual < 1e-10
    np.testing.assert_allclose(info.innovation_covariance, s, rtol=1e-10)
    assert np.all(np.linalg.eigvalsh(s) > 0)
    np.testing.assert_allclose(obs.gain, p @ h.T @ np.linalg.inv(s), rtol=1e-7, atol=1e-18)
    assert info.slowest_time_constant_s == pytest.approx(-1e-3 / np.log(info.spectral_radius))


def test_default_layout_passes_the_pbh_check(field):
    model, _pts, _obs, info = field
    rep = info.observability
    assert rep is not None and rep.detectable
    assert rep.observable_dim == model.n_states


def test_sda_and_scipy_agree_on_a_small_ring():
    model = uniform_ring(10)
    pts = [2, 5, 8]
    o1, i1 = design_observer(model, 1e-3, pts, riccati="sda")
    o2, i2 = design_observer(model, 1e-3, pts, riccati="scipy")
    np.testing.assert_allclose(o1.gain, o2.gain, rtol=1e-6, atol=1e-12 * np.abs(o2.gain).max())
    assert i1.riccati_iterations > 0 and i2.riccati_iterations == 0
    assert i1.riccati_residual < 1e-10


def test_solve_dare_rejects_unknown_method():
    with pytest.raises(DesignError, match="method"):
        solve_dare(np.eye(2), np.ones((1, 2)), np.eye(2), np.eye(1), method="newton")


def test_pbh_flags_the_translation_in_x_coordinates():
    model = uniform_ring(12)
    n = model.n
    d = model.D.toarray()
    k, c, f, m = (np.diag(model.stiffness_n_per_m), np.diag(model.damping_n_s_per_m),
                  np.diag(model.resistance_n_s_per_m), model.mass_kg)
    ax = np.block([[np.zeros((n, n)), np.eye(n)],
                   [-(d.T @ k @ d) / m[:, None], -(d.T @ c @ d + f) / m[:, None]]])
    sensors = [0, 4, 8]
    hx = np.hstack([k @ d, c @ d])[sensors]
    rep = observability(ax, hx)
    assert not rep.detectable
    assert rep.observable_dim <= 2 * n - 1
    assert any(abs(mo.eigenvalue) < 1e-6 for mo in rep.undetectable_modes)
    # the same sensors in [e; v] coordinates see everything that does not decay
    assert model_observability(model, [1, 5, 9]).detectable


def test_pbh_finds_the_invisible_member_of_each_symmetric_pair():
    model = uniform_ring(12)
    rep = model_observability(model, [3])
    assert rep.detectable  # every invisible mode is damped
    assert rep.observable_dim < model.n_states
    pairs = [mo for mo in rep.weak_modes if mo.multiplicity == 2]
    assert pairs and all(mo.unobservable >= 1 for mo in pairs)
    assert all(mo.frequency_hz > 0 for mo in pairs)
    # two sensors a quarter-ring apart break the symmetry for most pairs
    rep2 = model_observability(model, [3, 6])
    assert rep2.observable_dim > rep.observable_dim


def test_undetectable_layout_raises_and_speed_sensors_fix_it():
    model = uniform_ring(12, f=0.0)  # free uniform velocity: invisible to tension sensors
    with pytest.raises(NotDetectableError, match="unobservable"):
        design_observer(model, 1e-3, [1, 5, 9])
    obs, info = design_observer(model, 1e-3, [1, 5, 9], include_speeds=True)
    assert info.spectral_radius < 1
    assert obs.sensor_names[-2:] == ("omega_head", "omega_tail")


def test_pole_placement_refuses_a_big_model(field):
    model, pts, _, _ = field
    with pytest.raises(DesignError, match="kalman") as exc:
        design_observer(model, 1e-3, pts, method="place", check=False)
    assert str(MAX_PLACE_STATES) in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_pole_placement_on_a_small_lumped_model(field):
    model, _, _, _ = field
    obs, info, lm = design_lumped_observer(model, 15, 1e-3, [12, 37, 61, 85, 110, 134],
                                           method="place")
    assert lm.model.n_states <= MAX_PLACE_STATES
    assert info.spectral_radius < 1
    lam = np.linalg.eigvals(lm.model.A.toarray())
    want = np.sort_complex(np.exp((lam - 20.0) * 1e-3))
    got = np.sort_complex(np.linalg.eigvals(obs.closed_loop()))
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_subset_gain_is_the_kalman_update_for_the_subset(field):
    _, pts, obs, _ = field
    mask = np.ones(len(pts), dtype=bool)
    mask[[2, 7]] = False
    ls = obs.subset_gain(mask)
    hs = obs.h[mask]
    p = obs.covariance
    ref = p @ hs.T @ sla.inv(hs @ p @ hs.T + obs.r[np.ix_(mask, mask)])
    np.testing.assert_allclose(ls[:, mask], ref, rtol=1e-7, atol=1e-16)
    assert np.all(ls[:, ~mask] == 0)
    assert obs.subset_gain(mask) is ls  # cached
    assert np.all(obs.subset_gain(np.zeros(len(pts), dtype=bool)) == 0)


@pytest.mark.parametrize(
    ("kwargs", "err", "match"),
    [
        ({"dt": 0.0}, DataError, "dt"),
        ({"dt": -1e-3}, DataError, "dt"),
        ({"points": [0, 3]}, PointError, "1..12"),
        ({"points": [13]}, PointError, "1..12"),
        ({"points": [2, 2]}, DataError, "twice"),
        ({"points": []}, DataError, "sensor"),
        ({"method": "lqr"}, DesignError, "method"),
        ({"measurement_covariance": np.eye(2)}, DataError, "measurement_covariance"),
    ],
)
def test_bad_design_arguments_are_named(kwargs, err, match):
    model = uniform_ring(12)
    args = {"dt": 1e-3, "points": [1, 5, 9]}
    args.update(kwargs)
    with pytest.raises(err, match=match):
        design_observer(model, args.pop("dt"), args.pop("points"), **args)


def test_noise_model_validates():
    with pytest.raises(DesignError, match="sensor_noise_n"):
        NoiseModel(sensor_noise_n=0.0)
    with pytest.raises(DesignError, match="force_psd"):
        NoiseModel(force_psd_n2_s=-1.0)


def test_measurement_matrix_reads_tensions_and_speeds():
    model = uniform_ring(12)
    h = measurement_matrix(model, [3, 12], include_speeds=True)
    z = np.random.default_rng(1).normal(size=model.n_states)
    t = model.tensions(z)
    np.testing.assert_allclose(h[:2] @ z, t[[2, 11]])
    np.testing.assert_allclose(h[2:] @ z, model.speed_output() @ z)
