"""One-sided CUSUM: stepping vs batch, Siegmund's ARL, and calibration to a false-alarm target."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.errors import ConfigError
from chainwatch.sequential import (
    Cusum,
    calibrate_threshold,
    cusum_path,
    excursion_maxima,
    siegmund_arl,
    split_check,
)


@settings(max_examples=40, deadline=None)
@given(
    xs=st.lists(st.floats(-10, 10) | st.just(float("nan")), min_size=1, max_size=60),
    drift=st.floats(0, 2),
    mode=st.sampled_from(["up", "down"]),
)
def test_stepping_equals_batch_and_stays_nonnegative(xs, drift, mode):
    c = Cusum(drift, 1e9, mode)
    stepped = []
    for x in xs:
        c.update(x)
        stepped.append(c.statistic)
    batch = cusum_path(np.array(xs), drift, mode)
    np.testing.assert_allclose(batch, stepped)
    assert np.all(batch >= 0)


def test_batch_skips_missing_samples_column_by_column_as_stepping_does():
    rng = np.random.default_rng(4)
    x = rng.normal(0.3, 1.0, (500, 3))
    gone = rng.random(x.shape) < 0.1
    x[gone] = np.nan
    for mode in ("up", "down"):
        batch = cusum_path(x, 0.2, mode)
        for c in range(x.shape[1]):
            step = Cusum(0.2, 1e9, mode)
            col = []
            for v in x[:, c]:
                step.update(v)
                col.append(step.statistic)
            np.testing.assert_allclose(batch[:, c], col, rtol=1e-12, atol=1e-12)
        k = np.flatnonzero(gone[1:, 0])[0] + 1
        assert batch[k, 0] == batch[k - 1, 0]  # a missing sample leaves the statistic as it was


def test_siegmund_matches_textbook_and_simulation():
    # one-sided k = 0.5, h = 4: ARL0 ~ 336 samples (two-sided table value 168 = half)
    assert siegmund_arl(0.5, 4.0) == pytest.approx(336, rel=0.02)
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4000, 3000))
    g = cusum_path(x, 0.5, "up")
    hit = g >= 4.0
    assert hit.any(axis=0).all()
    run_lengths = hit.argmax(axis=0) + 1
    assert run_lengths.mean() == pytest.approx(siegmund_arl(0.5, 4.0), rel=0.06)
    # delay for a 1-sigma shift: the textbook 8.4 samples (Montgomery) within 15 %
    gs = cusum_path(rng.standard_normal((200, 3000)) + 1.0, 0.5, "up")
    delay = (gs >= 4.0).argmax(axis=0) + 1
    assert delay.mean() == pytest.approx(siegmund_arl(0.5, 4.0, shift=1.0), rel=0.15)


def test_calibrated_threshold_gives_target_rate():
    rng = np.random.default_rng(7)
    dt, target = 1e-3, 5.0  # one false alarm per 5 s = 5000 samples
    nominal = [cusum_path(rng.standard_normal(20000), 0.5, "up") for _ in range(5)]
    cal = calibrate_threshold(nominal, dt, 0.5, "up", target)
    # white Gaussian residuals: Siegmund's ARL0 at the fitted threshold is the target
    assert siegmund_arl(0.5, cal.threshold) * dt == pytest.approx(target, rel=0.3)
    # fresh data: count alarms with restart, over 200 target periods
    x = rng.standard_normal(1_000_000)
    c = Cusum(cal.drift, cal.threshold, "up")
    alarms = 0
    for v in x:
        if c.update(v):
            alarms += 1
            c.reset()
    expected = x.size * dt / target
    assert expected / 2 < alarms < expected * 2, (alarms, expected)


def test_tail_fit_predicts_held_out_excursions():
    # the fitted tail expects one excursion above the threshold per target period, and on
    # fresh white data the excursions above lower levels come as often as it says
    rng = np.random.default_rng(9)
    dt, target = 1e-3, 5.0
    cal = calibrate_threshold([cusum_path(rng.standard_normal(20000), 0.5, "up")
                               for _ in range(5)], dt, 0.5, "up", target)
    # the threshold is the fit's estimate raised to its upper confidence bound
    assert cal.expected_excursions(cal.point_threshold, target) == pytest.approx(1.0)
    assert cal.level_for(1.0, target) == pytest.approx(cal.point_threshold)
    assert cal.threshold > cal.point_threshold
    assert cal.expected_excursions(cal.threshold, target) < 1.0
    assert cal.level_for(1e9, target) == cal.base_level  # no extrapolation below the base
    with pytest.raises(ConfigError, match="base level"):
        cal.expected_excursions(cal.base_level - 1.0, 10.0)
    fresh = cusum_path(rng.standard_normal(400_000), 0.5, "up")
    m = excursion_maxima(fresh)
    for k in (100.0, 30.0):
        level = cal.level_for(k, fresh.size * dt)
        seen = int(np.sum(m >= level))
        assert k / 2 < seen < 2 * k, (k, seen)


def test_excursion_maxima_of_a_hand_made_path():
    g = np.array([0.0, 1.0, 3.0, 0.0, 0.0, 2.0, 0.5, 0.0, 4.0])
    assert excursion_maxima(g).tolist() == [3.0, 2.0, 4.0]
    assert excursion_maxima(np.zeros(5)).size == 0


def test_short_nominal_data_keep_threshold_above_their_maximum():
    rng = np.random.default_rng(8)
    nominal = [cusum_path(rng.standard_normal(3000), 0.5, "up") for _ in range(3)]
    cal = calibrate_threshold(nominal, 1e-3, 0.5, "up", 3600.0)
    assert cal.threshold > cal.max_nominal


def test_calibration_needs_data():
    with pytest.raises(ConfigError, match="excursions"):
        calibrate_threshold([np.zeros(100)], 1e-3, 0.5, "up", 10.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"drift": -1, "threshold": 1, "mode": "up"}, "drift"),
        ({"drift": 0.5, "threshold": 0, "mode": "up"}, "threshold"),
        ({"drift": 0.5, "threshold": 1, "mode": "sideways"}, "mode"),
    ],
)
def test_validation(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Cusum(**kwargs)


def test_gpd_fit_recovers_the_shape_and_never_goes_lighter_than_exponential():
    from scipy import stats

    from chainwatch.sequential import gpd_fit

    rng = np.random.default_rng(3)
    heavy = stats.genpareto.rvs(0.2, scale=2.0, size=40000, random_state=rng)
    xi, sigma = gpd_fit(heavy)
    assert xi == pytest.approx(0.2, abs=0.03) and sigma == pytest.approx(2.0, rel=0.05)
    xi, sigma = gpd_fit(rng.exponential(3.0, 40000))
    assert xi < 0.03 and sigma == pytest.approx(3.0, rel=0.05)
    light = rng.uniform(0.0, 1.0, 40000)  # xi = -1: clipped to the exponential's fit
    assert gpd_fit(light) == (0.0, pytest.approx(light.mean()))
    with pytest.raises(ConfigError, match="excess"):
        gpd_fit(np.array([1.0, -1.0]))


def _paths_with_maxima(maxima: np.ndarray) -> list[np.ndarray]:
    """CUSUM-like paths whose excursion maxima are exactly ``maxima`` (rows: runs)."""
    out = []
    for row in maxima:
        g = np.zeros(2 * row.size)
        g[1::2] = row
        out.append(g)
    return out


def test_confidence_bound_covers_the_true_level():
    # excursion maxima exponential (scale 1), one excursion every 2 samples: the true level for
    # the target is known, u + ln(rate_u T) with u the median ln 2.  The 90 % bound from ten
    # short runs must lie above it about 90 % of the time; the fit's own estimate far less.
    rng = np.random.default_rng(11)
    dt, target = 1e-3, 3600.0
    rate_u = 0.5 / (2 * dt)
    truth = math.log(2.0) + math.log(rate_u * target)
    above, above_point, ratio = 0, 0, []
    reps = 60
    for _ in range(reps):
        paths = _paths_with_maxima(rng.exponential(1.0, (10, 200)))
        cal = calibrate_threshold(paths, dt, 0.5, "up", target, confidence=0.9, n_boot=100)
        above += cal.threshold >= truth
        above_point += cal.point_threshold >= truth
        ratio.append(cal.threshold / truth)
    assert 0.8 <= above / reps <= 1.0, above
    assert above_point < above
    assert np.median(ratio) < 1.35  # a bound, not an arbitrary inflation


def test_tail_laws_and_their_inverse():
    # a generalised Pareto tail's expected counts and levels invert each other, and its
    # threshold lies above the exponential fit's on heavy-tailed maxima
    from scipy import stats

    rng = np.random.default_rng(5)
    maxima = stats.genpareto.rvs(0.15, scale=1.0, size=(8, 3000), random_state=rng)
    paths = _paths_with_maxima(maxima)
    gpd = calibrate_threshold(paths, 1e-3, 0.5, "up", 20.0, confidence=0.0)
    exp = calibrate_threshold(paths, 1e-3, 0.5, "up", 20.0, tail="exponential",
                              confidence=0.0)
    assert gpd.tail_shape == pytest.approx(0.15, abs=0.05) and exp.tail_shape == 0.0
    assert gpd.threshold > exp.threshold
    for cal in (gpd, exp):
        assert cal.expected_excursions(cal.threshold, 20.0) == pytest.approx(1.0)
        for k in (50.0, 5.0, 0.5):
            assert cal.expected_excursions(cal.level_for(k, 20.0), 20.0) == pytest.approx(k)
    # the heavy tail's counts on fresh data: the exponential fit under-predicts the far tail
    fresh = stats.genpareto.rvs(0.15, scale=1.0, size=200_000, random_state=rng)
    secs = fresh.size * 2e-3
    lv = gpd.level_for(20.0, secs)
    assert 10 < np.sum(fresh >= lv) < 40
    assert np.sum(fresh >= exp.level_for(20.0, secs)) > 40
    with pytest.raises(ConfigError, match="tail"):
        calibrate_threshold(paths, 1e-3, 0.5, "up", 20.0, tail="weibull")
    with pytest.raises(ConfigError, match="confidence"):
        calibrate_threshold(paths, 1e-3, 0.5, "up", 20.0, confidence=1.0)


def _runs_of_cusum_maxima(rng, n_runs: int, samples: int, drift: float = 0.5):
    paths = [cusum_path(rng.standard_normal(samples), drift, "up") for _ in range(n_runs)]
    return [excursion_maxima(p) for p in paths], [p.size * 1e-3 for p in paths]


def test_split_check_passes_runs_of_one_law_and_counts_as_its_fit_expects():
    # every run white noise: half the runs' tail predicts the other half's, so the Poisson
    # p-value is small no more often than its level says (Bonferroni over 3 counts makes it
    # conservative), and the counts seen are near the expected ones summed over 20 splits
    rng = np.random.default_rng(4)
    small, seen, expected = 0, np.zeros(3), np.zeros(3)
    for _ in range(20):
        m, secs = _runs_of_cusum_maxima(rng, 8, 10000)
        c = split_check(m, secs, base_quantile=0.9)
        assert c is not None and c["counts"] == [10.0, 3.0, 1.0]
        # each fold's fit expects each count in the other's seconds
        assert np.allclose(c["expected"], [[10.0, 3.0, 1.0]] * 2)
        small += c["p_value"] < 0.01
        seen += np.sum(c["observed"], axis=0)
        expected += np.sum(c["expected"], axis=0)
    assert small <= 1
    assert np.all(seen < 1.6 * expected) and np.all(seen > 0.5 * expected), (seen, expected)


def test_split_check_flags_rare_events_that_some_runs_lack():
    # the odd runs each hold three rare bursts (coal-load ramps, say) that lift the CUSUM far
    # above its white-noise excursions: the even runs' fit does not expect them (the odd
    # runs' fit, which has them, expects more than the even runs show: one-sided, no flag)
    rng = np.random.default_rng(5)
    paths = []
    for r in range(8):
        x = rng.standard_normal(10000)
        if r % 2:
            for k0 in (2000, 5000, 8000):
                x[k0:k0 + 60] += 3.0
        paths.append(cusum_path(x, 0.5, "up"))
    m = [excursion_maxima(p) for p in paths]
    secs = [p.size * 1e-3 for p in paths]
    c = split_check(m, secs, base_quantile=0.9)
    assert c["p_value"] < 1e-3
    assert c["observed"][0][2] >= 12 > 1 == pytest.approx(c["expected"][0][2])
    assert c["observed"][1][2] <= c["expected"][1][2]
    # with the bursts in no run (the same noise), nothing is flagged
    rng = np.random.default_rng(5)
    calm = [excursion_maxima(cusum_path(rng.standard_normal(10000), 0.5, "up"))
            for _ in range(8)]
    assert split_check(calm, secs, base_quantile=0.9)["p_value"] > 0.01


def test_split_check_needs_runs_and_checks_its_input():
    rng = np.random.default_rng(6)
    m, secs = _runs_of_cusum_maxima(rng, 3, 5000)
    assert split_check(m, secs) is None  # fewer than 4 runs: no two folds of 2
    m, secs = _runs_of_cusum_maxima(rng, 4, 200)
    assert split_check(m, secs, min_excursions=1000) is None
    with pytest.raises(ConfigError, match="runs of maxima"):
        split_check(m, secs[:3])
    with pytest.raises(ConfigError, match="counts"):
        split_check(m, secs, counts=(3.0, 0.0))


def test_too_few_excursions_refuse_by_default_or_bound_on_the_nominal_data():
    rng = np.random.default_rng(3)
    quiet = np.zeros(20_000)  # a CUSUM path with four small excursions in 20 s
    for k, top in ((1000, 0.4), (6000, 1.1), (9000, 0.2), (15000, 0.7)):
        quiet[k:k + 30] = top * np.hanning(30)
    with pytest.raises(ConfigError, match="CUSUM excursions, need at least 10"):
        calibrate_threshold([quiet], 1e-3, 1.0, "up", 86400.0, min_excursions=10)
    c = calibrate_threshold([quiet], 1e-3, 1.0, "up", 86400.0, min_excursions=10, few="bound")
    m = excursion_maxima(quiet)
    assert 0 < m.size < 10 and not c.tail_fitted
    assert c.threshold == max(2 * quiet.max(), 5.0)
    # the rate is the Poisson 95 % upper bound of the count seen, not a tail's extrapolation
    assert c.expected_excursions(c.threshold, 20.0) > m.size
    busy = np.maximum(rng.normal(size=20_000), 0.0)
    fitted = calibrate_threshold([busy], 1e-3, 0.0, "up", 86400.0, few="bound")
    assert fitted.tail_fitted
