"""Compiled inner loops of the steady-state observer (private; see :mod:`chainwatch.estimation`).

The discrete state matrix of the ring, Ad = expm(A dt), is dense in exact arithmetic but its
entries decay super-exponentially with the cyclic distance between elements (a wave travels a
bounded number of elements per sample).  Its four n x n blocks (ee, ev, ve, vv) are kept in
cyclic diagonal form ``block[i, (i + o0 + k) mod n]``, k = 0..w-1, and the product is taken with
wrap-padded copies xe, xv of the two halves of the state, so that no index wraps in a loop.

States are padded: element i's stretch at index i, its velocity at npad + i, npad = n rounded
up to 8 doubles (one cache line; the padding stays 0).  Two layouts of the same band:

* **single series**, ``band[run, k, b, l]`` (runs, w, 4, 8), 64-byte aligned: the coefficients
  of row 8 blk + l of each block of eight rows, one contiguous run per *distinct* block
  (:func:`share_blocks`, :func:`band_layouts`; a block within ``band_tol`` of an earlier one's
  coefficients is snapped to it and shares its run).  The measurement update writes z[k|k]
  straight into a wrap-padded work array ``xw``; everything runs on
  :data:`~chainwatch._simd.f64x8` vectors of eight rows, the band product in passes
  (``sched``) of consecutive blocks that load each coefficient vector once.
* **B series in lockstep**, ``rows[i, k, b]`` (n, w, 4), one contiguous block of coefficients
  per output row; the series are taken eight at a time, one ``<8 x double>`` vector per state
  of the eight, each coefficient broadcast once per sample for the eight.  A chunk costs the
  same with fewer than eight series, so :func:`chainwatch.estimation.estimate` runs a small
  remainder one series at a time.

Both evaluate every sum in the same order (Bd u, then diagonals k = 0..w-1, each adding
``(ee * xe + ev * xv)``; the gain's rank-one updates j = 0..q-1; the output entries in the
order of :func:`chainwatch.estimation.compiled_observer`'s rows), and no fastmath flag is set,
so LLVM may vectorise but not reassociate or contract: the lockstep kernel gives results
bit-identical to the single-series one, and both are deterministic.  H is CSR; the tension
output is ELL in the single-series step and CSR in the lockstep one (the extra ELL zeros add
exact zeros).  How the layouts were chosen and what each costs: ``docs/results.md``, "the
observer's compiled kernels".
"""

from __future__ import annotations

import numpy as np
from numba import njit

from chainwatch._simd import (
    VLANES,
    address,
    prefetchw,
    vadd,
    vbcast,
    vload,
    vmul,
    vsplat,
    vstore,
    vsub,
    vtstore,
    vzero,
)

__all__ = [
    "LANES", "aligned_zeros", "band_layouts", "build_band", "diagonal_bases", "ell", "pad_index",
    "pad_states", "padded_size", "run_batch", "run_gated", "run_multi", "share_blocks",
    "step_checked", "work_size", "xw_index",
]


def build_band(ad: np.ndarray, n: int, tol: float) -> tuple[np.ndarray, int, float]:
    """Cyclic-diagonal form of the 2 x 2 block matrix ``ad`` (2n x 2n).

    Keeps the smallest half-width b such that, in every block, the inf-norm of the dropped
    entries is <= ``tol`` times the block's inf-norm.  Returns ``(dia, o0, dropped)``: dia of
    shape (4, w, n) with ``dia[block, k, i] = block[i, (i + o0 + k) mod n]`` (blocks in the order
    ee, ev, ve, vv), first offset o0 (= -b, or 0 when the band covers the whole ring, w = n),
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


LANES = 8  # doubles per 64-byte cache line / AVX-512 register


def padded_size(n: int) -> int:
    """n rounded up to a whole number of cache lines of doubles (the kernels' row stride)."""
    return -(-n // LANES) * LANES


def aligned_zeros(shape: tuple[int, ...]) -> np.ndarray:
    """C-contiguous float64 zeros whose first element is 64-byte aligned."""
    count = int(np.prod(shape))
    buf = np.zeros(count + LANES)
    start = (-buf.ctypes.data % 64) // 8
    return buf[start:start + count].reshape(shape)


def pad_states(a: np.ndarray, n: int, axis: int = -1) -> np.ndarray:
    """Map the state axis (2n: e then v) of ``a`` to the padded layout (2 npad, zeros between)."""
    npad = padded_size(n)
    a = np.moveaxis(np.asarray(a, dtype=float), axis, -1)
    out = aligned_zeros((*a.shape[:-1], 2 * npad))
    out[..., :n] = a[..., :n]
    out[..., npad:npad + n] = a[..., n:]
    return np.moveaxis(out, -1, axis)


def ell(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR rows as ELL columns: ``(idx, val)`` of shape (K, rows), K the longest row.

    Entry p of row o is ``idx[p, o], val[p, o]`` in CSR order; short rows are padded with
    value 0 at their own first index (adding 0 * z leaves every finite sum unchanged).
    """
    counts = np.diff(indptr)
    rows = counts.shape[0]
    width = max(int(counts.max(initial=0)), 1)
    idx = np.zeros((width, rows), dtype=np.int64)
    val = np.zeros((width, rows))
    for o in range(rows):
        a, b = int(indptr[o]), int(indptr[o + 1])
        idx[: b - a, o] = indices[a:b]
        idx[b - a:, o] = indices[a] if b > a else 0
        val[: b - a, o] = data[a:b]
    return idx, val


def pad_index(idx: np.ndarray, n: int) -> np.ndarray:
    """State indices (0..2n-1) mapped to the padded layout."""
    idx = np.asarray(idx, dtype=np.int64)
    return np.where(idx >= n, idx + (padded_size(n) - n), idx)


def share_blocks(dia: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Snap equal blocks of eight rows of the band ``dia`` (4, w, n) to one representative.

    Along a uniform strand the cyclic-diagonal rows of Ad agree to expm's round-off.  Block
    ``blk`` (rows 8 blk .. 8 blk + 7, rows i >= n zero) takes the coefficients of an earlier
    representative block (the previous block's first, then the representatives in order) if,
    in each of the four Ad blocks b, every coefficient differs by at most ``tol`` times b's
    inf-norm (the entries' order of what the band truncation drops; ``tol = 0``: equal
    blocks only).  Returns ``(snapped, src, changed)``: ``snapped`` a copy of ``dia`` with
    those rows overwritten (both kernel layouts are built from it, so they use the same
    numbers), ``src`` (npad / 8,) the representative of each block (``src[blk] <= blk``), and
    ``changed`` the largest relative inf-norm of the change to an Ad block.
    """
    _, w, n = dia.shape
    npad = padded_size(n)
    full = np.zeros((4, w, npad))
    full[:, :, :n] = dia
    norms = np.abs(dia).sum(axis=1).max(axis=1)
    limit = tol * norms
    reps: list[int] = []
    src = np.empty(npad // LANES, dtype=np.int64)
    for blk in range(src.shape[0]):
        run = full[:, :, blk * LANES:(blk + 1) * LANES]
        found = blk
        for r in ([int(src[blk - 1])] if blk else []) + reps:
            diff = np.abs(run - full[:, :, r * LANES:(r + 1) * LANES]).max(axis=(1, 2))
            if np.all(diff <= limit):
                found = r
                break
        if found == blk:
            reps.append(blk)
        else:
            run[...] = full[:, :, found * LANES:(found + 1) * LANES]
        src[blk] = found
    snapped = np.ascontiguousarray(full[:, :, :n])
    change = np.abs(snapped - dia).sum(axis=1).max(axis=1)
    rel = np.divide(change, norms, out=np.zeros(4), where=norms > 0)
    return snapped, src, float(rel.max(initial=0.0))


def band_layouts(dia: np.ndarray, src: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The kernels' layouts of ``dia`` (4, w, n).

    Returns ``band`` (runs, w, 4, 8), ``band[run, k, b, l] = dia[b, k, 8 blk + l]`` for the
    representative blocks ``blk`` of ``src`` (:func:`share_blocks`; default every block its
    own), 64-byte aligned with zero rows i >= n (single-series kernel: one contiguous run of
    coefficients per distinct block of eight rows); ``sched`` (passes, 3), the single-series
    band product's passes ``(first block, blocks, run)``: up to four consecutive blocks of one
    run at a time (one coefficient load serves them all); and ``rows`` (n, w, 4), one
    contiguous block of coefficients per output row (B-series kernel).
    """
    _, w, n = dia.shape
    npad = padded_size(n)
    nb = npad // LANES
    src = np.arange(nb) if src is None else np.asarray(src, dtype=np.int64)
    full = np.zeros((4, w, npad))
    full[:, :, :n] = dia
    reps = np.unique(src)
    run_of = np.full(nb, -1, dtype=np.int64)
    run_of[reps] = np.arange(reps.size)
    band = aligned_zeros((reps.size, w, 4, LANES))
    band[...] = full.reshape(4, w, nb, LANES).transpose(2, 1, 0, 3)[reps]
    sched = []
    blk = 0
    while blk < nb:
        cnt = 1
        while cnt < 4 and blk + cnt < nb and src[blk + cnt] == src[blk]:
            cnt += 1
        cnt = 2 if cnt == 3 else cnt
        second = blk + 1
        if cnt == 1 and second < nb and w >= LANES and (
                second + 1 >= nb or src[second + 1] != src[second]):
            cnt = -2  # two blocks of different runs, sharing the state loads
        else:
            second = blk
        sched.append((blk, cnt, int(run_of[src[blk]]), int(run_of[src[second]])))
        blk += abs(cnt)
    rows = np.ascontiguousarray(dia.transpose(2, 1, 0))
    return band, np.asarray(sched, dtype=np.int64).reshape(-1, 4), rows


@njit(cache=True, inline="always")
def _wrap(j, n):  # pragma: no cover - compiled
    """j mod n for -n <= j < 2n, without an integer division."""
    if j < 0:
        return j + n
    if j >= n:
        return j - n
    return j


def work_size(npad: int, w: int) -> int:
    """Length of one half (stretches or velocities) of the single-series work array ``xw``."""
    return padded_size(npad + w + 1)


def xw_index(idx: np.ndarray, n: int, o0: int, nx: int) -> np.ndarray:
    """Padded state indices mapped to where z[k|k] lives in the work array ``xw``.

    Element i's stretch is at ``i - o0`` and its velocity at ``nx + i - o0``; positions below
    ``-o0`` and from ``n - o0`` on hold the cyclic ghost copies the band product reads.
    """
    npad = padded_size(n)
    idx = np.asarray(idx, dtype=np.int64)
    return np.where(idx >= npad, idx - npad + nx, idx) - o0


def diagonal_bases(idx: np.ndarray, val: np.ndarray, n: int, w: int, nx: int) -> np.ndarray:
    """Per ELL entry p (indices into ``xw``), ``b`` if row o can read ``xw[b + o]``, else -1.

    Such an entry is read with unit stride instead of gathered.  Position ``b + o`` may be the
    cyclic ghost copy of the element ``idx[p, o]`` names (positions P and P +- n of one half
    hold the same element), and a zero entry (ELL padding) may read any position.  The tension
    map of the ring has this form: the tension at point o reads element o's stretch and the
    velocities of elements o and o + 1 (o + 1 = n is the ghost copy of element 0).
    """
    rows = np.arange(idx.shape[1])
    out = np.full(idx.shape[0], -1, dtype=np.int64)
    if not rows.size:
        return out
    span = n + w - 1  # valid positions of one half
    for p in range(idx.shape[0]):
        d = idx[p] - rows
        base = int(np.median(d))
        pos = base + rows
        part = np.where(pos >= nx, nx, 0)
        local = pos - part
        same = np.isin(pos - idx[p], (0, n, -n)) & (np.where(idx[p] >= nx, nx, 0) == part)
        ok = (local >= 0) & (local < span) & (same | (val[p] == 0))
        if base >= 0 and np.all(ok):
            out[p] = base
    return out


@njit(cache=True, inline="always")
def _vcopy(xw, dst, src, cnt):  # pragma: no cover - compiled
    """xw[dst:dst + cnt] = xw[src:src + cnt] (disjoint ranges), eight at a time."""
    if cnt >= VLANES:
        for c in range(0, cnt - VLANES, VLANES):
            vstore(xw, dst + c, vload(xw, src + c))
        vstore(xw, dst + cnt - VLANES, vload(xw, src + cnt - VLANES))
    else:
        for c in range(cnt):
            xw[dst + c] = xw[src + c]


@njit(cache=True, error_model="numpy")
def _step(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, lt, e_idx, e_val, e_base, z, y, u,
          out_row, r, xw):  # pragma: no cover - compiled
    """One filter step: prior ``z`` (padded layout) updated in place, z[k|k] left in ``xw``.

    ``xw`` (2 nx) holds z[k|k] wrap-padded: stretches xe = xw[:nx], velocities xv = xw[nx:],
    element i at position i - o0, so that the band product reads ``xe[i + k]`` for output row
    i and diagonal k without a wrapped index.  Eight rows (one :data:`~chainwatch._simd.f64x8`)
    at a time throughout; the sums keep :func:`run_multi`'s order.
    """
    w = band.shape[1]
    nb = z.shape[0] // (2 * VLANES)
    npad = nb * VLANES
    nst = 2 * npad
    nx = xw.shape[0] // 2
    q = y.shape[0]
    half = -o0
    # innovation r = y - H z[k|k-1]
    for j in range(q):
        s = y[j]
        for p in range(h_ptr[j], h_ptr[j + 1]):
            s -= h_val[p] * z[h_idx[p]]
        r[j] = s
    # measurement update z[k|k] = z[k|k-1] + L r into xw at i - o0 (pad rows: 0), rank-one
    # updates j = 0..q-1 in order; two blocks of eight rows of both halves per pass
    nb2 = nb - nb % 2
    for bi in range(0, nb2, 2):
        i = bi * VLANES
        ae = vload(z, i)
        av = vload(z, npad + i)
        be = vload(z, i + VLANES)
        bv = vload(z, npad + i + VLANES)
        for j in range(q):
            rj = vsplat(r[j])
            lj = j * nst + i
            ae = vadd(ae, vmul(vload(lt, lj), rj))
            av = vadd(av, vmul(vload(lt, lj + npad), rj))
            be = vadd(be, vmul(vload(lt, lj + VLANES), rj))
            bv = vadd(bv, vmul(vload(lt, lj + npad + VLANES), rj))
        vstore(xw, half + i, ae)
        vstore(xw, nx + half + i, av)
        vstore(xw, half + i + VLANES, be)
        vstore(xw, nx + half + i + VLANES, bv)
    for bi in range(nb2, nb):
        i = bi * VLANES
        ae = vload(z, i)
        av = vload(z, npad + i)
        for j in range(q):
            rj = vsplat(r[j])
            lj = j * nst + i
            ae = vadd(ae, vmul(vload(lt, lj), rj))
            av = vadd(av, vmul(vload(lt, lj + npad), rj))
        vstore(xw, half + i, ae)
        vstore(xw, nx + half + i, av)
    # cyclic ghost copies: position p holds element (p + o0) mod n
    span = n + w - 1
    lo = min(half, span)
    hi = min(n + half, span)
    for part in range(2):
        base = part * nx
        _vcopy(xw, base, base + n, lo)
        _vcopy(xw, base + hi, base + hi - n, span - hi)
    # tensions from z[k|k] (ELL over xw)
    n_out = out_row.shape[0]
    k_ell = e_idx.shape[0]
    unit = n_out >= VLANES
    for p in range(k_ell):
        if e_base[p] < 0:
            unit = False
    if unit:  # every entry read with unit stride: eight outputs at a time (the last block
        # overlaps the one before; its outputs are recomputed identically)
        for ob in range(0, n_out, VLANES):
            o = min(ob, n_out - VLANES)
            acc = vzero()
            for p in range(k_ell):
                acc = vadd(acc, vmul(vload(e_val, p * n_out + o), vload(xw, e_base[p] + o)))
            vstore(out_row, o, acc)
    else:
        for o in range(n_out):
            out_row[o] = 0.0
        for p in range(k_ell):
            vp = e_val[p]
            ip = e_idx[p]
            for o in range(n_out):
                out_row[o] += vp[o] * xw[ip[o]]
    # time update z[k+1|k] = Bd u + Ad z[k|k]
    _band_product(band, sched, npad, nx, bdt, u, z, xw)


@njit(cache=True, inline="always")
def _bdu(bdt, nst, npad, i, u):  # pragma: no cover - compiled
    """(Bd u) of the eight rows from i of both halves, the sums' first term."""
    ae = vzero()
    av = vzero()
    for c in range(u.shape[0]):
        uc = vsplat(u[c])
        ae = vadd(ae, vmul(vload(bdt, c * nst + i), uc))
        av = vadd(av, vmul(vload(bdt, c * nst + npad + i), uc))
    return ae, av


@njit(cache=True, inline="always")
def _terms(ae, av, ee, ev, ve, vv, xa, xv):  # pragma: no cover - compiled
    """One diagonal's terms of two band sums: (ae + (ee xa + ev xv), av + (ve xa + vv xv))."""
    return (vadd(ae, vadd(vmul(ee, xa), vmul(ev, xv))),
            vadd(av, vadd(vmul(ve, xa), vmul(vv, xv))))


@njit(cache=True, inline="always")
def _diag(ae, av, band, rk, xa, xv):  # pragma: no cover - compiled
    """:func:`_terms` with the coefficients the four vectors of ``band`` from flat offset
    ``rk`` (ee, ev, ve, vv of one diagonal of a block)."""
    return _terms(ae, av, vload(band, rk), vload(band, rk + VLANES),
                  vload(band, rk + 2 * VLANES), vload(band, rk + 3 * VLANES), xa, xv)


@njit(cache=True, inline="always")
def _xterms(ae, av, c0, c1, c2, c3, xw, nx, j):  # pragma: no cover - compiled
    """:func:`_terms` of one diagonal's coefficients with the states of the block whose
    shifted rows start at ``j`` in ``xw`` (elongations at j, velocities at nx + j)."""
    return _terms(ae, av, c0, c1, c2, c3, vload(xw, j), vload(xw, nx + j))


@njit(cache=True, inline="always")
def _store(z, npad, i, ae, av):  # pragma: no cover - compiled
    """Write one block's two sums: rows i.. of both halves of ``z``."""
    vstore(z, i, ae)
    vstore(z, npad + i, av)


@njit(cache=True, inline="always")
def _band_product(band, sched, npad, nx, bdt, u, z, xw):  # pragma: no cover - compiled
    """z = Bd u + Ad xw over all padded rows, both halves, eight rows at a time.

    ``band[run, k, b]`` holds the eight rows' coefficients of diagonal k of block b, so a
    block of rows streams one contiguous run of coefficients; a pass ``sched[p]`` = (first
    block, count, run) takes ``count`` (1, 2 or 4) consecutive blocks that share the run, each
    coefficient loaded once for all of them.  Each row's sum (Bd u, then diagonals
    k = 0..w-1, each adding ``ee xe + ev xv``) stays in a register over all w.
    """
    w = band.shape[1]
    nst = 2 * npad
    for p in range(sched.shape[0]):
        i = sched[p, 0] * VLANES
        cnt = sched[p, 1]
        rb = sched[p, 2] * w * 4 * VLANES
        if cnt == 4:
            ae, av = _bdu(bdt, nst, npad, i, u)
            be, bv = _bdu(bdt, nst, npad, i + VLANES, u)
            ce, cv = _bdu(bdt, nst, npad, i + 2 * VLANES, u)
            de, dv = _bdu(bdt, nst, npad, i + 3 * VLANES, u)
            for k in range(w):
                rk = rb + k * 4 * VLANES
                c0 = vload(band, rk)
                c1 = vload(band, rk + VLANES)
                c2 = vload(band, rk + 2 * VLANES)
                c3 = vload(band, rk + 3 * VLANES)
                ae, av = _xterms(ae, av, c0, c1, c2, c3, xw, nx, i + k)
                be, bv = _xterms(be, bv, c0, c1, c2, c3, xw, nx, i + VLANES + k)
                ce, cv = _xterms(ce, cv, c0, c1, c2, c3, xw, nx, i + 2 * VLANES + k)
                de, dv = _xterms(de, dv, c0, c1, c2, c3, xw, nx, i + 3 * VLANES + k)
            _store(z, npad, i, ae, av)
            _store(z, npad, i + VLANES, be, bv)
            _store(z, npad, i + 2 * VLANES, ce, cv)
            _store(z, npad, i + 3 * VLANES, de, dv)
        elif cnt == 2:
            ae, av = _bdu(bdt, nst, npad, i, u)
            be, bv = _bdu(bdt, nst, npad, i + VLANES, u)
            for k in range(w):
                rk = rb + k * 4 * VLANES
                c0 = vload(band, rk)
                c1 = vload(band, rk + VLANES)
                c2 = vload(band, rk + 2 * VLANES)
                c3 = vload(band, rk + 3 * VLANES)
                ae, av = _xterms(ae, av, c0, c1, c2, c3, xw, nx, i + k)
                be, bv = _xterms(be, bv, c0, c1, c2, c3, xw, nx, i + VLANES + k)
            _store(z, npad, i, ae, av)
            _store(z, npad, i + VLANES, be, bv)
        elif cnt == -2:
            # block a diagonal k and block b = a + 1 diagonal k - 8 read the same states
            sb = sched[p, 3] * w * 4 * VLANES - 4 * VLANES * VLANES
            ae, av = _bdu(bdt, nst, npad, i, u)
            be, bv = _bdu(bdt, nst, npad, i + VLANES, u)
            for k in range(VLANES):
                rk = rb + k * 4 * VLANES
                xa = vload(xw, i + k)
                xv = vload(xw, nx + i + k)
                ae, av = _diag(ae, av, band, rk, xa, xv)
            for k in range(VLANES, w):
                rk = rb + k * 4 * VLANES
                sk = sb + k * 4 * VLANES
                xa = vload(xw, i + k)
                xv = vload(xw, nx + i + k)
                ae, av = _diag(ae, av, band, rk, xa, xv)
                be, bv = _diag(be, bv, band, sk, xa, xv)
            for k in range(w, w + VLANES):
                sk = sb + k * 4 * VLANES
                xa = vload(xw, i + k)
                xv = vload(xw, nx + i + k)
                be, bv = _diag(be, bv, band, sk, xa, xv)
            _store(z, npad, i, ae, av)
            _store(z, npad, i + VLANES, be, bv)
        else:
            ae, av = _bdu(bdt, nst, npad, i, u)
            for k in range(w):
                rk = rb + k * 4 * VLANES
                xa = vload(xw, i + k)
                xv = vload(xw, nx + i + k)
                ae, av = _diag(ae, av, band, rk, xa, xv)
            _store(z, npad, i, ae, av)


@njit(cache=True, inline="always")
def _innovation(h_ptr, h_idx, h_val, z, y, j):  # pragma: no cover - compiled
    """r_j = y_j - (H z)_j, summed as :func:`_step` sums it."""
    s = y[j]
    for p in range(h_ptr[j], h_ptr[j + 1]):
        s -= h_val[p] * z[h_idx[p]]
    return s


@njit(cache=True, inline="always")
def _refused(r, gate):  # pragma: no cover - compiled
    """Whether an innovation ``r`` (N) is not used: not finite, or of magnitude above ``gate``."""
    return not np.isfinite(r) or abs(r) > gate


@njit(cache=True)
def step_checked(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, lt, e_idx, e_val, e_base,
                 z, y, u, out_row, r, xw, gate):  # pragma: no cover - compiled
    """One step, after checking the sample.

    Returns 2 if ``u`` is not finite, 1 if a reading of ``y`` is refused: its innovation
    r_j = y_j - (H z)_j of the prior is not finite (y_j NaN or inf) or exceeds ``gate`` in
    magnitude (N; ``inf`` = no gate); the state is then untouched and ``r`` holds the
    innovations of every sensor (the caller steps again with the refused readings' gain
    columns zero).  Else 0, after the step.
    """
    for c in range(u.shape[0]):
        if not np.isfinite(u[c]):
            return 2
    refused = False
    for j in range(y.shape[0]):
        s = _innovation(h_ptr, h_idx, h_val, z, y, j)
        r[j] = s
        if _refused(s, gate):
            refused = True
    if refused:
        return 1
    _step(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, lt, e_idx, e_val, e_base, z, y, u,
          out_row, r, xw)
    return 0


_AHEAD = 16  # samples ahead of the step whose output rows run_batch prefetches


@njit(cache=True, inline="always")
def _keep_state(states, t, xw, n, half, nx):  # pragma: no cover - compiled
    """Copy the state after sample ``t`` out of the work vector into ``states[t]``."""
    for i in range(n):
        states[t, i] = xw[half + i]
        states[t, n + i] = xw[nx + half + i]


@njit(cache=True)
def run_batch(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, gains, gidx, e_idx, e_val,
              e_base, z, y, u, out, innov, states, xw):  # pragma: no cover - compiled
    """Run one series over T samples.

    ``z`` is the padded prior (2 npad), updated in place; ``y`` has NaNs replaced by 0 and
    ``gains[gidx[t]]`` (q x 2 npad, transposed padded gains) zero for them; ``states`` is
    (T, 2n) to store z[k|k] (unpadded), or (0, 0); ``xw`` the zeroed work array (2 nx).
    """
    nx = xw.shape[0] // 2
    half = -o0
    store = states.shape[0] > 0
    t_len = y.shape[0]
    n_out = out.shape[1]
    q = innov.shape[1]
    for t in range(t_len):
        # the output rows _AHEAD samples on, fetched for writing (they are streamed to memory)
        ta = t + _AHEAD
        if ta < t_len:
            base = ta * n_out
            for e in range(0, n_out, VLANES):
                prefetchw(out, base + e)
            prefetchw(out, base + n_out - 1)
            prefetchw(innov, ta * q)
            prefetchw(innov, ta * q + q - 1)
        _step(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, gains[gidx[t]], e_idx, e_val,
              e_base, z, y[t], u[t], out[t], innov[t], xw)
        if store:
            _keep_state(states, t, xw, n, half, nx)


@njit(cache=True)
def run_gated(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, gains, gidx, e_idx, e_val,
              e_base, z, y, present, u, out, innov, states, xw, t0, gate
              ):  # pragma: no cover - compiled
    """:func:`run_batch` from sample ``t0`` on, with the outlier gate checked first.

    ``present`` (T, q) flags the readings used so far (the others have y 0 and gain columns
    0).  Stops before the first sample at which a present reading is refused (its innovation
    not finite or above ``gate`` in magnitude, N, as in :func:`step_checked`): returns that
    sample, with ``z`` its prior (untouched) and ``innov`` of that sample holding every
    sensor's innovation; the caller marks the refused readings missing and calls again from
    there.  Returns T when the series is done.
    """
    nx = xw.shape[0] // 2
    half = -o0
    store = states.shape[0] > 0
    t_len = y.shape[0]
    q = innov.shape[1]
    for t in range(t0, t_len):
        refused = False
        for j in range(q):
            s = _innovation(h_ptr, h_idx, h_val, z, y[t], j)
            innov[t, j] = s
            if present[t, j] and _refused(s, gate):
                refused = True
        if refused:
            return t
        _step(band, sched, o0, n, bdt, h_ptr, h_idx, h_val, gains[gidx[t]], e_idx, e_val,
              e_base, z, y[t], u[t], out[t], innov[t], xw)
        if store:
            _keep_state(states, t, xw, n, half, nx)
    return t_len


_T_BLOCK = 32  # samples of y, u and gidx staged at a time per chunk of series


@njit(cache=True, error_model="numpy")
def run_multi(rows, o0, bdt, h_ptr, h_idx, h_val, gains, gidx, o_ptr, o_idx, o_val, z, y, u,
              out, innov, states):  # pragma: no cover - compiled
    """Run B independent series in lockstep over T samples (same sums as :func:`run_batch`).

    Parameters are those of :func:`run_batch` with a leading series axis on ``z`` (B, 2 npad),
    ``y`` (B, T, q), ``u`` (B, T, m), ``gidx`` (B, T), ``out``, ``innov`` and ``states``
    ((B, T, 2n) or (0, 0, 0)); ``gains`` is (G, 2 npad, q) (untransposed), ``rows`` the
    (n, w, 4) band layout and the output map is CSR.

    The series are taken eight at a time (one :data:`~chainwatch._simd.f64x8` vector per
    state, the last chunk padded with idle lanes), each chunk over all T samples.  Row i of
    the chunk's work arrays is ``[e_i of its 8 series | v_i of its 8 series]``: ``zc`` the
    prior, ``xw`` z[k|k] wrap-padded (element i at row i - o0, the cyclic ghost rows copied
    from it).  Every coefficient is loaded once per sample for the 8 series, and each output
    row's band sum is accumulated in registers over all w diagonals (no accumulator traffic).
    """
    n = rows.shape[0]
    w = rows.shape[1]
    npad = z.shape[1] // 2
    nst = 2 * npad
    nb = y.shape[0]
    t_len = y.shape[1]
    q = y.shape[2]
    m = u.shape[2]
    n_out = o_ptr.shape[0] - 1
    store = states.shape[0] > 0
    half = -o0
    span = n + w - 1  # rows of xw
    row = 2 * VLANES  # doubles per work-array row
    w4 = 4 * w
    # one 64-byte aligned buffer: xw, zc, y and u staged for a block of samples, then r and
    # the outputs of one sample
    tb = _T_BLOCK
    sx, sz, sy, su, sr = span * row, n * row, tb * q * VLANES, tb * m * VLANES, q * VLANES
    buf = np.zeros(sx + sz + sy + su + sr + n_out * VLANES + VLANES)
    a0 = ((-address(buf)) % 64) // 8
    xw = buf[a0:a0 + sx]
    zc = buf[a0 + sx:a0 + sx + sz]
    ys = buf[a0 + sx + sz:a0 + sx + sz + sy]
    us = buf[a0 + sx + sz + sy:a0 + sx + sz + sy + su]
    rs = buf[a0 + sx + sz + sy + su:a0 + sx + sz + sy + su + sr]
    ob = buf[a0 + sx + sz + sy + su + sr:a0 + sx + sz + sy + su + sr + n_out * VLANES]
    gb = np.zeros((tb, VLANES), dtype=np.int64)
    lo = min(half, span)
    hi = min(n + half, span)
    # offsets in zc (H, prior) and xw (output map, z[k|k]) of each CSR entry's state
    h_off = np.empty(h_idx.shape[0], dtype=np.int64)
    for p in range(h_idx.shape[0]):
        s = h_idx[p]
        h_off[p] = s * row if s < npad else (s - npad) * row + VLANES
    o_off = np.empty(o_idx.shape[0], dtype=np.int64)
    for p in range(o_idx.shape[0]):
        s = o_idx[p]
        o_off[p] = (s + half) * row if s < npad else (s - npad + half) * row + VLANES
    n2 = n - n % 2
    o8 = n_out - n_out % VLANES
    q8 = q - q % VLANES
    i8 = n - n % VLANES
    n_st = 2 * n
    for c0 in range(0, nb, VLANES):
        nl = min(VLANES, nb - c0)
        for i in range(sz):
            zc[i] = 0.0
        for i in range(sy):
            ys[i] = 0.0
        for i in range(su):
            us[i] = 0.0
        for lane in range(nl):
            for i in range(n):
                zc[i * row + lane] = z[c0 + lane, i]
                zc[i * row + VLANES + lane] = z[c0 + lane, npad + i]
        for t in range(t_len):
            tl = t % tb
            if tl == 0:  # stage the next block of samples, one series at a time
                for lane in range(nl):
                    b = c0 + lane
                    for tt in range(t, min(t + tb, t_len)):
                        r = tt - t
                        gb[r, lane] = gidx[b, tt]
                        for j in range(q):
                            ys[(r * q + j) * VLANES + lane] = y[b, tt, j]
                        for c in range(m):
                            us[(r * m + c) * VLANES + lane] = u[b, tt, c]
            yo = tl * q * VLANES
            uo = tl * m * VLANES
            g0 = gb[tl, 0]
            shared = True
            for lane in range(1, nl):
                if gb[tl, lane] != g0:
                    shared = False
            # innovation r = y - H z[k|k-1]
            for j in range(q):
                acc = vload(ys, yo + j * VLANES)
                for p in range(h_ptr[j], h_ptr[j + 1]):
                    acc = vsub(acc, vmul(vsplat(h_val[p]), vload(zc, h_off[p])))
                vstore(rs, j * VLANES, acc)
            base = (c0 * t_len + t) * q
            for j in range(0, q8, VLANES):
                vtstore(innov, base + j, t_len * q, rs, j * VLANES, VLANES, nl)
            for lane in range(nl):
                for j in range(q8, q):
                    innov[c0 + lane, t, j] = rs[j * VLANES + lane]
            # measurement update z[k|k] = z[k|k-1] + L r into xw, rank-one updates j = 0..q-1
            if shared:
                ge = g0 * nst * q
                for i in range(0, n2, 2):  # two elements per pass: four independent sums
                    ae = vload(zc, i * row)
                    av = vload(zc, i * row + VLANES)
                    be = vload(zc, i * row + row)
                    bv = vload(zc, i * row + row + VLANES)
                    le = ge + i * q
                    lv = ge + (npad + i) * q
                    for j in range(q):
                        rj = vload(rs, j * VLANES)
                        ae = vadd(ae, vmul(vbcast(gains, le + j), rj))
                        av = vadd(av, vmul(vbcast(gains, lv + j), rj))
                        be = vadd(be, vmul(vbcast(gains, le + q + j), rj))
                        bv = vadd(bv, vmul(vbcast(gains, lv + q + j), rj))
                    vstore(xw, (i + half) * row, ae)
                    vstore(xw, (i + half) * row + VLANES, av)
                    vstore(xw, (i + half) * row + row, be)
                    vstore(xw, (i + half) * row + row + VLANES, bv)
                for i in range(n2, n):
                    ae = vload(zc, i * row)
                    av = vload(zc, i * row + VLANES)
                    le = ge + i * q
                    lv = ge + (npad + i) * q
                    for j in range(q):
                        rj = vload(rs, j * VLANES)
                        ae = vadd(ae, vmul(vbcast(gains, le + j), rj))
                        av = vadd(av, vmul(vbcast(gains, lv + j), rj))
                    vstore(xw, (i + half) * row, ae)
                    vstore(xw, (i + half) * row + VLANES, av)
            else:  # series with different missing sensors at this sample: lane by lane
                for lane in range(VLANES):
                    g = gb[tl, lane] if lane < nl else g0
                    for part in range(2):
                        for i in range(n):
                            s = part * npad + i
                            v = zc[i * row + part * VLANES + lane]
                            for j in range(q):
                                v += gains[g, s, j] * rs[j * VLANES + lane]
                            xw[(i + half) * row + part * VLANES + lane] = v
            # cyclic ghost rows: row p holds element (p + o0) mod n
            for p in range(lo):
                vstore(xw, p * row, vload(xw, (p + n) * row))
                vstore(xw, p * row + VLANES, vload(xw, (p + n) * row + VLANES))
            for p in range(hi, span):
                vstore(xw, p * row, vload(xw, (p - n) * row))
                vstore(xw, p * row + VLANES, vload(xw, (p - n) * row + VLANES))
            # tensions from z[k|k]
            for o in range(n_out):
                acc = vzero()
                for p in range(o_ptr[o], o_ptr[o + 1]):
                    acc = vadd(acc, vmul(vsplat(o_val[p]), vload(xw, o_off[p])))
                vstore(ob, o * VLANES, acc)
            base = (c0 * t_len + t) * n_out
            for o in range(0, o8, VLANES):
                vtstore(out, base + o, t_len * n_out, ob, o * VLANES, VLANES, nl)
            for lane in range(nl):
                for o in range(o8, n_out):
                    out[c0 + lane, t, o] = ob[o * VLANES + lane]
            if store:
                base = (c0 * t_len + t) * n_st
                for i in range(0, i8, VLANES):
                    xi = (i + half) * row
                    vtstore(states, base + i, t_len * n_st, xw, xi, row, nl)
                    vtstore(states, base + n + i, t_len * n_st, xw, xi + VLANES, row, nl)
                for lane in range(nl):
                    for i in range(i8, n):
                        states[c0 + lane, t, i] = xw[(i + half) * row + lane]
                        states[c0 + lane, t, n + i] = xw[(i + half) * row + VLANES + lane]
            # time update z[k+1|k] = Bd u + Ad z[k|k]: diagonals k = 0..w-1 in registers
            for i in range(n):
                ae = vzero()
                av = vzero()
                for c in range(m):
                    uc = vload(us, uo + c * VLANES)
                    ae = vadd(ae, vmul(vbcast(bdt, c * nst + i), uc))
                    av = vadd(av, vmul(vbcast(bdt, c * nst + npad + i), uc))
                rb = i * w4
                xb = i * row
                for k in range(w):
                    xa = vload(xw, xb + k * row)
                    xv = vload(xw, xb + k * row + VLANES)
                    rk = rb + 4 * k
                    ae = vadd(ae, vadd(vmul(vbcast(rows, rk), xa),
                                       vmul(vbcast(rows, rk + 1), xv)))
                    av = vadd(av, vadd(vmul(vbcast(rows, rk + 2), xa),
                                       vmul(vbcast(rows, rk + 3), xv)))
                vstore(zc, i * row, ae)
                vstore(zc, i * row + VLANES, av)
        for lane in range(nl):
            for i in range(n):
                z[c0 + lane, i] = zc[i * row + lane]
                z[c0 + lane, npad + i] = zc[i * row + VLANES + lane]
