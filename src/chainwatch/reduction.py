"""Reduced observers: the paper's dimension-minimised (lumped) observer, and order reduction.

Dimension-minimised observer (the paper's TDEA, Table 1)
---------------------------------------------------------
:func:`lump` groups I0 consecutive elements of each strand into one element of a coarser ring:

* masses add, m'_g = sum m_j; resistances add, f'_g = sum f_j;
* the I0 links a..b leaving the group's elements a..b become one link in series:
  1/k'_g = sum 1/k_j and 1/c'_g = sum 1/c_j (a zero k or c makes the lumped one zero);
* the strands are lumped separately, so the tail drive (element 1) stays on lumped element 1 and
  the head drive (element n/2 + 1) on lumped element n'/2 + 1.  When I0 does not divide n/2,
  each strand gets ceil(n/2 / I0) groups of sizes differing by at most one (larger first).

The lumped link g stretches by the sum of its links' stretches, so its tension is the
compliance-weighted mean of T_a..T_b: it is attributed to the mid contact point
x_g = (a + b)/2 (1-based, fractional).  The full n-point distribution is reconstructed by linear
interpolation in the contact-point number along each strand separately (there is a drive force
jump at each sprocket), with linear extrapolation from the strand's two end nodes (constant if a
strand has a single group).  A steady running tension that is linear along each strand is
reconstructed exactly.

A sensor at contact point p is assigned to the lumped link containing it (``sensor_map="link"``,
the paper's construction) or, better, measured through the same interpolation row as the
reconstruction (``sensor_map="interpolate"``): the link mapping has a bias of
(p - x_g) x tension gradient per element in running.

Order reduction of an observer (or any LTI system)
--------------------------------------------------
:func:`balanced_truncation` (square-root method on scipy's Lyapunov solvers, continuous or
discrete; eigenvalues on or outside the stability boundary, e.g. the conserved pretension mode,
are split off by an ordered Schur form and a Sylvester equation and kept exactly) and
:func:`modal_truncation` (dominant modes by residue over distance to the stability boundary).
:func:`observer_system` writes a steady-state observer as the LTI map [u; y] -> tensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from chainwatch.errors import DataError, DesignError
from chainwatch.model import ChainModel
from chainwatch.observer import DesignInfo, Observer, design_observer
from chainwatch.points import to_index, to_indices, to_points

__all__ = [
    "LumpedModel",
    "ReducedSystem",
    "balanced_truncation",
    "design_lumped_observer",
    "lump",
    "modal_truncation",
    "observer_system",
    "simulate",
]


def _series(values: np.ndarray) -> float:
    if np.any(values <= 0):
        return 0.0
    return float(1.0 / np.sum(1.0 / values))


@dataclass(frozen=True)
class LumpedModel:
    """A ring of n' = 2 ceil(n/2 / I0) lumped elements and the maps to and from the full ring.

    Attributes
    ----------
    model : ChainModel
        The lumped ring (eqs 1-6 with lumped parameters).
    i0 : int
        Elements per group (the paper's I0).
    n_full : int
    groups : tuple of (int, int)
        0-based (first, last) full element of each lumped element, inclusive; the same numbers
        are the 0-based indices of its links.
    link_positions : (n',) ndarray
        1-based fractional contact point x_g each lumped tension is attributed to.
    full_mass_kg : (n,) ndarray
        Masses of the full ring (for :meth:`reduce_state`).
    """

    model: ChainModel
    i0: int
    n_full: int
    groups: tuple[tuple[int, int], ...]
    link_positions: np.ndarray
    full_mass_kg: np.ndarray

    @property
    def n(self) -> int:
        return self.model.n

    def group_of_point(self, point: int) -> int:
        """1-based lumped contact point whose link contains full contact ``point``."""
        j = to_index(point, self.n_full, what="sensor point")
        for g, (a, b) in enumerate(self.groups):
            if a <= j <= b:
                return g + 1
        raise AssertionError("groups cover the ring")  # pragma: no cover

    def reconstruction(self) -> sp.csr_matrix:
        """Sparse P (n x n'): full tensions = P @ lumped tensions (interpolation per strand)."""
        n, nr = self.n_full, self.n
        rows, cols, vals = [], [], []
        half_r = nr // 2
        for strand in range(2):
            gs = np.arange(strand * half_r, (strand + 1) * half_r)
            xs = self.link_positions[gs]
            lo, hi = strand * (n // 2), (strand + 1) * (n // 2)
            for j in range(lo, hi):
                p = j + 1.0
                if gs.size == 1:
                    rows.append(j)
                    cols.append(int(gs[0]))
                    vals.append(1.0)
                    continue
                s = int(np.clip(np.searchsorted(xs, p) - 1, 0, gs.size - 2))
                t = (p - xs[s]) / (xs[s + 1] - xs[s])
                rows += [j, j]
                cols += [int(gs[s]), int(gs[s + 1])]
                vals += [1.0 - t, t]
        return sp.csr_matrix((vals, (rows, cols)), shape=(n, nr))

    def reduce_state(self, z: np.ndarray) -> np.ndarray:
        """Lumped state of full state(s) ``z`` (..., 2n).

        Stretches are summed over each group, velocities mass-averaged.
        """
        z = np.asarray(z, dtype=float)
        n = self.n_full
        if z.shape[-1] != 2 * n:
            raise DataError(f"z: expected last axis {2 * n}, got shape {z.shape}")
        e, v = z[..., :n], z[..., n:]
        m = self.full_mass_kg
        es, vs = [], []
        for a, b in self.groups:
            es.append(e[..., a:b + 1].sum(axis=-1))
            w = m[a:b + 1]
            vs.append((v[..., a:b + 1] * w).sum(axis=-1) / w.sum())
        return np.concatenate([np.stack(es, axis=-1), np.stack(vs, axis=-1)], axis=-1)

    def full_tensions(self, z_lumped: np.ndarray) -> np.ndarray:
        """Reconstructed tensions (N) at all n contact points from lumped state(s) (..., 2n')."""
        t = self.model.tensions(z_lumped)
        flat = t.reshape(-1, self.n)
        full = np.asarray(self.reconstruction() @ flat.T).T
        return full.reshape(*t.shape[:-1], self.n_full)


def lump(model: ChainModel, i0: int) -> LumpedModel:
    """Lump I0 consecutive elements of each strand (the paper's dimension-minimised model).

    Parameters
    ----------
    model : ChainModel
        Full ring of n elements.
    i0 : int
        Elements per group, 1 <= I0 < n/2 (each strand keeps at least two lumped elements).

    Returns
    -------
    LumpedModel

    Raises
    ------
    DesignError
        If I0 is not an integer in 1..n/2 - 1.
    """
    n = model.n
    half = n // 2
    if isinstance(i0, bool) or not isinstance(i0, int | np.integer) or not 1 <= i0 < half:
        raise DesignError(
            f"i0: elements per group must be an integer with 1 <= I0 < n/2 = {half} "
            f"(got {i0!r})"
        )
    ng = math.ceil(half / int(i0))
    chunks = np.array_split(np.arange(half), ng)
    groups: list[tuple[int, int]] = []
    for offset in (0, half):
        groups += [(int(c[0]) + offset, int(c[-1]) + offset) for c in chunks]
    m, k, c, f = (model.mass_kg, model.stiffness_n_per_m, model.damping_n_s_per_m,
                  model.resistance_n_s_per_m)
    mass = np.array([m[a:b + 1].sum() for a, b in groups])
    stiff = np.array([_series(k[a:b + 1]) for a, b in groups])
    damp = np.array([_series(c[a:b + 1]) for a, b in groups])
    res = np.array([f[a:b + 1].sum() for a, b in groups])
    pos = np.array([(a + b) / 2 + 1.0 for a, b in groups])
    reduced = ChainModel(mass, stiff, damp, res, model.radius_head_m, model.radius_tail_m)
    return LumpedModel(reduced, int(i0), n, tuple(groups), pos, m.copy())


def design_lumped_observer(
    model: ChainModel,
    i0: int,
    dt: float,
    points: Sequence[int],
    *,
    include_speeds: bool = False,
    sensor_map: str = "link",
    **design_kwargs,
) -> tuple[Observer, DesignInfo, LumpedModel]:
    """The paper's dimension-minimised observer: design on :func:`lump` (model, I0).

    The returned observer's output gives the reconstructed tensions at all n full contact
    points, so :func:`chainwatch.estimation.estimate` returns (T, n) as for the full observer.

    Parameters
    ----------
    model, i0 : ChainModel, int
        Full ring and elements per group.
    dt : float
        Sample interval (s).
    points : sequence of int
        1-based *full-ring* sensor points.
    include_speeds : bool
        Also measure the drive speeds.
    sensor_map : {"link", "interpolate"}
        How a sensor sees the lumped state (see module docstring).
    **design_kwargs
        Passed to :func:`chainwatch.observer.design_observer` (noise, method, riccati, ...).

    Raises
    ------
    DesignError
        If two sensors fall in one lumped link with ``sensor_map="link"``.
    """
    lm = lump(model, i0)
    pts = [int(p) for p in points]
    to_indices(pts, model.n, what="sensor point")
    if len(set(pts)) != len(pts):
        raise DataError(f"points: a contact point is listed twice ({pts})")
    rec = lm.reconstruction()
    c_r = lm.model.tension_output(None)
    full_out = (rec @ c_r).tocsr()
    if sensor_map == "link":
        mapped = [lm.group_of_point(p) for p in pts]
        if len(set(mapped)) != len(mapped):
            raise DesignError(
                f"points: with I0 = {i0}, sensors {pts} share lumped links {mapped}; use fewer "
                "sensors, a smaller I0 or sensor_map='interpolate'"
            )
        h = lm.model.tension_output(mapped).toarray()
    elif sensor_map == "interpolate":
        h = full_out[to_indices(pts, model.n)].toarray()
    else:
        raise DesignError(f"sensor_map: must be 'link' or 'interpolate' (got {sensor_map!r})")
    names = [f"tension_{p}" for p in pts]
    if include_speeds:
        h = np.vstack([h, lm.model.speed_output().toarray()])
        names += ["omega_head", "omega_tail"]
    obs, info = design_observer(
        lm.model, dt, pts, include_speeds=include_speeds, output=full_out,
        output_points=to_points(range(model.n)), measurement=h, sensor_names=names,
        **design_kwargs,
    )
    return obs, info, lm


# --------------------------------------------------------------------------- LTI reduction
@dataclass(frozen=True)
class ReducedSystem:
    """A reduced LTI system x+ = A x + B w (or x' = ...), y = C x + D w, with its report.

    Attributes
    ----------
    a, b, c, d : ndarray
    dt : float or None
        Sample interval (s); None for continuous time.
    order, full_order : int
    kept_unstable : int
        Eigenvalues on/outside the stability boundary kept exactly (not reduced).
    hsv : ndarray or None
        Hankel singular values of the stable part (balanced truncation).
    error_bound : float or None
        2 * sum of the discarded HSVs: ||G - G_r||_inf <= error_bound.
    flops_per_sample : int
        2 (r^2 + r (m + p) + p m) for the dense reduced system.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float | None
    order: int
    full_order: int
    kept_unstable: int
    hsv: np.ndarray | None
    error_bound: float | None
    flops_per_sample: int


def _check_abcd(a, b, c, d):
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    nx = a.shape[0]
    if a.ndim != 2 or a.shape != (nx, nx):
        raise DataError(f"a: must be square, got shape {a.shape}")
    if b.ndim != 2 or b.shape[0] != nx:
        raise DataError(f"b: expected {nx} rows, got shape {b.shape}")
    if c.ndim != 2 or c.shape[1] != nx:
        raise DataError(f"c: expected {nx} columns, got shape {c.shape}")
    d = np.zeros((c.shape[0], b.shape[1])) if d is None else np.asarray(d, dtype=float)
    if d.shape != (c.shape[0], b.shape[1]):
        raise DataError(f"d: expected shape {(c.shape[0], b.shape[1])}, got {d.shape}")
    return a, b, c, d


def _flops(r: int, m: int, p: int) -> int:
    return 2 * (r * r + r * (m + p) + p * m)


def _split_stable(a, b, c, dt, margin):
    """Block-diagonalise into stable and (marginally) unstable parts."""
    if dt is None:
        def stable(re, im=0.0):
            return re < -margin
    else:
        def stable(re, im=0.0):
            return math.hypot(re, im) < 1.0 - margin
    t, u, ns = sla.schur(a, output="real", sort=stable)
    nx = a.shape[0]
    if ns == nx:
        return (a, b, c), (np.zeros((0, 0)), np.zeros((0, b.shape[1])), np.zeros((c.shape[0], 0)))
    t11, t12, t22 = t[:ns, :ns], t[:ns, ns:], t[ns:, ns:]
    x = sla.solve_sylvester(t11, -t22, -t12)
    bt = u.T @ b
    ct = c @ u
    bs = bt[:ns] - x @ bt[ns:]
    bu = bt[ns:]
    cs = ct[:, :ns]
    cu = ct[:, ns:] + cs @ x
    return (t11, bs, cs), (t22, bu, cu)


def _psd_factor(w: np.ndarray) -> np.ndarray:
    lam, v = sla.eigh(0.5 * (w + w.T))
    return v * np.sqrt(np.clip(lam, 0.0, None))


def balanced_truncation(
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray | None = None,
    *,
    order: int | None = None,
    tol: float | None = None,
    dt: float | None = None,
    margin: float = 1e-9,
) -> ReducedSystem:
    """Square-root balanced truncation, continuous (``dt=None``) or discrete time.

    Gramians from ``solve_continuous_lyapunov`` (A W + W A^T + B B^T = 0) or
    ``solve_discrete_lyapunov`` (W = A W A^T + B B^T); the Hankel singular values sigma_i are
    the singular values of L_o^T L_c.  Eigenvalues with Re >= -margin (continuous) or
    |lambda| >= 1 - margin (discrete), such as the conserved pretension mode, are split off
    (ordered real Schur form plus a Sylvester equation) and kept unreduced.

    Parameters
    ----------
    a, b, c, d : ndarray
        System matrices (d default zero).
    order : int, optional
        Order of the reduced *stable* part; or
    tol : float, optional
        Smallest order with 2 sum_{i > r} sigma_i <= tol.
    dt : float, optional
        Sample interval (s) for a discrete system.

    Returns
    -------
    ReducedSystem
        With ``error_bound`` = 2 sum of discarded sigma_i (the H-infinity error bound).
    """
    a, b, c, d = _check_abcd(a, b, c, d)
    if (order is None) == (tol is None):
        raise DataError("order, tol: give exactly one of them")
    (as_, bs, cs), (au, bu, cu) = _split_stable(a, b, c, dt, margin)
    ns = as_.shape[0]
    if dt is None:
        wc = sla.solve_continuous_lyapunov(as_, -bs @ bs.T)
        wo = sla.solve_continuous_lyapunov(as_.T, -cs.T @ cs)
    else:
        wc = sla.solve_discrete_lyapunov(as_, bs @ bs.T)
        wo = sla.solve_discrete_lyapunov(as_.T, cs.T @ cs)
    lc, lo = _psd_factor(wc), _psd_factor(wo)
    uu, hsv, vh = sla.svd(lo.T @ lc)
    if order is not None:
        if isinstance(order, bool) or not isinstance(order, int | np.integer) or not (
            0 <= order <= ns
        ):
            raise DataError(f"order: must be an integer in 0..{ns} (stable states), got {order!r}")
        r = int(order)
    else:
        if not tol >= 0:
            raise DataError(f"tol: must be >= 0 (got {tol})")
        tails = 2 * np.concatenate([np.cumsum(hsv[::-1])[::-1], [0.0]])
        r = int(np.flatnonzero(tails <= tol)[0])
    pos = hsv[:r] > 1e-300
    r = int(pos.sum())
    s = 1.0 / np.sqrt(hsv[:r])
    tr = lc @ vh[:r].T * s
    tl = lo @ uu[:, :r] * s
    ar = tl.T @ as_ @ tr
    br = tl.T @ bs
    cr = cs @ tr
    nu = au.shape[0]
    a_out = sla.block_diag(ar, au)
    b_out = np.vstack([br, bu])
    c_out = np.hstack([cr, cu])
    return ReducedSystem(
        a=a_out, b=b_out, c=c_out, d=d, dt=dt, order=r + nu, full_order=a.shape[0],
        kept_unstable=nu, hsv=hsv, error_bound=float(2 * hsv[r:].sum()),
        flops_per_sample=_flops(r + nu, b.shape[1], c.shape[0]),
    )


def modal_truncation(
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    d: np.ndarray | None = None,
    *,
    order: int,
    dt: float | None = None,
) -> ReducedSystem:
    """Keep the ``order`` most dominant modes (a complex pair counts 2, never split).

    Dominance of mode i: ||C v_i|| ||w_i^H B|| / dist_i (w_i^H the rows of V^{-1}), with
    dist_i = -Re(lambda_i)
    (continuous) or 1 - |lambda_i| (discrete); modes on or beyond the stability boundary are
    always kept.  The result is in real block-diagonal (modal) form; the order may exceed
    ``order`` by one to keep a pair whole.
    """
    a, b, c, d = _check_abcd(a, b, c, d)
    nx = a.shape[0]
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or not 1 <= order <= nx:
        raise DataError(f"order: must be an integer in 1..{nx}, got {order!r}")
    lam, vr = sla.eig(a)
    # left eigenvectors as the rows of V^{-1}: biorthogonal also within repeated eigenvalues
    # (LAPACK returns each complex pair adjacent, v_{i+1} = conj(v_i)).
    vinv = sla.inv(vr)
    dist = -lam.real if dt is None else 1.0 - np.abs(lam)
    res = np.linalg.norm(c @ vr, axis=0) * np.linalg.norm(vinv @ b, axis=1)
    dom = np.where(dist > 1e-12, res / np.maximum(dist, 1e-300), np.inf)
    chosen: list[int] = []
    size = 0
    for i in np.argsort(-dom, kind="stable"):
        if size >= order:
            break
        if lam[i].imag < 0:
            continue
        chosen.append(int(i))
        size += 1 if lam[i].imag == 0 else 2
    blocks_a, rows_b, cols_c = [], [], []
    for i in chosen:
        li, bi, ci = lam[i], vinv[i] @ b, c @ vr[:, i]
        if li.imag == 0:
            blocks_a.append(np.array([[li.real]]))
            rows_b.append(bi.real[None, :])
            cols_c.append(ci.real[:, None])
        else:
            blocks_a.append(np.array([[li.real, -li.imag], [li.imag, li.real]]))
            rows_b.append(np.vstack([bi.real, bi.imag]))
            cols_c.append(np.column_stack([2 * ci.real, -2 * ci.imag]))
    ar = sla.block_diag(*blocks_a)
    br = np.vstack(rows_b)
    cr = np.hstack(cols_c)
    r = ar.shape[0]
    return ReducedSystem(
        a=ar, b=br, c=cr, d=d, dt=dt, order=r, full_order=nx,
        kept_unstable=int(np.sum(dist[chosen] <= 1e-12)),
        hsv=None, error_bound=None, flops_per_sample=_flops(r, b.shape[1], c.shape[0]),
    )


def observer_system(observer: Observer) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The observer as a discrete LTI map from w = [u; y] to the estimated tensions.

    x = z[k|k-1]:  x+ = Ad (I - L H) x + [Bd, Ad L] w,   F = C_T (I - L H) x + [0, C_T L] w.
    Returns dense ``(a, b, c, d)`` (time step ``observer.dt``).
    """
    ad, lg, h = observer.ad, observer.gain, observer.h
    ct = observer.output.toarray()
    ilh = np.eye(observer.n_states) - lg @ h
    a = ad @ ilh
    b = np.hstack([observer.bd, ad @ lg])
    c = ct @ ilh
    d = np.hstack([np.zeros((ct.shape[0], observer.n_inputs)), ct @ lg])
    return a, b, c, d


def simulate(system: ReducedSystem, w: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
    """Outputs (T, p) of a discrete :class:`ReducedSystem` driven by w (T, m)."""
    if system.dt is None:
        raise DataError("system: simulate needs a discrete system (dt set)")
    w = np.asarray(w, dtype=float)
    if w.ndim != 2 or w.shape[1] != system.b.shape[1]:
        raise DataError(f"w: expected shape (T, {system.b.shape[1]}), got {w.shape}")
    x = np.zeros(system.order) if x0 is None else np.asarray(x0, dtype=float).copy()
    out = np.empty((w.shape[0], system.c.shape[0]))
    a, b, c, d = system.a, system.b, system.c, system.d
    for k in range(w.shape[0]):
        out[k] = c @ x + d @ w[k]
        x = a @ x + b @ w[k]
    return out
