"""The hypothesis bank from the conveyor's model (``chainwatch.detection.model_bank``):
its signatures' physics (causality, signs, scales), its window, its refusals, and how it places
faults on chainwatch's own prototype of a single-chain conveyor (physics it was not made from:
Coulomb friction, scrapers as bodies, sprocket teeth, PI drives)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.bank import Bank
from chainwatch.detection.calibration import calibrate
from chainwatch.detection.classify import _place_share
from chainwatch.detection.detector import Detector
from chainwatch.detection.model_bank import (
    MODEL_CLASSIFY_SAMPLES,
    blind_time_s,
    build_model_bank,
    model_settings,
    model_window,
)
from chainwatch.detection.settings import DetectorSettings
from chainwatch.errors import ConfigError
from chainwatch.prototype import simulate
from chainwatch.tdea import observer_model

PLANTS = Path(__file__).parent / "plants"
TINY = PLANTS / "tiny_loop.toml"  # 16 elements of 2.736 m, one chain, sensors 3, 8, 12
DATASHEET = PLANTS / "oracle_datasheet.toml"  # 146 elements, 399.5 m, one chain


@pytest.fixture(scope="module")
def tiny_bank():
    conv = load_conveyor(TINY)
    det = Detector(conv, {"left": [3, 8, 12]}, 1e-3)
    return det, build_model_bank(det)


def _sig(bank: Bank, kind: str, point: int, phase: int = 0) -> np.ndarray:
    (i,) = np.flatnonzero((bank.kind == kind) & (bank.point == point) & (bank.phase == phase))
    return bank.signatures[i]


def test_blind_time_and_window_follow_the_wave_speed(tiny_bank):
    det, bank = tiny_bank
    model = observer_model(det.conveyor)
    hop = np.sqrt(model.mass_kg / model.stiffness_n_per_m)
    # witnesses (1-based contacts): sensors 3, 8, 12 and the sprockets' contacts 16, 1, 8, 9;
    # the widest gap is 3..8 on the carrying strand (its elements heavy with coal): contacts
    # 5 and 6 are two elements from the nearest witness (elements 4, 5 to contact 3; 7, 8 to
    # contact 8; 1-based)
    assert blind_time_s(det.conveyor, det.sensors) == pytest.approx(
        max(hop[3] + hop[4], hop[6] + hop[7]), rel=1e-9)
    w = model_window(det.conveyor, det.sensors, det.dt)
    assert w == int(np.ceil(blind_time_s(det.conveyor, det.sensors) / det.dt)) \
        + MODEL_CLASSIFY_SAMPLES
    assert bank.window == w and bank.meta["source"] == "conveyor model"
    assert set(bank.point[bank.kind == "breakage"]) == set(range(1, 17))


def test_breakage_signature_is_causal_and_scaled_by_the_model_tension(tiny_bank):
    det, bank = tiny_bank
    model = observer_model(det.conveyor)
    z = model.steady_state(model.steady_torques(det.conveyor.chain_speed_m_s,
                                                det.conveyor.torque_shares),
                           det.conveyor.spec.tension.pretension_n)
    brk = np.flatnonzero(bank.kind == "breakage")
    np.testing.assert_allclose(bank.scale[brk], model.tensions(z)[bank.point[brk] - 1])
    # a breakage at point 5 reaches sensor 3 (2 elements) long before sensor 12 (7 elements):
    # the sensor-3 channel peaks before the wave can reach sensor 12, the sensor-12 channel
    # after it
    s = _sig(bank, "breakage", 5)
    hop = np.sqrt(model.mass_kg / model.stiffness_n_per_m)
    k12 = int(hop[5:12].sum() / det.dt)
    assert np.argmax(np.abs(s[:, 0])) < k12 <= np.argmax(np.abs(s[:, 2]))
    # the tension falls at the nearest sensor (point 3): its innovation goes negative
    assert s[: int(4 * hop[3:5].sum() / det.dt), 0].min() < -10.0


def test_stuck_raises_the_tension_ahead_and_lowers_it_behind(tiny_bank):
    _, bank = tiny_bank
    # the chain moves from point 1 towards the head (point 8 on the carrying strand): a flight
    # held at point 5 pulls the chain ahead of it (towards sensor 8) tighter and slackens the
    # chain behind it (towards sensor 3); a breakage there slackens both sides
    s = _sig(bank, "stuck", 5)
    b = _sig(bank, "breakage", 5)
    first = slice(0, 12)
    assert s[first, 0].sum() < 0 < s[first, 1].sum()
    assert b[first, 0].sum() < 0 and b[first, 1].sum() < 0
    # the rise time is a nuisance parameter: the ramped flight's force (phase 1) starts slower
    ramp = _sig(bank, "stuck", 5, phase=1)
    assert np.abs(ramp[first]).sum() < 0.5 * np.abs(s[first]).sum()


def test_model_bank_refuses_twin_chains_and_bad_arguments(tiny_bank):
    det, _ = tiny_bank
    twin = Detector(load_conveyor("paper_lab"), {"left": [19], "right": [19]}, 1e-3)
    with pytest.raises(ConfigError, match="twin-chain"):
        build_model_bank(twin)
    with pytest.raises(ConfigError, match="window"):
        build_model_bank(det, window=5)
    with pytest.raises(ConfigError, match="stuck_rises_s"):
        build_model_bank(det, stuck_rises_s=(-0.1,))


def test_place_share_counts_other_types_as_rivals():
    kinds = np.array(["breakage", "breakage", "stuck", "stuck"])
    bank = Bank(kinds, np.array(["left"] * 4), np.array([10, 30, 10, 40]),
                np.full(4, -1), np.zeros((4, 10, 1)), np.ones(4), 1e-3, {})
    chain = np.ones(4, dtype=bool)
    lam = np.array([100.0, 50.0, 99.0, 20.0])
    # a stuck flight at the same place fits nearly as well: the type is not settled
    assert _place_share(bank, lam, chain, 100, 3) == pytest.approx(1 / (1 + np.exp(-0.5)))
    lam[2] = 10.0
    assert _place_share(bank, lam, chain, 100, 3) > 0.99
    # differences in units of rel x the best lambda: 2 units apart at rel 0.01
    lam = np.array([1000.0, 980.0, 0.0, 0.0])
    assert _place_share(bank, lam, chain, 100, 3, rel=0.01) == pytest.approx(
        1 / (1 + np.exp(-1.0)), rel=1e-6)


def test_model_bank_places_faults_on_the_prototype():
    """Chainwatch's own prototype of the oracle datasheet's 400 m single chain (3 sensors; its
    Coulomb friction, scraper bodies, sprocket polygon and PI drives are not the model's),
    calibrated on two 10 s nominal runs with the model bank: breakages at six evenly spaced
    points of both strands are all found as chain faults within +-7 points, at least four of
    them typed breakages, the median error at most 2 points (measured: errors 0, 0, 6, 1, 4,
    0, one typed a stuck flight); a 50 kN stuck flight is typed stuck; the nominal runs raise
    no alarm."""
    conv = load_conveyor(DATASHEET)
    sensors = {"left": [19, 68, 117]}
    nominal = [simulate(conv, 10.0, 1000.0, 11 + i, sensors=sensors) for i in range(2)]
    det = Detector(conv, sensors, 1e-3,
                   settings=DetectorSettings(**model_settings(conv, sensors)))
    calibrate(det, nominal, bank=build_model_bank)
    assert det.raw_bank.meta["source"] == "conveyor model"
    for rec in nominal:
        assert not det.run(rec).alarms
    t0 = 6.01
    errors, types = [], []
    for p in (10, 35, 60, 85, 110, 135):
        rec = simulate(conv, 7.0, 1000.0, 60 + p, sensors=sensors,
                       faults=[f"breakage:left:{p}@{t0}"])
        (a, *_) = det.run(rec).alarms
        d = abs(a.point - p) % conv.n
        errors.append(min(d, conv.n - d))
        types.append(a.type)
        assert a.type in ("breakage", "stuck") and a.time - t0 < 0.1, (p, a)
    assert max(errors) <= 7 and np.median(errors) <= 2, errors
    assert types.count("breakage") >= 4, types
    rec = simulate(conv, 7.0, 1000.0, 99, sensors=sensors,
                   faults=[f"stuck:left:71@{t0}:50kN:0.02s"])
    (a, *_) = det.run(rec).alarms
    assert a.type == "stuck", a


def test_the_chain_behind_a_breakage_goes_slack_not_into_compression(tiny_bank):
    from chainwatch.detection.model_bank import _slack_run

    det, _ = tiny_bank
    model = observer_model(det.conveyor)
    conv = det.conveyor
    z = model.steady_state(model.steady_torques(conv.chain_speed_m_s, conv.torque_shares),
                           conv.spec.tension.pretension_n)
    t_ss = model.tensions(z)
    n = model.n
    # the carrying strand's tension rises towards the head: a breakage at point 6 releases
    # more than sensor 3 (behind it, towards the tail) carries, which the linear equations
    # would take below zero
    assert t_ss[5] > t_ss[2]
    k = model.stiffness_n_per_m.copy()[None]
    c = model.damping_n_s_per_m.copy()[None]
    k[0, 5] = c[0, 5] = 0.0
    tens, _ = _slack_run(model, z, k, c, np.zeros((1, n)), np.zeros((1, 40)), np.zeros(n),
                         1e-3, 40, {"left": np.array([2])}, (model.head_element, 0))
    at3 = tens["left"][:, 0, 0]
    assert at3.min() >= 0.0
    assert at3[20:].max() < 0.05 * t_ss[2]  # slack once the release has passed


def test_bounded_magnitude_is_fitted_at_the_bound():
    from chainwatch.detection.bank import glr_fit

    rng = np.random.default_rng(3)
    sig = rng.standard_normal((1, 20, 2))
    bank = Bank(np.array(["breakage"]), np.array(["left"]), np.array([5]), np.array([-1]),
                sig, np.ones(1), 1e-3, {}, magnitude_range=np.array([[0.5, 2.0]]))
    free = Bank(bank.kind, bank.side, bank.point, bank.channel, sig, bank.scale, 1e-3, {})
    den = float((sig ** 2).sum())
    for m, lam in ((1.0, den), (0.1, 2 * 0.5 * 0.1 * den - 0.25 * den),
                   (3.0, 2 * 2.0 * 3.0 * den - 4.0 * den)):
        w = m * sig[0]
        fit = glr_fit(bank, w, np.array([0]), 20, min_energy=0.0)
        assert fit.lam[0] == pytest.approx(lam)
        assert fit.magnitude[0] == pytest.approx(min(max(m, 0.5), 2.0))
        assert glr_fit(free, w, np.array([0]), 20, min_energy=0.0).lam[0] == pytest.approx(
            m * m * den)


def test_magnitude_range_survives_save_load_and_transforms(tiny_bank, tmp_path):
    from chainwatch.detection.bank import load_bank

    _, bank = tiny_bank
    back = load_bank(bank.save(tmp_path / "b.npz"))
    np.testing.assert_array_equal(back.magnitude_range, bank.magnitude_range)
    brk = bank.kind == "breakage"
    np.testing.assert_allclose(bank.magnitude_range[brk], [[0.5, 2.0]] * int(brk.sum()))
    wired = bank.projected(np.eye(bank.signatures.shape[2])).with_drive(np.ones(4))
    assert wired.magnitude_range is bank.magnitude_range
