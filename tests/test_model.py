"""Linear model (paper eqs 1-6) against analytic solutions and an independent implementation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.adapters import to_control, to_scipy
from chainwatch.conveyor import load_conveyor
from chainwatch.discretise import zoh
from chainwatch.errors import ModelError
from chainwatch.model import ChainModel
from chainwatch.modes import damped_modes, undamped_modes


def uniform_ring(n, m=10.0, k=1e7, c=0.0, f=0.0, r=0.39):
    return ChainModel(np.full(n, m), np.full(n, k), np.full(n, c), np.full(n, f), r, r)


def random_ring(n, seed):
    rng = np.random.default_rng(seed)
    return ChainModel(
        rng.uniform(5, 20, n),
        rng.uniform(5e6, 2e7, n),
        rng.uniform(50, 500, n),
        rng.uniform(0, 50, n),
        rng.uniform(0.3, 0.5),
        rng.uniform(0.3, 0.5),
    )


# ----------------------------------------------------------------- natural frequencies
@pytest.mark.parametrize("n", [4, 10, 146, 292])
def test_free_ring_frequencies_analytic(n):
    m, k = 7.37, 1.25e9
    freqs = undamped_modes(uniform_ring(n, m, k)).frequencies_hz
    j = np.arange(n)
    exact = np.sort(np.sqrt(k / m) / np.pi * np.sin(np.pi * j / n))
    assert freqs[0] == 0.0
    np.testing.assert_allclose(freqs[1:], exact[1:], rtol=1e-9)
    assert np.all(np.diff(freqs) >= 0)


def test_mode_shapes_mass_normalised():
    model = random_ring(12, 1)
    modes = undamped_modes(model)
    phi = modes.shapes
    np.testing.assert_allclose(phi.T @ (model.mass_kg[:, None] * phi), np.eye(12), atol=1e-10)
    d = model.D.toarray()
    kmat = d.T @ (model.stiffness_n_per_m[:, None] * d)
    omega2 = (2 * np.pi * modes.frequencies_hz) ** 2
    np.testing.assert_allclose(phi.T @ kmat @ phi, np.diag(omega2), atol=1e-6 * omega2.max())


def test_damped_modes_uniform_ring():
    # stiffness-proportional damping c = beta k: zeta_j = beta omega_j / 2 for each elastic mode
    n, m, k, beta = 20, 10.0, 1e6, 1e-4
    model = uniform_ring(n, m, k, c=beta * k)
    dm = damped_modes(model)
    osc = np.abs(dm.eigenvalues.imag) > 1e-9
    omega_d = np.abs(dm.eigenvalues[osc])
    np.testing.assert_allclose(dm.damping_ratios[osc], beta * omega_d / 2, rtol=1e-8)
    # two zero eigenvalues: pretension mode and the free uniform velocity (f = 0)
    assert np.sum(np.abs(dm.eigenvalues) < 1e-8) == 2


def test_preset_first_mode_damping_ratio():
    conv = load_conveyor("paper_lab")
    model = ChainModel.from_conveyor(conv)
    model = ChainModel(
        model.mass_kg, model.stiffness_n_per_m, model.damping_n_s_per_m, 0 * model.mass_kg,
        model.radius_head_m, model.radius_tail_m,
    )
    dm = damped_modes(model)
    osc = np.abs(dm.eigenvalues.imag) > 1e-6
    assert dm.damping_ratios[osc][0] == pytest.approx(0.05, rel=1e-6)


# ----------------------------------------------------------------- steady tension
def closed_form_steady(n, f_carry, f_return, v0, share_head, pretension):
    """Steady tensions of a uniform-stiffness ring with uniform resistance on each strand."""
    n2 = n // 2
    total = v0 * (n2 * f_carry + n2 * f_return)
    f_head = share_head * total
    offs = np.empty(n)
    offs[:n2] = np.arange(n2) * f_carry * v0  # T_i = T_1 + (i - 1) f_c v0, i = 1..n/2
    offs[n2] = offs[n2 - 1] + f_return * v0 - f_head  # across the head sprocket (element n/2+1)
    offs[n2:] = offs[n2] + np.arange(n - n2) * f_return * v0  # return strand
    return pretension - offs.mean() + offs  # uniform k: the mean tension is the pretension


def test_steady_tension_field_preset_closed_form():
    conv = load_conveyor("field_300m")
    model = ChainModel.from_conveyor(conv)
    f = model.resistance_n_s_per_m
    v0 = conv.chain_speed_m_s
    u = model.steady_torques(v0, conv.torque_shares)
    z = model.steady_state(u, conv.spec.tension.pretension_n)
    expect = closed_form_steady(conv.n, f[0], f[-1], v0, conv.torque_shares[0],
                                conv.spec.tension.pretension_n)
    np.testing.assert_allclose(model.tensions(z), expect, rtol=1e-9)
    np.testing.assert_allclose(z[conv.n:], v0, rtol=1e-9)
    # the rise along the carrying strand is the friction integral of eqs (1)-(4)
    t = model.tensions(z)
    rise = t[conv.n // 2 - 1] - t[0]
    assert rise == pytest.approx(conv.carrying_resistance_n_per_m * conv.element_length_m
                                 * (conv.n // 2 - 1), rel=1e-9)
    assert np.argmax(t) == conv.n // 2 - 1 and np.argmin(t[: conv.n // 2]) == 0


@settings(max_examples=25, deadline=None)
@given(
    half=st.integers(2, 40),
    f_carry=st.floats(0.1, 1e4),
    f_return=st.floats(0.0, 1e4),
    v0=st.floats(0.1, 3.0),
    share=st.floats(0.05, 0.95),
    pretension=st.floats(0, 5e5),
)
def test_steady_tension_closed_form_property(half, f_carry, f_return, v0, share, pretension):
    n = 2 * half
    f = np.concatenate([np.full(half, f_carry), np.full(half, f_return)])
    model = ChainModel(np.full(n, 50.0), np.full(n, 5e7), np.full(n, 1e4), f, 0.39, 0.39)
    u = model.steady_torques(v0, (share, 1 - share))
    z = model.steady_state(u, pretension)
    expect = closed_form_steady(n, f_carry, f_return, v0, share, pretension)
    scale = max(np.abs(expect).max(), 1.0)
    np.testing.assert_allclose(model.tensions(z), expect, atol=1e-8 * scale)


def test_steady_state_without_resistance_is_rest():
    model = uniform_ring(8, f=0.0)
    z = model.steady_state(np.zeros(2), 1000.0)
    np.testing.assert_allclose(model.tensions(z), 1000.0)
    np.testing.assert_allclose(z[8:], 0.0, atol=1e-12)
    with pytest.raises(ModelError, match="no equilibrium"):
        model.steady_state(np.array([100.0, 0.0]), 1000.0)


# ----------------------------------------------------------------- energy
def test_energy_conserved_without_damping_and_resistance():
    model = uniform_ring(30, m=5.0, k=2e6)
    rng = np.random.default_rng(3)
    z = model.rest_state(2e4) + np.concatenate([rng.normal(0, 1e-3, 30), rng.normal(0, 0.5, 30)])
    ad, _ = zoh(model.A, model.B, 1e-3)
    e0 = model.energy(z)
    for _ in range(2000):
        z = ad @ z
    assert model.energy(z) == pytest.approx(e0, rel=1e-9)


def test_energy_decays_with_damping_and_resistance():
    model = random_ring(30, 5)
    rng = np.random.default_rng(4)
    z = model.rest_state(2e4) + np.concatenate([rng.normal(0, 1e-4, 30), rng.normal(0, 0.5, 30)])
    ad, _ = zoh(model.A, model.B, 1e-4)
    energies = []
    for _ in range(3000):
        z = ad @ z
        energies.append(model.energy(z))
    energies = np.array(energies)
    assert np.all(np.diff(energies) <= 1e-12 * energies[0])
    assert energies[-1] < 0.99 * energies[0]


def test_energy_rate_equals_dissipation_plus_power():
    # dE/dt = -(Dv)^T C (Dv) - v^T F v + v^T B u, evaluated on the continuous A, B
    model = random_ring(16, 6)
    rng = np.random.default_rng(7)
    z = rng.normal(size=32)
    u = rng.normal(size=2) * 100
    zdot = model.A @ z + model.B @ u
    n = 16
    e, v = z[:n], z[n:]
    de = np.sum(model.mass_kg * v * zdot[n:]) + np.sum(model.stiffness_n_per_m * e * zdot[:n])
    dv = np.roll(v, -1) - v
    expect = (-np.sum(model.damping_n_s_per_m * dv**2) - np.sum(model.resistance_n_s_per_m * v**2)
              + v @ (model.B.toarray()[n:] * model.mass_kg[:, None]) @ u)
    assert de == pytest.approx(expect, rel=1e-10)


# ----------------------------------------------------------------- discretisation
def test_zoh_matches_expm_and_fine_rk4():
    conv = load_conveyor("paper_lab")
    model = ChainModel.from_conveyor(conv)
    dt = 1e-3
    ad, bd = zoh(model.A, model.B, dt)
    a = model.A.toarray()
    np.testing.assert_allclose(ad, sla.expm(a * dt), atol=1e-12, rtol=1e-10)
    # fine RK4 on z' = A z + B u with u held, from a disturbed state
    rng = np.random.default_rng(0)
    u = model.steady_torques(conv.chain_speed_m_s, conv.torque_shares)
    noise = np.concatenate([rng.normal(0, 1e-6, 146), rng.normal(0, 1e-2, 146)])
    z0 = model.rest_state(3e4) + noise
    asp, bu = model.A, model.B @ u
    h = dt / 2000  # |lambda|max ~ 9e4 1/s: RK4 needs h < 3e-5 s

    def rhs(z):
        return asp @ z + bu

    z = z0.copy()
    for _ in range(2000):
        k1 = rhs(z)
        k2 = rhs(z + h / 2 * k1)
        k3 = rhs(z + h / 2 * k2)
        k4 = rhs(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    exact = ad @ z0 + bd @ u
    scale = np.abs(exact - z0).max()
    np.testing.assert_allclose(exact, z, atol=1e-7 * scale)


def test_zoh_rejects_bad_input():
    with pytest.raises(ValueError, match="dt"):
        zoh(np.eye(2), np.ones((2, 1)), 0.0)
    with pytest.raises(ValueError, match="shape"):
        zoh(np.eye(3), np.ones((2, 1)), 0.1)


def test_scipy_adapter_discrete_equals_zoh():
    model = random_ring(10, 2)
    sys = to_scipy(model, [1, 5], dt=0.01)
    ad, bd = zoh(model.A, model.B, 0.01)
    np.testing.assert_allclose(sys.A, ad)
    np.testing.assert_allclose(sys.B, bd)
    assert sys.C.shape == (2, 20)


# ----------------------------------------------------------------- independent python-control model
def paper_xv_model(m, k, c, f, rh, rt):
    """Eqs (1)-(4) transcribed literally in the paper's coordinates Z = [x; x'] (control.ss).

    Outputs: tensions T_i = k_i (x_{i+1} - x_i) + c_i (x'_{i+1} - x'_i) at every contact point.
    """
    import control

    n = m.size
    mass = np.diag(m)
    stiff = np.zeros((n, n))
    damp = np.zeros((n, n))
    for j in range(n):  # element j (0-based) between links j-1 and j
        jm, jp = (j - 1) % n, (j + 1) % n
        stiff[j, j] += k[jm] + k[j]
        stiff[j, jm] -= k[jm]
        stiff[j, jp] -= k[j]
        damp[j, j] += c[jm] + c[j] + f[j]
        damp[j, jm] -= c[jm]
        damp[j, jp] -= c[j]
    force = np.zeros((n, 2))
    force[n // 2, 0] = 1 / rh  # eq (2): head torque on element n/2 + 1
    force[0, 1] = 1 / rt  # eq (1): tail torque on element 1
    minv = np.linalg.inv(mass)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ stiff, -minv @ damp]])
    b = np.vstack([np.zeros((n, 2)), minv @ force])
    rel = np.roll(np.eye(n), 1, axis=1) - np.eye(n)  # (x_{i+1} - x_i)
    cout = np.hstack([k[:, None] * rel, c[:, None] * rel])
    return control.ss(a, b, cout, np.zeros((n, 2)))


@pytest.mark.parametrize("which", ["random", "paper_lab"])
def test_matches_independent_control_model(which):
    pytest.importorskip("control")
    if which == "random":
        model = random_ring(24, 11)
    else:
        model = ChainModel.from_conveyor(load_conveyor("paper_lab"))
    ref = paper_xv_model(
        model.mass_kg, model.stiffness_n_per_m, model.damping_n_s_per_m,
        model.resistance_n_s_per_m, model.radius_head_m, model.radius_tail_m,
    )
    ours = to_control(model)
    assert ours.input_labels == ["torque_head", "torque_tail"]
    assert ours.output_labels[0] == "tension_1"
    # same spectrum: the paper's translation eigenvalue 0 is our pretension eigenvalue 0
    lam_ref = np.sort_complex(np.linalg.eigvals(ref.A))
    lam_our = np.sort_complex(np.linalg.eigvals(ours.A))
    scale = np.abs(lam_ref).max()
    np.testing.assert_allclose(lam_our, lam_ref, atol=1e-7 * scale)
    # same transfer functions from torques to every contact tension
    for w in [0.3, 5.0, 60.0, 700.0]:
        g_ref = ref(1j * w)
        g_our = ours(1j * w)
        # dense solves of (sI - A) at low s are ill-conditioned to ~1e-7 of the largest entry;
        # a wrong matrix entry shows as an O(1) difference
        np.testing.assert_allclose(g_our, g_ref, rtol=1e-6, atol=1e-6 * np.abs(g_ref).max())


# ----------------------------------------------------------------- structure and validation
def test_matrix_structure():
    model = ChainModel.from_conveyor(load_conveyor("paper_lab"))
    a, b = model.A, model.B
    assert a.shape == (292, 292) and b.shape == (292, 2)
    assert a.nnz < 8 * 292  # banded ring, sparse
    h = model.tension_output([1, 73, 146])
    assert h.shape == (3, 292)
    s = model.speed_output() @ np.concatenate([np.zeros(146), np.full(146, 1.0)])
    np.testing.assert_allclose(s, 1.0 / model.radius_head_m)
    # tension of a pure rigid translation is zero: [e; v] has no translation state
    z = np.concatenate([np.zeros(146), np.ones(146)])
    np.testing.assert_allclose(model.tension_output() @ z, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mass_kg": np.ones(5)}, "even"),
        ({"mass_kg": -np.ones(6)}, "mass_kg"),
        ({"stiffness_n_per_m": -np.ones(6)}, "stiffness_n_per_m"),
        ({"damping_n_s_per_m": np.ones(4)}, "damping_n_s_per_m: expected 6"),
        ({"resistance_n_s_per_m": np.full(6, np.nan)}, "finite"),
        ({"radius_head_m": 0.0}, "radius_head_m"),
    ],
)
def test_model_validation(kwargs, match):
    base = {
        "mass_kg": np.ones(6),
        "stiffness_n_per_m": np.ones(6),
        "damping_n_s_per_m": np.zeros(6),
        "resistance_n_s_per_m": np.zeros(6),
        "radius_head_m": 0.4,
        "radius_tail_m": 0.4,
    }
    base.update(kwargs)
    with pytest.raises(ModelError, match=match):
        ChainModel(**base)
