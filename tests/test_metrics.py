"""zeta_F (eq 10), delta_F (eq 11) and RMS errors against hand computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from chainwatch.errors import DataError, PointError
from chainwatch.metrics import delta_f, per_point_rms_error, rms_error, zeta_f, zeta_f_rms


def test_zeta_f_by_hand():
    # n = 4: carrying strand = points 1, 2 (omega = 2)
    f = np.array([3.0, 4.0, 100.0, -7.0])
    fbar = np.array([4.0, 2.0, 0.0, 0.0])
    # sqrt(((1)^2 + (-2)^2)/2) / sqrt((9 + 16)/2) = sqrt(5/2)/sqrt(25/2) = 1/sqrt(5)
    assert zeta_f(fbar, f) == pytest.approx(1 / np.sqrt(5))
    # all four points: sqrt((1 + 4 + 10000 + 49)/4) / sqrt((9 + 16 + 10000 + 49)/4)
    assert zeta_f(fbar, f, points=[1, 2, 3, 4]) == pytest.approx(np.sqrt(10054 / 10074))
    assert delta_f(fbar, f) == zeta_f(fbar, f)


def test_window_and_rms_errors_by_hand():
    f = np.array([[3.0, 4.0, 0.0, 0.0], [6.0, 8.0, 0.0, 0.0]])
    fbar = f + np.array([[1.0, -1.0, 5, 5], [2.0, 0.0, 5, 5]])
    z0 = np.sqrt(1.0) / np.sqrt(12.5)
    z1 = np.sqrt(2.0) / np.sqrt(50.0)
    np.testing.assert_allclose(zeta_f(fbar, f), [z0, z1])
    assert zeta_f_rms(fbar, f) == pytest.approx(np.sqrt((z0**2 + z1**2) / 2))
    np.testing.assert_allclose(per_point_rms_error(fbar, f), [np.sqrt(2.5), np.sqrt(0.5)])
    assert rms_error(fbar, f) == pytest.approx(np.sqrt(6 / 4))


@settings(max_examples=50, deadline=None)
@given(arrays(float, (5, 6), elements=st.floats(1e3, 1e6)),
       arrays(float, (5, 6), elements=st.floats(-1e4, 1e4)), st.floats(0.1, 10.0))
def test_zeta_is_scale_invariant_and_zero_for_a_perfect_estimate(f, err, scale):
    assert np.all(zeta_f(f, f) == 0)
    np.testing.assert_allclose(zeta_f(scale * (f + err), scale * f), zeta_f(f + err, f),
                               rtol=1e-6, atol=1e-12)
    assert np.all(zeta_f(f + err, f) >= 0)


def test_metric_input_errors():
    with pytest.raises(DataError, match="shapes differ"):
        zeta_f(np.zeros(4), np.zeros(6))
    with pytest.raises(PointError):
        zeta_f(np.ones(4), np.ones(4), points=[5])
    with pytest.raises(DataError, match="undefined"):
        zeta_f(np.ones(4), np.zeros(4))
    with pytest.raises(DataError, match="finite"):
        zeta_f(np.array([np.nan, 1, 1, 1]), np.ones(4))
    with pytest.raises(DataError, match="axes"):
        rms_error(np.ones(4), np.ones(4))
