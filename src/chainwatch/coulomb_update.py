"""The ``coulomb`` time update of the full observer: each element's own Coulomb friction and
tension-only links (``[estimator] time_update = "coulomb"``,
:class:`chainwatch.conveyor.Estimator`).

The linear model of eq (5) resists element j with f_j v_j, the Coulomb force F_j = f_j v0 of
the description linearised at the steady speed v0.  Below v0 (the start-up) that is too
little resistance, and while running it damps every elastic mode of the ring as a viscous
term would, which a Coulomb force (constant once the element moves) does not.  Its links also
push when compressed, where a chain goes slack.  This update keeps the observer's gain and
measurement update (:mod:`chainwatch.estimation`) and predicts instead with

    M v' = -D^T max(K e + C D v, 0) - F tanh(v / v_eps) - f (vbar - v_meas) + B_f U
    e'   = D v

element by element: F_j tanh(v_j / v_eps) is the smoothed Coulomb force at the element's own
speed (v_eps = ``friction_speed_m_s``), max(T_i, 0) a tension-only link, and the last term
holds the ring's mass-weighted mean speed vbar to the measured chain speed v_meas (its
linearisation is the linear model's own resistance to a uniform speed; without it a Coulomb
ring has no restoring force on its speed and drifts with any error of the friction level).
The elastic ring (eq 5 without F_res) steps with its exact zero-order hold; the friction and
slack forces, computed from z[k|k], are held over the step.

Reported tensions are max(T_i, 0) of z[k|k].  The gain is the linear design's (the
steady-state Kalman gain of eq 5): a steady gain for a time-varying nonlinear predictor, not
an extended Kalman filter.  Missing and gated readings are handled as in
:mod:`chainwatch.estimation` (subset gains of the same observer).  A plain numpy loop: one
dense matrix-vector product of 2n x (3n + 2) per sample, about 0.1 ms at n = 146 (the
compiled linear update takes 2 us).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chainwatch.discretise import zoh
from chainwatch.errors import DataError
from chainwatch.estimation import EstimationResult
from chainwatch.model import ChainModel
from chainwatch.observer import Observer

__all__ = ["CoulombUpdate", "estimate_coulomb"]


@dataclass(frozen=True)
class CoulombUpdate:
    """The nonlinear time update of one chain loop (see the module docstring).

    Attributes
    ----------
    step_matrix : (2n, 3n + 2) [Ad, Gf, Bd]: the ZOH state matrix of the elastic ring (eq 5
        without resistance), its map of element forces (N, held over the step) and of the
        inputs U = [T_h, T_t] (N m), so that z[k+1] = step_matrix @ [z; forces; U].
    stiffness_n_per_m, damping_n_s_per_m : (n,) k_i, c_i of link i: T_i = k_i e_i +
        c_i (v_{i+1} - v_i) (N), :meth:`tensions`.
    coulomb_n : (n,) F_j = f_j v0, element j's Coulomb force (N).
    resistance_n_s_per_m : (n,) f_j (N s/m), the weight of the speed hold.
    mass_share : (n,) m_j / sum(m): vbar = mass_share @ v.
    friction_speed_m_s : v_eps (m/s).
    """

    step_matrix: np.ndarray
    stiffness_n_per_m: np.ndarray
    damping_n_s_per_m: np.ndarray
    coulomb_n: np.ndarray
    resistance_n_s_per_m: np.ndarray
    mass_share: np.ndarray
    friction_speed_m_s: float

    @classmethod
    def from_model(cls, model: ChainModel, speed_m_s: float, dt: float,
                   friction_speed_m_s: float) -> CoulombUpdate:
        """The update of ``model`` (its f_j the Coulomb force at ``speed_m_s`` over that
        speed, as :meth:`chainwatch.conveyor.Conveyor.element_arrays` makes it) at step ``dt``."""
        if not (np.isfinite(speed_m_s) and speed_m_s > 0):
            raise DataError(f"speed_m_s: must be > 0 (got {speed_m_s})")
        if not (np.isfinite(friction_speed_m_s) and friction_speed_m_s > 0):
            raise DataError(f"friction_speed_m_s: must be > 0 (got {friction_speed_m_s})")
        n = model.n
        elastic = ChainModel(model.mass_kg, model.stiffness_n_per_m, model.damping_n_s_per_m,
                             np.zeros(n), model.radius_head_m, model.radius_tail_m)
        forces = np.vstack([np.zeros((n, n)), np.diag(1.0 / model.mass_kg)])
        ad, bg = zoh(elastic.A, np.hstack([forces, elastic.B.toarray()]), dt)
        f = model.resistance_n_s_per_m
        return cls(np.hstack([ad, bg]), model.stiffness_n_per_m.copy(),
                   model.damping_n_s_per_m.copy(), f * speed_m_s, f.copy(),
                   model.mass_kg / model.mass_kg.sum(), float(friction_speed_m_s))

    @property
    def n(self) -> int:
        """Number of elements."""
        return int(self.coulomb_n.size)

    def tensions(self, z: np.ndarray) -> np.ndarray:
        """(n,) linear link tensions T = K e + C D v (N) of state ``z`` (negative: slack)."""
        n = self.n
        v = z[n:]
        dv = np.empty(n)
        np.subtract(v[1:], v[:-1], out=dv[:-1])
        dv[-1] = v[0] - v[-1]
        return self.stiffness_n_per_m * z[:n] + self.damping_n_s_per_m * dv

    def forces(self, z: np.ndarray, speed_m_s: float,
               tensions: np.ndarray | None = None) -> np.ndarray:
        """(n,) element forces (N) of friction, speed hold and slack links at state ``z``, for
        a measured chain speed ``speed_m_s`` (m/s); ``tensions`` = :meth:`tensions` of ``z``
        if known."""
        n = self.n
        v = z[n:]
        if tensions is None:
            tensions = self.tensions(z)
        force = -self.coulomb_n * np.tanh(v / self.friction_speed_m_s)
        force -= self.resistance_n_s_per_m * (self.mass_share @ v - speed_m_s)
        slack = np.maximum(-tensions, 0.0)  # the compression a link cannot carry
        force += slack  # link i pushes element i back by its compression ...
        force[1:] -= slack[:-1]  # ... and element i + 1 forward
        force[0] -= slack[-1]
        return force

    def step(self, z: np.ndarray, u: np.ndarray, speed_m_s: float,
             tensions: np.ndarray | None = None) -> np.ndarray:
        """z[k+1|k] from z[k|k], the input ``u`` (2,) and the measured chain speed (m/s);
        ``tensions`` = :meth:`tensions` of ``z`` if known."""
        w = np.concatenate([z, self.forces(z, speed_m_s, tensions), u])
        return self.step_matrix @ w


def estimate_coulomb(observer: Observer, update: CoulombUpdate, y: np.ndarray, u: np.ndarray,
                     speed_m_s: np.ndarray, *, z0: np.ndarray,
                     gate_n: float | None = None) -> EstimationResult:
    """Run ``observer``'s measurement update with ``update``'s prediction over one series.

    Parameters
    ----------
    observer : a full-ring observer (2n states) of :func:`chainwatch.observer.design_observer`.
    update : its :class:`CoulombUpdate`.
    y : (T, q) measurements (N) in ``observer.sensor_names`` order; NaN or inf = missing.
    u : (T, 2) inputs [T_h, T_t] (N m).
    speed_m_s : (T,) measured chain speed (m/s).
    z0 : (2n,) prior state z[0|-1].
    gate_n : outlier gate (N), as in :func:`chainwatch.estimation.estimate`.

    Returns
    -------
    EstimationResult
        Tensions max(T, 0) (N) at all n points from z[k|k], innovations, final state
        z[T|T-1], per-sensor ``skipped`` and ``gated`` counts; no states.
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    speed = np.asarray(speed_m_s, dtype=float)
    n = update.n
    t_len, q = y.shape
    if observer.n_states != 2 * n or observer.n_sensors != q:
        raise DataError(f"observer: expected {2 * n} states and {q} sensors, got "
                        f"{observer.n_states} and {observer.n_sensors}")
    if u.shape != (t_len, 2) or speed.shape != (t_len,):
        raise DataError(f"u, speed_m_s: expected shapes ({t_len}, 2) and ({t_len},), got "
                        f"{u.shape} and {speed.shape}")
    for name, arr in (("u", u), ("speed_m_s", speed)):
        bad = np.flatnonzero(~np.isfinite(arr.reshape(t_len, -1)).all(axis=1))
        if bad.size:
            raise DataError(f"{name}: not finite at sample {int(bad[0])} (0-based)")
    z = np.array(z0, dtype=float)
    out = np.empty((t_len, n))
    innov = np.full((t_len, q), np.nan)
    skipped = np.zeros(q, dtype=np.int64)
    gated = np.zeros(q, dtype=np.int64)
    h = observer.h
    for k in range(t_len):
        r = y[k] - h @ z
        ok = np.isfinite(r)
        if gate_n is not None:
            refused = ok & (np.abs(r) > gate_n)
            gated += refused
            ok &= ~refused
        gated += np.isfinite(y[k]) & ~np.isfinite(r)
        skipped += ~ok
        innov[k, ok] = r[ok]
        if ok.any():
            gain = observer.gain if ok.all() else observer.subset_gain(ok)
            z = z + gain[:, ok] @ r[ok]
        tensions = update.tensions(z)
        out[k] = np.maximum(tensions, 0.0)
        z = update.step(z, u[k], float(speed[k]), tensions)
    return EstimationResult(out, tuple(range(1, n + 1)), innov, z, None, skipped, gated)
