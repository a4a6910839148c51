"""Observer design for the chain ring (paper eqs 7-8): steady-state Kalman gain or pole placement.

The paper's continuous observer (eq 7) is

    Zbar' = (A - G H) Zbar + B U + G Y,        Ybar = Htilde Zbar                    (eqs 7, 8)

with G of shape 2n x q (the paper's text says q x n; a gain maps q innovations to 2n states).  We
run it where the data are, in discrete time at the sensor sample interval ``dt`` with the exact
zero-order-hold matrices (Ad, Bd) of :func:`chainwatch.discretise.zoh`, in *filter* form:

    r[k]      = y[k] - H z[k|k-1]                       innovation
    z[k|k]    = z[k|k-1] + L r[k]                       measurement update
    z[k+1|k]  = Ad z[k|k] + Bd u[k]                     time update

which is eq (7) discretised with the predictor gain G = Ad L:
z[k+1|k] = (Ad - G H) z[k|k-1] + Bd u[k] + G y[k].  The estimated tensions (eq 8, with Htilde
replaced by the tension map of all n contact points) are read from z[k|k].

Default gain: the steady-state Kalman gain of the discrete algebraic Riccati equation (DARE)

    P = Ad P Ad^T - Ad P H^T (H P H^T + R)^{-1} H P Ad^T + Q,   L = P H^T S^{-1},
    S = H P H^T + R (innovation covariance)

solved by a structured doubling algorithm (SDA, default) or ``scipy.linalg.solve_discrete_are``,
both in internally scaled coordinates (stretches times k, velocities times sqrt(k m): every
scaled state is in newtons).  Noise model (:class:`NoiseModel`, all overridable):

* force noise of power spectral density ``force_psd_n2_s`` (N^2 s) on every element's velocity
  equation, held over each sample: Q_f = Gd (psd / dt) Gd^T with Gd the ZOH map of M^{-1};
* a random walk of the pretension mode (e proportional to 1/k, the conserved stretch sum):
  ``pretension_walk_n`` newtons of uniform tension per 1 ms step (scaled by sqrt(dt / 1 ms)).
  Without it that mode is marginally stable and unforced, and the DARE has no stabilising
  solution ("symplectic pencil has eigenvalues too close to the unit circle");
* measurement noise ``sensor_noise_n`` (N) on every tension sensor and ``speed_noise_rad_s``
  (rad/s) on the drive-speed measurements.

Pole placement (``method="place"``, ``scipy.signal.place_poles``) is offered for small models only
(at most :data:`MAX_PLACE_STATES` states): with q << 2n it is numerically ill-conditioned (gains
1e4-1e7 and noise amplification 1e5-1e9 at 292 states).  Use it on a lumped model from
:func:`chainwatch.reduction.lump`.

The observability check (:func:`observability`) is a modal PBH test by eigenvalue group; the
Krylov rank test is useless at this size (condition ~1e40).  A Kalman design needs it only when
its own closed loop does not settle the question: a stabilising gain proves the layout
detectable (:func:`closed_loop_detectable`), at no cost beyond the design.  Designs can be
cached on disk (``cache=``, :mod:`chainwatch.cache`).
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from chainwatch.discretise import zoh
from chainwatch.errors import (
    ConvergenceWarning,
    DataError,
    DesignError,
    NotDetectableError,
)
from chainwatch.model import ChainModel
from chainwatch.points import to_indices, to_points

if TYPE_CHECKING:
    from chainwatch.cache import DesignCache

__all__ = [
    "MAX_PLACE_STATES",
    "DesignInfo",
    "NoiseModel",
    "ObservabilityReport",
    "Observer",
    "WeakMode",
    "closed_loop_detectable",
    "design_observer",
    "measurement_matrix",
    "model_observability",
    "observability",
    "solve_dare",
]

#: Largest model (number of states) on which :func:`design_observer` attempts pole placement.
MAX_PLACE_STATES = 60
#: Largest model (number of states) whose design runs its dense linear algebra on one BLAS
#: thread: at this size threads gain little, and on a loaded machine they cost up to 10x
#: (measured at 292 states on 2 shared cores: eig 1.18 s on two threads, 0.15 s on one).
SINGLE_THREAD_MAX_STATES = 1000
#: Version of the design code, part of every cache key: change it whenever a change of this
#: module can change a designed observer.
DESIGN_VERSION = "observer-design-2"


# --------------------------------------------------------------------------- noise model
@dataclass(frozen=True)
class NoiseModel:
    """Stated default noise intensities of the Kalman design (all SI, all overridable).

    Attributes
    ----------
    force_psd_n2_s : float
        Power spectral density (N^2 s) of a white force disturbance on every element.  A low
        value trusts the model; it did better under model mismatch in a sweep 3e3..3e5.
    pretension_walk_n : float
        Standard deviation (N) of the uniform-tension random walk per 1 ms; scaled by
        sqrt(dt / 1 ms) for other sample intervals.  Must be > 0 for the DARE to be solvable.
    sensor_noise_n : float
        Standard deviation (N) of each tension sensor's white noise.
    speed_noise_rad_s : float
        Standard deviation (rad/s) of each drive-speed measurement.
    """

    force_psd_n2_s: float = 3e3
    pretension_walk_n: float = 200.0
    sensor_noise_n: float = 500.0
    speed_noise_rad_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("force_psd_n2_s", "pretension_walk_n", "sensor_noise_n", "speed_noise_rad_s"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise DesignError(f"NoiseModel.{name}: must be finite and >= 0 (got {val})")
        for name in ("sensor_noise_n", "speed_noise_rad_s"):
            if not getattr(self, name) > 0:
                raise DesignError(f"NoiseModel.{name}: must be > 0 (R must be positive definite)")


# --------------------------------------------------------------------------- observability
@dataclass(frozen=True)
class WeakMode:
    """One eigenvalue group that the sensors see weakly (or not at all).

    ``eigenvalue`` is continuous-time (1/s); ``frequency_hz`` = |lambda| / 2 pi; ``damping_ratio``
    = -Re(lambda) / |lambda| (0 for lambda = 0).  ``mu`` is the smallest singular value of the
    normalised output map on the group's eigenspace; ``unobservable`` of the group's
    ``multiplicity`` dimensions are numerically invisible.
    """

    eigenvalue: complex
    frequency_hz: float
    damping_ratio: float
    multiplicity: int
    mu: float
    unobservable: int

    def __str__(self) -> str:
        return (
            f"lambda={self.eigenvalue.real:.4g}{self.eigenvalue.imag:+.4g}j 1/s "
            f"({self.frequency_hz:.4g} Hz, damping {self.damping_ratio:.3g}, mu={self.mu:.2e}, "
            f"x{self.multiplicity})"
        )


@dataclass(frozen=True)
class ObservabilityReport:
    """Result of the modal PBH test :func:`observability`.

    Attributes
    ----------
    eigenvalues : (N,) complex ndarray
        Continuous-time eigenvalues of A (1/s).
    group : (N,) int ndarray
        Eigenvalue-group label of each eigenvalue.
    mu : (n_groups,) ndarray
        Smallest singular value of the normalised H on each group's eigenspace (0 if the group
        has more dimensions than there are sensors).
    weak_modes : tuple of WeakMode
        Groups with mu < ``weak_tol`` (Im(lambda) >= 0 member of each conjugate pair), weakest
        first.
    observable_dim : int
        Number of states minus the numerically unobservable dimensions.
    n_states : int
    detectable : bool
        True if every unobservable dimension belongs to an asymptotically stable eigenvalue.
    undetectable_modes : tuple of WeakMode
        Unobservable groups with Re(lambda) >= -stability margin.
    min_mu : float
    """

    eigenvalues: np.ndarray
    group: np.ndarray
    mu: np.ndarray
    weak_modes: tuple[WeakMode, ...]
    observable_dim: int
    n_states: int
    detectable: bool
    undetectable_modes: tuple[WeakMode, ...]
    min_mu: float

    @property
    def observable(self) -> bool:
        """True if no dimension is numerically unobservable."""
        return self.observable_dim == self.n_states


def observability(
    a: np.ndarray | sp.spmatrix,
    h: np.ndarray | sp.spmatrix,
    *,
    weak_tol: float = 1e-3,
    zero_tol: float = 1e-8,
    group_rtol: float = 1e-7,
    stable_margin: float = 1e-9,
) -> ObservabilityReport:
    """Modal (PBH) observability and detectability test of a continuous pair (A, H).

    For every group of (numerically) equal eigenvalues lambda_g with orthonormal eigenspace
    basis W_g, ``mu_g = sigma_min(Hn W_g)``, Hn being H with each row scaled to unit norm.
    A mode is unobservable where the singular values vanish: the Popov-Belevitch-Hautus test
    rank[lambda I - A; H] < N restricted to eigenvectors.  Grouping matters: on a symmetric ring
    every elastic frequency is double, and one sensor always sits on a node of some
    combination of the pair.

    Parameters
    ----------
    a : (N, N) array or sparse
        Continuous-time system matrix, in a well-scaled state basis (eigenvectors are normalised
        to unit 2-norm in it).
    h : (q, N) array or sparse
        Output map.
    weak_tol : float
        Groups with mu below this are listed as weak.
    zero_tol : float
        Singular values below this (relative to the unit-norm rows) count as unobservable.
    group_rtol : float
        Eigenvalues closer than ``group_rtol * max|lambda|`` are grouped.
    stable_margin : float
        An unobservable group is undetectable if Re(lambda) >= -stable_margin * max|lambda|.

    Returns
    -------
    ObservabilityReport

    Notes
    -----
    Dense eigen-decomposition, O(N^3): about 0.3 s at N = 292.
    """
    a = a.toarray() if sp.issparse(a) else np.asarray(a, dtype=float)
    h = h.toarray() if sp.issparse(h) else np.atleast_2d(np.asarray(h, dtype=float))
    n = a.shape[0]
    if a.shape != (n, n):
        raise DataError(f"a: must be square, got shape {a.shape}")
    if h.ndim != 2 or h.shape[1] != n:
        raise DataError(f"h: must have {n} columns to match a, got shape {h.shape}")
    norms = np.linalg.norm(h, axis=1)
    if np.any(norms == 0):
        raise DataError("h: a sensor row is all zero (sees nothing)")
    hn = h / norms[:, None]
    lam, w = sla.eig(a)
    scale = max(float(np.abs(lam).max()), 1e-300)
    dist = np.abs(lam[:, None] - lam[None, :])
    _, group = connected_components(sp.csr_matrix(dist <= group_rtol * scale), directed=False)
    n_groups = int(group.max()) + 1
    mu = np.zeros(n_groups)
    unobs = np.zeros(n_groups, dtype=int)
    mult = np.zeros(n_groups, dtype=int)
    centre = np.zeros(n_groups, dtype=complex)
    for g in range(n_groups):
        idx = np.flatnonzero(group == g)
        mult[g] = idx.size
        centre[g] = lam[idx].mean()
        # orthonormal basis of the (possibly defective) eigenspace
        u, s, _ = sla.svd(w[:, idx], full_matrices=False)
        basis = u[:, s > 1e-10 * s[0]]
        sv = sla.svd(hn @ basis, compute_uv=False)
        d = basis.shape[1]
        sv_full = np.concatenate([sv, np.zeros(max(d - sv.size, 0))])
        mu[g] = float(sv_full.min())
        unobs[g] = int(np.sum(sv_full < zero_tol)) + (idx.size - d)

    def mode(g: int) -> WeakMode:
        lg = complex(centre[g])
        mag = abs(lg)
        return WeakMode(
            eigenvalue=lg,
            frequency_hz=mag / (2 * np.pi),
            damping_ratio=(-lg.real / mag) if mag > 0 else 0.0,
            multiplicity=int(mult[g]),
            mu=float(mu[g]),
            unobservable=int(unobs[g]),
        )

    upper = [g for g in range(n_groups) if centre[g].imag >= -1e-12 * scale]
    weak = sorted((mode(g) for g in upper if mu[g] < weak_tol), key=lambda m: m.mu)
    undet = tuple(
        mode(g)
        for g in upper
        if unobs[g] > 0 and centre[g].real >= -stable_margin * scale
    )
    return ObservabilityReport(
        eigenvalues=lam,
        group=group,
        mu=mu,
        weak_modes=tuple(weak),
        observable_dim=int(n - unobs.sum()),
        n_states=n,
        detectable=not undet,
        undetectable_modes=undet,
        min_mu=float(mu.min()),
    )


def _state_scale(model: ChainModel) -> np.ndarray:
    """Diagonal S with S z in newtons: stretches times k, velocities times sqrt(k m)."""
    k = model.stiffness_n_per_m.copy()
    kpos = k[k > 0]
    kref = float(kpos.mean()) if kpos.size else 1.0
    k[k <= 0] = kref
    return np.concatenate([k, np.sqrt(k * model.mass_kg)])


def measurement_matrix(
    model: ChainModel, points: Sequence[int], *, include_speeds: bool = False
) -> np.ndarray:
    """Dense H (q x 2n): tensions (N) at 1-based ``points``, then [omega_head, omega_tail] (rad/s).

    Raises
    ------
    PointError
        If a point is outside 1..n.
    DataError
        If ``points`` is empty (without speeds) or lists a point twice.
    """
    pts = list(points)
    if len(set(pts)) != len(pts):
        raise DataError(f"points: a contact point is listed twice ({pts})")
    if not pts and not include_speeds:
        raise DataError("points: at least one sensor is needed")
    rows = []
    if pts:
        to_indices(pts, model.n, what="sensor point")
        rows.append(model.tension_output(pts).toarray())
    if include_speeds:
        rows.append(model.speed_output().toarray())
    return np.vstack(rows)


def model_observability(
    model: ChainModel,
    points: Sequence[int],
    *,
    include_speeds: bool = False,
    weak_tol: float = 1e-3,
    zero_tol: float = 1e-8,
    measurement: np.ndarray | None = None,
) -> ObservabilityReport:
    """:func:`observability` of a :class:`ChainModel` with sensors at 1-based ``points``.

    The test runs in energy-scaled coordinates (stretches times sqrt(k), velocities times
    sqrt(m)), so a unit eigenvector carries unit mechanical energy (2 x 1 J).  ``measurement``
    (q x 2n) replaces the H built from ``points``.
    """
    h = (measurement_matrix(model, points, include_speeds=include_speeds)
         if measurement is None else np.asarray(measurement, dtype=float))
    k = model.stiffness_n_per_m
    k_safe = np.where(k > 0, k, float(k[k > 0].mean()) if np.any(k > 0) else 1.0)
    s = np.concatenate([np.sqrt(k_safe), np.sqrt(model.mass_kg)])  # energy coordinates
    a = model.A.toarray()
    a_s = (a * s[:, None]) / s[None, :]
    h_s = h / s[None, :]
    return observability(a_s, h_s, weak_tol=weak_tol, zero_tol=zero_tol)


# --------------------------------------------------------------------------- Riccati
def _dare_residual(a: np.ndarray, h: np.ndarray, q: np.ndarray, r: np.ndarray,
                   p: np.ndarray) -> float:
    """Relative Frobenius residual of the filter DARE at ``p``."""
    s = h @ p @ h.T + r
    aph = a @ p @ h.T
    rhs = a @ p @ a.T - aph @ sla.solve(s, aph.T, assume_a="pos") + q
    return float(np.linalg.norm(p - rhs) / max(np.linalg.norm(p), 1e-300))


def _sda(a: np.ndarray, g: np.ndarray, hq: np.ndarray, tol: float,
         max_iter: int) -> tuple[np.ndarray, int, str | None]:
    """Structured doubling for X = a^T X (I + g X)^{-1} a + hq (Chu, Fan & Lin 2005).

    A_{k+1} = A_k W^{-1} A_k,  G_{k+1} = G_k + A_k W^{-1} G_k A_k^T,
    H_{k+1} = H_k + A_k^T H_k W^{-1} A_k,  W = I + G_k H_k.  H_k -> X quadratically.
    Returns (X, doublings, None), or (last iterate, max_iter, a note) if it did not converge.
    """
    n = a.shape[0]
    eye = np.eye(n)
    ak, gk, hk = a.copy(), g.copy(), hq.copy()
    for it in range(1, max_iter + 1):
        lu = sla.lu_factor(eye + gk @ hk)
        wa = sla.lu_solve(lu, ak)
        wg = sla.lu_solve(lu, gk)
        h_new = hk + ak.T @ hk @ wa
        g_new = gk + ak @ wg @ ak.T
        ak = ak @ wa
        ak[np.abs(ak) < 1e-250] = 0.0  # A_k -> 0 as rho^(2^k): avoid subnormal arithmetic
        h_new = 0.5 * (h_new + h_new.T)
        gk = 0.5 * (g_new + g_new.T)
        if not np.all(np.isfinite(h_new)):
            raise DesignError(
                "solve_dare: SDA diverged (no stabilising solution; check detectability)"
            )
        change = np.linalg.norm(h_new - hk) / max(np.linalg.norm(h_new), 1e-300)
        hk = h_new
        if change < tol:
            return hk, it, None
    return hk, max_iter, (f"solve_dare: SDA did not converge in {max_iter} doublings (last "
                          f"change {change:.2e})")


def solve_dare(
    a: np.ndarray,
    h: np.ndarray,
    q: np.ndarray,
    r: np.ndarray,
    *,
    method: str = "sda",
    tol: float = 1e-14,
    max_iter: int = 60,
) -> tuple[np.ndarray, float, int]:
    """Prior covariance P of the filter DARE; returns ``(P, relative_residual, iterations)``.

    .. math::

        P = A P A^T - A P H^T (H P H^T + R)^{-1} H P A^T + Q

    Parameters
    ----------
    a : (N, N) ndarray
        Discrete state matrix.
    h : (q, N) ndarray
        Measurement matrix.
    q : (N, N) ndarray
        Process noise covariance per step (symmetric positive semi-definite).
    r : (q, q) ndarray
        Measurement noise covariance (symmetric positive definite).
    method : {"sda", "scipy"}
        Structured doubling (fast, small residual) or ``scipy.linalg.solve_discrete_are``.
    tol, max_iter : float, int
        SDA stopping rule on the relative change of P.

    Returns
    -------
    P : (N, N) ndarray
    residual : float
        ||P - Ric(P)||_F / ||P||_F.
    iterations : int
        Doublings (0 for scipy).

    Raises
    ------
    DesignError
        If the solver finds no finite stabilising solution.
    """
    p, resid, it, note = _solve_dare(a, h, q, r, method=method, tol=tol, max_iter=max_iter)
    if note is not None:
        warnings.warn(note, ConvergenceWarning, stacklevel=2)
    return p, resid, it


def _solve_dare(a: np.ndarray, h: np.ndarray, q: np.ndarray, r: np.ndarray, *, method: str,
                tol: float = 1e-14, max_iter: int = 60
                ) -> tuple[np.ndarray, float, int, str | None]:
    """:func:`solve_dare` returning its convergence note (or None) instead of warning."""
    note = None
    if method == "sda":
        rinv_h = sla.solve(r, h, assume_a="pos")
        g = h.T @ rinv_h
        p, it, note = _sda(a.T, 0.5 * (g + g.T), q, tol, max_iter)
    elif method == "scipy":
        try:
            p = sla.solve_discrete_are(a.T, h.T, q, r)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise DesignError(f"solve_dare: scipy failed ({exc}); check detectability") from None
        it = 0
    else:
        raise DesignError(f"method: must be 'sda' or 'scipy' (got {method!r})")
    p = 0.5 * (p + p.T)
    try:
        resid = _dare_residual(a, h, q, r, p)
    except np.linalg.LinAlgError:  # H P H^T + R singular: P is no covariance
        raise DesignError("solve_dare: the solution is not a covariance (H P H^T + R singular); "
                          "no stabilising solution, check detectability") from None
    return p, resid, it, note


# --------------------------------------------------------------------------- observer
@dataclass(eq=False)
class Observer:
    """A discrete steady-state observer in filter form (eq 7 discretised; see module docstring).

    Attributes
    ----------
    dt : float
        Sample interval (s).
    ad, bd : ndarray
        ZOH state (N x N) and input (N x m) matrices; inputs U = [T_h, T_t] (N m).
    h : (q, N) ndarray
        Measurement matrix; rows are sensors in ``sensor_names`` order.
    gain : (N, q) ndarray
        Filter gain L (z[k|k] = z[k|k-1] + L r[k]); the eq (7) gain is G = Ad L.
    covariance : (N, N) ndarray or None
        Steady prior covariance P (Kalman designs) used for missing-sensor updates.
    r : (q, q) ndarray
        Measurement noise covariance.
    output : (n_out, N) scipy.sparse CSR
        Map from z[k|k] to the estimated tensions (N) at ``output_points``.
    sensor_names : tuple of str
        ``"tension_<point>"`` and ``"omega_head"``, ``"omega_tail"``.
    output_points : tuple of int
        1-based contact points of the output columns.
    process_covariance : (N, N) ndarray or None
        Q per step of a Kalman design.
    """

    dt: float
    ad: np.ndarray
    bd: np.ndarray
    h: np.ndarray
    gain: np.ndarray
    covariance: np.ndarray | None
    r: np.ndarray
    output: sp.csr_matrix
    sensor_names: tuple[str, ...]
    output_points: tuple[int, ...]
    process_covariance: np.ndarray | None = None
    _subset_cache: dict[bytes, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def n_states(self) -> int:
        return int(self.ad.shape[0])

    @property
    def n_sensors(self) -> int:
        return int(self.h.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.bd.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.output.shape[0])

    @property
    def predictor_gain(self) -> np.ndarray:
        """G = Ad L, the gain of eq (7) in discrete time."""
        return self.ad @ self.gain

    def closed_loop(self) -> np.ndarray:
        """Ad - G H = Ad (I - L H), the error dynamics of the prior estimate."""
        return self.ad - self.predictor_gain @ self.h

    def subset_gain(self, available: np.ndarray) -> np.ndarray:
        """Filter gain (N x q) for the sensors flagged ``available``; missing columns are zero.

        Kalman designs: the optimal update of the steady prior for the subset,
        L_s = P H_s^T (H_s P H_s^T + R_ss)^{-1}.  Pole-placement designs (no covariance): the
        missing sensors' columns of L are dropped.  Gains are cached per mask.
        """
        mask = np.asarray(available, dtype=bool)
        if mask.shape != (self.n_sensors,):
            raise DataError(f"available: expected {self.n_sensors} flags, got shape {mask.shape}")
        key = mask.tobytes()
        cached = self._subset_cache.get(key)
        if cached is not None:
            return cached
        out = np.zeros_like(self.gain)
        if mask.all():
            out[:] = self.gain
        elif mask.any():
            if self.covariance is None:
                out[:, mask] = self.gain[:, mask]
            else:
                hs = self.h[mask]
                p = self.covariance
                s = hs @ p @ hs.T + self.r[np.ix_(mask, mask)]
                out[:, mask] = sla.solve(s, hs @ p, assume_a="pos").T
        self._subset_cache[key] = out
        return out


@dataclass(frozen=True)
class DesignInfo:
    """What :func:`design_observer` did and how good the result is.

    Attributes
    ----------
    method : str
        ``"kalman"`` or ``"place"``.
    gain : (N, q) ndarray
        Filter gain L; ``predictor_gain`` is the eq (7) gain G = Ad L.
    predictor_gain : (N, q) ndarray
    spectral_radius : float
        rho(Ad - G H) (< 1 for a converging observer).
    slowest_time_constant_s : float
        -dt / ln(rho).
    riccati_residual : float or None
        Relative DARE residual (Kalman designs).
    riccati_iterations : int
    riccati_seconds : float
        Time of the gain computation (of the original design, for a cached one).
    innovation_covariance : (q, q) ndarray or None
        S = H P H^T + R (Kalman designs).
    detectability : str
        How the layout was found detectable: ``"closed loop"`` (the stabilising Kalman design
        itself, :func:`closed_loop_detectable`), ``"pbh"`` (the modal test
        :func:`model_observability`: before a pole placement, or after a closed loop that did
        not settle it) or ``"unchecked"`` (``check=False``).
    cached : bool
        True if the design was read from a :class:`chainwatch.cache.DesignCache`.
    notes : tuple of str
        The design's convergence warnings (issued again when a cached design is read).
    observability : ObservabilityReport or None
        The modal PBH report of the layout: computed on first access if the design did not
        need it (None for a design made with ``check=False``).
    weak_modes : tuple of WeakMode
        ``observability.weak_modes`` (computed on first access, as ``observability``).
    """

    method: str
    gain: np.ndarray
    predictor_gain: np.ndarray
    spectral_radius: float
    slowest_time_constant_s: float
    riccati_residual: float | None
    riccati_iterations: int
    riccati_seconds: float
    innovation_covariance: np.ndarray | None
    detectability: str = "unchecked"
    cached: bool = False
    notes: tuple[str, ...] = ()
    report: ObservabilityReport | None = field(default=None, repr=False)
    report_fn: Callable[[], ObservabilityReport] | None = field(
        default=None, repr=False, compare=False)

    @property
    def observability(self) -> ObservabilityReport | None:
        if self.report is None and self.report_fn is not None:
            object.__setattr__(self, "report", self.report_fn())
        return self.report

    @property
    def weak_modes(self) -> tuple[WeakMode, ...]:
        rep = self.observability
        return rep.weak_modes if rep is not None else ()

    @property
    def report_computed(self) -> bool:
        """True if the modal report exists without computing it."""
        return self.report is not None


def _process_noise(model: ChainModel, ad_dt: float, noise: NoiseModel,
                   gd: np.ndarray) -> np.ndarray:
    n = model.n
    q = (noise.force_psd_n2_s / ad_dt) * (gd @ gd.T)
    k = model.stiffness_n_per_m
    p = np.concatenate([np.divide(1.0, k, out=np.zeros(n), where=k > 0), np.zeros(n)])
    sigma = noise.pretension_walk_n * np.sqrt(ad_dt / 1e-3)
    q += sigma**2 * np.outer(p, p)
    return 0.5 * (q + q.T)


def closed_loop_detectable(spectral_radius: float, dt: float, rate_bound_per_s: float, *,
                           stable_margin: float = 1e-9) -> bool:
    """Detectability of (A, H) proven by a stabilising discrete observer of the pair.

    A mode the sensors cannot see (A v = lambda v, H v = 0) keeps its eigenvalue in every
    observer's error dynamics, (Ad - G H) v = Ad v = exp(lambda dt) v, whatever the gain G.
    The modal test :func:`observability` calls such a mode undetectable if
    Re(lambda) >= -``stable_margin`` max|lambda|; its closed-loop eigenvalue then has modulus
    >= exp(-stable_margin rate_bound dt) for any ``rate_bound_per_s`` >= max|lambda| (a matrix
    norm of A).  So an observer whose spectral radius is below that bound proves the layout
    detectable in the PBH test's sense, at no cost beyond the design.  False means
    inconclusive: run :func:`model_observability` for the verdict and the modes.

    Parameters
    ----------
    spectral_radius : float
        rho(Ad - G H) of a designed observer.
    dt : float
        Sample interval (s).
    rate_bound_per_s : float
        An upper bound of max|lambda(A)| (1/s), e.g. ``||A||_inf``.
    stable_margin : float
        As in :func:`observability`.
    """
    if not (np.isfinite(spectral_radius) and spectral_radius >= 0):
        return False
    return bool(spectral_radius < np.exp(-stable_margin * rate_bound_per_s * dt))


def _rate_bound(model: ChainModel) -> float:
    """||A||_inf (1/s), an upper bound of the magnitude of every eigenvalue of A."""
    return float(abs(model.A).sum(axis=1).max())


@contextlib.contextmanager
def _blas_threads(n_states: int) -> Iterator[None]:
    """One BLAS thread for designs of at most :data:`SINGLE_THREAD_MAX_STATES` states."""
    if n_states > SINGLE_THREAD_MAX_STATES:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _refuse(report: ObservabilityReport, pts: list[int]) -> None:
    if not report.detectable:
        modes = "; ".join(str(m) for m in report.undetectable_modes[:5])
        raise NotDetectableError(
            f"points {pts}: the layout leaves {len(report.undetectable_modes)} mode(s) "
            f"unobservable and not asymptotically stable: {modes}. Move or add sensors, or "
            "measure the drive speeds (include_speeds=True)"
        )


def design_observer(
    model: ChainModel,
    dt: float,
    points: Sequence[int],
    *,
    include_speeds: bool = False,
    method: str = "kalman",
    noise: NoiseModel | None = None,
    process_covariance: np.ndarray | None = None,
    measurement_covariance: np.ndarray | None = None,
    riccati: str = "sda",
    poles: Sequence[complex] | None = None,
    pole_shift_per_s: float = 20.0,
    check: bool = True,
    output: sp.spmatrix | None = None,
    output_points: Sequence[int] | None = None,
    measurement: np.ndarray | None = None,
    sensor_names: Sequence[str] | None = None,
    cache: DesignCache | None = None,
) -> tuple[Observer, DesignInfo]:
    """Design a discrete observer (eqs 7-8) for ``model`` at sample interval ``dt``.

    Parameters
    ----------
    model : ChainModel
        Linear ring (eqs 1-6) in [e; v] coordinates.
    dt : float
        Sample interval (s), e.g. 1e-3 for 1 kHz sensors.  Exact ZOH at any dt.
    points : sequence of int
        1-based contact points carrying tension sensors.
    include_speeds : bool
        Also measure [omega_head, omega_tail] (rad/s), after the tensions.
    method : {"kalman", "place"}
        Steady-state Kalman gain (default) or pole placement (small models only).
    noise : NoiseModel, optional
        Default :class:`NoiseModel` ().
    process_covariance, measurement_covariance : ndarray, optional
        Q (N x N, per step) and R (q x q) overriding ``noise``.
    riccati : {"sda", "scipy"}
        DARE solver (see :func:`solve_dare`).
    poles : sequence of complex, optional
        Discrete observer poles for ``method="place"``; default exp((lambda_i - shift) dt) for the
        continuous eigenvalues lambda_i of A, shift = ``pole_shift_per_s`` (1/s).
    check : bool
        Refuse an undetectable layout.  A Kalman design is its own test: a stabilising gain
        proves the layout detectable (:func:`closed_loop_detectable`); only if the Riccati
        solve fails or its closed loop is not clearly stable is the dense modal test
        :func:`model_observability` run, to refuse the layout naming the modes (or, if it
        finds the layout detectable, to go on).  Pole placement runs the modal test first.
    output, output_points : optional
        Output map from the state to tensions and its 1-based points (default: all n points of
        ``model``); used by the lumped observer of :mod:`chainwatch.reduction`.
    measurement, sensor_names : optional
        An explicit H (q x 2n) and its sensor names, replacing the one built from ``points``
        (used by the lumped observer).
    cache : chainwatch.cache.DesignCache, optional
        Read the design from this cache if it holds one for exactly these inputs (model
        matrices, dt, H, noise, options, design code and library versions), else design and
        store it.  A cached design is bit-identical to a fresh one; a refused layout is never
        stored.

    Returns
    -------
    observer : Observer
    info : DesignInfo

    Raises
    ------
    NotDetectableError
        If a mode the sensors cannot see is not asymptotically stable.
    DesignError
        If pole placement is asked for more than :data:`MAX_PLACE_STATES` states or fails, or
        the Riccati equation has no stabilising solution.

    Examples
    --------
    >>> from chainwatch.conveyor import load_conveyor
    >>> from chainwatch.model import ChainModel
    >>> model = ChainModel.from_conveyor(load_conveyor("field_300m"))
    >>> obs, info = design_observer(model, 1e-3, [12, 37, 61, 85, 110, 134])
    >>> info.spectral_radius < 1
    True
    """
    if not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
        raise DataError(f"dt: sample interval must be a finite number > 0 (got {dt!r})")
    if method not in ("kalman", "place"):
        raise DesignError(f"method: must be 'kalman' or 'place' (got {method!r})")
    noise = noise if noise is not None else NoiseModel()
    pts = [int(p) for p in points]
    n_states = model.n_states
    if measurement is None:
        h = measurement_matrix(model, pts, include_speeds=include_speeds)
        names = tuple(f"tension_{p}" for p in pts) + (
            ("omega_head", "omega_tail") if include_speeds else ()
        )
    else:
        h = np.atleast_2d(np.asarray(measurement, dtype=float))
        if h.shape[1] != n_states or not np.all(np.isfinite(h)):
            raise DataError(f"measurement: expected finite (q, {n_states}), got {h.shape}")
        names = tuple(sensor_names) if sensor_names is not None else tuple(
            f"sensor_{j + 1}" for j in range(h.shape[0]))
        if len(names) != h.shape[0]:
            raise DataError("sensor_names: one name per measurement row is needed")
    nq = h.shape[0]
    if method == "place" and n_states > MAX_PLACE_STATES:
        raise DesignError(
            f"method='place': {n_states} states > {MAX_PLACE_STATES}. Pole placement with "
            f"q = {nq} sensors is ill-conditioned at this size (gains 1e4-1e7, noise amplified "
            "1e5-1e9 times at 292 states); use method='kalman' (default), or lump the model "
            "first with chainwatch.reduction.lump(model, i0) to at most "
            f"{MAX_PLACE_STATES // 2} elements"
        )
    out = output if output is not None else model.tension_output(None)
    out = sp.csr_matrix(out)
    if out.shape[1] != n_states:
        raise DataError(f"output: must have {n_states} columns, got shape {out.shape}")
    opts = tuple(output_points) if output_points is not None else tuple(to_points(range(model.n)))
    if len(opts) != out.shape[0]:
        raise DataError("output_points: one point per output row is needed")

    def report_fn() -> ObservabilityReport:
        with _blas_threads(n_states):
            return model_observability(model, pts, include_speeds=include_speeds,
                                       measurement=h)

    key = None
    if cache is not None:
        key = cache.key("observer", _design_inputs(
            model, dt, h, names, include_speeds, method, noise, process_covariance,
            measurement_covariance, riccati, poles, pole_shift_per_s, check, out, opts))
        entry = cache.load("observer", key)
        if entry is not None:
            return _design_from_entry(entry, float(dt), h, names, out, opts, method, report_fn)

    with _blas_threads(n_states):
        obs, info = _design(model, float(dt), pts, h, names, nq, include_speeds, method, noise,
                            process_covariance, measurement_covariance, riccati, poles,
                            pole_shift_per_s, check, out, opts, report_fn)
    if cache is not None and key is not None:
        cache.store("observer", key, _design_entry(obs, info),
                    about={"n_states": n_states, "dt_s": float(dt), "sensors": list(names),
                           "method": method, "design": DESIGN_VERSION})
    return obs, info


def _design(model: ChainModel, dt: float, pts: list[int], h: np.ndarray,
            names: tuple[str, ...], nq: int, include_speeds: bool, method: str,
            noise: NoiseModel, process_covariance: np.ndarray | None,
            measurement_covariance: np.ndarray | None, riccati: str,
            poles: Sequence[complex] | None, pole_shift_per_s: float, check: bool,
            out: sp.csr_matrix, opts: tuple[int, ...],
            report_fn: Callable[[], ObservabilityReport]) -> tuple[Observer, DesignInfo]:
    """The design of :func:`design_observer` (arguments checked, no cache)."""
    n_states = model.n_states
    report = None
    detectability = "unchecked"
    if check and method == "place":
        report = report_fn()
        _refuse(report, pts)
        detectability = "pbh"

    # ZOH of [B, M^-1 (force on each element)]: one expm
    n = model.n
    minv = sp.vstack([sp.csr_matrix((n, n)), sp.diags(1.0 / model.mass_kg)]).tocsr()
    ad, bdg = zoh(model.A, sp.hstack([model.B, minv]).tocsr(), dt)
    bd, gd = bdg[:, :2], bdg[:, 2:]

    if measurement_covariance is not None:
        r = np.asarray(measurement_covariance, dtype=float)
        if r.shape != (nq, nq):
            raise DataError(f"measurement_covariance: expected shape ({nq}, {nq}), got {r.shape}")
    else:
        var = np.full(nq, noise.sensor_noise_n**2)
        if include_speeds:
            var[-2:] = noise.speed_noise_rad_s**2
        r = np.diag(var)

    t0 = time.perf_counter()
    p = None
    q = None
    s_cov = None
    resid = None
    iters = 0
    notes: list[str] = []
    if method == "kalman":
        if process_covariance is not None:
            q = np.asarray(process_covariance, dtype=float)
            if q.shape != (n_states, n_states):
                raise DataError(
                    f"process_covariance: expected shape ({n_states}, {n_states}), got {q.shape}"
                )
        else:
            q = _process_noise(model, dt, noise, gd)
        sc = _state_scale(model)
        a_s = ad * sc[:, None] / sc[None, :]
        h_s = h / sc[None, :]
        q_s = q * sc[:, None] * sc[None, :]
        try:
            # a solve that did not converge is judged below with the layout's detectability
            p_s, resid, iters, note = _solve_dare(a_s, h_s, q_s, r, method=riccati)
            p = p_s / sc[:, None] / sc[None, :]
            p = 0.5 * (p + p.T)
            s_cov = h @ p @ h.T + r
            gain = sla.solve(s_cov, h @ p, assume_a="pos").T
        except (DesignError, np.linalg.LinAlgError) as exc:
            if check:  # an undetectable layout is the likely cause: say which modes
                report = report_fn()
                _refuse(report, pts)
            if isinstance(exc, DesignError):
                raise
            raise DesignError(f"design_observer: the Riccati solution gives no gain ({exc}); "
                              "check detectability") from None
        if note is not None:
            notes.append(note)
    else:
        import scipy.signal as ss

        if poles is None:
            lam = np.linalg.eigvals(model.A.toarray())
            poles_d = np.exp((lam - pole_shift_per_s) * dt)
        else:
            poles_d = np.asarray(poles, dtype=complex)
            if poles_d.shape != (n_states,):
                raise DataError(f"poles: expected {n_states} poles, got shape {poles_d.shape}")
        poles_d = _clean_conjugates(poles_d)
        try:
            with warnings.catch_warnings():
                # YT warns when its conditioning objective stops improving; the poles are
                # still placed, which is checked below.
                warnings.simplefilter("ignore", UserWarning)
                res = ss.place_poles(ad.T, (h @ ad).T, poles_d, method="YT", maxiter=50)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise DesignError(
                f"method='place': scipy.signal.place_poles failed ({exc}); use method='kalman'"
            ) from None
        placed = np.linalg.eigvals(ad - ad @ np.asarray(res.gain_matrix).T @ h)
        want = np.sort_complex(poles_d)
        got = np.sort_complex(placed)
        err = float(np.max(np.abs(want - got)))
        if not err <= 1e-6:
            raise DesignError(
                f"method='place': poles placed only to within {err:.2e} (ill-conditioned with "
                f"q = {nq} sensors for {n_states} states); use method='kalman'"
            )
        gain = np.asarray(res.gain_matrix).T
    secs = time.perf_counter() - t0

    obs = Observer(
        dt=dt, ad=ad, bd=bd, h=h, gain=gain, covariance=p, r=r, output=out,
        sensor_names=names, output_points=opts, process_covariance=q,
    )
    rho = float(np.abs(np.linalg.eigvals(obs.closed_loop())).max())
    if check and method == "kalman":
        if closed_loop_detectable(rho, dt, _rate_bound(model)):
            detectability = "closed loop"
        else:
            report = report_fn()
            _refuse(report, pts)
            detectability = "pbh"
    for note in notes:
        warnings.warn(note, ConvergenceWarning, stacklevel=3)
    tau = float(-dt / np.log(rho)) if 0 < rho < 1 else float("inf")
    if rho >= 1:
        notes.append(f"design_observer: spectral radius {rho:.6f} >= 1; the observer diverges")
        warnings.warn(notes[-1], ConvergenceWarning, stacklevel=3)
    info = DesignInfo(
        method=method,
        gain=gain,
        predictor_gain=obs.predictor_gain,
        spectral_radius=rho,
        slowest_time_constant_s=tau,
        riccati_residual=resid,
        riccati_iterations=iters,
        riccati_seconds=secs,
        innovation_covariance=s_cov,
        detectability=detectability,
        report=report,
        report_fn=report_fn if check else None,
        notes=tuple(notes),
    )
    return obs, info


def _design_inputs(model: ChainModel, dt: float, h: np.ndarray, names: tuple[str, ...],
                   include_speeds: bool, method: str, noise: NoiseModel,
                   process_covariance: np.ndarray | None,
                   measurement_covariance: np.ndarray | None, riccati: str,
                   poles: Sequence[complex] | None, pole_shift_per_s: float, check: bool,
                   out: sp.csr_matrix, opts: tuple[int, ...]) -> dict:
    """Everything a design depends on, for its cache key."""
    import scipy

    return {
        "design": DESIGN_VERSION,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "model": (model.mass_kg, model.stiffness_n_per_m, model.damping_n_s_per_m,
                  model.resistance_n_s_per_m, float(model.radius_head_m),
                  float(model.radius_tail_m)),
        "dt_s": float(dt),
        "h": h,
        "sensor_names": names,
        "include_speeds": bool(include_speeds),
        "method": method,
        "noise": noise,
        "process_covariance": (None if process_covariance is None
                               else np.asarray(process_covariance, dtype=float)),
        "measurement_covariance": (None if measurement_covariance is None
                                   else np.asarray(measurement_covariance, dtype=float)),
        "riccati": riccati,
        "poles": None if poles is None else np.asarray(poles, dtype=complex),
        "pole_shift_per_s": float(pole_shift_per_s),
        "check": bool(check),
        "output": out,
        "output_points": opts,
    }


_OPTIONAL = ("covariance", "process_covariance", "innovation_covariance")


def _design_entry(obs: Observer, info: DesignInfo) -> dict[str, np.ndarray]:
    """The arrays of a design for :meth:`chainwatch.cache.DesignCache.store`."""
    arrays = {
        "ad": obs.ad, "bd": obs.bd, "gain": obs.gain, "r": obs.r,
        "predictor_gain": info.predictor_gain,
        "scalars": np.array([info.spectral_radius, info.slowest_time_constant_s,
                             np.nan if info.riccati_residual is None else info.riccati_residual,
                             float(info.riccati_iterations), info.riccati_seconds]),
        "detectability": np.array(info.detectability),
        "notes": np.array(info.notes, dtype=str),
    }
    for name, val in (("covariance", obs.covariance),
                      ("process_covariance", obs.process_covariance),
                      ("innovation_covariance", info.innovation_covariance)):
        if val is not None:
            arrays[name] = val
    return arrays


def _design_from_entry(entry: dict[str, np.ndarray], dt: float, h: np.ndarray,
                       names: tuple[str, ...], out: sp.csr_matrix, opts: tuple[int, ...],
                       method: str, report_fn: Callable[[], ObservabilityReport]
                       ) -> tuple[Observer, DesignInfo]:
    """Observer and info from a verified cache entry (H, output and names are part of the key
    and come from the caller)."""
    rho, tau, resid, iters, secs = (float(x) for x in entry["scalars"])
    detectability = str(entry["detectability"])
    opt = {name: entry.get(name) for name in _OPTIONAL}
    obs = Observer(dt=dt, ad=entry["ad"], bd=entry["bd"], h=h, gain=entry["gain"],
                   covariance=opt["covariance"], r=entry["r"], output=out, sensor_names=names,
                   output_points=opts, process_covariance=opt["process_covariance"])
    info = DesignInfo(
        method=method,
        gain=obs.gain,
        predictor_gain=entry["predictor_gain"],
        spectral_radius=rho,
        slowest_time_constant_s=tau,
        riccati_residual=None if np.isnan(resid) else resid,
        riccati_iterations=int(iters),
        riccati_seconds=secs,
        innovation_covariance=opt["innovation_covariance"],
        detectability=detectability,
        cached=True,
        notes=tuple(str(x) for x in entry["notes"]),
        report_fn=report_fn if detectability != "unchecked" else None,
    )
    for note in info.notes:
        warnings.warn(note, ConvergenceWarning, stacklevel=3)
    return obs, info


def _clean_conjugates(poles: np.ndarray) -> np.ndarray:
    """Make near-real poles exactly real and pair the rest as exact conjugates (place_poles)."""
    out = []
    cplx = []
    for p in poles:
        if abs(p.imag) <= 1e-12 * max(abs(p), 1e-300):
            out.append(complex(p.real, 0.0))
        elif p.imag > 0:
            cplx.append(p)
    for p in cplx:
        out.extend([p, np.conj(p)])
    if len(out) != poles.size:
        raise DataError("poles: complex poles must come in conjugate pairs")
    return np.array(out)
