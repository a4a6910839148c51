"""Compiled inner loops of the steady-state observer (private; see :mod:`chainwatch.estimation`).

The discrete state matrix of the ring, Ad = expm(A dt), is dense in exact arithmetic but its
entries decay super-exponentially with the cyclic distance between elements (a wave travels a
bounded number of elements per sample).  Each of its four n x n blocks (ee, ev, ve, vv) is stored
in cyclic diagonal form ``dia[block, k, i] = block[i, (i + o0 + k) mod n]``, k = 0..w-1, and the
product is taken with a wrap-padded copy of the block column of the state, so the innermost loop
runs contiguously over i (vectorised by LLVM; no fastmath, so the result is deterministic).  The
gain is applied as q rank-one updates (L is N x q, q << N); H and the tension output are CSR.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["build_band", "run_batch", "step_checked"]


def build_band(ad: np.ndarray, n: int, tol: float) -> tuple[np.ndarray, int, float]:
    """Cyclic-diagonal form of the 2 x 2 block matrix ``ad`` (2n x 2n).

    Keeps the smallest half-width b such that, in every block, the inf-norm of the dropped
    entries is <= ``tol`` times the block's inf-norm.  Returns ``(dia, o0, dropped)``: dia of
    shape (4, w, n), first offset o0 (= -b, or 0 when the band covers the whole ring, w = n),
    and the largest relative dropped inf-norm.
    """
    i = np.arange(n)
    dist = (i[None, :] - i[:, None]) % n
    dist = np.minimum(dist, n - dist)
    half = 0
    blocks = [ad[r * n:(r + 1) * n, c * n:(c + 1) * n] for r in range(2) for c in range(2)]
    for blk in blocks:
        absb = np.abs(blk)
        norm = absb.sum(axis=1).max()
        if norm == 0:
            continue
        # dropped(b) = max_i sum_{dist > b} |blk_ij|
        for b in range(n // 2 + 1):
            dropped = np.where(dist > b, absb, 0.0).sum(axis=1).max()
            if dropped <= tol * norm:
                break
        half = max(half, b)
    if 2 * half + 1 >= n:
        o0, w = 0, n
    else:
        o0, w = -half, 2 * half + 1
    dia = np.empty((4, w, n))
    worst = 0.0
    for bi, blk in enumerate(blocks):
        kept = np.zeros_like(blk)
        for k in range(w):
            cols = (i + o0 + k) % n
            dia[bi, k] = blk[i, cols]
            kept[i, cols] = blk[i, cols]
        norm = np.abs(blk).sum(axis=1).max()
        if norm > 0:
            worst = max(worst, float(np.abs(blk - kept).sum(axis=1).max() / norm))
    return dia, o0, worst


@njit(cache=True)
def _step(dia, o0, bd, h_ptr, h_idx, h_val, lt, o_ptr, o_idx, o_val, z, y, u,
          out_row, r, zpost, xpad):  # pragma: no cover - compiled
    n = dia.shape[2]
    w = dia.shape[1]
    nstate = 2 * n
    q = y.shape[0]
    m = u.shape[0]
    # innovation r = y - H z[k|k-1]
    for j in range(q):
        s = y[j]
        for p in range(h_ptr[j], h_ptr[j + 1]):
            s -= h_val[p] * z[h_idx[p]]
        r[j] = s
    # measurement update z[k|k] = z[k|k-1] + L r
    for i in range(nstate):
        zpost[i] = z[i]
    for j in range(q):
        rj = r[j]
        row = lt[j]
        for i in range(nstate):
            zpost[i] += row[i] * rj
    # tensions from z[k|k]
    for o in range(o_ptr.shape[0] - 1):
        s = 0.0
        for p in range(o_ptr[o], o_ptr[o + 1]):
            s += o_val[p] * zpost[o_idx[p]]
        out_row[o] = s
    # time update z[k+1|k] = Ad z[k|k] + Bd u
    for i in range(nstate):
        s = 0.0
        for c in range(m):
            s += bd[i, c] * u[c]
        z[i] = s
    for cb in range(2):
        base = cb * n
        for j in range(n + w - 1):
            xpad[j] = zpost[base + (j + o0) % n]
        for rb in range(2):
            d = dia[rb * 2 + cb]
            off = rb * n
            for k in range(w):
                dk = d[k]
                for i in range(n):
                    z[off + i] += dk[i] * xpad[i + k]


@njit(cache=True)
def step_checked(dia, o0, bd, h_ptr, h_idx, h_val, lt, o_ptr, o_idx, o_val, z, y, u,
                 out_row, r, zpost, xpad):  # pragma: no cover - compiled
    """One step; returns 1 if ``y`` holds a NaN, 2 if ``u`` is not finite (state untouched)."""
    for c in range(u.shape[0]):
        if not np.isfinite(u[c]):
            return 2
    for j in range(y.shape[0]):
        if np.isnan(y[j]):
            return 1
    _step(dia, o0, bd, h_ptr, h_idx, h_val, lt, o_ptr, o_idx, o_val, z, y, u,
          out_row, r, zpost, xpad)
    return 0


@njit(cache=True)
def run_batch(dia, o0, bd, h_ptr, h_idx, h_val, gains, gidx, o_ptr, o_idx, o_val, z, y, u,
              out, innov, states):  # pragma: no cover - compiled
    """Run over T samples; ``y`` has NaNs replaced by 0 and gains[gidx[t]] zero for them."""
    n = dia.shape[2]
    w = dia.shape[1]
    nstate = 2 * n
    zpost = np.empty(nstate)
    xpad = np.empty(n + w - 1)
    store = states.shape[0] > 0
    for t in range(y.shape[0]):
        _step(dia, o0, bd, h_ptr, h_idx, h_val, gains[gidx[t]], o_ptr, o_idx, o_val, z, y[t],
              u[t], out[t], innov[t], zpost, xpad)
        if store:
            for i in range(nstate):
                states[t, i] = zpost[i]
