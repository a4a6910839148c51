"""Run a steady-state observer over data: batch :func:`estimate`, streaming :class:`Estimator`.

Both run the same compiled step (:mod:`chainwatch._kernels`), the discrete form of eq (7):

    r[k] = y[k] - H z[k|k-1];  z[k|k] = z[k|k-1] + L r[k];  F[k] = C_T z[k|k];
    z[k+1|k] = Ad z[k|k] + Bd u[k]

F[k] are the estimated tensions (N) at the observer's output points (all n contact points; for
a lumped observer the full-ring reconstruction).  Ad is applied in cyclic-banded form and L as q
rank-one updates, so the cost per sample is about 8 n w + 4 n q flops (w = band width) instead of
the dense 2 (2n)^2 + ... .  (Folding the gain into the time update, z[k+1|k] = Ad z[k|k-1] +
G r[k] + Bd u[k] with G = Ad L and F[k] = C_T z[k|k-1] + (C_T L) r[k], costs 2 n_out q flops
more and saves nothing: the band product is the same.)

Several series: with a leading batch axis the series are run either one after another through
the single-series loop or in lockstep, eight at a time (one 8-lane vector per state, each
coefficient loaded once per sample for the eight series).  By default full groups of eight go
in lockstep and a remainder of fewer than :data:`LOCKSTEP_MIN_SERIES` series one by one (a
group is padded to eight lanes).  Both evaluate every sum in the same order, so the results
are bit-identical to running each series alone.

Missing and refused samples
---------------------------
A non-finite y[k] (NaN or inf) means that sensor has no sample at step k: its innovation is
skipped and the measurement update uses the subset gain of the other sensors,
:meth:`Observer.subset_gain` (for a Kalman design the optimal update of the steady prior P for
that subset, L_s = P H_s^T (H_s P H_s^T + R_ss)^{-1}; computed once per pattern of missing
sensors and cached).  The prior covariance is not propagated (the filter stays steady-state),
so a long gap is suboptimal but never poisons the state.  A step with every sensor missing is
a pure prediction.

With an outlier gate ``gate_n`` (N) a finite reading whose innovation |r_j[k]| exceeds it is
refused: implausible (a unit error, a corrupted sample), it is treated as missing at that step,
so that one absurd sample cannot swamp the state for the observer's settling time.  The gate
is meant to be physical, e.g. twice the chain's breaking force (the innovation of a real fault
is at most the chain's tension), and is off by default.  Skipped and refused readings are
counted per sensor (``skipped``, ``gated``).  A non-finite input u is an error naming it.

Array convention: time along axis -2, channels along axis -1 (``(T, q)``, ``(T, m)``); a leading
batch axis ``(B, T, q)`` runs B independent series (Monte Carlo) through the same observer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chainwatch._kernels import (
    aligned_zeros,
    band_layouts,
    build_band,
    diagonal_bases,
    ell,
    pad_index,
    pad_states,
    padded_size,
    run_batch,
    run_gated,
    run_multi,
    share_blocks,
    step_checked,
    work_size,
    xw_index,
)
from chainwatch._simd import VLANES
from chainwatch.errors import DataError
from chainwatch.observer import Observer

__all__ = ["EstimationResult", "Estimator", "compiled_observer", "estimate"]

#: Smallest group of series that :func:`estimate` steps in lockstep by default.  The lockstep
#: kernel runs the series in groups of eight lanes; a group of fewer costs as much as eight,
#: about 9-10 us per sample against ~2.1-2.5 us per series one by one, so full groups of eight go
#: in lockstep and a remainder of fewer than this many series runs one by one (measured: 3
#: series cost the same both ways, 4 ran 1.3x faster in lockstep).
LOCKSTEP_MIN_SERIES = 4
_NO_STATES = np.empty((0, 0))  # the kernels' ``states`` when the states are not kept


@dataclass(frozen=True)
class CompiledObserver:
    """Arrays the compiled kernels use, built once per observer by :func:`compiled_observer`.

    States are stored padded: element i's stretch at index i, its velocity at ``npad + i``
    (``npad`` = n rounded up to 8, the padding always zero), so that every row of the band
    starts on a cache line.  ``band`` (runs, w, 4, 8) with its pass schedule ``band_sched``
    and ``rows`` (n, w, 4) hold the cyclic diagonals of Ad for the single-series and lockstep
    kernels (:func:`chainwatch._kernels.band_layouts`), ``bdt`` is Bd^T,
    ``lt`` L^T and ``gain`` L (padded); H is CSR (``h_*``) and the output map CSR (``o_*``,
    lockstep), with padded state indices, and ELL (``e_*``, single series) with indices into
    the single-series work array ``xw`` (2 ``nx``: z[k|k] wrap-padded,
    :func:`chainwatch._kernels.xw_index`);
    ``e_base[p]`` >= 0 where entry p of every row is read with unit stride from there.

    ``band_width`` is w (number of kept cyclic diagonals per block, n if dense);
    ``band_dropped`` the largest relative inf-norm of the dropped part of a block of Ad;
    ``band_runs`` the number of distinct coefficient runs of the npad / 8 blocks of eight rows
    (blocks whose coefficients agree to ``band_tol`` share one,
    :func:`chainwatch._kernels.share_blocks`) and ``band_snapped`` the largest relative
    inf-norm of the change that snapping made to a block of Ad (every entry moves by at most
    ``band_tol`` times its block's inf-norm; both kernels use the snapped values);
    ``flops_per_sample`` the multiply-adds x 2 of one step (unpadded).
    """

    observer: Observer
    n: int
    npad: int
    band: np.ndarray
    band_sched: np.ndarray
    rows: np.ndarray
    o0: int
    bdt: np.ndarray
    h_ptr: np.ndarray
    h_idx: np.ndarray
    h_val: np.ndarray
    lt: np.ndarray
    gain: np.ndarray
    o_ptr: np.ndarray
    o_idx: np.ndarray
    o_val: np.ndarray
    e_idx: np.ndarray
    e_val: np.ndarray
    e_base: np.ndarray
    nx: int
    band_width: int
    band_dropped: float
    band_runs: int
    band_snapped: float
    flops_per_sample: int


def _cyclic_rows(out, n: int):
    """CSR rows of the output map with each row's entries ordered stretches first, then
    velocities, each by cyclic distance from the row's (first) stretch element: every tension
    row then sums its terms in the same pattern (point n's neighbour is element 1), which the
    single-series kernel reads with unit stride."""
    out = out.tocsr(copy=True)
    out.sort_indices()
    for o in range(out.shape[0]):
        a, b = out.indptr[o], out.indptr[o + 1]
        idx = out.indices[a:b]
        if not idx.size:
            continue
        ref = idx[idx < n].min() if np.any(idx < n) else idx.min() % n
        key = (idx >= n) * n + (idx % n - ref) % n
        order = np.argsort(key, kind="stable")
        out.indices[a:b] = idx[order]
        out.data[a:b] = out.data[a:b][order]
    return out


def compiled_observer(observer: Observer, *, band_tol: float = 1e-12) -> CompiledObserver:
    """Banded/CSR arrays of ``observer`` for the kernels.

    Parameters
    ----------
    band_tol : float
        Relative inf-norm of each Ad block that may be dropped outside the cyclic band, and
        the largest change of an entry (relative to its block's inf-norm) by which blocks of
        eight rows are snapped to an equal earlier block to share its coefficients.  The
        default 1e-12 changes the estimates by ~5e-13 of their scale (field_300m: band 33
        diagonals instead of 37 at 1e-15, 10 distinct runs instead of 12, 1.91 us per sample
        instead of 2.11 on one series), ten orders of magnitude below the observer's accuracy;
        1e-15 keeps results equal to the dense product to round-off; 0 keeps the whole matrix
        exactly.
    """
    if not (np.isfinite(band_tol) and band_tol >= 0):
        raise DataError(f"band_tol: must be finite and >= 0 (got {band_tol})")
    n_states = observer.n_states
    if n_states % 2:
        raise DataError(f"observer: expected an even number of states, got {n_states}")
    n = n_states // 2
    dia, o0, dropped = build_band(observer.ad, n, band_tol)
    dia, src, snapped = share_blocks(dia, band_tol)
    band, sched, rows = band_layouts(dia, src)
    h = observer.h
    h_ptr, h_idx, h_val = [0], [], []
    for row in h:
        nz = np.flatnonzero(row)
        h_idx.extend(nz.tolist())
        h_val.extend(row[nz].tolist())
        h_ptr.append(len(h_idx))
    out = _cyclic_rows(observer.output.tocsr(), n)
    w = dia.shape[1]
    nx = work_size(padded_size(n), w)
    e_idx, e_val = ell(out.indptr, xw_index(pad_index(out.indices, n), n, int(o0), nx),
                       out.data.astype(float))
    q, m = observer.n_sensors, observer.n_inputs
    flops = 2 * (4 * n * w + n_states * q + len(h_idx) + out.nnz + n_states * m)
    return CompiledObserver(
        observer=observer,
        n=n,
        npad=padded_size(n),
        band=band,
        band_sched=sched,
        rows=rows,
        o0=int(o0),
        bdt=pad_states(observer.bd.T, n),
        h_ptr=np.asarray(h_ptr, dtype=np.int64),
        h_idx=pad_index(h_idx, n),
        h_val=np.asarray(h_val, dtype=float),
        lt=pad_states(observer.gain.T, n),
        gain=np.ascontiguousarray(pad_states(observer.gain, n, axis=0)),
        o_ptr=out.indptr.astype(np.int64),
        o_idx=pad_index(out.indices, n),
        o_val=out.data.astype(float),
        e_idx=e_idx,
        e_val=e_val,
        e_base=diagonal_bases(e_idx, e_val, n, w, nx),
        nx=int(nx),
        band_width=int(w),
        band_dropped=float(dropped),
        band_runs=int(band.shape[0]),
        band_snapped=float(snapped),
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
    skipped : (..., q) int ndarray
        Per sensor, the samples the measurement update did not use: non-finite readings and
        the readings refused by the outlier gate.
    gated : (..., q) int ndarray
        Of those, the finite readings refused: by the gate (``gate_n``), or because their
        innovation is not finite (a reading near the float range).
    """

    tensions: np.ndarray
    points: tuple[int, ...]
    innovations: np.ndarray
    final_state: np.ndarray
    states: np.ndarray | None
    skipped: np.ndarray | None = None
    gated: np.ndarray | None = None


def _check_series(name: str, arr: np.ndarray, width: int, allow_nan: bool,
                  allow_inf: bool = False) -> np.ndarray:
    a = np.asarray(arr, dtype=float)
    if a.ndim < 2 or a.shape[-1] != width:
        raise DataError(
            f"{name}: expected shape (T, {width}) or (batch, T, {width}), got {np.shape(arr)}"
        )
    if allow_inf:
        return a
    bad = ~np.isfinite(a) if not allow_nan else np.isinf(a)
    if np.any(bad):
        what = "inf" if allow_nan else "NaN or inf"
        raise DataError(f"{name}: contains {what} values (time index {np.argwhere(bad)[0][-2]})")
    return a


def _gate(gate_n: float | None) -> float:
    """The kernels' gate (N): ``gate_n``, or inf without one."""
    if gate_n is None:
        return float("inf")
    g = float(gate_n)
    if not (np.isfinite(g) and g > 0):
        raise DataError(f"gate_n: the outlier gate must be a finite force > 0 (N) or None "
                        f"(got {gate_n!r})")
    return g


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


def _unpad(zp: np.ndarray, n: int) -> np.ndarray:
    """Padded states (..., 2 npad) back to (..., 2n)."""
    npad = zp.shape[-1] // 2
    return np.concatenate([zp[..., :n], zp[..., npad:npad + n]], axis=-1)


def estimate(
    observer: Observer | CompiledObserver,
    y: np.ndarray,
    u: np.ndarray,
    *,
    z0: np.ndarray | None = None,
    return_states: bool = False,
    lockstep: bool | None = None,
    gate_n: float | None = None,
) -> EstimationResult:
    """Run ``observer`` over a whole series (batch; compiled loop).

    Parameters
    ----------
    observer : Observer or CompiledObserver
        From :func:`chainwatch.observer.design_observer` (compile once with
        :func:`compiled_observer` to reuse).
    y : (T, q) or (B, T, q) array
        Measurements in ``observer.sensor_names`` order (N, rad/s); NaN or inf = missing
        sample.
    u : (T, m) or (B, T, m) array
        Inputs [T_h, T_t] (N m), held over each sample; broadcast against y's batch axes.
    z0 : (N,) or (B, N) array, optional
        Prior state z[0|-1] (default zeros; ``model.rest_state(T0)`` converges faster).
    return_states : bool
        Also return z[k|k].
    lockstep : bool, optional
        How B > 1 series are run: True steps them together, eight at a time (each coefficient
        loaded once per sample for the eight), False one after the other through the
        single-series loop.  The numbers are bit-identical either way; the default (None)
        runs the series in groups of eight in lockstep and a remainder of fewer than
        ``LOCKSTEP_MIN_SERIES`` (4) one by one, which measured fastest (B <= 3: one by one).
    gate_n : float, optional
        Outlier gate (N): a reading whose innovation exceeds it in magnitude is treated as
        missing at that step (see the module docstring); default none.  A series in which a
        reading is refused is run once more through the single-series kernel with the gate
        checked before every update (:func:`chainwatch._kernels.run_gated`), so the numbers
        are those of :class:`Estimator` with the same gate, bit for bit.

    Returns
    -------
    EstimationResult
    """
    c = _as_obs(observer)
    obs = c.observer
    q, m = obs.n_sensors, obs.n_inputs
    gate = _gate(gate_n)
    ya = _check_series("y", y, q, allow_nan=True, allow_inf=True)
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
    missing = ~np.isfinite(ya)
    if missing.any():
        masks, gidx = np.unique(~missing.reshape(-1, q), axis=0, return_inverse=True)
        gains = np.stack([obs.subset_gain(mk) for mk in masks])
        gidx = np.ascontiguousarray(gidx.reshape(nb, t_len), dtype=np.int64)
        ya = np.where(missing, 0.0, ya)
    else:
        masks = None
        gidx = np.zeros((nb, t_len), dtype=np.int64)
        gains = c.gain[None]
    ya = np.ascontiguousarray(ya)
    ua = np.ascontiguousarray(ua)
    zp = pad_states(z, c.n)
    z_start = zp.copy()
    # series [0, n_lock) in lockstep, the rest one by one
    if lockstep is None:
        rest = nb % VLANES
        n_lock = nb if rest >= LOCKSTEP_MIN_SERIES else nb - rest
    else:
        n_lock = nb if lockstep else 0
    states = np.empty((nb, t_len, obs.n_states) if return_states else (nb, 0, 0))
    if n_lock:
        lgains = np.ascontiguousarray(pad_states(gains, c.n, axis=1)) if missing.any() else gains
        lstates = states[:n_lock] if return_states else np.empty((0, 0, 0))
        run_multi(c.rows, c.o0, c.bdt, c.h_ptr, c.h_idx, c.h_val, lgains, gidx[:n_lock],
                  c.o_ptr, c.o_idx, c.o_val, zp[:n_lock], ya[:n_lock], ua[:n_lock],
                  tens[:n_lock], innov[:n_lock], lstates)
    if n_lock < nb:
        if missing.any():
            gains_t = np.ascontiguousarray(pad_states(gains.transpose(0, 2, 1), c.n))
        else:
            gains_t = c.lt[None]
        for b in range(n_lock, nb):
            run_batch(c.band, c.band_sched, c.o0, c.n, c.bdt, c.h_ptr, c.h_idx, c.h_val,
                      gains_t, gidx[b], c.e_idx, c.e_val, c.e_base, zp[b], ya[b], ua[b],
                      tens[b], innov[b], states[b], aligned_zeros((2 * c.nx,)))
    # the gate (and a finite reading whose innovation overflows), checked on the innovations
    # of the run: a series with no reading refused is what the gated run gives; the others
    # are run again
    gated = np.zeros((nb, q), dtype=np.int64)
    if missing.any():
        over = (~missing & (~np.isfinite(innov) | (np.abs(innov) > gate))).any(axis=(1, 2))
    else:  # two reductions, no temporaries (a NaN or inf extreme is not finite)
        hi, lo = innov.max(axis=(1, 2)), innov.min(axis=(1, 2))
        over = ~(np.isfinite(hi) & np.isfinite(lo) & (hi <= gate) & (-lo <= gate))
    for b in np.flatnonzero(over):
        zp[b] = z_start[b]
        gated[b] = _run_gated_series(c, masks, gidx[b], zp[b], ya[b].copy(), ~missing[b],
                                     ua[b], tens[b], innov[b], states[b], gate)
        missing[b] |= np.isnan(innov[b])
    z = _unpad(zp, c.n)
    innov[missing] = np.nan
    shape = tuple(batch)
    return EstimationResult(
        tensions=tens.reshape(*shape, t_len, obs.n_outputs),
        points=obs.output_points,
        innovations=innov.reshape(*shape, t_len, q),
        final_state=z.reshape(*shape, obs.n_states),
        states=states.reshape(*shape, t_len, obs.n_states) if return_states else None,
        skipped=missing.sum(axis=1).reshape(*shape, q),
        gated=gated.reshape(*shape, q),
    )


def _run_gated_series(c: CompiledObserver, masks: np.ndarray | None, gidx: np.ndarray,
                      zp: np.ndarray, y: np.ndarray, present: np.ndarray, u: np.ndarray,
                      tens: np.ndarray, innov: np.ndarray, states: np.ndarray,
                      gate: float) -> np.ndarray:
    """Run one series with the outlier gate (:func:`chainwatch._kernels.run_gated`), from the
    padded prior ``zp`` (updated in place); ``masks`` are the patterns of present sensors
    ``gidx`` indexes (None: every sensor present throughout).  A refused reading is made
    missing where it was (y 0, the subset gain of the rest, its innovation NaN), as
    :meth:`Estimator.step` does.  ``y`` (NaN readings set to 0), ``present`` and ``gidx``
    are changed in place.
    Returns the refused readings per sensor, (q,)."""
    obs = c.observer
    q = obs.n_sensors
    pats = [np.ones(q, dtype=bool)] if masks is None else [np.asarray(mk) for mk in masks]
    index = {mk.tobytes(): i for i, mk in enumerate(pats)}
    gains_t = np.ascontiguousarray(pad_states(
        np.stack([obs.subset_gain(mk) for mk in pats]).transpose(0, 2, 1), c.n))
    present = np.ascontiguousarray(present)
    xw = aligned_zeros((2 * c.nx,))
    refused = np.zeros(q, dtype=np.int64)
    t, t_len = 0, y.shape[0]
    while True:
        t = run_gated(c.band, c.band_sched, c.o0, c.n, c.bdt, c.h_ptr, c.h_idx, c.h_val,
                      gains_t, gidx, c.e_idx, c.e_val, c.e_base, zp, y, present, u, tens,
                      innov, states, xw, t, gate)
        if t >= t_len:
            break
        bad = present[t] & (~np.isfinite(innov[t]) | (np.abs(innov[t]) > gate))
        refused += bad
        present[t] &= ~bad
        y[t, bad] = 0.0
        key = present[t].tobytes()
        if key not in index:
            index[key] = len(pats)
            pats.append(present[t].copy())
            extra = pad_states(obs.subset_gain(present[t]).T, c.n)[None]
            gains_t = np.ascontiguousarray(np.concatenate([gains_t, extra]))
        gidx[t] = index[key]
    innov[~present] = np.nan
    return refused


class Estimator:
    """Streaming observer: :meth:`step` one sample at a time with preallocated state.

    Gives the same numbers as :func:`estimate` (same compiled step).

    Parameters
    ----------
    observer : Observer or CompiledObserver
    z0 : (N,) array, optional
        Prior state z[0|-1] (default zeros).
    gate_n : float, optional
        Outlier gate (N): a reading whose innovation exceeds it in magnitude is treated as
        missing at that step (see the module docstring); default none.

    Attributes
    ----------
    skipped : (q,) int array
        Per sensor, the samples :meth:`step` did not use (non-finite or refused by the gate).
    gated : (q,) int array
        Of those, the finite readings refused (by the gate, or their innovation not finite).

    Examples
    --------
    >>> est = Estimator(obs, z0=model.rest_state(250e3))       # doctest: +SKIP
    >>> for y_k, u_k in zip(y, u):                              # doctest: +SKIP
    ...     tensions = est.step(y_k, u_k)
    """

    def __init__(self, observer: Observer | CompiledObserver,
                 z0: np.ndarray | None = None, gate_n: float | None = None) -> None:
        self._c = _as_obs(observer)
        obs = self._c.observer
        self._q, self._m = obs.n_sensors, obs.n_inputs
        self._gate = _gate(gate_n)
        self.skipped = np.zeros(self._q, dtype=np.int64)
        self.gated = np.zeros(self._q, dtype=np.int64)
        c = self._c
        self._z = pad_states(_initial(c, z0, ()), c.n)
        self._r = np.empty(self._q)
        self._xw = aligned_zeros((2 * c.nx,))
        self._out = np.empty(obs.n_outputs)
        self._yc = np.empty(self._q)
        self._gains_t: dict[bytes, np.ndarray] = {}
        # kernel arguments around (gain, ..., y, u, out): prebuilt, the call is per sample
        self._pre = (c.band, c.band_sched, c.o0, c.n, c.bdt, c.h_ptr, c.h_idx, c.h_val)
        self._mid = (c.e_idx, c.e_val, c.e_base, self._z)
        self._post = (self._r, self._xw)
        self._lt1 = c.lt[None]  # the gains run() takes: every sensor present

    @property
    def compiled(self) -> CompiledObserver:
        return self._c

    @property
    def state(self) -> np.ndarray:
        """Copy of the current prior state z[k|k-1]."""
        return _unpad(self._z, self._c.n)

    @property
    def gate_n(self) -> float | None:
        """The outlier gate (N), or None."""
        return self._gate if np.isfinite(self._gate) else None

    @property
    def innovation(self) -> np.ndarray:
        """Copy of the last innovation r[k] (NaN for missing and refused readings)."""
        return self._r.copy()

    def reset(self, z0: np.ndarray | None = None) -> None:
        """Restart from ``z0`` (default zeros); the counts of skipped readings restart too."""
        self._z[:] = pad_states(_initial(self._c, z0, ()), self._c.n)
        self.skipped[:] = 0
        self.gated[:] = 0

    def step(self, y: np.ndarray, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Process one sample; return the estimated tensions (N) at the output points.

        Parameters
        ----------
        y : (q,) float64 array
            Measurements (NaN or inf = missing; a reading refused by the gate is missing
            too).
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
        elif not (isinstance(out, np.ndarray) and out.dtype == np.float64
                  and out.flags.c_contiguous and out.shape == self._out.shape):
            # the kernel stores eight outputs at a time into a contiguous row
            res = self.step(y, u)
            out[...] = res
            return out
        pre, post = self._pre, self._post
        rc = step_checked(*pre, c.lt, *self._mid, y, u, out, *post, self._gate)
        if rc == 2:
            raise DataError(f"u: inputs must be finite (got {u})")
        if rc:
            r = self._r
            missing = ~np.isfinite(r) | (np.abs(r) > self._gate)
            self.skipped += missing
            self.gated += missing & np.isfinite(y)
            key = missing.tobytes()
            gain_t = self._gains_t.get(key)
            if gain_t is None:
                gain_t = pad_states(c.observer.subset_gain(~missing).T, c.n)
                self._gains_t[key] = gain_t
            np.copyto(self._yc, y)
            self._yc[missing] = 0.0
            step_checked(*pre, gain_t, *self._mid, self._yc, u, out, *post, np.inf)
            self._r[missing] = np.nan
        return out

    def run(self, y: np.ndarray, u: np.ndarray, innov: np.ndarray,
            out: np.ndarray | None = None) -> None:
        """Process T samples: what T calls of :meth:`step` do, in one compiled loop.

        The samples go through the gated loop (:func:`chainwatch._kernels.run_gated`) with
        every sensor present up to the first missing or refused reading; from there on with
        the gain of the sensors present when the rest has one pattern of missing readings
        (a sample with a reading refused by the gate, or other patterns, goes through
        :meth:`step`), so the numbers are :meth:`step`'s, bit for bit.

        Parameters
        ----------
        y : (T, q) array
            Measurements (N; NaN or inf = missing).
        u : (T, m) array
            Inputs [T_h, T_t] (N m), each held over its sample; all finite (else DataError
            before any sample is processed).
        innov : (T, q) C-contiguous float64 array
            Written with the innovations r[k] (N; NaN for missing and refused readings).
        out : (T, n_out) C-contiguous float64 array, optional
            Written with the estimated tensions (N); default not kept.
        """
        y = np.ascontiguousarray(y, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        t_len = y.shape[0]
        if y.shape != (t_len, self._q) or u.shape != (t_len, self._m) \
                or innov.shape != (t_len, self._q) or not innov.flags.c_contiguous:
            raise DataError(f"y, u, innov: expected ({t_len}, {self._q}), ({t_len}, "
                            f"{self._m}), ({t_len}, {self._q}) (innov C-contiguous); got "
                            f"{y.shape}, {u.shape}, {innov.shape}")
        if t_len == 0:
            return
        if not np.isfinite(u).all():
            raise DataError("u: inputs must be finite (got a non-finite value in sample "
                            f"{int(np.flatnonzero(~np.isfinite(u).all(axis=1))[0])})")
        ones, zeros, tens = self._work(t_len)
        keep = None
        if out is None or not (out.dtype == np.float64 and out.flags.c_contiguous
                               and out.shape == tens.shape):
            keep, out = out, tens
        t = run_gated(*self._pre, self._lt1, zeros, *self._mid, y, ones, u, out, innov,
                      _NO_STATES, self._xw, 0, self._gate)
        if t < t_len:  # a missing or refused reading
            self._run_missing(y[t:], u[t:], innov[t:], out[t:])
        self._r[:] = innov[-1]
        if keep is not None:
            keep[...] = out

    def _run_missing(self, y: np.ndarray, u: np.ndarray, innov: np.ndarray,
                     out: np.ndarray) -> None:
        """:meth:`run` of samples whose first has a missing or refused reading."""
        c = self._c
        t_len = y.shape[0]
        missing = ~np.isfinite(y)
        miss0 = missing[0]
        if not (missing == miss0).all():
            for t in range(t_len):  # several patterns of missing readings
                self.step(y[t], u[t], out[t])
                innov[t] = self._r
            return
        key = miss0.tobytes()
        gain_t = self._gains_t.get(key) if miss0.any() else c.lt
        if gain_t is None:
            gain_t = pad_states(c.observer.subset_gain(~miss0).T, c.n)
            self._gains_t[key] = gain_t
        yk = np.where(missing, 0.0, y)
        present = np.ascontiguousarray(~missing)
        self.skipped += missing.sum(axis=0)
        t = 0
        while t < t_len:
            t = run_gated(*self._pre, gain_t[None], self._work(t_len)[1], *self._mid, yk,
                          present, u, out, innov, _NO_STATES, self._xw, t, self._gate)
            if t < t_len:  # a reading refused: that sample as step takes it
                self.skipped -= missing[t]
                self.step(y[t], u[t], out[t])
                innov[t] = self._r
                t += 1
        innov[:, miss0] = np.nan

    def _work(self, t_len: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Work arrays of :meth:`run` for ``t_len`` samples (reused): every sensor present
        (T, q), the gain index 0 (T,), tensions not kept (T, n_out)."""
        work = getattr(self, "_run_work", None)
        if work is None or work[0].shape[0] < t_len:
            cap = max(t_len, 64)
            work = (np.ones((cap, self._q), dtype=bool), np.zeros(cap, dtype=np.int64),
                    np.empty((cap, self._out.shape[0])))
            self._run_work = work
        return work[0][:t_len], work[1][:t_len], work[2][:t_len]
