"""Sequential change tests on standardised residual streams: one-sided CUSUM and its calibration.

A one-sided CUSUM (Page 1954) on a stream x_k that is zero-mean, unit-variance before a change:

    g_k = max(0, g_{k-1} + s x_k - drift),   alarm when g_k >= threshold,

with s = +1 for rises (``mode="up"``) and s = -1 for falls (``mode="down"``).  ``drift`` is half
the smallest shift (in standard deviations) worth detecting quickly.  The mean time between false
alarms (average run length ARL0, in samples) grows about exponentially with the threshold; for
white Gaussian x Siegmund's approximation gives it (:func:`siegmund_arl`).  Residuals of a real
plant are neither white nor Gaussian, so thresholds are calibrated on nominal data
(:func:`calibrate_threshold`), by extrapolating the tail of the statistic's excursion maxima (a
generalised Pareto law, exponential at its lightest) to the target, at an upper confidence bound
that the nominal runs support (a bootstrap over the runs).

Design after river's ``drift.CUSUM``: validated constructor, small stepping state, ``reset()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.special import gammaincinv

from chainwatch.errors import ConfigError

__all__ = [
    "Cusum",
    "CusumCalibration",
    "calibrate_threshold",
    "cusum_path",
    "excursion_maxima",
    "gpd_fit",
    "siegmund_arl",
    "split_check",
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
    flat = np.ascontiguousarray(arr.reshape(arr.shape[0], -1))
    out = np.empty_like(flat)
    _cusum_columns(flat, sign, float(drift), out)
    return out.reshape(arr.shape)


@njit(cache=True)
def _cusum_columns(flat: np.ndarray, sign: float, drift: float, out: np.ndarray) -> None:
    """``out[k, c]``: the CUSUM of column c after sample k, g <- max(0, g + sign x - drift)
    from g = 0, a NaN sample leaving g as it was (a NaN g + step, from infinite samples, kept
    as NaN, as ``np.maximum`` does)."""
    g = np.zeros(flat.shape[1])
    for k in range(flat.shape[0]):
        for c in range(flat.shape[1]):
            step = sign * flat[k, c] - drift
            if not np.isnan(step):
                v = g[c] + step
                g[c] = v if (v > 0.0 or np.isnan(v)) else 0.0
            out[k, c] = g[c]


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


#: Largest generalised-Pareto shape a tail fit accepts (a heavier tail than this is not a CUSUM
#: excursion law; the probability-weighted-moment estimator also needs a finite variance,
#: xi < 0.5).
MAX_TAIL_SHAPE = 0.45


def gpd_fit(excess: np.ndarray) -> tuple[float, float]:
    """Shape xi and scale sigma of a generalised Pareto law fitted to excesses ``y >= 0``.

    P(Y > y) = (1 + xi y / sigma)^(-1/xi), exp(-y / sigma) when xi = 0.  Probability-weighted
    moments (Hosking & Wallis 1987, Technometrics 29: 339): a0 = mean(y), a1 = mean((1 - p_i)
    y_(i)) with p_i = (i - 0.35) / n over the sorted y, then xi = 2 - a0 / (a0 - 2 a1).  The
    shape is clipped to [0, ``MAX_TAIL_SHAPE``]: a tail lighter than exponential (xi < 0, a
    finite end point) is not extrapolated as such, the exponential's maximum-likelihood scale
    mean(y) is used instead; with xi > 0 sigma = mean(y) (1 - xi) keeps the fitted mean excess.
    """
    y = np.sort(np.asarray(excess, dtype=float))
    if y.size < 2 or not np.all(np.isfinite(y)) or y[0] < 0:
        raise ConfigError("excess: need at least 2 finite values >= 0 for a tail fit")
    a0 = float(y.mean())
    p = (np.arange(1, y.size + 1) - 0.35) / y.size
    a1 = float(np.mean((1.0 - p) * y))
    d = a0 - 2.0 * a1
    xi = 2.0 - a0 / d if d > 0 else 0.0
    if not xi > 0:
        return 0.0, a0
    xi = min(xi, MAX_TAIL_SHAPE)
    return xi, a0 * (1.0 - xi)


def _survival(y: float, shape: float, scale: float) -> float:
    """P(excess > y) of the tail law (y >= 0)."""
    if shape < 1e-12:
        return math.exp(-y / scale)
    return (1.0 + shape * y / scale) ** (-1.0 / shape)


def _quantile(p: float, shape: float, scale: float) -> float:
    """Excess exceeded with probability p (0 < p <= 1): the inverse of :func:`_survival`."""
    if shape < 1e-12:
        return -scale * math.log(p)
    return scale / shape * (p ** -shape - 1.0)


@dataclass(frozen=True)
class CusumCalibration:
    """A threshold fitted on nominal data for a target mean time between false alarms.

    Attributes
    ----------
    threshold : float
        Decision interval h: the level the tail fit expects to be exceeded once a target period,
        at the upper ``confidence`` bound of the bootstrap over the nominal runs (so the fitted
        tail expects fewer than one false alarm a target period at it).
    drift : float
    mode : str
    target_mtbfa_s : float
        Target mean time between false alarms (s).
    nominal_s : float
        Seconds of nominal data the fit used.
    tail_scale : float
        Scale sigma of the tail of excursion maxima above the base level (statistic units).
    excursions_per_s : float
        Rate of excursions above the tail's base level.
    base_level : float
        Level above which excursion maxima were fitted.
    max_nominal : float
        Largest statistic seen on the nominal data.
    tail_shape : float
        Generalised-Pareto shape xi of the tail (0: exponential; :func:`gpd_fit`).
    confidence : float
        Confidence of the threshold's bound (0: the fit's own estimate).
    point_threshold : float or None
        The fit's own estimate of the level for the target (the threshold at ``confidence``
        0); None in calibrations made before the bound.
    tail_fitted : bool
        False when the nominal data had too few excursions to fit a tail (``few="bound"`` of
        :func:`calibrate_threshold`): the threshold then rests on the nominal data alone.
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
    tail_shape: float = 0.0
    confidence: float = 0.0
    point_threshold: float | None = None
    tail_fitted: bool = True

    def expected_excursions(self, level: float, seconds: float) -> float:
        """Expected number of excursions whose maximum exceeds ``level`` (>= base_level) in
        ``seconds`` of nominal running, by the fitted tail (its own estimate, not the bound):
        the threshold's false alarms at ``level`` = threshold.  Below the base level the tail
        model does not hold."""
        if level < self.base_level:
            raise ConfigError(f"level: {level:g} is below the tail's base level "
                              f"{self.base_level:g}")
        return float(self.excursions_per_s * seconds
                     * _survival(level - self.base_level, self.tail_shape, self.tail_scale))

    def level_for(self, count: float, seconds: float) -> float:
        """The level whose expected excursion count in ``seconds`` is ``count`` (inverse of
        :meth:`expected_excursions`; the base level when count is larger than the fit's)."""
        if not (count > 0 and seconds > 0):
            raise ConfigError("count and seconds: must be > 0")
        p = min(count / (self.excursions_per_s * seconds), 1.0)
        return self.base_level + _quantile(p, self.tail_shape, self.tail_scale)


#: Least threshold, in drift units (at least 1), of a test whose nominal data show too few
#: excursions to fit a tail: the textbook CUSUM decision interval of about five.
FEW_FLOOR = 5.0


def _poisson_upper_95(k: int) -> float:
    """One-sided 95 % upper bound of a Poisson mean after ``k`` events (3.00 for none)."""
    return float(gammaincinv(k + 1, 0.95))


def excursion_maxima(path: np.ndarray) -> np.ndarray:
    """Maxima of the excursions (maximal runs above zero) of a CUSUM path (T,)."""
    g = np.asarray(path, dtype=float)
    positive = g > 0
    # excursion boundaries: starts where positive begins, ends where it stops
    edges = np.flatnonzero(np.diff(np.concatenate([[0], positive.astype(np.int8), [0]])))
    return np.array([float(g[a:b].max()) for a, b in zip(edges[::2], edges[1::2], strict=True)])


def _tail_fit(maxima: np.ndarray, seconds: float, base_quantile: float, tail: str = "gpd"
              ) -> tuple[float, float, float, float]:
    """(base level u, shape, scale, rate above u per s) of excursion maxima."""
    base = float(np.quantile(maxima, base_quantile))
    above = maxima[maxima > base] - base
    if above.size < 2:
        return base, 0.0, float(np.std(maxima) + 1e-12), max(above.size, 1) / seconds
    shape, scale = gpd_fit(above) if tail == "gpd" else (0.0, float(above.mean()))
    return base, shape, max(scale, 1e-12), above.size / seconds


def _level(fit: tuple[float, float, float, float], target_s: float) -> float:
    """The level the tail ``fit`` expects to be exceeded once in ``target_s`` (at least u)."""
    base, shape, scale, rate = fit
    return base + _quantile(min(1.0 / (rate * target_s), 1.0), shape, scale)


def calibrate_threshold(
    paths: list[np.ndarray],
    dt: float,
    drift: float,
    mode: str,
    target_mtbfa_s: float,
    *,
    base_quantile: float = 0.5,
    min_excursions: int = 20,
    tail: str = "gpd",
    confidence: float = 0.9,
    n_boot: int = 200,
    seed: int = 0,
    few: str = "refuse",
) -> CusumCalibration:
    """Threshold for a target mean time between false alarms, from nominal CUSUM paths.

    The statistic's excursions (maximal runs above zero) have maxima M_j.  Above a base level u
    (the ``base_quantile`` of the maxima) their excesses are modelled as generalised Pareto,
    P(M > u + y | M > u) = (1 + xi y / sigma)^(-1/xi) (exponential, exp(-y / sigma), when
    xi = 0; :func:`gpd_fit`, never lighter than exponential).  With r_u excursions above u per
    second the false-alarm rate at threshold h is r_u P(M > h | M > u); the level where it is
    1 / target_mtbfa_s is the fit's estimate.  That estimate varies from one set of nominal runs
    to the next more than the excursion count suggests (runs differ: sensor noise, coal
    sequence), so the threshold is its upper ``confidence`` bound from a bootstrap that
    resamples whole runs (``n_boot`` resamples; excursions instead when there are fewer than 5
    paths): the tail's own estimate then expects fewer than one false alarm a target period.
    When the nominal data are shorter than one target period the threshold is also kept above
    the largest value they reached.

    Parameters
    ----------
    paths : list of (T,) arrays
        CUSUM statistics (:func:`cusum_path`) of nominal runs, armed samples only.
    dt : float
        Sample interval (s).
    drift, mode : as for :class:`Cusum` (recorded in the result).
    target_mtbfa_s : float
        Target mean time between false alarms (s), e.g. 86400 for one a day.
    base_quantile : float
        Quantile of the excursion maxima above which the tail is fitted (0 < . < 1).
    min_excursions : int
        Fewest excursions to fit a tail on.
    tail : {"gpd", "exponential"}
        The tail law: generalised Pareto (shape fitted, >= 0) or exponential (shape 0).
    confidence : float
        Confidence of the bound (0 <= . < 1; 0: the fit's own estimate, no bootstrap).
    n_boot : int
        Bootstrap resamples for the bound.
    seed : int
        Seed of the bootstrap (the threshold is reproducible).
    few : {"refuse", "bound"}
        With fewer than ``min_excursions`` excursions: refuse, or set the threshold on the
        nominal data alone, at twice their largest value and at least :data:`FEW_FLOOR` drift
        units (at least 1), with the excursion rate at its one-sided 95 % Poisson upper bound
        (``tail_fitted`` False; the extrapolated time between false alarms is then what the
        nominal data support, not a tail's extrapolation).

    Raises
    ------
    ConfigError
        If fewer than ``min_excursions`` excursions are available to fit the tail and ``few``
        is "refuse", or an argument is out of range.

    Examples
    --------
    A statistic that never leaves zero in 10 s gives no tail to fit:

    >>> import numpy as np
    >>> c = calibrate_threshold([np.zeros(10_000)], 1e-3, 1.0, "up", 86400.0, few="bound")
    >>> c.tail_fitted, c.threshold, round(1 / c.excursions_per_s, 2)
    (False, 5.0, 3.34)
    """
    _check(drift, 1.0, mode)
    if not (dt > 0 and target_mtbfa_s > 0):
        raise ConfigError("dt and target_mtbfa_s: must be > 0")
    if not 0 < base_quantile < 1:
        raise ConfigError(f"base_quantile: {base_quantile:g} must be in (0, 1)")
    if tail not in ("gpd", "exponential"):
        raise ConfigError(f"tail: {tail!r} is not 'gpd' or 'exponential'")
    if few not in ("refuse", "bound"):
        raise ConfigError(f"few: {few!r} is not 'refuse' or 'bound'")
    if not 0 <= confidence < 1:
        raise ConfigError(f"confidence: {confidence:g} must be in [0, 1)")
    if confidence > 0 and n_boot < 20:
        raise ConfigError(f"n_boot: {n_boot} resamples are too few for a bound (>= 20)")
    per_run: list[np.ndarray] = []
    secs: list[float] = []
    top = 0.0
    for g in paths:
        g = np.asarray(g, dtype=float)
        secs.append(g.size * dt)
        if g.size:
            top = max(top, float(np.nanmax(g)))
        per_run.append(excursion_maxima(g) if g.size else np.zeros(0))
    total_s = float(sum(secs))
    m = np.concatenate(per_run) if per_run else np.zeros(0)
    if m.size < min_excursions and few == "bound" and total_s > 0:
        h = max(2.0 * top, FEW_FLOOR * max(float(drift), 1.0))
        return CusumCalibration(
            threshold=h, drift=float(drift), mode=mode, target_mtbfa_s=float(target_mtbfa_s),
            nominal_s=total_s, tail_scale=1e-12,
            excursions_per_s=_poisson_upper_95(m.size) / total_s, base_level=h,
            max_nominal=top, tail_shape=0.0, confidence=0.0, point_threshold=None,
            tail_fitted=False)
    if m.size < min_excursions:
        raise ConfigError(
            f"nominal data: {m.size} CUSUM excursions, need at least {min_excursions} to fit "
            "the false-alarm tail (record longer nominal runs or lower the drift)"
        )
    fit = _tail_fit(m, total_s, base_quantile, tail)
    h_point = _level(fit, target_mtbfa_s)
    h = h_point
    if confidence > 0:
        rng = np.random.default_rng(seed)
        levels = []
        by_run = len(per_run) >= 5
        sec_arr = np.asarray(secs)
        for _ in range(n_boot):
            if by_run:
                idx = rng.integers(0, len(per_run), len(per_run))
                mb = np.concatenate([per_run[i] for i in idx])
                sb = float(sec_arr[idx].sum())
            else:
                mb, sb = m[rng.integers(0, m.size, m.size)], total_s
            if mb.size >= 2 and sb > 0:
                levels.append(_level(_tail_fit(mb, sb, base_quantile, tail), target_mtbfa_s))
        if levels:  # (resamples of only empty runs are skipped)
            h = max(h_point, float(np.quantile(levels, confidence)))
    if total_s <= target_mtbfa_s:
        # less nominal data than one target period: it should show no alarm at all
        h = max(h, top * (1 + 1e-9))
    base, shape, scale, rate = fit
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
        tail_shape=shape,
        confidence=float(confidence),
        point_threshold=h_point,
    )


def split_check(maxima: list[np.ndarray], seconds: list[float], *,
                base_quantile: float = 0.5, tail: str = "gpd",
                counts: tuple[float, ...] = (10.0, 3.0, 1.0), min_excursions: int = 10
                ) -> dict[str, object] | None:
    """Two-fold check that a tail fit on some nominal runs predicts the others.

    A threshold is extrapolated from the tail of the nominal runs' excursion maxima; that is
    only as good as the runs are a fair sample of the running the detector will see.  Rare
    events (a coal-load ramp, a speed change) make a heavy tail that some runs may lack.  The
    runs are split in two folds (alternate runs); each fold's tail is fitted as the calibration
    fits it (point estimate, :func:`calibrate_threshold` without the bound) and the other
    fold's excursions are counted above the levels that fit expects to be exceeded ``counts``
    times in the other fold's seconds.  A fit too light for the other fold shows more than
    expected; the check is one-sided.

    Parameters
    ----------
    maxima : list of (M_r,) arrays
        Excursion maxima of each nominal run (:func:`excursion_maxima`), all of them.
    seconds : list of float
        Armed seconds of each run.
    base_quantile, tail, min_excursions : as for :func:`calibrate_threshold`.
    counts : tuple of float
        Expected exceedances in the other fold at which to compare.

    Returns
    -------
    dict or None
        ``{"counts": [...], "expected": [[...], [...]], "observed": [[...], [...]],
        "p_value": p}``: per direction (the even runs' fit against the odd runs, then the odd
        runs' against the even) and count, the expected and observed exceedances, and p the
        smallest Poisson probability of seeing at least the observed count given the expected
        one, times the number of comparisons (Bonferroni).  None when there are fewer than 4
        runs or a fold has fewer than ``min_excursions`` excursions.

    Raises
    ------
    ConfigError
        If ``maxima`` and ``seconds`` differ in length or ``counts`` are not > 0.
    """
    from scipy.stats import poisson

    if len(maxima) != len(seconds):
        raise ConfigError(f"split_check: {len(maxima)} runs of maxima, {len(seconds)} of "
                          "seconds")
    if not counts or any(not k > 0 for k in counts):
        raise ConfigError(f"split_check: counts {counts} must be > 0")
    if len(maxima) < 4:
        return None
    runs = [np.asarray(m, dtype=float) for m in maxima]
    folds = [(np.concatenate(runs[f::2]), float(sum(seconds[f::2]))) for f in (0, 1)]
    if any(m.size < min_excursions or not s > 0 for m, s in folds):
        return None
    expected = np.zeros((2, len(counts)))
    observed = np.zeros((2, len(counts)), dtype=int)
    for f in (0, 1):
        (m_fit, s_fit), (m_test, s_test) = folds[f], folds[1 - f]
        base, shape, scale, rate = _tail_fit(m_fit, s_fit, base_quantile, tail)
        for i, k in enumerate(counts):
            p = min(k / (rate * s_test), 1.0)
            level = base + _quantile(p, shape, scale)
            expected[f, i] = rate * s_test * p
            observed[f, i] = int(np.sum(m_test >= level))
    p_min = min(float(poisson.sf(o - 1, e)) for o, e in zip(observed.ravel(), expected.ravel(),
                                                               strict=True))
    return {"counts": [float(k) for k in counts], "expected": expected.tolist(),
            "observed": observed.tolist(), "p_value": min(1.0, expected.size * p_min)}
