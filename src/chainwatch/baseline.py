"""The paper's ARMA forecast baseline (eq 9), one ARIMA(p, 0, q) per contact point (statsmodels).

    X_t = phi_1 X_{t-1} + ... + phi_p X_{t-p} + eps_t - theta_1 eps_{t-1} - ... - theta_q eps_{t-q}
                                                                                        (eq 9)

(statsmodels writes the MA part with + signs; only the sign convention of theta differs), with a
constant, fit on the tensions of a window (the paper: 1-2 s at h = 0.01 s) and forecast ahead
(to 3 s).  A stationary ARMA forecast relaxes to the fitted mean within a few correlation times,
so the baseline predicts roughly the fit window's mean: it cannot follow a change (its delta_F,
eq 11, is the paper's 0.11 against zeta_F of 0.05-0.07).

Speed: the default fit method is ``"hannan_rissanen"`` (about 30 ms per 100-point series;
``"innovations_mle"`` ~0.15 s, ``"statespace"`` slower).  Multi-threaded BLAS made the fits 10x
slower on small series: the fits run under ``threadpoolctl.threadpool_limits(1)`` when
threadpoolctl is installed; otherwise set ``OPENBLAS_NUM_THREADS=1`` (or ``OMP_NUM_THREADS=1``)
in the environment *before* Python starts (it cannot be changed once numpy is loaded).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from chainwatch.errors import ConvergenceWarning, DataError
from chainwatch.points import to_indices, to_points

__all__ = ["ArmaForecast", "arma_forecast", "paper_baseline"]


@dataclass(frozen=True)
class ArmaForecast:
    """Per-point ARMA forecasts.

    Attributes
    ----------
    forecast : (steps, p) ndarray
        Forecast tensions (N), one column per series.
    params : tuple of ndarray
        Fitted parameters per series (constant, AR, MA, sigma2 in statsmodels order).
    converged : (p,) bool ndarray
        False where the fit emitted a convergence warning (forecast kept, flagged).
    messages : tuple of str
        The warnings, prefixed with the series' column or contact point.
    points : tuple of int or None
        1-based contact points of the columns (from :func:`paper_baseline`).
    """

    forecast: np.ndarray
    params: tuple[np.ndarray, ...]
    converged: np.ndarray
    messages: tuple[str, ...]
    points: tuple[int, ...] | None = None


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # documented: set OPENBLAS_NUM_THREADS=1 before start-up instead
        yield
        return
    with threadpool_limits(limits=1):
        yield


def arma_forecast(
    series: np.ndarray,
    steps: int,
    *,
    order: tuple[int, int] = (2, 1),
    method: str = "hannan_rissanen",
    labels: Sequence[str] | None = None,
) -> ArmaForecast:
    """Fit ARIMA(p, 0, q) with a constant to each column of ``series`` and forecast ``steps``.

    Parameters
    ----------
    series : (T, p) array
        Fit window, one column per series (N); T >= 10 + p + q, finite.
    steps : int
        Forecast horizon (samples), >= 1.
    order : (int, int)
        (p, q) of eq (9).
    method : str
        statsmodels ``ARIMA.fit`` method ("hannan_rissanen", "innovations_mle", "statespace",
        ...).
    labels : sequence of str, optional
        Names used in convergence messages.

    Returns
    -------
    ArmaForecast
        Convergence warnings from statsmodels are caught per series, recorded in ``messages``
        and ``converged``, and summarised in one :class:`chainwatch.errors.ConvergenceWarning`.
        A fit that fails (non-invertible MA part, non-stationary AR part) is refit without the
        invertibility constraint, then with method "statespace"; each fallback is recorded and
        flagged the same way.
    """
    from statsmodels.tools.sm_exceptions import ConvergenceWarning as SmConvergenceWarning
    from statsmodels.tsa.arima.model import ARIMA

    x = np.asarray(series, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise DataError(f"series: expected shape (T, p), got {np.shape(series)}")
    p_ar, q_ma = (int(v) for v in order)
    if p_ar < 0 or q_ma < 0:
        raise DataError(f"order: (p, q) must be >= 0 (got {order})")
    if x.shape[0] < 10 + p_ar + q_ma:
        raise DataError(f"series: needs at least {10 + p_ar + q_ma} samples, got {x.shape[0]}")
    if not np.all(np.isfinite(x)):
        raise DataError("series: must be finite")
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise DataError(f"steps: must be an integer >= 1 (got {steps!r})")
    names = list(labels) if labels is not None else [f"column {j}" for j in range(x.shape[1])]
    if len(names) != x.shape[1]:
        raise DataError("labels: one label per column is needed")
    out = np.empty((int(steps), x.shape[1]))
    params: list[np.ndarray] = []
    ok = np.ones(x.shape[1], dtype=bool)
    msgs: list[str] = []
    with _one_blas_thread():
        for j in range(x.shape[1]):
            col = x[:, j]
            if np.ptp(col) == 0:  # a constant series: the ARMA fit is singular
                out[:, j] = col[0]
                params.append(np.array([col[0]]))
                msgs.append(f"{names[j]}: constant series, forecast = its value")
                continue
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", SmConvergenceWarning)
                fit = None
                # e.g. hannan_rissanen: "Non-invertible moving average parameters", or GLS on
                # a non-stationary AR part: refit without the invertibility constraint, then
                # by state-space MLE; every fallback is recorded and the series flagged.
                attempts = ((method, True), (method, False), ("statespace", False))
                for k, (how, invertible) in enumerate(attempts):
                    try:
                        fit = ARIMA(col, order=(p_ar, 0, q_ma), trend="c",
                                    enforce_invertibility=invertible).fit(method=how)
                        break
                    except ValueError as exc:
                        nxt = attempts[k + 1] if k + 1 < len(attempts) else None
                        ok[j] = False
                        msgs.append(f"{names[j]}: {exc} -> " + (
                            f"refit with method={nxt[0]!r}, enforce_invertibility={nxt[1]}"
                            if nxt else "no fit"))
                if fit is None:
                    raise DataError(f"series: no ARMA{order} fit for {names[j]} ({msgs[-1]})")
            for w in caught:
                if issubclass(w.category, SmConvergenceWarning):
                    ok[j] = False
                    msgs.append(f"{names[j]}: {w.message}")
                else:
                    warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
            out[:, j] = fit.forecast(int(steps))
            params.append(np.asarray(fit.params, dtype=float))
    if not ok.all():
        warnings.warn(
            f"arma_forecast: {int((~ok).sum())} of {ok.size} fits did not converge "
            f"(first: {next(m for m in msgs if 'constant' not in m)})",
            ConvergenceWarning,
            stacklevel=2,
        )
    return ArmaForecast(out, tuple(params), ok, tuple(msgs))


def paper_baseline(
    tensions: np.ndarray,
    dt: float,
    *,
    fit_window_s: tuple[float, float] = (1.0, 2.0),
    horizon_end_s: float = 3.0,
    t0_s: float = 0.0,
    points: Sequence[int] | None = None,
    order: tuple[int, int] = (2, 1),
    method: str = "hannan_rissanen",
) -> tuple[np.ndarray, ArmaForecast]:
    """The paper's baseline: fit eq (9) on [t_a, t_b) of each contact point, forecast to t_end.

    Parameters
    ----------
    tensions : (T, n) array
        Tensions (N) sampled every ``dt`` from ``t0_s`` (e.g. the truth decimated to h = 0.01 s).
    dt : float
        Sample interval h (s).
    fit_window_s : (float, float)
        Fit window [t_a, t_b) (s); the paper's (1, 2).
    horizon_end_s : float
        Last forecast time (s), > t_b; the paper's 3 s.
    points : sequence of int, optional
        1-based contact points (default all).

    Returns
    -------
    times : (steps,) ndarray
        Forecast times t_b, t_b + dt, ..., <= horizon_end_s (s).
    forecast : ArmaForecast
        With ``points`` set.
    """
    x = np.asarray(tensions, dtype=float)
    if x.ndim != 2:
        raise DataError(f"tensions: expected shape (T, n), got {np.shape(tensions)}")
    if not (np.isfinite(dt) and dt > 0):
        raise DataError(f"dt: must be > 0 (got {dt})")
    ta, tb = fit_window_s
    if not t0_s <= ta < tb < horizon_end_s:
        raise DataError(
            f"fit_window_s, horizon_end_s: need t0 <= t_a < t_b < t_end (got {t0_s}, "
            f"{fit_window_s}, {horizon_end_s})"
        )
    ia = round((ta - t0_s) / dt)
    ib = round((tb - t0_s) / dt)
    if ib > x.shape[0]:
        raise DataError(f"tensions: {x.shape[0]} samples end before t_b = {tb} s")
    n = x.shape[1]
    pts = list(points) if points is not None else to_points(range(n))
    idx = to_indices(pts, n)
    steps = round((horizon_end_s - tb) / dt) + 1
    times = t0_s + (ib + np.arange(steps)) * dt
    res = arma_forecast(x[ia:ib][:, idx], steps, order=order, method=method,
                        labels=[f"contact point {p}" for p in pts])
    return times, ArmaForecast(res.forecast, res.params, res.converged, res.messages, tuple(pts))
