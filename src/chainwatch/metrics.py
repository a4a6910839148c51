"""Estimation accuracy measures of the paper (eqs 10, 11) and per-point errors.

All functions take tension arrays with contact points along the last axis (N) and time along the
axis before it; ``points`` selects 1-based contact points (default: the carrying strand
1..n/2, as in the paper's Table 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from chainwatch.errors import DataError
from chainwatch.points import carrying_points, to_indices

__all__ = [
    "delta_f",
    "per_point_rms_error",
    "rms_error",
    "zeta_f",
    "zeta_f_rms",
]


def _pair(estimate: np.ndarray, actual: np.ndarray, points: Sequence[int] | None,
          min_ndim: int) -> tuple[np.ndarray, np.ndarray]:
    est = np.asarray(estimate, dtype=float)
    act = np.asarray(actual, dtype=float)
    if est.shape != act.shape:
        raise DataError(f"estimate, actual: shapes differ ({est.shape} vs {act.shape})")
    if est.ndim < min_ndim:
        raise DataError(f"estimate: needs at least {min_ndim} axes, got shape {est.shape}")
    n = est.shape[-1]
    pts = carrying_points(n) if points is None else list(points)
    idx = to_indices(pts, n)
    if idx.size == 0:
        raise DataError("points: empty selection")
    est, act = est[..., idx], act[..., idx]
    if not (np.all(np.isfinite(est)) and np.all(np.isfinite(act))):
        raise DataError("estimate, actual: must be finite at the selected points")
    return est, act


def zeta_f(estimate: np.ndarray, actual: np.ndarray,
           points: Sequence[int] | None = None) -> np.ndarray:
    """Relative RMS error of eq (10) at each instant.

    .. math::

        \\zeta_F = \\sqrt{\\frac{1}{\\omega}\\sum_i (\\bar F_i - f_i)^2} \\Big/
                  \\sqrt{\\frac{1}{\\omega}\\sum_i f_i^2}

    Parameters
    ----------
    estimate, actual : (..., n) array
        Estimated F-bar and true f tensions (N) at all n contact points.
    points : sequence of int, optional
        1-based points i of the sum (default carrying strand 1..n/2, omega = n/2).

    Returns
    -------
    ndarray of shape (...)
    """
    est, act = _pair(estimate, actual, points, 1)
    num = np.sqrt(np.mean((est - act) ** 2, axis=-1))  # eq (10) numerator
    den = np.sqrt(np.mean(act**2, axis=-1))  # eq (10) denominator
    if np.any(den == 0):
        raise DataError("actual: all-zero tensions at an instant; zeta_F is undefined")
    return num / den


def delta_f(forecast: np.ndarray, actual: np.ndarray,
            points: Sequence[int] | None = None) -> np.ndarray:
    """Relative RMS error of the ARMA forecast F against f, eq (11) (same formula as eq 10)."""
    return zeta_f(forecast, actual, points)


def zeta_f_rms(estimate: np.ndarray, actual: np.ndarray,
               points: Sequence[int] | None = None) -> np.ndarray:
    """Time-RMS of the instantaneous eq (10) over a window: sqrt(mean_t zeta_F(t)^2).

    ``estimate``, ``actual`` of shape (..., T, n); a single instant is noisy (run-to-run
    standard deviation up to 30 %), the window value is not.
    """
    z = zeta_f(estimate, actual, points)
    if z.ndim < 1:
        raise DataError("estimate: needs a time axis (..., T, n) for a window")
    return np.sqrt(np.mean(z**2, axis=-1))


def per_point_rms_error(estimate: np.ndarray, actual: np.ndarray,
                        points: Sequence[int] | None = None) -> np.ndarray:
    """RMS over time of F-bar_i - f_i (N) at each selected point: shape (..., n_points)."""
    est, act = _pair(estimate, actual, points, 2)
    return np.sqrt(np.mean((est - act) ** 2, axis=-2))


def rms_error(estimate: np.ndarray, actual: np.ndarray,
              points: Sequence[int] | None = None) -> np.ndarray:
    """RMS error (N) over time and the selected points; shape (...)."""
    est, act = _pair(estimate, actual, points, 2)
    return np.sqrt(np.mean((est - act) ** 2, axis=(-2, -1)))
