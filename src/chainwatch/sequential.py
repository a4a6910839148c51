"""Sequential change tests on standardised residual streams: one-sided CUSUM and its calibration.

A one-sided CUSUM (Page 1954) on a stream x_k that is zero-mean, unit-variance before a change:

    g_k = max(0, g_{k-1} + s x_k - drift),   alarm when g_k >= threshold,

with s = +1 for rises (``mode="up"``) and s = -1 for falls (``mode="down"``).  ``drift`` is half
the smallest shift (in standard deviations) worth detecting quickly.  The mean time between false
alarms (average run length ARL0, in samples) grows about exponentially with the threshold; for
white Gaussian x Siegmund's approximation gives it (:func:`siegmund_arl`).  Residuals of a real
plant are neither white nor Gaussian, so thresholds are calibrated on nominal data
(:func:`calibrate_threshold`), by extrapolating the exponential tail of the statistic's excursions.

Design after river's ``drift.CUSUM``: validated constructor, small stepping state, ``reset()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chainwatch.errors import ConfigError

__all__ = [
    "Cusum",
    "CusumCalibration",
    "calibrate_threshold",
    "cusum_path",
    "excursion_maxima",
    "siegmund_arl",
]

_MODES = ("up", "down")


def _check(drift: float, threshold: float, mode: str) -> None:
    if mode not in _MODES:
        raise ConfigError(f"mode: must be one of {_MODES} (got {mode!r})")
    if not (np.isfinite(drift) and drift >= 0):
        raise ConfigError(f"drift: must be a finite number >= 0 (got {drift!r})")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ConfigError(f"threshold: must be a finite number > 0 (got {threshold!r})")


class Cusum:
    """One-sided CUSUM with a stepping API.

    Parameters
    ----------
    drift : float
        Reference value k >= 0 subtracted each step (standard deviations of x).
    threshold : float
        Decision interval h > 0.
    mode : {"up", "down"}
        Detect a rise or a fall of the mean of x.

    Examples
    --------
    >>> c = Cusum(drift=0.5, threshold=5.0, mode="down")
    >>> [c.update(x) for x in (0.1, -3.0, -3.0)]
    [False, False, True]
    >>> round(c.statistic, 2)
    5.0
    """

    def __init__(self, drift: float, threshold: float, mode: str = "up") -> None:
        _check(drift, threshold, mode)
        self.drift = float(drift)
        self.threshold = float(threshold)
        self.mode = mode
        self._sign = 1.0 if mode == "up" else -1.0
        self.statistic = 0.0
        self.n_seen = 0

    def update(self, x: float) -> bool:
        """Feed one sample; return True when the statistic reaches the threshold.

        A NaN sample (missing) leaves the statistic unchanged.
        """
        self.n_seen += 1
        if x == x:  # not NaN
            self.statistic = max(0.0, self.statistic + self._sign * x - self.drift)
        return self.statistic >= self.threshold

    def reset(self) -> None:
        """Back to the initial state (statistic 0)."""
        self.statistic = 0.0
        self.n_seen = 0


def cusum_path(x: np.ndarray, drift: float, mode: str = "up") -> np.ndarray:
    """The CUSUM statistic g_k for every sample of ``x`` (shape (T,) or (T, c): per column).

    NaN samples leave the statistic unchanged.  Equivalent to stepping :class:`Cusum`.
    """
    _check(drift, 1.0, mode)
    arr = np.asarray(x, dtype=float)
    sign = 1.0 if mode == "up" else -1.0
    flat = arr.reshape(arr.shape[0], -1)
    out = np.empty_like(flat)
    g = np.zeros(flat.shape[1])
    for k in range(flat.shape[0]):
        step = sign * flat[k] - drift
        g = np.where(np.isnan(step), g, np.maximum(0.0, g + step))
        out[k] = g
    return out.reshape(arr.shape)


def siegmund_arl(drift: float, threshold: float, shift: float = 0.0) -> float:
    """Siegmund's approximation of the average run length (samples) of a one-sided CUSUM.

    For white unit-variance Gaussian x with mean ``shift``: with d = shift - drift and
    b = threshold + 1.166, ARL = (exp(-2 d b) + 2 d b - 1) / (2 d^2), and b^2 when d = 0.
    ``shift = 0`` gives ARL0 (mean time between false alarms), ``shift > drift`` the delay.
    """
    _check(drift, threshold, "up")
    d = shift - drift
    b = threshold + 1.166
    if abs(d) < 1e-9:
        return b * b
    return (math.exp(-2 * d * b) + 2 * d * b - 1) / (2 * d * d)


@dataclass(frozen=True)
class CusumCalibration:
    """A threshold fitted on nominal data for a target mean time between false alarms.

    Attributes
    ----------
    threshold : float
        Decision interval h giving the target rate by tail extrapolation.
    drift : float
    mode : str
    target_mtbfa_s : float
        Target mean time between false alarms (s).
    nominal_s : float
        Seconds of nominal data the fit used.
    tail_scale : float
        Scale of the exponential tail of excursion maxima (statistic units).
    excursions_per_s : float
        Rate of excursions above the tail's base level.
    base_level : float
        Level above which excursion maxima were fitted.
    max_nominal : float
        Largest statistic seen on the nominal data.
    """

    threshold: float
    drift: float
    mode: str
    target_mtbfa_s: float
    nominal_s: float
    tail_scale: float
    excursions_per_s: float
    base_level: float
    max_nominal: float

    def expected_excursions(self, level: float, seconds: float) -> float:
        """Expected number of excursions whose maximum exceeds ``level`` (>= base_level) in
        ``seconds`` of nominal running, by the fitted tail: the threshold's false alarms at
        ``level`` = threshold.  Below the base level the tail model does not hold."""
        if level < self.base_level:
            raise ConfigError(f"level: {level:g} is below the tail's base level "
                              f"{self.base_level:g}")
        return float(self.excursions_per_s * seconds
                     * math.exp(-(level - self.base_level) / self.tail_scale))

    def level_for(self, count: float, seconds: float) -> float:
        """The level whose expected excursion count in ``seconds`` is ``count`` (inverse of
        :meth:`expected_excursions`; the base level when count is larger than the fit's)."""
        if not (count > 0 and seconds > 0):
            raise ConfigError("count and seconds: must be > 0")
        return self.base_level + self.tail_scale * max(
            math.log(self.excursions_per_s * seconds / count), 0.0)


def excursion_maxima(path: np.ndarray) -> np.ndarray:
    """Maxima of the excursions (maximal runs above zero) of a CUSUM path (T,)."""
    g = np.asarray(path, dtype=float)
    positive = g > 0
    # excursion boundaries: starts where positive begins, ends where it stops
    edges = np.flatnonzero(np.diff(np.concatenate([[0], positive.astype(np.int8), [0]])))
    return np.array([float(g[a:b].max()) for a, b in zip(edges[::2], edges[1::2], strict=True)])


def calibrate_threshold(
    paths: list[np.ndarray],
    dt: float,
    drift: float,
    mode: str,
    target_mtbfa_s: float,
    *,
    base_quantile: float = 0.5,
    min_excursions: int = 20,
) -> CusumCalibration:
    """Threshold for a target mean time between false alarms, from nominal CUSUM paths.

    The statistic's excursions (maximal runs above zero) have maxima M_j.  Above a base level u
    (the ``base_quantile`` of the maxima) their tail is modelled as exponential,
    P(M > u + y | M > u) = exp(-y / scale), scale = mean(M - u | M > u) (the maximum-likelihood
    estimate).  With r_u excursions above u per second, the false-alarm rate at threshold h is
    r_u exp(-(h - u) / scale); solving for the target gives
    h = u + scale * ln(r_u * target_mtbfa_s).  When the nominal data are shorter than one target
    period the threshold is also kept above the largest value they reached.

    Parameters
    ----------
    paths : list of (T,) arrays
        CUSUM statistics (:func:`cusum_path`) of nominal runs, armed samples only.
    dt : float
        Sample interval (s).
    drift, mode : as for :class:`Cusum` (recorded in the result).
    target_mtbfa_s : float
        Target mean time between false alarms (s), e.g. 86400 for one a day.

    Raises
    ------
    ConfigError
        If fewer than ``min_excursions`` excursions are available to fit the tail.
    """
    _check(drift, 1.0, mode)
    if not (dt > 0 and target_mtbfa_s > 0):
        raise ConfigError("dt and target_mtbfa_s: must be > 0")
    maxima: list[float] = []
    total_s = 0.0
    top = 0.0
    for g in paths:
        g = np.asarray(g, dtype=float)
        total_s += g.size * dt
        if g.size == 0:
            continue
        top = max(top, float(np.nanmax(g)))
        maxima.extend(excursion_maxima(g).tolist())
    if len(maxima) < min_excursions:
        raise ConfigError(
            f"nominal data: {len(maxima)} CUSUM excursions, need at least {min_excursions} to fit "
            "the false-alarm tail (record longer nominal runs or lower the drift)"
        )
    m = np.array(maxima)
    base = float(np.quantile(m, base_quantile))
    above = m[m > base]
    scale = float(np.mean(above - base)) if above.size else float(np.std(m) + 1e-12)
    rate = above.size / total_s
    h = base + scale * math.log(max(rate * target_mtbfa_s, 1.0))
    if total_s <= target_mtbfa_s:
        # less nominal data than one target period: it should show no alarm at all
        h = max(h, top * (1 + 1e-9))
    return CusumCalibration(
        threshold=h,
        drift=float(drift),
        mode=mode,
        target_mtbfa_s=float(target_mtbfa_s),
        nominal_s=total_s,
        tail_scale=scale,
        excursions_per_s=rate,
        base_level=base,
        max_nominal=top,
    )
