"""Compiled per-sample loops of the streaming detector (private; used by :mod:`.stream`).

Each loop is a recursion :class:`~chainwatch.detection.stream.DetectorStream` runs over the
samples of a push: the sensor health run lengths, the drive residuals' running sums, the raw
streams (squared whitened innovations, chi-square energy), the slow levels' exponential
average, the standardised streams and the CUSUMs.  Every value is the batch run's numpy
expression evaluated in the same order (a row sum in numpy's pairwise order, the filter in
:func:`scipy.signal.lfilter`'s), and no fastmath flag is set, so the numbers are the whole-array
run's bit for bit whatever the size of the pushes.

Arrays are the stream's buffers (time along axis 0), indexed by buffer row; the callers map
absolute samples to rows.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cusum_scan", "drive_residuals", "health_runs", "level_filter", "raw_streams",
           "standardised"]

#: The standardisations of :meth:`~chainwatch.detection.detector.Detector.statistics`: the
#: slow level with the sd scaled by it, the slow level alone, the nominal mean.
SCALED, LEVEL, NOMINAL = 0, 1, 2


@njit(cache=True, inline="always")
def _pairwise_sum(a, n):  # pragma: no cover - compiled
    """sum(a[:n]) as numpy's ``add.reduce`` takes it (eight partial sums for n >= 8; n <= 128)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[0], a[1], a[2], a[3]
    r4, r5, r6, r7 = a[4], a[5], a[6], a[7]
    i = 8
    while i < n - n % 8:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return 0.0 + res


@njit(cache=True, inline="always")
def _nan_to_num(x):  # pragma: no cover - compiled
    """:func:`numpy.nan_to_num` of one value."""
    if x != x:
        return 0.0
    if x == np.inf:
        return np.finfo(np.float64).max
    if x == -np.inf:
        return -np.finfo(np.float64).max
    return x


@njit(cache=True, inline="always")
def _minimum(a, b):  # pragma: no cover - compiled
    """:func:`numpy.minimum` of two values (a NaN wins)."""
    return a if (a <= b or a != a) else b


@njit(cache=True)
def health_runs(y, gate, prev, run, found, need, i_first, hits):  # pragma: no cover
    """Sensor health over the rows of ``y`` (n, C) (N): per channel the run of missing
    readings (not finite or above ``gate`` in magnitude) and of repeated ones (equal to the one
    before, ``prev`` (C,) for the first row) ending at each row, carried in ``run`` (2, C)
    (missing, repeated; updated, as ``prev`` to the last row).  From row ``i_first`` on, the
    first row at which a run not yet ``found`` (2, C; updated) reaches ``need`` (2,) samples
    is a hit: written to ``hits`` (>= 2 C, 4) as (row, channel, 0 missing / 1 repeated, run).
    Returns the number of hits."""
    n, c = y.shape
    m = 0
    for i in range(n):
        for ch in range(c):
            v = y[i, ch]
            bad = not (abs(v) <= gate)
            same = (not bad) and v == prev[ch]
            prev[ch] = v
            for j in range(2):
                if (bad if j == 0 else same):
                    run[j, ch] += 1
                else:
                    run[j, ch] = 0
                if i >= i_first and not found[j, ch] and run[j, ch] >= need[j]:
                    found[j, ch] = True
                    hits[m, 0] = i
                    hits[m, 1] = ch
                    hits[m, 2] = j
                    hits[m, 3] = run[j, ch]
                    m += 1
    return m


@njit(cache=True)
def drive_residuals(d, bad, dcum, row, k0, gap, n_ref, sd, off, x):  # pragma: no cover
    """Drive residuals of the samples k0.. (absolute) in buffer rows ``row``..: ``d`` (n, 4)
    their signals (missing ones, ``bad``, already held), ``dcum`` the buffer of running sums
    (sample k's row the sum of samples 0..k; written from ``row``, read back to the reference's
    start), ``off`` the absolute sample of buffer row 0.  ``x`` (n, 4) gets each signal minus
    its mean over the ``n_ref`` samples ending ``gap`` before (the signal itself where there
    are none), 0 where missing, over ``sd`` (4,)."""
    n, m = d.shape
    for i in range(n):
        for j in range(m):
            prev = dcum[row + i - 1, j] if k0 + i > 0 else 0.0
            dcum[row + i, j] = prev + d[i, j]
    for i in range(n):
        k = k0 + i
        r1 = max(k - gap + 1, 0)
        r0 = max(r1 - n_ref, 0)
        cnt = r1 - r0
        for j in range(m):
            if cnt > 0:
                c1 = dcum[r1 - 1 - off, j] if r1 > 0 else 0.0
                c0 = dcum[r0 - 1 - off, j] if r0 > 0 else 0.0
                ref = (c1 - c0) / cnt
            else:
                ref = d[i, j]
            v = 0.0 if bad[i, j] else d[i, j] - ref
            x[i, j] = v / sd[j]


@njit(cache=True)
def raw_streams(w, dx, e, ch):  # pragma: no cover - compiled
    """The raw streams of whitened innovations ``w`` (n, C) (NaN as 0) and, when ``dx`` has
    columns, drive residuals ``dx`` (n, 4): the normalised chi-square energy ``e`` (n,),
    (||w||^2 - C) / sqrt(2 C), and the squared channels ``ch`` (n, C [+ 4])."""
    n, c = w.shape
    nd = dx.shape[1]
    root = np.sqrt(2.0 * c)
    sq = np.empty(c)
    for i in range(n):
        for j in range(c):
            v = _nan_to_num(w[i, j])
            sq[j] = v * v
            ch[i, j] = sq[j]
        e[i] = (_pairwise_sum(sq, c) - c) / root
        for j in range(nd):
            ch[i, c + j] = dx[i, j] * dx[i, j]


@njit(cache=True)
def level_filter(e, ch, lim_e, lim_c, mu_e, mu_c, a, ye_prev, yc_prev, ye, yc
                 ):  # pragma: no cover - compiled
    """The slow levels' exponential average y_k = (1 - a) y_{k-1} + a x_k (as
    :func:`scipy.signal.lfilter` ``([a], [1, a - 1])`` runs it) of the streams clipped at their
    limits, less their nominal means: ``e`` (n,) into ``ye``, ``ch`` (n, S) into ``yc``,
    continued from the outputs before, ``ye_prev`` and ``yc_prev`` (S,)."""
    n, s = ch.shape
    om = 1 - a
    z = om * ye_prev
    for i in range(n):
        y = z + a * (_minimum(e[i], lim_e) - mu_e)
        ye[i] = y
        z = om * y
    for j in range(s):
        z = om * yc_prev[j]
        for i in range(n):
            y = z + a * (_minimum(ch[i, j], lim_c[j]) - mu_c[j])
            yc[i, j] = y
            z = om * y


@njit(cache=True)
def standardised(e, ch, lvl_e0, lvl_c0, ye, yc, mu_e, sd_e, mu_c, sd_c, c, mode, se, sc, scale
                 ):  # pragma: no cover - compiled
    """Standardised streams of rows i: ``se`` (n,) and ``sc`` (n, S) the raw streams ``e``,
    ``ch`` minus their slow level (``mode`` SCALED, LEVEL: the filter's output of the row before
    plus the mean, ``ye``/``yc`` rows i - 1, the first row's ``lvl_e0``/``lvl_c0``; NOMINAL:
    the nominal means) over the nominal sd (SCALED: times the level over the mean, clipped to
    0.25..4; ``scale`` (n, c) gets that factor of the c tension channels, else 1)."""
    n, s = ch.shape
    base_e = np.sqrt(2 * c)
    den_e = mu_e * base_e + c
    for i in range(n):
        if mode == NOMINAL:
            lvl_e = mu_e
        else:
            lvl_e = lvl_e0 if i == 0 else ye[i - 1] + mu_e
        if mode == SCALED:
            r_e = min(max((lvl_e * base_e + c) / den_e, 0.25), 4.0)
            se[i] = (e[i] - lvl_e) / (sd_e * r_e)
        else:
            se[i] = (e[i] - lvl_e) / sd_e
        for j in range(s):
            if mode == NOMINAL:
                lvl = mu_c[j]
            else:
                lvl = lvl_c0[j] if i == 0 else yc[i - 1, j] + mu_c[j]
            if mode == SCALED:
                r = min(max(lvl / max(mu_c[j], 1e-12), 0.25), 4.0)
                sc[i, j] = (ch[i, j] - lvl) / (sd_c[j] * r)
                if j < c:
                    scale[i, j] = r
            else:
                sc[i, j] = (ch[i, j] - lvl) / sd_c[j]
                if j < c:
                    scale[i, j] = 1.0


@njit(cache=True)
def cusum_scan(se, sc, i, i_end, drift_e, drift_c, wts, g, g_c, zeros, k0, record, rec_g,
               thr_e, thr_c, watch_e, watch_c, quiet, jam_fire, k_stop
               ):  # pragma: no cover - compiled
    """The CUSUMs over rows i..i_end - 1 of the standardised streams ``se`` (n,), ``sc``
    (n, S): g <- max(0, g + x - drift) (a NaN step leaves it), the channel statistic the
    largest of ``g_c`` (S,) times ``wts``.  State in place: ``g`` (1,) the energy CUSUM,
    ``g_c``, ``zeros`` (2,) the last samples at which each was 0; row i is sample k0 + i;
    ``record``: ``rec_g`` (n, 2) gets both statistics.

    With ``quiet`` the scan stops after the first row at which a test could decide: a CUSUM
    at its threshold (``thr_e``, ``thr_c``) and still watched, a jam test firing
    (``jam_fire`` (n,)), or the sample ``k_stop`` reached (a sensor health event due).
    Returns the rows done and whether it stopped so."""
    s = sc.shape[1]
    ge = g[0]
    for r in range(i, i_end):
        k = k0 + r
        step = se[r] - drift_e
        if not np.isnan(step):
            v = ge + step
            ge = v if v > 0.0 else 0.0
        gc = -np.inf
        for j in range(s):
            step = sc[r, j] - drift_c
            if not np.isnan(step):
                v = g_c[j] + step
                g_c[j] = v if (v > 0.0 or v != v) else 0.0
            gm = g_c[j] * wts[j]
            if gm > gc or gm != gm:
                gc = gm
        if ge <= 0:
            zeros[0] = k
        if gc <= 0:
            zeros[1] = k
        if record:
            rec_g[r, 0] = ge
            rec_g[r, 1] = gc
        if quiet and ((watch_e and ge >= thr_e) or (watch_c and gc >= thr_c) or jam_fire[r]
                      or k >= k_stop):
            g[0] = ge
            return r + 1, True
    g[0] = ge
    return i_end, False
