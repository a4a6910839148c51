"""Conveyor description: presets, derived values, and one test per invalid-configuration rule."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from chainwatch.conveyor import (
    GRAVITY,
    Conveyor,
    list_presets,
    load_conveyor,
    round_link_pitch_radius,
)
from chainwatch.errors import ConfigError


def test_presets_listed_and_load():
    names = list_presets()
    assert {"paper_lab", "field_300m"} <= set(names)
    for name in names:
        conv = load_conveyor(name)
        assert conv.n % 2 == 0
        arrays = conv.element_arrays()
        assert arrays.n == conv.n


def test_paper_lab_matches_paper():
    conv = load_conveyor("paper_lab")
    assert conv.n == 146
    # paper: 1.0 m/s at 2.56 rad/s on R = 0.39 m
    assert conv.pitch_radius_m == pytest.approx(0.390, abs=5e-4)
    assert conv.chain_speed_m_s == pytest.approx(1.0, abs=2e-3)
    assert conv.spec.load.coal_kg_per_m == 0.0


def test_round_link_radius_formula():
    # domain-facts 1.2: 48x152 z = 6/7/8 -> 0.295 / 0.342 / 0.390 m; 42x146 -> 0.283/0.329/0.375
    for z, r in [(6, 0.295), (7, 0.342), (8, 0.390)]:
        assert round_link_pitch_radius(0.152, 0.048, z) == pytest.approx(r, abs=1e-3)
    for z, r in [(6, 0.283), (7, 0.329), (8, 0.375)]:
        assert round_link_pitch_radius(0.146, 0.042, z) == pytest.approx(r, abs=1e-3)


def test_field_300m_resistance_matches_domain_estimate():
    # domain-facts 1.4: carry strand about 1.59 kN/m, return 0.28 kN/m per strand
    conv = load_conveyor("field_300m")
    assert conv.carrying_resistance_n_per_m == pytest.approx(1590, rel=0.02)
    assert conv.return_resistance_n_per_m == pytest.approx(280, rel=0.02)
    shares = conv.torque_shares
    assert shares[0] == pytest.approx(2 / 3) and shares[1] == pytest.approx(1 / 3)


def test_element_arrays_and_overrides(field_dict):
    d = copy.deepcopy(field_dict)
    d["element"] = [
        {"index": 37, "stiffness_n_per_m": 0.0},
        {"index": 1, "mass_kg": 99.0, "resistance_n_s_per_m": 7.0, "damping_n_s_per_m": 3.0},
    ]
    conv = Conveyor.from_dict(d)
    a = conv.element_arrays()
    base = load_conveyor("field_300m").element_arrays()
    assert a.stiffness_n_per_m[36] == 0.0
    assert a.mass_kg[0] == 99.0 and a.resistance_n_s_per_m[0] == 7.0
    assert a.damping_n_s_per_m[0] == 3.0
    untouched = np.ones(conv.n, bool)
    untouched[[0, 36]] = False
    for name in ("mass_kg", "stiffness_n_per_m", "damping_n_s_per_m", "resistance_n_s_per_m"):
        np.testing.assert_array_equal(getattr(a, name)[untouched], getattr(base, name)[untouched])


def test_coal_only_on_carrying_strand():
    conv = load_conveyor("field_300m")
    a = conv.element_arrays()
    le = conv.element_length_m
    n2 = conv.n // 2
    coal = conv.coal_per_chain_kg_per_m * le
    np.testing.assert_allclose(a.mass_kg[:n2] - a.mass_kg[n2:], coal)
    # viscous equivalent of Coulomb friction at the steady speed, f = F / v0
    v0 = conv.chain_speed_m_s
    f_carry = GRAVITY * le * (0.35 * conv.moving_mass_per_m_kg + 0.5 * conv.coal_per_chain_kg_per_m)
    np.testing.assert_allclose(a.resistance_n_s_per_m[:n2], f_carry / v0)


def test_damping_ratio_defines_beta():
    conv = load_conveyor("paper_lab")
    m = conv.element_arrays().mass_kg[0]
    k = conv.element_stiffness_n_per_m
    w1 = 2 * math.sqrt(k / m) * math.sin(math.pi / conv.n)
    assert conv.damping_time_constant_s == pytest.approx(2 * 0.05 / w1, rel=1e-12)


def test_default_stiffness_and_breaking_force(field_dict):
    d = copy.deepcopy(field_dict)
    del d["chain"]["axial_stiffness_n"]
    conv = Conveyor.from_dict(d)
    assert conv.spec.chain.ea_n == pytest.approx(0.854e11 * 0.048**2)
    assert conv.spec.chain.mbf_n == pytest.approx(2.895e6, rel=1e-3)


def test_loop_or_element_length_equivalent(field_dict):
    d = copy.deepcopy(field_dict)
    d["geometry"] = {"element_length_m": 602.0 / 146}
    a = Conveyor.from_dict(d).element_arrays()
    b = load_conveyor("field_300m").element_arrays()
    np.testing.assert_allclose(a.mass_kg, b.mass_kg, rtol=1e-12)


def test_toml_file_path(tmp_path):
    p = tmp_path / "mine.toml"
    text = (
        "name = 'mine'\nn_elements = 10\n[chain]\nwire_diameter_m = 0.034\npitch_m = 0.126\n"
        "mass_per_m_kg = 22.7\n[geometry]\nloop_length_m = 100.0\n[damping]\nratio = 0.03\n"
        "[sprocket]\nteeth = 7\n[drives.head]\nspeed_rad_s = 3.0\n[drives.tail]\n"
        "speed_rad_s = 3.0\n[tension]\npretension_n = 20000.0\n"
    )
    p.write_text(text)
    conv = load_conveyor(p)
    assert conv.n == 10 and conv.name == "mine"
    assert conv.element_length_m == pytest.approx(10.0)


# ----------------------------------------------------------------- invalid configurations
def _err(d: dict) -> str:
    with pytest.raises(ConfigError) as info:
        Conveyor.from_dict(d)
    msg = str(info.value)
    assert "\n" not in msg, "errors are one line"
    return msg


@pytest.mark.parametrize(
    ("path", "value", "expect"),
    [
        (("n_elements",), 145, ["n_elements", "even"]),
        (("n_elements",), 2, ["n_elements", "even"]),
        (("chain", "axial_stiffness_n"), -1.0, ["chain.axial_stiffness_n", "greater than 0"]),
        (("chain", "mass_per_m_kg"), 0.0, ["chain.mass_per_m_kg", "greater than 0"]),
        (("chain", "pitch_m"), 0.09, ["pitch_m", "twice wire_diameter_m"]),
        (("damping", "ratio"), 1.0, ["damping.ratio", "less than 1"]),
        (("damping", "ratio"), -0.1, ["damping.ratio", "greater than or equal to 0"]),
        (("sensors", "left"), [0, 5], ["sensors.left", "contact point 0", "1..146"]),
        (("sensors", "right"), [147], ["sensors.right", "contact point 147", "1..146"]),
        (("sensors", "left"), [5, 5], ["sensors.left", "twice"]),
        (("sensors", "noise_n"), -1.0, ["sensors.noise_n"]),
        (("sensors", "sample_rate_hz"), 0.0, ["sensors.sample_rate_hz"]),
        (("drives", "tail", "speed_rad_s"), 2.0, ["drives", "tail.speed_rad_s", "one speed"]),
        (("drives", "head", "torque_share"), 0.0, ["drives.head.torque_share"]),
        (("drives", "head", "ramp_s"), -1.0, ["drives.head.ramp_s"]),
        (("sprocket", "teeth"), 2, ["sprocket.teeth"]),
        (("sprocket", "pitch_radius_m"), -0.3, ["sprocket.pitch_radius_m"]),
        (("num_chains",), 3, ["num_chains"]),
        (("tension", "pretension_n"), -5.0, ["tension.pretension_n"]),
        (("friction", "coal_trough"), -0.2, ["friction.coal_trough"]),
        (("load", "coal_kg_per_m"), -1.0, ["load.coal_kg_per_m"]),
        (("load", "scraper_spacing_m"), 0.0, ["load.scraper_spacing_m"]),
        (("geometry", "element_length_m"), 4.0, ["geometry", "exactly one"]),
        (("damping", "coefficient_n_s_per_m"), 1e5, ["damping", "exactly one"]),
        (("chain", "stifness"), 1.0, ["chain.stifness", "unknown field"]),
    ],
)
def test_invalid_field_named(field_dict, path, value, expect):
    d = copy.deepcopy(field_dict)
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    msg = _err(d)
    for word in expect:
        assert word in msg, f"{word!r} not in {msg!r}"


def test_missing_field_named(field_dict):
    d = copy.deepcopy(field_dict)
    del d["chain"]["pitch_m"]
    msg = _err(d)
    assert "chain.pitch_m" in msg and "missing" in msg


@pytest.mark.parametrize(
    ("override", "expect"),
    [
        ({"index": 0, "mass_kg": 1.0}, ["element[0].index", "1..146"]),
        ({"index": 147}, ["element[0].index", "1..146"]),
        ({"index": 3, "stiffness_n_per_m": -2.0}, ["element.0.stiffness_n_per_m"]),
        ({"index": 3, "mass_kg": 0.0}, ["element.0.mass_kg"]),
        ({"index": 3, "spring": 1.0}, ["element.0.spring", "unknown field"]),
    ],
)
def test_invalid_override_named(field_dict, override, expect):
    d = copy.deepcopy(field_dict)
    d["element"] = [override]
    msg = _err(d)
    for word in expect:
        assert word in msg, f"{word!r} not in {msg!r}"


def test_duplicate_override(field_dict):
    d = copy.deepcopy(field_dict)
    d["element"] = [{"index": 3, "mass_kg": 1.0}, {"index": 3, "mass_kg": 2.0}]
    assert "overridden twice" in _err(d)


def test_bad_toml_and_unknown_name(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("n_elements = = 4\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_conveyor(p)
    with pytest.raises(ConfigError, match="neither a preset"):
        load_conveyor("no_such_conveyor")
