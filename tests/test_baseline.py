"""ARMA forecast baseline (eq 9)."""

from __future__ import annotations

import numpy as np
import pytest

from chainwatch.baseline import arma_forecast, paper_baseline
from chainwatch.errors import DataError


def ar1(rng, t, mean, phi, sd):
    x = np.empty(t)
    x[0] = mean
    for k in range(1, t):
        x[k] = mean + phi * (x[k - 1] - mean) + rng.normal(0, sd)
    return x


def test_forecast_converges_to_the_fit_window_mean():
    rng = np.random.default_rng(4)
    series = np.column_stack([ar1(rng, 100, 2e5, 0.6, 2e3), ar1(rng, 100, 3e5, 0.3, 1e3)])
    res = arma_forecast(series, 100)
    assert res.forecast.shape == (100, 2)
    win_mean = series.mean(axis=0)
    win_sd = series.std(axis=0)
    # far ahead the forecast is flat, at the fitted mean ~ the window mean
    assert np.all(np.abs(res.forecast[-1] - res.forecast[-10]) < 0.05 * series.std(axis=0))
    assert np.all(np.abs(res.forecast[-1] - win_mean) < 0.5 * win_sd)
    # the first step still uses the last values (it is a forecast, not just the mean)
    assert not np.allclose(res.forecast[0], res.forecast[-1], rtol=1e-6)
    assert res.converged.all()


def test_paper_baseline_window_and_horizon():
    rng = np.random.default_rng(1)
    dt = 0.01
    t = np.arange(0, 2.5, dt)
    tensions = np.column_stack([1e5 + 1e3 * np.sin(2 * np.pi * t) + rng.normal(0, 300, t.size)
                                for _ in range(4)])
    times, res = paper_baseline(tensions, dt, points=[1, 3])
    assert times[0] == pytest.approx(2.0) and times[-1] == pytest.approx(3.0)
    assert res.forecast.shape == (times.size, 2)
    assert res.points == (1, 3)
    fit = tensions[100:200][:, [0, 2]]
    assert np.all(np.abs(res.forecast[-1] - fit.mean(axis=0)) < 3 * fit.std(axis=0))


def test_constant_series_is_flagged_not_fitted():
    res = arma_forecast(np.full((50, 1), 7.0), 5)
    np.testing.assert_array_equal(res.forecast, 7.0)
    assert "constant" in res.messages[0]


def test_baseline_input_errors():
    with pytest.raises(DataError, match="steps"):
        arma_forecast(np.ones((50, 1)), 0)
    with pytest.raises(DataError, match="at least"):
        arma_forecast(np.ones((5, 1)), 3)
    with pytest.raises(DataError, match="finite"):
        arma_forecast(np.full((50, 1), np.nan), 3)
    with pytest.raises(DataError, match="t_a < t_b"):
        paper_baseline(np.ones((300, 2)), 0.01, fit_window_s=(2.0, 1.0))
    with pytest.raises(DataError, match="before t_b"):
        paper_baseline(np.ones((150, 2)), 0.01)
