"""chainwatch fit and validate on prototype recordings of a small face (one chain, coal).

The prototype is chainwatch's nonlinear simulator (Coulomb friction, polygon action, take-up),
not the linear model the fit uses, so the parameters are recovered to its model misfit.  It
runs with a 0.2 ms integrator step: its backward Euler step adds numerical damping and slows
the waves at the polygon harmonics (20-40 Hz here) by about omega^2 h^2 / 3, which at the
default 1 ms puts the apparent stiffness 3-5 % low.
"""

from __future__ import annotations

import numpy as np
import pytest

from chainwatch.conveyor import Conveyor, load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.fit import (
    description_toml,
    fit_description,
    fit_dynamics,
    fit_static,
    fitted_conveyor,
)
from chainwatch.metrics import zeta_f
from chainwatch.prototype import simulate
from chainwatch.recording import Recording
from chainwatch.tdea import estimate_recording
from chainwatch.validate import validate_recording

SMALL = {
    "name": "small_fit", "n_elements": 40, "num_chains": 1,
    "chain": {"wire_diameter_m": 0.026, "pitch_m": 0.092, "mass_per_m_kg": 14.0,
              "axial_stiffness_n": 5.0e7},
    "geometry": {"loop_length_m": 40.0}, "damping": {"ratio": 0.05}, "sprocket": {"teeth": 7},
    "drives": {"head": {"speed_rad_s": 4.0, "ramp_s": 1.0, "torque_share": 2.0},
               "tail": {"speed_rad_s": 4.0, "ramp_s": 1.0, "torque_share": 1.0}},
    "load": {"coal_kg_per_m": 100.0, "scraper_mass_kg": 10.0, "scraper_spacing_m": 0.92},
    "friction": {"chain_trough": 0.35, "coal_trough": 0.5},
    "tension": {"pretension_n": 40000.0},
    "sensors": {"left": [2, 6, 10, 14, 18, 22, 26, 30, 34, 38], "noise_n": 300.0},
}
#: Zero-mean offsets put on the recorded sensors (N).
OFFSETS = np.array([1500.0, -800.0, 0.0, 600.0, -1200.0, 300.0, -900.0, 1100.0, -400.0, -200.0])

pytestmark = pytest.mark.xdist_group("fit")


@pytest.fixture(scope="module")
def truth() -> Conveyor:
    return Conveyor.from_dict(SMALL)


@pytest.fixture(scope="module")
def recording(truth: Conveyor) -> Recording:
    return simulate(truth, 4.5, 1000.0, seed=5, max_step_s=2e-4)


def _biased(rec: Recording) -> Recording:
    mt = dict(rec.measured_tension)
    mt["left"] = mt["left"] + OFFSETS
    return Recording(rec.time, rec.drive, rec.sensor_points, mt, rec.true_tension,
                     rec.metadata, rec.true_drive, rec.speed_setpoint)


def _off(conv: Conveyor, sign: float) -> Conveyor:
    d = conv.spec.model_dump()
    d["chain"]["axial_stiffness_n"] *= 1 + 0.2 * sign
    d["friction"]["chain_trough"] *= 1 - 0.2 * sign
    d["friction"]["coal_trough"] *= 1 + 0.2 * sign
    d["tension"]["pretension_n"] *= 1 - 0.2 * sign
    return Conveyor.from_dict(d)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_static_fit_recovers_pretension_frictions_and_offsets(truth, recording, sign):
    wrong = _off(truth, sign)
    st = fit_static(wrong, [_biased(recording)])
    assert st.values["pretension_n"] == pytest.approx(40000.0, rel=0.01)
    assert st.values["chain_trough"] == pytest.approx(0.35, rel=0.05)
    assert st.values["coal_trough"] == pytest.approx(0.5, rel=0.05)
    got = np.array([st.offsets_n[f"tension_left_{p}"] for p in SMALL["sensors"]["left"]])
    sd = np.array([st.offsets_sigma_n[f"tension_left_{p}"] for p in SMALL["sensors"]["left"]])
    # standstill is the first ~25 ms of the ramp: 300 N noise over ~25 samples
    assert np.all(np.abs(got - OFFSETS) < np.maximum(5 * sd, 150.0))
    assert st.offsets_fitted


def test_a_strand_friction_of_its_own_is_fitted_with_the_chain_friction():
    """A description that gives the return strand its own chain friction: the fit scales it
    with ``chain_trough`` (their ratio kept), recovering both within 5 %, and says so."""
    d = {**SMALL, "friction": {**SMALL["friction"], "chain_trough_return": 0.25}}
    truth = Conveyor.from_dict(d)
    rec = simulate(truth, 4.5, 1000.0, seed=6, max_step_s=2e-4)
    wrong = _off(truth, 1.0)
    assert wrong.spec.friction.chain_trough_return == 0.25  # _off leaves it: ratio 0.25 / 0.28
    low = wrong.replace(friction={**wrong.spec.friction.model_dump(),
                                  "chain_trough_return": 0.25 * 0.8})
    res = fit_description(low, [rec], dynamics=False)
    fr = res.conveyor.spec.friction
    assert fr.chain_trough == pytest.approx(0.35, rel=0.05)
    assert fr.chain_trough_return == pytest.approx(0.25, rel=0.05)
    assert any("chain_trough_return fitted with chain_trough" in x
               for x in res.as_json()["notes"])


def test_fitted_description_round_trips_and_estimates_better(truth, recording, tmp_path):
    wrong = _off(truth, 1.0)
    rec = _biased(recording)
    fitted = fitted_conveyor(wrong, fit_static(wrong, [rec]))
    path = tmp_path / "fitted.toml"
    path.write_text(description_toml(fitted))
    again = load_conveyor(path)
    assert again.spec == fitted.spec
    assert again.spec.sensors.offset_n["tension_left_2"] == pytest.approx(1500.0, abs=150.0)
    t = rec.time
    late = t >= 2.5

    def zeta(conv: Conveyor) -> float:
        est = estimate_recording(conv, rec).tensions["left"]
        return float(zeta_f(est[late], rec.true_tensions("left")[late]).mean())

    right = Conveyor.from_dict(dict(SMALL, sensors=dict(SMALL["sensors"], offset_n={
        f"tension_left_{p}": float(o) for p, o in zip(SMALL["sensors"]["left"], OFFSETS,
                                                    strict=True)})))
    z_wrong, z_fit, z_right = zeta(wrong), zeta(again), zeta(right)
    assert z_fit < z_wrong
    assert abs(z_fit - z_right) < 0.25 * z_right


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_dynamic_fit_recovers_the_stiffness(truth, recording, sign):
    wrong = _off(truth, sign)
    rec = _biased(recording)
    dyn = fit_dynamics(fitted_conveyor(wrong, fit_static(wrong, [rec])), [rec])
    assert not [n for n in dyn.notes if n.startswith("stiffness")]
    assert dyn.stiffness_scale * (1 + 0.2 * sign) == pytest.approx(1.0, rel=0.05)
    # the polygon harmonics the fit used are the tooth-passing frequency's multiples
    f0 = 7 * 4.0 / (2 * np.pi)
    assert dyn.harmonics
    assert all(h["frequency_hz"] == pytest.approx(h["order"] * f0, rel=0.01)
               for h in dyn.harmonics)


def test_offset_keys_are_checked():
    d = dict(SMALL, sensors=dict(SMALL["sensors"], offset_n={"tension_left_41": 1.0}))
    with pytest.raises(ConfigError, match="offset_n"):
        Conveyor.from_dict(d)


def test_validate_flags_a_wrong_description(truth, recording):
    good = validate_recording(truth, recording)
    bad = validate_recording(_off(truth, 1.0), recording)
    assert good["verdicts"]["pretension_friction"]["verdict"] == "consistent"
    assert bad["verdicts"]["pretension_friction"]["verdict"] == "inconsistent"
    assert good["verdicts"]["stiffness_mass_damping"]["verdict"] == "consistent"
    stiff = bad["verdicts"]["stiffness_mass_damping"]
    assert stiff["verdict"] == "inconsistent"
    assert stiff["best_stiffness_scale"] * 1.2 == pytest.approx(1.0, rel=0.05)
    tooth = 7 * 4.0 / (2 * np.pi)
    # the strongest steady-running peaks are the polygon action's harmonics
    labels = [p["label"] for p in good["spectrum"]["peaks"] if p["frequency_hz"] < 20]
    assert labels and all(lab.startswith("polygon") for lab in labels)
    assert good["spectrum"]["tooth_passing_hz"] == pytest.approx(tooth)
