"""Element lengths, contact-point positions, friction per strand and ramp shapes."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from chainwatch.conveyor import (
    GRAVITY,
    Conveyor,
    load_conveyor,
    ramp_fraction,
    ramp_peak_rate,
)
from chainwatch.errors import ConfigError
from chainwatch.model import ChainModel
from chainwatch.prototype import build_params


def _with(d: dict, **changes) -> dict:
    out = copy.deepcopy(d)
    for path, value in changes.items():
        node = out
        keys = path.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    return out


@pytest.fixture
def wraps(field_dict) -> Conveyor:
    """field_300m with 12 m sprocket-wrap elements."""
    return Conveyor.from_dict(_with(field_dict, geometry__sprocket_element_length_m=12.0))


def test_sprocket_elements_take_their_length_and_the_rest_share_the_loop(wraps):
    n, big_l = wraps.n, 602.0
    ell = wraps.element_lengths_m
    assert ell.sum() == pytest.approx(big_l, rel=1e-12)
    assert ell[0] == ell[n // 2] == 12.0
    others = np.delete(ell, [0, n // 2])
    np.testing.assert_allclose(others, (big_l - 24.0) / (n - 2), rtol=1e-12)
    assert wraps.loop_length_m == big_l
    assert wraps.element_length_m == pytest.approx(big_l / n)


def test_element_values_follow_the_lengths(wraps):
    a = wraps.element_arrays()
    ell, lam = wraps.element_lengths_m, wraps.link_lengths_m
    n2 = wraps.n // 2
    np.testing.assert_allclose(lam, 0.5 * (ell + np.roll(ell, -1)), rtol=1e-15)
    np.testing.assert_allclose(a.stiffness_n_per_m, wraps.spec.chain.ea_n / lam, rtol=1e-12)
    np.testing.assert_allclose(a.damping_n_s_per_m,
                               wraps.damping_time_constant_s * a.stiffness_n_per_m, rtol=1e-12)
    per_m = wraps.moving_mass_per_m_kg + np.where(np.arange(wraps.n) < n2,
                                                  wraps.coal_per_chain_kg_per_m, 0.0)
    np.testing.assert_allclose(a.mass_kg, per_m * ell, rtol=1e-12)
    v0 = wraps.chain_speed_m_s
    np.testing.assert_allclose(a.resistance_n_s_per_m[:n2] * v0,
                               wraps.carrying_resistance_n_per_m * ell[:n2], rtol=1e-12)
    np.testing.assert_allclose(a.resistance_n_s_per_m[n2:] * v0,
                               wraps.return_resistance_n_per_m * ell[n2:], rtol=1e-12)
    # the ring's total mass and resistance are those of the loop, as with uniform elements
    uniform = load_conveyor("field_300m").element_arrays()
    assert a.mass_kg.sum() == pytest.approx(uniform.mass_kg.sum(), rel=1e-9)


def test_positions_from_the_tail_sprocket(wraps):
    n, big_l = wraps.n, wraps.loop_length_m
    ell = wraps.element_lengths_m
    centres = wraps.element_positions_m
    ends = wraps.contact_point_positions_m
    assert centres[0] == 0.0
    np.testing.assert_allclose(ends, np.cumsum(ell) - ell[0] / 2, rtol=1e-12)
    np.testing.assert_allclose(ends - centres, ell / 2, rtol=1e-12)
    assert wraps.head_position_m == pytest.approx(big_l / 2, rel=1e-12)  # symmetric wraps
    assert ends[-1] == pytest.approx(big_l - ell[0] / 2, rel=1e-12)
    assert wraps.point_position_m(1) == pytest.approx(6.0)
    assert wraps.point_position_m(n // 2) == pytest.approx(big_l / 2 - 6.0)
    # the prototype's bodies start at the element centres and its sensors at the points
    p = build_params(wraps)
    np.testing.assert_allclose(p.rest_positions_m[:: p.refine], centres, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(p.point_positions_m, ends, rtol=1e-12)


def test_nearest_point_inverts_point_position(wraps):
    n = wraps.n
    for i in range(1, n + 1):
        x = wraps.point_position_m(i)
        assert wraps.nearest_point(x) == i
        assert wraps.nearest_point(x + wraps.loop_length_m) == i
        assert wraps.nearest_point(x - 0.4 * wraps.element_lengths_m[i - 1]) == i
    assert wraps.nearest_point(-1.0) == n  # just before the tail sprocket: the last point
    for bad in (math.nan, math.inf, "3", True):
        with pytest.raises(ConfigError, match="position_m"):
            wraps.nearest_point(bad)


def test_uniform_positions_are_the_paper_layout():
    conv = load_conveyor("paper_lab")
    x = conv.contact_point_positions_m
    np.testing.assert_array_equal(x, (np.arange(1, conv.n + 1) - 0.5) * conv.loop_length_m
                                  / conv.n)


def test_equal_lengths_given_explicitly_give_the_uniform_model(field_dict):
    le = 602.0 / 146
    d = _with(field_dict)
    d["element"] = [{"index": 5, "length_m": le}]
    a = Conveyor.from_dict(d).element_arrays()
    b = load_conveyor("field_300m").element_arrays()
    for name in ("mass_kg", "stiffness_n_per_m", "damping_n_s_per_m", "resistance_n_s_per_m"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12)


def test_element_length_and_sprocket_length_add_up(field_dict):
    d = _with(field_dict, geometry={"element_length_m": 4.0, "sprocket_element_length_m": 10.0})
    d["element"] = [{"index": 40, "length_m": 6.0}]
    conv = Conveyor.from_dict(d)
    assert conv.loop_length_m == pytest.approx(4.0 * 143 + 10.0 * 2 + 6.0)
    assert conv.element_lengths_m[39] == 6.0


@pytest.mark.parametrize(("geometry", "element", "match"), [
    ({"loop_length_m": 20.0, "sprocket_element_length_m": 10.0}, [],
     "geometry.loop_length_m: 20.0 m leaves 0 m"),
    ({"loop_length_m": 602.0, "sprocket_element_length_m": -1.0}, [],
     "geometry.sprocket_element_length_m"),
    ({"loop_length_m": 602.0}, [{"index": 3, "length_m": 0.0}], "element.0.length_m"),
])
def test_lengths_that_cannot_make_the_loop_are_refused(field_dict, geometry, element, match):
    d = _with(field_dict, geometry=geometry)
    d["element"] = element
    with pytest.raises(ConfigError, match=match) as err:
        Conveyor.from_dict(d, source="'face.toml'")
    assert "\n" not in str(err.value)


def test_every_element_given_must_sum_to_the_loop():
    conv = load_conveyor("paper_lab")
    n = conv.n
    d = conv.spec.model_dump()
    d["geometry"] = {"loop_length_m": 100.0}
    d["element"] = [{"index": j, "length_m": 0.5} for j in range(1, n + 1)]
    with pytest.raises(ConfigError, match="sum to 73 m"):
        Conveyor.from_dict(d)
    d["geometry"] = {"loop_length_m": 0.5 * n}
    assert Conveyor.from_dict(d).loop_length_m == 0.5 * n


def test_model_steady_tension_steps_by_each_elements_resistance(wraps):
    """The linear model's steady state: the tension across element j (interior, no drive)
    changes by its Coulomb force f_j v0, which follows the element's length."""
    model = ChainModel.from_conveyor(wraps)
    v0 = wraps.chain_speed_m_s
    u = model.steady_torques(v0, wraps.torque_shares)
    t = model.tensions(model.steady_state(u, wraps.spec.tension.pretension_n))
    ell = wraps.element_lengths_m
    n2 = wraps.n // 2
    for j in (2, 10, n2 - 1):  # carrying elements (1-based j + 1)
        step = t[j] - t[j - 1]
        assert step == pytest.approx(wraps.carrying_resistance_n_per_m * ell[j], rel=1e-6)
    for j in (n2 + 2, wraps.n - 2):
        step = t[j] - t[j - 1]
        assert step == pytest.approx(wraps.return_resistance_n_per_m * ell[j], rel=1e-6)


def test_friction_per_strand(field_dict):
    d = _with(field_dict, friction={"chain_trough": 0.35, "chain_trough_return": 0.2,
                                    "coal_trough": 0.5})
    conv = Conveyor.from_dict(d)
    m = conv.moving_mass_per_m_kg
    assert conv.return_resistance_n_per_m == pytest.approx(GRAVITY * 0.2 * m)
    assert conv.carrying_resistance_n_per_m == pytest.approx(
        GRAVITY * (0.35 * m + 0.5 * conv.coal_per_chain_kg_per_m))
    d = _with(d, friction__chain_trough_carrying=0.6)
    conv = Conveyor.from_dict(d)
    assert conv.carrying_resistance_n_per_m == pytest.approx(
        GRAVITY * (0.6 * m + 0.5 * conv.coal_per_chain_kg_per_m))
    f = conv.element_arrays().resistance_n_s_per_m
    n2 = conv.n // 2
    v0, le = conv.chain_speed_m_s, conv.element_length_m
    np.testing.assert_allclose(f[n2:], GRAVITY * 0.2 * m * le / v0, rtol=1e-12)
    p = build_params(conv)
    assert (p.mu_chain, p.mu_chain_return) == (0.6, 0.2)
    with pytest.raises(ConfigError, match=r"friction\.chain_trough_return"):
        Conveyor.from_dict(_with(d, friction__chain_trough_return=2.5))


def test_ramp_shapes():
    x = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.5])
    np.testing.assert_allclose(ramp_fraction(x, "smooth"),
                               [0, 0.1464466, 0.5, 0.8535534, 1, 1], atol=1e-7)
    np.testing.assert_allclose(ramp_fraction(x, "linear"), [0, 0.25, 0.5, 0.75, 1, 1])
    np.testing.assert_allclose(ramp_fraction(x, "s-curve"),
                               [0, 0.1035156, 0.5, 0.8964844, 1, 1], atol=1e-7)
    grid = np.linspace(0, 1, 200001)
    for shape in ("smooth", "linear", "s-curve"):
        w = ramp_fraction(grid, shape)
        assert np.all(np.diff(w) >= 0)
        assert np.diff(w).max() / (grid[1] - grid[0]) == pytest.approx(
            ramp_peak_rate(shape), rel=1e-4)
    with pytest.raises(ConfigError, match="ramp_shape"):
        ramp_fraction(0.5, "cubic")


def test_drive_speed_and_ramp_shape_in_the_description(field_dict):
    d = _with(field_dict, drives__head__ramp_shape="linear", drives__head__ramp_s=2.0)
    conv = Conveyor.from_dict(d)
    head, tail = conv.startup_speed_rad_s(np.array([0.5, 1.0, 3.0]))
    w0 = conv.spec.drives.head.speed_rad_s
    np.testing.assert_allclose(head, [0.25 * w0, 0.5 * w0, w0])
    np.testing.assert_allclose(tail, w0 * ramp_fraction(np.array([0.5, 1.0, 3.0]), "smooth"))
    step = _with(field_dict, drives__tail__ramp_s=0.0)
    _, tail = Conveyor.from_dict(step).startup_speed_rad_s(np.array([0.0, 1e-6]))
    np.testing.assert_allclose(tail, [0.0, w0])
    with pytest.raises(ConfigError, match=r"drives\.head\.ramp_shape"):
        Conveyor.from_dict(_with(field_dict, drives__head__ramp_shape="scurve"))


def test_stiffness_override_carries_its_damping(field_dict):
    d = _with(field_dict)
    d["element"] = [{"index": 3, "stiffness_n_per_m": 1.0e7},
                    {"index": 4, "stiffness_n_per_m": 0.0},
                    {"index": 5, "stiffness_n_per_m": 1.0e7, "damping_n_s_per_m": 12.0}]
    conv = Conveyor.from_dict(d)
    c = conv.element_arrays().damping_n_s_per_m
    assert c[2] == pytest.approx(conv.damping_time_constant_s * 1.0e7)
    assert c[3] == 0.0  # a broken link: no spring, no dashpot
    assert c[4] == 12.0
    p = build_params(conv)
    r = p.refine
    np.testing.assert_allclose(p.link_c[:, 3 * r:4 * r], 0.0)
    np.testing.assert_allclose(p.link_c[:, 2 * r:3 * r], conv.damping_time_constant_s * 1e7 * r)


def test_prototype_mass_override_is_the_whole_element(field_dict):
    conv = load_conveyor("field_300m")
    coal = conv.element_coal_kg()[2]
    d = _with(field_dict)
    d["element"] = [{"index": 3, "mass_kg": coal + 100.0}]
    p = build_params(Conveyor.from_dict(d))
    r = p.refine
    assert p.base_mass_kg[2 * r:3 * r].sum() == pytest.approx(100.0)
    np.testing.assert_array_equal(p.friction_mass_kg, build_params(conv).friction_mass_kg)
    d["element"] = [{"index": 3, "mass_kg": 0.5 * coal}]
    with pytest.raises(ConfigError, match=r"element\[0\].mass_kg"):
        build_params(Conveyor.from_dict(d))


def test_recording_of_other_lengths_or_friction_is_told_apart(field_dict):
    from chainwatch.checks import description_differences

    plain = Conveyor.from_dict(field_dict)
    wrapped = Conveyor.from_dict(_with(field_dict, geometry__sprocket_element_length_m=12.0))
    diff = description_differences(wrapped.spec.model_dump(mode="json"), plain)
    assert any(k.startswith("geometry.element_lengths_m") for k, *_ in diff)
    # the same friction said two ways is the same description
    same = Conveyor.from_dict(_with(field_dict, friction__chain_trough_return=0.35))
    assert description_differences(same.spec.model_dump(mode="json"), plain) == []
    other = Conveyor.from_dict(_with(field_dict, friction__chain_trough_return=0.2))
    diff = description_differences(other.spec.model_dump(mode="json"), plain)
    assert [k for k, *_ in diff] == ["friction.chain_trough_return"]


def test_prototype_refuses_elements_shorter_than_a_link(field_dict):
    d = _with(field_dict)
    d["element"] = [{"index": 9, "length_m": 0.05}, {"index": 10, "length_m": 0.05}]
    conv = Conveyor.from_dict(d)
    assert conv.element_arrays().stiffness_n_per_m[8] == pytest.approx(
        conv.spec.chain.ea_n / 0.05)  # the linear model takes it
    with pytest.raises(ConfigError, match=r"geometry: the link from element 9 to element 10 "
                                          r"is 0\.0500 m, shorter than one chain link"):
        build_params(conv)
