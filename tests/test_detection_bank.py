"""The hypothesis bank: its training configuration, its signatures and the windowed GLR."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.bank import (
    BANK_VERSION,
    Bank,
    GlrCorrelation,
    glr_fit,
    glr_fit_long,
    glr_fit_travelling_jam,
    jam_path_nodes,
    load_bank,
    signature_tail,
)
from chainwatch.detection.campaign import layout
from chainwatch.detection.detector import Detector
from chainwatch.detection.streams import drive_columns, drive_stream
from chainwatch.detection.training import (
    TrainingConfig,
    _difference_inputs,
    _linear_responses,
    build_bank,
)
from chainwatch.errors import ConfigError
from chainwatch.points import arc_centre, ring_arc
from chainwatch.prototype import CoalProfile, simulate
from chainwatch.prototype.physics import PhysicsOptions


@pytest.fixture(scope="module")
def det():
    conv = load_conveyor("paper_lab")
    pts = layout(conv.n, 5)
    return Detector(conv, {"left": pts, "right": pts}, 1e-3)


@pytest.fixture(scope="module")
def tiny_bank(det):
    return build_bank(det, step=50, window=20, training=TrainingConfig(phases=2))


def test_training_configuration_differs_from_the_evaluation_prototype(det, tiny_bank):
    # campaign and test evaluation runs use the default PhysicsOptions: the bank must not
    conv = det.conveyor
    ev = PhysicsOptions()
    k_default = conv.spec.chain.ea_n / (2 * conv.spec.chain.pitch_m)
    tr = tiny_bank.meta["training_physics"]
    assert tr["scraper_stiffness_n_per_m"] == pytest.approx(0.8 * k_default)
    assert tr["tooth_stiffness_n_per_m"] == pytest.approx(1.25 * k_default)
    assert tr["v_eps_m_s"] == pytest.approx(2 * ev.v_eps_m_s)
    assert tr["takeup_stiffness_n_per_m"] == pytest.approx(0.8 * ev.takeup_stiffness_n_per_m)
    meta = tiny_bank.meta
    assert meta["version"] == BANK_VERSION
    assert meta["training"]["coal_kg_per_m"] == 100.0
    # onsets spread over one scraper period (the scraper phase is a nuisance parameter)
    period = meta["scraper_period_s"]
    assert np.diff(meta["onsets_s"]) == pytest.approx([period / 2], abs=1e-3)
    assert set(tiny_bank.phase[tiny_bank.channel < 0]) == {0, 1}
    with pytest.raises(ConfigError, match="phases"):
        TrainingConfig(phases=0)


def test_signature_is_the_difference_of_the_whitened_innovations(det):
    # the linear-response shortcut must give exactly what running the observers on the two
    # recordings and subtracting gives
    tr = TrainingConfig()
    kw = {"sensors": det.sensors, "physics": tr.physics(det.conveyor),
          "coal": CoalProfile.uniform(tr.coal_kg_per_m)}
    k0, win = 1650, 30
    nom = simulate(det.conveyor, 1.7, 1000.0, 3, **kw)
    flt = simulate(det.conveyor, 1.7, 1000.0, 3, faults=["breakage:left:41@1.650"], **kw)
    direct = (det.whitened_stack(flt) - det.whitened_stack(nom))[k0:k0 + win]
    dy, du, dd = _difference_inputs(det, flt, nom, k0, win)
    sig = _linear_responses(det, [dy], [du])[0]
    assert np.abs(direct).max() > 1.0
    np.testing.assert_allclose(sig, direct, atol=1e-8 * np.abs(direct).max())
    # the drive residuals' signature from the window alone equals the difference of the two
    # recordings' drive residuals computed over the whole runs
    whole = (drive_stream(drive_columns(flt)) - drive_stream(drive_columns(nom)))[k0:k0 + win]
    assert np.abs(whole[:, 0]).max() > 100.0  # the break moves the head torque (N m)
    scale = np.abs(whole).max(axis=0) + 1e-300
    np.testing.assert_allclose(dd / scale, whole / scale, atol=1e-9)


def test_right_chain_fault_mirrors_the_left_one(det):
    # the bank measures left-chain faults and mirrors them: the prototype's chains are alike
    tr = TrainingConfig()
    kw = {"sensors": det.sensors, "physics": tr.physics(det.conveyor),
          "coal": CoalProfile.uniform(tr.coal_kg_per_m)}
    nom = simulate(det.conveyor, 1.7, 1000.0, 4, **kw)
    d = {}
    for side in ("left", "right"):
        rec = simulate(det.conveyor, 1.7, 1000.0, 4, faults=[f"stuck:{side}:77@1.650:50kN"],
                       **kw)
        d[side] = _difference_inputs(det, rec, nom, 1650, 40)
    quantum = 2 * det.conveyor.spec.chain.mbf_n / 2**16
    assert np.abs(d["left"][0]["left"]).max() > 50 * quantum
    np.testing.assert_allclose(d["left"][0]["left"], d["right"][0]["right"], atol=quantum)
    np.testing.assert_allclose(d["left"][0]["right"], d["right"][0]["left"], atol=quantum)
    np.testing.assert_allclose(d["left"][1], d["right"][1], atol=1e-3)
    np.testing.assert_allclose(d["left"][2], d["right"][2], atol=1e-3)


def test_glr_fit_matches_the_direct_sums(tiny_bank):
    rng = np.random.default_rng(2)
    c = tiny_bank.signatures.shape[2]
    w = rng.standard_normal((200, c))
    h0 = int(np.flatnonzero(tiny_bank.kind == "breakage")[0])
    w[100:120] += 0.5 * tiny_bank.signatures[h0]
    starts = np.arange(90, 111)
    fit = glr_fit(tiny_bank, w, starts, 125)
    corr = GlrCorrelation(tiny_bank, w, 80, 150)
    again = glr_fit(tiny_bank, w, starts, 125, corr=corr)
    np.testing.assert_allclose(again.lam, fit.lam)
    # direct: every start, every hypothesis
    best = np.zeros(tiny_bank.kind.size)
    for tau in starts:
        n = min(125 - tau, tiny_bank.window)
        s = tiny_bank.signatures[:, :n]
        num = np.einsum("hkc,kc->h", s, w[tau:tau + n])
        den = np.einsum("hkc,hkc->h", s, s)
        lam = num ** 2 / den
        lam[np.isin(tiny_bank.kind, ("breakage", "stuck", "jam")) & (num < 0)] = 0.0
        best = np.maximum(best, lam)
    np.testing.assert_allclose(fit.lam, best, rtol=1e-9)
    assert int(np.argmax(fit.lam)) == h0 and fit.start[h0] == 100


def _extended(bank, h, length):
    """Signature h of ``bank`` continued past its window by its tail, (length, C): the
    direct form the long-span GLR must agree with."""
    level, slope, k_ref = signature_tail(bank, np.array([h]))
    win = bank.window
    k = np.arange(win, length)[:, None]
    return np.vstack([bank.signatures[h, :min(win, length)],
                      level[0] + slope[0] * (k - k_ref)])


def test_long_span_glr_is_the_direct_fit_of_the_continued_signatures(tiny_bank):
    rng = np.random.default_rng(5)
    c = tiny_bank.signatures.shape[2]
    w = rng.standard_normal((400, c))
    kinds = tiny_bank.kind.astype(str)
    jam = int(np.flatnonzero(kinds == "jam")[3])
    drift = int(np.flatnonzero(kinds == "sensor-drift")[1])
    bias = int(np.flatnonzero(kinds == "sensor-bias")[2])
    sig = _extended(tiny_bank, jam, 200)
    m0 = np.sqrt(400.0 / float(np.sum(sig * sig)))  # a GLR of ~400
    w[100:300] += m0 * sig
    hyps = np.array([jam, drift, bias])
    starts = np.arange(95, 106)
    fit = glr_fit_long(tiny_bank, w, hyps, starts, 300)
    for h in hyps:
        best = -np.inf
        for tau in starts:
            s = _extended(tiny_bank, h, 300 - tau)
            num = float(np.sum(s * w[tau:300]))
            lam = num * num / float(np.sum(s * s))
            if kinds[h] == "jam" and num < 0:
                lam = 0.0
            best = max(best, lam)
        assert fit.lam[h] == pytest.approx(best, rel=1e-9)
    assert fit.start[jam] == pytest.approx(100, abs=2)
    assert fit.magnitude[jam] == pytest.approx(m0, rel=0.2)
    others = np.setdiff1d(np.arange(tiny_bank.kind.size), hyps)
    assert np.all(np.isneginf(fit.lam[others]))
    # within the window it is the ordinary windowed GLR
    short = glr_fit_long(tiny_bank, w, hyps, starts, 110)
    np.testing.assert_allclose(short.lam[hyps], glr_fit(tiny_bank, w, starts, 110).lam[hyps],
                               rtol=1e-9)
    # a drift's tail is a ramp, a bias's and a jam's a constant level
    _, slope, _ = signature_tail(tiny_bank, hyps)
    assert np.abs(slope[1]).max() > 0 and not np.any(slope[[0, 2]])
    # restricted to some channels = the same fit on those columns of data and signatures
    cols = np.arange(c // 2, c)
    part = glr_fit_long(tiny_bank, w, hyps, starts, 300, channels=cols)
    sub = Bank(tiny_bank.kind, tiny_bank.side, tiny_bank.point, tiny_bank.channel,
               tiny_bank.signatures[:, :, cols], tiny_bank.scale, tiny_bank.dt, tiny_bank.meta)
    np.testing.assert_allclose(part.lam[hyps],
                               glr_fit_long(sub, w[:, cols], hyps, starts, 300).lam[hyps],
                               rtol=1e-9)
    with pytest.raises(ConfigError, match="span"):
        glr_fit_long(tiny_bank, w, hyps, starts, 500)


def test_bank_of_another_version_is_refused(tiny_bank, tmp_path):
    path = tiny_bank.save(tmp_path / "bank.npz")
    back = load_bank(path)
    np.testing.assert_array_equal(back.phase, tiny_bank.phase)
    np.testing.assert_array_equal(back.drive_signatures, tiny_bank.drive_signatures)
    # sensor hypotheses cannot move the drives
    sensor = np.char.startswith(back.kind.astype(str), "sensor")
    assert sensor.any() and not np.any(back.drive_signatures[sensor])
    assert np.abs(back.drive_signatures[~sensor]).max() > 0
    scaled = back.with_drive(np.array([300.0, 300.0, 2e-3, 2e-3]))
    assert scaled.signatures.shape[2] == back.signatures.shape[2] + 4
    np.testing.assert_allclose(scaled.signatures[..., -4:] * [300.0, 300.0, 2e-3, 2e-3],
                               back.drive_signatures)
    with pytest.raises(ConfigError, match="drive_sd"):
        back.with_drive(np.array([1.0, -1.0, 1.0, 1.0]))
    tiny_bank.meta["version"] = BANK_VERSION - 1
    try:
        tiny_bank.save(tmp_path / "old.npz")
    finally:
        tiny_bank.meta["version"] = BANK_VERSION
    with pytest.raises(ConfigError, match="version"):
        load_bank(tmp_path / "old.npz")


def test_ring_arc_takes_the_short_way_round():
    assert ring_arc(np.array([10, 12, 13]), 146) == (10, 13)
    assert ring_arc(np.array([10, 12]), 146, widen=1) == (9, 13)
    assert ring_arc(np.array([145, 1, 2]), 146) == (145, 2)  # wraps past n
    assert ring_arc(np.array([146]), 146, widen=1) == (145, 1)
    assert ring_arc(np.arange(1, 147, 3), 146, widen=1) == (1, 146)


@given(st.integers(1, 146), st.integers(1, 146))
def test_arc_centre_halves_the_arc(low, high):
    n = 146
    c = arc_centre(low, high, n)
    width = (high - low) % n + 1
    before, after = (c - low) % n, (high - c) % n  # steps from each end, along the arc
    assert before + after == width - 1  # on the arc
    assert 0 <= after - before <= 1  # in its middle


def test_any_sensor_hypothesis_explains_one_channel_not_two(det):
    rng = np.random.default_rng(8)
    c = det.n_channels
    imp = det._impulse_responses(30)
    w = rng.standard_normal((100, c))
    dist = rng.standard_normal(30) * 4e3  # an arbitrary waveform (N) in channel 2
    for i in range(30):
        w[40 + i:70] += dist[i] * imp[2, :30 - i]
    lam, ch = det.any_sensor_lambda(w, 40, 69)
    assert ch == 2
    excess = float((w[40:70] ** 2).sum() - 30 * c)
    assert lam > 0.9 * excess
    # the same disturbance in two channels: one channel explains about half of it
    w2 = rng.standard_normal((100, c))
    for j in (1, 3):
        for i in range(30):
            w2[40 + i:70] += dist[i] * imp[j, :30 - i]
    lam2, _ = det.any_sensor_lambda(w2, 40, 69)
    excess2 = float((w2[40:70] ** 2).sum() - 30 * c)
    assert lam2 < 0.75 * excess2


def test_jam_detectability_follows_the_signature_energy(tiny_bank):
    from scipy.stats import chi2

    from chainwatch.detection.bank import TEMPLATE_JAM_FACTOR, jam_detectability

    res = jam_detectability(tiny_bank, (1.1, 1.5, 2.0), target_mtbfa_s=3600.0)
    jam = tiny_bank.kind == "jam"
    # lambda*: one exceedance of the max over the jam hypotheses and starts per target period
    starts = 3600.0 / tiny_bank.dt
    assert jam.sum() * starts * chi2.sf(res["lambda_star"], 1) == pytest.approx(1.0, rel=1e-6)
    # at the template factor a position is detectable iff its best phase's |s|^2 >= lambda*
    e = np.einsum("hkc,hkc->h", tiny_bank.signatures[jam], tiny_bank.signatures[jam])
    keys = [f"{s}:{p}" for s, p in zip(tiny_bank.side[jam], tiny_bank.point[jam], strict=True)]
    best = {k: max(e[[i for i, kk in enumerate(keys) if kk == k]]) for k in set(keys)}
    m = jam_detectability(tiny_bank, (TEMPLATE_JAM_FACTOR,), target_mtbfa_s=3600.0)
    want = sorted(k for k, v in best.items() if v >= m["lambda_star"])
    assert sorted(m[f"x{TEMPLATE_JAM_FACTOR}"]["points"]) == want
    # a stiffer jam is never less detectable
    shares = [res[f"x{f}"]["share"] for f in (1.1, 1.5, 2.0)]
    assert shares == sorted(shares)
    with pytest.raises(ConfigError, match="factor"):
        jam_detectability(tiny_bank, (0.9,))
    # over a longer span the energy is the signature continued by its tail (direct sum)
    span = 3 * tiny_bank.window
    lng = jam_detectability(tiny_bank, (TEMPLATE_JAM_FACTOR,), target_mtbfa_s=3600.0,
                            span_s=span * tiny_bank.dt)
    e_long = np.array([float(np.sum(_extended(tiny_bank, h, span) ** 2))
                       for h in np.flatnonzero(jam)])
    best = {k: max(e_long[[i for i, kk in enumerate(keys) if kk == k]]) for k in set(keys)}
    k_med = f"x{TEMPLATE_JAM_FACTOR}"
    assert lng[k_med]["energy_median"] == pytest.approx(float(np.median(list(best.values()))))
    assert lng[k_med]["share"] >= m[k_med]["share"]
    assert lng["window_s"] == pytest.approx(span * tiny_bank.dt)
    with pytest.raises(ConfigError, match="shorter"):
        jam_detectability(tiny_bank, (1.5,), span_s=0.5 * tiny_bank.window * tiny_bank.dt)


def _synthetic_bank(sigs, points, kind="stuck", sides=None):
    from chainwatch.detection.bank import Bank

    h = len(points)
    sides = sides or ["left"] * h
    return Bank(np.array([kind] * h), np.array(sides), np.array(points, dtype=np.int64),
                np.full(h, -1, dtype=np.int64), np.asarray(sigs, dtype=float),
                np.ones(h), 1e-3, {}, np.zeros(h, dtype=np.int64))


def _travel_bank():
    """Jam hypotheses at points 1, 4, ..., 22 of a 24-point ring, two scraper phases (the
    scrapers 6 points apart: a phase shifts them 3 points), random signatures."""
    rng = np.random.default_rng(11)
    pts = [p for p in range(1, 25, 3) for _ in (0, 1)]
    phase = [j for _ in range(1, 25, 3) for j in (0, 1)]
    b = _synthetic_bank(rng.standard_normal((len(pts), 12, 5)), pts, kind="jam")
    b.phase = np.array(phase, dtype=np.int64)
    b.meta = {"onsets_s": [0.0, 0.5], "step": 3}
    return b


def test_a_travelling_jam_moves_to_the_hypothesis_at_the_links_new_place():
    b = _travel_bank()
    travel, n = (0.01, 6.0), 24  # 0.01 points a sample, scrapers 6 points apart
    jam, idx = jam_path_nodes(b, np.array([0.0, 100.0, 300.0, 2400.0, -300.0]), travel, n)
    assert np.array_equal(jam, np.arange(b.kind.size))
    assert np.array_equal(idx[:, 0], np.arange(jam.size))  # not moved: itself
    assert np.array_equal(idx[:, 1], np.arange(jam.size))  # 1 point on: still nearest itself
    for i in range(jam.size):
        p, j = int(b.point[i]), int(b.phase[i])
        # 3 points on, the scrapers 3 points on too: the next position at the next phase
        k = idx[i, 2]
        assert (b.point[k], b.phase[k]) == ((p + 2) % n + 1, (j + 1) % 2)
        assert (b.point[idx[i, 3]], b.phase[idx[i, 3]]) == (p, j)  # once round the ring
        k = idx[i, 4]  # and back
        assert (b.point[k], b.phase[k]) == ((p - 4) % n + 1, (j + 1) % 2)


def test_travelling_jam_glr_is_the_direct_fit_of_the_moving_template():
    b = _travel_bank()
    travel, n = (0.01, 6.0), 24
    level = signature_tail(b, np.arange(b.kind.size))[0]

    def template(h, anchor, t):
        # per sample: the level of the hypothesis nearest the link's place (3-point steps)
        p0, j0 = int(b.point[h]), int(b.phase[h])
        k = np.floor(travel[0] * (t - anchor) / 3.0 + 0.5).astype(int)
        out = np.zeros((t.size, level.shape[1]))
        for i, kk in enumerate(k):
            p, j = (p0 - 1 + 3 * kk) % n + 1, (j0 + kk) % 2
            out[i] = level[int(np.flatnonzero((b.point == p) & (b.phase == j))[0])]
        return out

    lo, hi, f0, end = 0, 500, 510, 1500
    t = np.arange(end)
    h0, a0 = 5, 700
    u0 = template(h0, a0, t)
    rng = np.random.default_rng(3)
    w = rng.standard_normal((end, level.shape[1])) + 0.4 * u0
    w = w - w[lo:hi].mean(axis=0)  # the jam baseline, as Detector.jam_baselined
    anchors = np.array([600, 650, 700, 750])
    fit = glr_fit_travelling_jam(b, w, (lo, hi), f0, end, anchors, travel, n)
    assert int(np.argmax(fit.lam)) == h0 and fit.start[h0] == a0
    assert fit.magnitude[h0] == pytest.approx(0.4, rel=0.1)
    for h in (h0, 2, 9):
        best = 0.0
        for a in anchors:
            u = template(h, a, t)
            u = u - u[lo:hi].mean(axis=0)
            num = float(np.sum(u[f0:] * w[f0:]))
            best = max(best, num * num / float(np.sum(u[f0:] ** 2)) if num > 0 else 0.0)
        # the block form (a level over TRAVEL_BLOCK samples; the link changes place at block
        # edges here, anchors and steps being multiples of 50 samples) = the per-sample one
        assert fit.lam[h] == pytest.approx(best, rel=1e-9), h
    # magnitude >= 0: the negated pattern is no jam of this hypothesis
    neg = glr_fit_travelling_jam(b, -w, (lo, hi), f0, end, np.array([a0]), travel, n,
                                 hyps=np.array([h0]))
    assert neg.lam[h0] == 0.0 and np.isneginf(neg.lam[np.arange(b.kind.size) != h0]).all()
    # fitted with either sign (the calibration's nominal spread): the negated pattern fits
    # as well, with the magnitude negated
    both = glr_fit_travelling_jam(b, -w, (lo, hi), f0, end, anchors, travel, n, signed=True)
    assert both.lam[h0] == pytest.approx(fit.lam[h0], rel=1e-12)
    assert both.magnitude[h0] == pytest.approx(-fit.magnitude[h0], rel=1e-12)
    # the templates kept for the same relative spans: the fit of other data at other
    # samples is the one made afresh
    cache: dict = {}
    glr_fit_travelling_jam(b, w, (lo, hi), f0, end, anchors, travel, n, cache=cache)
    w2 = np.vstack([rng.standard_normal((37, w.shape[1])), w[::-1]])
    again = glr_fit_travelling_jam(b, w2, (lo + 37, hi + 37), f0 + 37, end + 37, anchors + 37,
                                   travel, n, cache=cache)
    fresh = glr_fit_travelling_jam(b, w2, (lo + 37, hi + 37), f0 + 37, end + 37, anchors + 37,
                                   travel, n)
    assert len(cache) == 1
    assert np.array_equal(again.lam, fresh.lam) and np.array_equal(again.start, fresh.start)
    with pytest.raises(ConfigError, match="travelling"):
        glr_fit_travelling_jam(b, w, (lo, hi), f0, end + 1, anchors, travel, n)


def test_location_resolvability_matches_monte_carlo():
    # the nearest rival's win probability Phi(-sqrt(D)/2) checked against simulated GLRs
    from scipy.stats import norm

    from chainwatch.detection.bank import TEMPLATE_STUCK_N, location_resolvability

    rng = np.random.default_rng(7)
    win, c = 20, 3
    base = rng.standard_normal((win, c))
    rival = 0.8 * base + 0.6 * rng.standard_normal((win, c))
    near = base + 0.01 * rng.standard_normal((win, c))  # within the radius: not a rival
    sigs = np.stack([base, near, rival])
    bank = _synthetic_bank(sigs, [10, 12, 30])
    s_h, s_g = base.ravel(), rival.ravel()
    d1 = s_h @ s_h - (s_h @ s_g) ** 2 / (s_g @ s_g)  # D at magnitude 1
    m = 3.0 / np.sqrt(d1)  # D = 9: the rival wins with probability Phi(-1.5) = 6.7 %
    sev = m * TEMPLATE_STUCK_N
    res = location_resolvability(bank, "stuck", sev, n=146, span_s=win * 1e-3, radius=3)
    p = norm.sf(1.5)
    assert res["points"]["left:10"] == pytest.approx(p, rel=1e-9)
    # Monte Carlo: data m s_h + white noise, how often the rival's GLR is the larger
    x = m * s_h[None] + rng.standard_normal((40000, s_h.size))
    lam_h = (x @ s_h) ** 2 / (s_h @ s_h)
    lam_g = (x @ s_g) ** 2 / (s_g @ s_g)
    assert np.mean(lam_g > lam_h) == pytest.approx(p, abs=0.01)
    # a rival with the same signature cannot be told apart; with no rival at all, nothing is
    same = location_resolvability(_synthetic_bank(np.stack([base, base]), [10, 40]), "stuck",
                                  sev, n=146, span_s=win * 1e-3)
    assert same["p_wrong_mean"] == pytest.approx(0.5)
    alone = location_resolvability(_synthetic_bank(np.stack([base, near]), [10, 12]), "stuck",
                                   sev, n=146, span_s=win * 1e-3)
    assert alone["p_wrong_mean"] == 0.0
    # the ring wraps: points 1 and 146 are neighbours, so no rival
    wrap = location_resolvability(_synthetic_bank(np.stack([base, base]), [1, 146]), "stuck",
                                  sev, n=146, span_s=win * 1e-3)
    assert wrap["p_wrong_mean"] == 0.0
    # a rival pointing the other way fits nothing (chain faults have magnitude >= 0)
    anti = location_resolvability(_synthetic_bank(np.stack([base, -base]), [10, 40]), "stuck",
                                  sev, n=146, span_s=win * 1e-3)
    d_all = m * m * float(s_h @ s_h)
    assert anti["points"]["left:10"] == pytest.approx(norm.sf(np.sqrt(d_all) / 2), rel=1e-9)
    # the other chain side is no rival of a position
    other = location_resolvability(
        _synthetic_bank(np.stack([base, base]), [10, 40], sides=["left", "right"]), "stuck",
        sev, n=146, span_s=win * 1e-3)
    assert other["p_wrong_mean"] == 0.0
    with pytest.raises(ConfigError, match="longer"):
        location_resolvability(bank, "stuck", sev, n=146, span_s=2 * win * 1e-3)
    with pytest.raises(ConfigError, match="force"):
        location_resolvability(bank, "stuck", -1.0, n=146, span_s=win * 1e-3)


def test_detectability_over_a_short_span_and_by_severity():
    from scipy.stats import chi2

    from chainwatch.detection.bank import TEMPLATE_STUCK_N, detectability

    rng = np.random.default_rng(3)
    sigs = rng.standard_normal((4, 30, 2)) * np.array([0.5, 1.0, 2.0, 4.0])[:, None, None]
    bank = _synthetic_bank(sigs, [5, 20, 50, 90], kind="breakage")
    res = detectability(bank, "breakage", (), target_mtbfa_s=3600.0, span_s=0.010)
    lam = float(chi2.isf(1.0 / (4 * 3600.0 / 1e-3), 1))
    assert res["lambda_star"] == pytest.approx(lam)
    e10 = (sigs[:, :10] ** 2).sum(axis=(1, 2))  # the first 10 ms only
    assert res["breakage"]["share"] == pytest.approx(float(np.mean(e10 >= lam)))
    assert res["breakage"]["energy_median"] == pytest.approx(float(np.median(e10)))
    st = detectability(_synthetic_bank(sigs, [5, 20, 50, 90]), "stuck",
                       (TEMPLATE_STUCK_N, 0.5 * TEMPLATE_STUCK_N), target_mtbfa_s=3600.0)
    e = (sigs ** 2).sum(axis=(1, 2))
    assert st["50kN"]["energy_median"] == pytest.approx(float(np.median(e)))
    assert st["25kN"]["energy_median"] == pytest.approx(0.25 * float(np.median(e)))
    assert st["25kN"]["share"] <= st["50kN"]["share"]
    with pytest.raises(ConfigError, match="only a jam"):
        detectability(bank, "breakage", (), span_s=0.1)


def test_side_resolvability_matches_monte_carlo():
    # the other side's best hypothesis wins with Phi(-sqrt(D)/2); same-side ones are no rivals
    from scipy.stats import norm

    from chainwatch.detection.bank import TEMPLATE_STUCK_N, side_resolvability

    rng = np.random.default_rng(11)
    win, c = 20, 4
    base = rng.standard_normal((win, c))
    weak = 0.5 * base + 0.87 * rng.standard_normal((win, c))   # other side, fits less
    strong = 0.9 * base + 0.44 * rng.standard_normal((win, c))  # other side, the best rival
    same_side = base + 0.01 * rng.standard_normal((win, c))     # same side: not a rival
    bank = _synthetic_bank(np.stack([base, same_side, weak, strong]), [10, 60, 30, 100],
                           sides=["left", "left", "right", "right"])
    s_h, s_g = base.ravel(), strong.ravel()
    d1 = s_h @ s_h - (s_h @ s_g) ** 2 / (s_g @ s_g)
    m = 2.0 / np.sqrt(d1)  # D = 4: the other side wins with Phi(-1) = 15.9 %
    res = side_resolvability(bank, "stuck", m * TEMPLATE_STUCK_N, span_s=win * 1e-3)
    p = norm.sf(1.0)
    assert res["points"]["left:10"] == pytest.approx(p, rel=1e-9)
    x = m * s_h[None] + rng.standard_normal((40000, s_h.size))
    lam_h = (x @ s_h) ** 2 / (s_h @ s_h)
    lam_o = np.maximum(np.maximum(x @ s_g, 0) ** 2 / (s_g @ s_g),
                       np.maximum(x @ weak.ravel(), 0) ** 2 / (weak.ravel() @ weak.ravel()))
    assert np.mean(lam_o > lam_h) == pytest.approx(p, abs=0.01)
    with pytest.raises(ConfigError, match="one chain side"):
        side_resolvability(_synthetic_bank(np.stack([base, weak]), [10, 30]), "stuck",
                           TEMPLATE_STUCK_N, span_s=win * 1e-3)
    with pytest.raises(ConfigError, match="longer"):
        side_resolvability(bank, "stuck", TEMPLATE_STUCK_N, span_s=2 * win * 1e-3)


def test_drive_ar_fit_recovers_an_ar_process_and_whitens_it():
    # Yule-Walker on a simulated AR(2) per channel (pooled over two runs) gives its
    # coefficients back, and the whitening filter returns the driving white noise
    from scipy.signal import lfilter

    from chainwatch.detection.calibration import fit_channel_ar
    from chainwatch.detection.streams import ar_whiten

    rng = np.random.default_rng(11)
    true = np.array([[0.5, 0.2], [1.2, -0.5], [0.0, 0.0], [-0.3, 0.1]])
    runs, noise = [], []
    for _ in range(2):
        e = rng.standard_normal((100_000, 4))
        x = np.column_stack([lfilter([1.0], np.r_[1.0, -true[j]], e[:, j]) for j in range(4)])
        runs.append(x)
        noise.append(e)
    ar = fit_channel_ar(runs, 2)
    assert ar.shape == (4, 2)
    assert ar == pytest.approx(true, abs=0.01)
    w = ar_whiten(runs[0], true)
    assert np.allclose(w, noise[0])
    with pytest.raises(ConfigError, match="drive_ar_order"):
        fit_channel_ar(runs, 0)
    with pytest.raises(ConfigError, match="constant"):
        fit_channel_ar([np.zeros((50, 4))], 2)


def test_whitened_drive_signatures_are_the_whitened_fault_response(tiny_bank):
    # a signature is zero before its onset, so filtering it alone (with_drive's ar) equals
    # filtering the whole stream in which the fault's response follows a zero history
    from chainwatch.detection.streams import ar_whiten

    assert tiny_bank.drive_signatures is not None
    ar = np.array([[0.3, 0.1], [0.2, 0.0], [0.6, -0.1], [0.5, 0.05]])
    sd = np.array([100.0, 120.0, 0.01, 0.02])
    b = tiny_bank.with_drive(sd, ar=ar)
    c = tiny_bank.signatures.shape[2]
    h = 0
    pre = np.zeros((37, 4))
    full = ar_whiten(np.vstack([pre, tiny_bank.drive_signatures[h]]), ar)[37:]
    assert np.allclose(b.signatures[h, :, c:], full / sd)
    assert np.allclose(b.signatures[h, :, :c], tiny_bank.signatures[h])
    plain = tiny_bank.with_drive(sd)
    assert not np.allclose(plain.signatures[h, :, c:], b.signatures[h, :, c:])


def test_time_whitened_bank_filters_the_tension_signatures_exactly(tiny_bank):
    # the innovations' time-whitening filter applied to a signature alone equals the filter
    # over a stream in which the signature follows a zero history; drive signatures untouched
    from chainwatch.detection.streams import ar_whiten

    c = tiny_bank.signatures.shape[2]
    rng = np.random.default_rng(2)
    ar = rng.uniform(-0.2, 0.3, (c, 3))
    sd = rng.uniform(0.5, 2.0, c)
    b = tiny_bank.time_whitened(ar, sd)
    h = int(np.flatnonzero(tiny_bank.kind == "breakage")[0])
    full = ar_whiten(np.vstack([np.zeros((25, c)), tiny_bank.signatures[h]]), ar)[25:]
    assert np.allclose(b.signatures[h], full / sd)
    assert b.drive_signatures is tiny_bank.drive_signatures
    assert b.meta["innov_ar_order"] == 3
    assert not np.allclose(b.signatures[h], tiny_bank.signatures[h])


def test_nuisance_directions_of_a_slow_common_component_are_found_and_removed(tiny_bank):
    # white innovations plus a slow common component (a coal-load level, say) along one fixed
    # direction per side: the fitted axis is that direction, its variance in 100-sample means
    # far above white noise's and the next ones at white noise's; the projected bank keeps
    # the part of each signature orthogonal to it and the drive signatures as they are
    from chainwatch.detection.calibration import fit_innov_nuisance
    from chainwatch.detection.streams import nuisance_projection

    rng = np.random.default_rng(8)
    q = 5
    channels = [(s, p) for s in ("left", "right") for p in range(1, q + 1)]
    u = {s: rng.standard_normal(q) for s in ("left", "right")}
    u = {s: v / np.linalg.norm(v) for s, v in u.items()}
    runs = []
    for _ in range(3):
        level = np.repeat(rng.uniform(-1, 1, 20), 1000)  # a new level every second
        x = rng.standard_normal((level.size, 2 * q))
        x[:, :q] += np.outer(level, u["left"])
        x[:, q:] += np.outer(level, -2 * u["right"])
        runs.append(x)
    bases, var = fit_innov_nuisance(runs, channels, 1, 100)
    for s in ("left", "right"):
        b = np.asarray(bases[s])[:, 0]
        assert abs(b @ u[s]) > 0.999 and b[np.argmax(np.abs(b))] > 0
        assert var[s][0] > 20 and all(0.6 < v < 1.6 for v in var[s][1:]), var[s]
    p = nuisance_projection(bases, channels)
    y = runs[0] @ p
    assert np.abs(y[:, :q] @ np.asarray(bases["left"])).max() < 1e-9
    with pytest.raises(ConfigError, match="must be below the 5 channels"):
        fit_innov_nuisance(runs, channels, 5, 100)
    with pytest.raises(ConfigError, match="blocks of 100000 samples"):
        fit_innov_nuisance(runs, channels, 1, 100_000)
    # the bank's tension signatures through the same projection (its own channels)
    c = tiny_bank.signatures.shape[2]
    pb = np.eye(c)
    v = rng.standard_normal(c // 2)
    v /= np.linalg.norm(v)
    pb[: c // 2, : c // 2] -= np.outer(v, v)
    b = tiny_bank.projected(pb)
    assert np.allclose(b.signatures, tiny_bank.signatures @ pb)
    assert np.allclose(b.signatures[..., : c // 2] @ v, 0.0)
    assert b.drive_signatures is tiny_bank.drive_signatures
    assert b.meta["innov_nuisance_removed"] == 1
    with pytest.raises(ConfigError, match="left basis of shape"):
        nuisance_projection({"left": [[1.0]] * 3}, channels)
