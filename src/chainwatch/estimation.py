"""Run a steady-state observer over data: batch :func:`estimate`, streaming :class:`Estimator`.

Both run the same compiled step (:mod:`chainwatch._kernels`), the discrete form of eq (7):

    r[k] = y[k] - H z[k|k-1];  z[k|k] = z[k|k-1] + L r[k];  F[k] = C_T z[k|k];
    z[k+1|k] = Ad z[k|k] + Bd u[k]

F[k] are the estimated tensions (N) at the observer's output points (all n contact points; for
a lumped observer the full-ring reconstruction).  Ad is applied in cyclic-banded form and L as q
rank-one updates, so the cost per sample is about 8 n w + 4 n q flops (w = band width) instead of
the dense 2 (2n)^2 + ... .

Missing samples
---------------
A NaN in y[k] means that sensor has no sample at step k: its innovation is skipped and the
measurement update uses the subset gain of the other sensors, :meth:`Observer.subset_gain`
(for a Kalman design the optimal update of the steady prior P for that subset,
L_s = P H_s^T (H_s P H_s^T + R_ss)^{-1}; computed once per pattern of missing sensors and
cached).  The prior covariance is not propagated (the filter stays steady-state), so a long gap
is suboptimal but never poisons the state.  A step with every sensor missing is a pure
prediction.  ``inf`` is an error.

Array convention: time along axis -2, channels along axis -1 (``(T, q)``, ``(T, m)``); a leading
batch axis ``(B, T, q)`` runs B independent series (Monte Carlo) through the same observer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chainwatch._kernels import build_band, run_batch, step_checked
from chainwatch.errors import DataError
from chainwatch.observer import Observer

__all__ = ["EstimationResult", "Estimator", "compiled_observer", "estimate"]


@dataclass(frozen=True)
class CompiledObserver:
    """Arrays the compiled kernels use, built once per observer by :func:`compiled_observer`.

    ``band_width`` is w (number of kept cyclic diagonals per block, n if dense);
    ``band_dropped`` the largest relative inf-norm of the dropped part of a block of Ad;
    ``flops_per_sample`` the multiply-adds x 2 of one step.
    """

    observer: Observer
    dia: np.ndarray
    o0: int
    bd: np.ndarray
    h_ptr: np.ndarray
    h_idx: np.ndarray
    h_val: np.ndarray
    lt: np.ndarray
    o_ptr: np.ndarray
    o_idx: np.ndarray
    o_val: np.ndarray
    band_width: int
    band_dropped: float
    flops_per_sample: int


def compiled_observer(observer: Observer, *, band_tol: float = 1e-15) -> CompiledObserver:
    """Banded/CSR arrays of ``observer`` for the kernels.

    Parameters
    ----------
    band_tol : float
        Relative inf-norm of each Ad block that may be dropped outside the cyclic band.  The
        default 1e-15 keeps results equal to the dense product to round-off; 0 keeps the whole
        matrix.
    """
    if not (np.isfinite(band_tol) and band_tol >= 0):
        raise DataError(f"band_tol: must be finite and >= 0 (got {band_tol})")
    n_states = observer.n_states
    if n_states % 2:
        raise DataError(f"observer: expected an even number of states, got {n_states}")
    n = n_states // 2
    dia, o0, dropped = build_band(observer.ad, n, band_tol)
    h = observer.h
    h_ptr, h_idx, h_val = [0], [], []
    for row in h:
        nz = np.flatnonzero(row)
        h_idx.extend(nz.tolist())
        h_val.extend(row[nz].tolist())
        h_ptr.append(len(h_idx))
    out = observer.output.tocsr()
    out.sort_indices()
    w = dia.shape[1]
    q, m = observer.n_sensors, observer.n_inputs
    flops = 2 * (4 * n * w + n_states * q + len(h_idx) + out.nnz + n_states * m)
    return CompiledObserver(
        observer=observer,
        dia=np.ascontiguousarray(dia),
        o0=int(o0),
        bd=np.ascontiguousarray(observer.bd),
        h_ptr=np.asarray(h_ptr, dtype=np.int64),
        h_idx=np.asarray(h_idx, dtype=np.int64),
        h_val=np.asarray(h_val, dtype=float),
        lt=np.ascontiguousarray(observer.gain.T),
        o_ptr=out.indptr.astype(np.int64),
        o_idx=out.indices.astype(np.int64),
        o_val=out.data.astype(float),
        band_width=int(w),
        band_dropped=float(dropped),
        flops_per_sample=int(flops),
    )


@dataclass(frozen=True)
class EstimationResult:
    """Output of :func:`estimate` (batch axes first, then time).

    Attributes
    ----------
    tensions : (..., T, n_out) ndarray
        Estimated tensions (N) at ``points`` from z[k|k] (eq 8).
    points : tuple of int
        1-based contact points of the tension columns.
    innovations : (..., T, q) ndarray
        r[k] = y[k] - H z[k|k-1]; NaN where the sample was missing.
    final_state : (..., N) ndarray
        z[T|T-1], to continue with another call.
    states : (..., T, N) ndarray or None
        z[k|k] if asked for.
    """

    tensions: np.ndarray
    points: tuple[int, ...]
    innovations: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None


def _check_series(name: str, arr: np.ndarray, width: int, allow_nan: bool) -> np.ndarray:
    a = np.asarray(arr, dtype=float)
    if a.ndim < 2 or a.shape[-1] != width:
        raise DataError(
            f"{name}: expected shape (T, {width}) or (batch, T, {width}), got {np.shape(arr)}"
        )
    bad = ~np.isfinite(a) if not allow_nan else np.isinf(a)
    if np.any(bad):
        what = "inf" if allow_nan else "NaN or inf"
        raise DataError(f"{name}: contains {what} values (time index {np.argwhere(bad)[0][-2]})")
    return a


def _as_obs(observer: Observer | CompiledObserver) -> CompiledObserver:
    if isinstance(observer, CompiledObserver):
        return observer
    if isinstance(observer, Observer):
        return compiled_observer(observer)
    raise DataError(f"observer: expected an Observer, got {type(observer).__name__}")


def _initial(c: CompiledObserver, z0: np.ndarray | None, batch: tuple[int, ...]) -> np.ndarray:
    n_states = c.observer.n_states
    if z0 is None:
        return np.zeros((*batch, n_states))
    z = np.asarray(z0, dtype=float)
    if z.shape[-1:] != (n_states,) or not np.all(np.isfinite(z)):
        raise DataError(f"z0: expected finite values of shape ({n_states},), got {z.shape}")
    return np.broadcast_to(z, (*batch, n_states)).copy()


def estimate(
    observer: Observer | CompiledObserver,
    y: np.ndarray,
    u: np.ndarray,
    *,
    z0: np.ndarray | None = None,
    return_states: bool = False,
) -> EstimationResult:
    """Run ``observer`` over a whole series (batch; compiled loop).

    Parameters
    ----------
    observer : Observer or CompiledObserver
        From :func:`chainwatch.observer.design_observer` (compile once with
        :func:`compiled_observer` to reuse).
    y : (T, q) or (B, T, q) array
        Measurements in ``observer.sensor_names`` order (N, rad/s); NaN = missing sample.
    u : (T, m) or (B, T, m) array
        Inputs [T_h, T_t] (N m), held over each sample; broadcast against y's batch axes.
    z0 : (N,) or (B, N) array, optional
        Prior state z[0|-1] (default zeros; ``model.rest_state(T0)`` converges faster).
    return_states : bool
        Also return z[k|k].

    Returns
    -------
    EstimationResult
    """
    c = _as_obs(observer)
    obs = c.observer
    q, m = obs.n_sensors, obs.n_inputs
    ya = _check_series("y", y, q, allow_nan=True)
    ua = _check_series("u", u, m, allow_nan=False)
    t_len = ya.shape[-2]
    if ua.shape[-2] != t_len:
        raise DataError(f"u: expected {t_len} samples to match y, got {ua.shape[-2]}")
    batch = np.broadcast_shapes(ya.shape[:-2], ua.shape[:-2])
    ya = np.broadcast_to(ya, (*batch, t_len, q)).reshape(-1, t_len, q)
    ua = np.broadcast_to(ua, (*batch, t_len, m)).reshape(-1, t_len, m)
    z = _initial(c, z0, batch).reshape(-1, obs.n_states)
    nb = ya.shape[0]
    tens = np.empty((nb, t_len, obs.n_outputs))
    innov = np.empty((nb, t_len, q))
    states = np.empty((nb, t_len, obs.n_states)) if return_states else np.empty((0, 0))
    for b in range(nb):
        missing = np.isnan(ya[b])
        if missing.any():
            masks, gidx = np.unique(~missing, axis=0, return_inverse=True)
            gains = np.stack([np.ascontiguousarray(obs.subset_gain(mk).T) for mk in masks])
            yb = np.where(missing, 0.0, ya[b])
        else:
            gidx = np.zeros(t_len, dtype=np.int64)
            gains = c.lt[None]
            yb = np.ascontiguousarray(ya[b])
        st = states[b] if return_states else states
        run_batch(c.dia, c.o0, c.bd, c.h_ptr, c.h_idx, c.h_val, gains,
                  np.ascontiguousarray(gidx, dtype=np.int64).ravel(), c.o_ptr, c.o_idx, c.o_val,
                  z[b], yb, np.ascontiguousarray(ua[b]), tens[b], innov[b], st)
        innov[b][missing] = np.nan
    shape = tuple(batch)
    return EstimationResult(
        tensions=tens.reshape(*shape, t_len, obs.n_outputs),
        points=obs.output_points,
        innovations=innov.reshape(*shape, t_len, q),
        final_state=z.reshape(*shape, obs.n_states),
        states=states.reshape(*shape, t_len, obs.n_states) if return_states else None,
    )


class Estimator:
    """Streaming observer: :meth:`step` one sample at a time with preallocated state.

    Gives the same numbers as :func:`estimate` (same compiled step).

    Parameters
    ----------
    observer : Observer or CompiledObserver
    z0 : (N,) array, optional
        Prior state z[0|-1] (default zeros).

    Examples
    --------
    >>> est = Estimator(obs, z0=model.rest_state(250e3))       # doctest: +SKIP
    >>> for y_k, u_k in zip(y, u):                              # doctest: +SKIP
    ...     tensions = est.step(y_k, u_k)
    """

    def __init__(self, observer: Observer | CompiledObserver,
                 z0: np.ndarray | None = None) -> None:
        self._c = _as_obs(observer)
        obs = self._c.observer
        self._q, self._m = obs.n_sensors, obs.n_inputs
        self._z = _initial(self._c, z0, ())
        self._r = np.empty(self._q)
        self._zpost = np.empty(obs.n_states)
        self._xpad = np.empty(obs.n_states // 2 + self._c.dia.shape[1] - 1)
        self._out = np.empty(obs.n_outputs)
        self._yc = np.empty(self._q)
        self._gains_t: dict[bytes, np.ndarray] = {}

    @property
    def compiled(self) -> CompiledObserver:
        return self._c

    @property
    def state(self) -> np.ndarray:
        """Copy of the current prior state z[k|k-1]."""
        return self._z.copy()

    @property
    def innovation(self) -> np.ndarray:
        """Copy of the last innovation r[k] (NaN for missing sensors)."""
        return self._r.copy()

    def reset(self, z0: np.ndarray | None = None) -> None:
        """Restart from ``z0`` (default zeros)."""
        self._z[:] = _initial(self._c, z0, ())

    def step(self, y: np.ndarray, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Process one sample; return the estimated tensions (N) at the output points.

        Parameters
        ----------
        y : (q,) float64 array
            Measurements (NaN = missing).
        u : (m,) float64 array
            Inputs [T_h, T_t] (N m) held until the next sample.
        out : (n_out,) float64 array, optional
            Written in place and returned; default a new array.
        """
        c = self._c
        if not (isinstance(y, np.ndarray) and y.dtype == np.float64 and y.shape == (self._q,)):
            y = np.asarray(y, dtype=float)
            if y.shape != (self._q,):
                raise DataError(f"y: expected shape ({self._q},), got {y.shape}")
        if not (isinstance(u, np.ndarray) and u.dtype == np.float64 and u.shape == (self._m,)):
            u = np.asarray(u, dtype=float)
            if u.shape != (self._m,):
                raise DataError(f"u: expected shape ({self._m},), got {u.shape}")
        if out is None:
            out = np.empty(self._out.shape[0])
        rc = step_checked(c.dia, c.o0, c.bd, c.h_ptr, c.h_idx, c.h_val, c.lt, c.o_ptr, c.o_idx,
                          c.o_val, self._z, y, u, out, self._r, self._zpost, self._xpad)
        if rc == 2:
            raise DataError(f"u: inputs must be finite (got {u})")
        if rc:
            missing = np.isnan(y)
            key = missing.tobytes()
            gain_t = self._gains_t.get(key)
            if gain_t is None:
                gain_t = np.ascontiguousarray(c.observer.subset_gain(~missing).T)
                self._gains_t[key] = gain_t
            np.copyto(self._yc, y)
            self._yc[missing] = 0.0
            step_checked(c.dia, c.o0, c.bd, c.h_ptr, c.h_idx, c.h_val, gain_t, c.o_ptr,
                         c.o_idx, c.o_val, self._z, self._yc, u, out, self._r, self._zpost,
                         self._xpad)
            self._r[missing] = np.nan
        return out
