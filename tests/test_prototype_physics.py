"""Physics of the virtual prototype: closed forms, sign laws, convergence, symmetry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.conveyor import load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.prototype import DriveOptions, PhysicsOptions, contact_point_positions, simulate
from chainwatch.prototype.reference import tiny_conveyor


@pytest.fixture(scope="module")
def field():
    return load_conveyor("field_300m")


def _window_mean(rec, a, b, side="left"):
    sel = (rec.time >= a) & (rec.time < b)
    return rec.true_tensions(side)[sel].mean(axis=0)


@pytest.mark.parametrize("mode", ["prescribed", "pi"])
def test_steady_tension_rise_equals_friction_integral(field, mode):
    """Mean rise along the carrying strand = (mu_c m_moving + mu_coal m_coal) g x distance.

    Averaged over whole periods of the body passage at the sprockets (body length / mean chain
    speed; the polygon mean speed is omega R sin(pi/2z)/(pi/2z)), after the start-up transient.
    """
    rec = simulate(field, 8.0, 200, 0, drives=DriveOptions(mode=mode))
    z = field.spec.sprocket.teeth
    v_mean = field.chain_speed_m_s * np.sin(np.pi / (2 * z)) / (np.pi / (2 * z))
    period = (field.element_length_m / 2) / v_mean  # default refine = 2
    m = _window_mean(rec, 8.0 - 3 * period, 9.0)
    n = field.n
    pos = contact_point_positions(field)
    per_m = 9.80665 * (field.spec.friction.chain_trough * field.moving_mass_per_m_kg
                       + field.spec.friction.coal_trough * field.coal_per_chain_kg_per_m)
    # end to end: contact point 1 -> n/2
    expected = per_m * (pos[n // 2 - 1] - pos[0])
    assert (m[n // 2 - 1] - m[0]) == pytest.approx(expected, rel=0.04)
    # interior slope, away from the sprockets (points 5 .. n/2 - 4)
    i, j = 4, n // 2 - 5
    assert (m[j] - m[i]) / (pos[j] - pos[i]) == pytest.approx(per_m, rel=0.02)
    # the tension is lowest near point 1 and highest at point n/2 on the carrying strand
    assert np.argmax(m[: n // 2]) >= n // 2 - 2
    assert np.argmin(m) in (0, n - 1, n - 2)


def test_rest_state_is_the_pretension(field):
    """Before the drives move (first samples) every link carries exactly the take-up pretension."""
    rec = simulate(field, 0.002, 1000, 0, drives=DriveOptions(mode="prescribed"))
    t0 = field.spec.tension.pretension_n
    # omega_ref ~ t^2 near t = 0, so after 2 ms the change is far below 0.1 %
    assert np.allclose(rec.true_tensions("left"), t0, rtol=1e-3)
    assert np.allclose(rec.true_tensions("right"), t0, rtol=1e-3)


def test_discretisation_converges(field):
    """Steady distribution: 2x -> 4x refinement changes it by < 1 % (relative RMS, as eq. 10)."""
    means = {}
    for refine in (1, 2, 4):
        rec = simulate(field, 8.0, 50, 0, physics=PhysicsOptions(refine=refine))
        means[refine] = _window_mean(rec, 4.0, 8.1)[: field.n // 2]

    def zeta(a, b):
        return np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2))

    z12, z24 = zeta(means[1], means[4]), zeta(means[2], means[4])
    assert z24 < 0.01
    assert z24 < z12  # refining moves towards the finer answer


def test_left_right_identical_without_faults():
    cv = tiny_conveyor(n=12, loop_length_m=30.0)
    rec = simulate(cv, 0.6, 200, 3)
    np.testing.assert_allclose(rec.true_tensions("left"), rec.true_tensions("right"), rtol=1e-9,
                               atol=1e-6)


@settings(max_examples=6, deadline=None)
@given(pretension=st.floats(0.0, 40e3), coal=st.floats(0.0, 600.0),
       mode=st.sampled_from(["pi", "prescribed"]))
def test_no_link_tension_is_ever_negative(pretension, coal, mode):
    """Tension-only links: whatever the pretension (down to a slack chain) no tension < 0."""
    cv = tiny_conveyor(n=12, loop_length_m=30.0, coal_kg_per_m=coal, pretension_n=pretension)
    rec = simulate(cv, 0.5, 500, 0, drives=DriveOptions(mode=mode))
    for side in ("left", "right"):
        t = rec.true_tensions(side)
        assert np.all(np.isfinite(t))
        assert t.min() >= 0.0
    assert rec.metadata["diagnostics"]["negative_link_force_events"] == 0


def test_slack_chain_goes_slack():
    """With no pretension the return strand behind the head goes slack (exact zeros)."""
    cv = tiny_conveyor(n=12, loop_length_m=30.0, coal_kg_per_m=400.0, pretension_n=0.0)
    rec = simulate(cv, 0.6, 500, 0, drives=DriveOptions(mode="prescribed"))
    assert np.any(rec.true_tensions("left") == 0.0)


def test_polygon_effect_modulates_chain_speed_at_tooth_frequency(field):
    """Prescribed omega: head torque ripples at the link-passing rate z omega / pi."""
    rec = simulate(field, 4.1, 1000, 0, drives=DriveOptions(mode="prescribed"))
    sel = rec.time >= 2.0
    x = rec.true_drive["torque_head"][sel]
    x = x - x.mean()
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    freqs = np.fft.rfftfreq(x.size, 1 / 1000)
    f_link = field.spec.sprocket.teeth * field.spec.drives.head.speed_rad_s / np.pi
    at = np.argmin(np.abs(freqs - f_link))
    near = (np.abs(freqs - f_link) > 1.0) & (np.abs(freqs - f_link) < 4.0)
    # a spectral line at the link-passing frequency, well above its neighbourhood
    assert spec[at - 2:at + 3].max() > 5 * np.median(spec[near])


def test_pi_drives_follow_the_set_point(field):
    rec = simulate(field, 4.1, 100, 0)
    sel = rec.time >= 3.0
    w0 = field.spec.drives.head.speed_rad_s
    assert rec.true_drive["speed_head"][sel].mean() == pytest.approx(w0, rel=0.01)
    # the steady torque split follows the description's shares (2:1)
    th = rec.true_drive["torque_head"][sel].mean()
    tt = rec.true_drive["torque_tail"][sel].mean()
    assert th / (th + tt) == pytest.approx(field.torque_shares[0], abs=0.03)
    # and the total balances the friction of both strands of both chains (closed form)
    r = field.pitch_radius_m
    force = 2 * field.face_length_m * (field.carrying_resistance_n_per_m
                                       + field.return_resistance_n_per_m)
    assert (th + tt) / r == pytest.approx(force, rel=0.05)


def test_speed_change_settles_at_the_new_speed_with_coulomb_friction_torque():
    """A commanded speed change: the sprockets follow the set point to the new speed, the set
    point recorded is the half-cosine ramp (its midpoint halfway), and the drive torque in
    steady running at 60 % of the speed is the same as at full speed (Coulomb friction does
    not depend on the speed; a viscous resistance would take 40 % off it)."""
    conv = load_conveyor("paper_lab")
    w0 = conv.spec.drives.head.speed_rad_s
    rec = simulate(conv, 6.0, 1000.0, 0, drives=DriveOptions(speed_changes=((2.0, 0.6, 1.0),)))
    sp = rec.speed_setpoint
    assert sp is not None
    k = np.searchsorted(rec.time, [1.9, 2.5, 3.5, 5.0])
    assert sp[k[0]] == pytest.approx(w0)
    assert sp[k[1]] == pytest.approx(0.8 * w0, rel=1e-6)  # halfway through the ramp
    assert sp[k[2]] == pytest.approx(0.6 * w0)
    late = rec.time >= 5.0
    early = (rec.time >= 1.3) & (rec.time < 2.0)
    for key in ("speed_head", "speed_tail"):
        assert rec.true_drive[key][late].mean() == pytest.approx(0.6 * w0, rel=5e-3)
    total = rec.true_drive["torque_head"] + rec.true_drive["torque_tail"]
    assert total[late].mean() == pytest.approx(total[early].mean(), rel=0.05)


def test_speed_changes_are_validated():
    conv = load_conveyor("paper_lab")
    with pytest.raises(ConfigError, match=r"speed_changes\[1\].*before the previous"):
        DriveOptions(speed_changes=((2.0, 0.6, 1.0), (2.5, 1.0, 1.0)))
    with pytest.raises(ConfigError, match=r"speed_changes\[0\]: speed factor"):
        DriveOptions(speed_changes=((2.0, 0.0, 1.0),))
    with pytest.raises(ConfigError, match=r"speed_changes\[0\]: ramp"):
        DriveOptions(speed_changes=((2.0, 0.5, 0.0),))
    with pytest.raises(ConfigError, match="before the start-up ramp ends"):
        simulate(conv, 1.0, 1000.0, 0, drives=DriveOptions(speed_changes=((0.2, 0.5, 1.0),)))
