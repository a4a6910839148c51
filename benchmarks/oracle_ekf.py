"""An extended Kalman filter for the start-up on the oracle plant: does a gain that knows the
tail link is slack meet the goal after the ramp?  (Not in ``make bench``; the measurements
behind docs/decisions.md, "an extended Kalman filter for the start-up".)

The prediction is the ``[estimator] time_update = "coulomb"`` update
(:class:`chainwatch.coulomb_update.CoulombUpdate`: each element's own smoothed Coulomb force,
the ring's mean speed held to the measured chain speed, tension-only links).  The gain is an
extended Kalman filter's: the prior covariance is propagated with the Jacobian A_k of that step,
P[k+1|k] = A_k P[k|k] A_k^T + Q, and each sample corrected with
K = P H^T (H P H^T + R)^{-1}, P[k|k] = P - K (H P H^T + R) K^T (Q, R, H: the full observer's
design, :func:`chainwatch.tdea.build_observer`).  A slack link has no stiffness and no damping
in A_k.  Two Jacobians:

- ``ekf-slack``: the linear model's ZOH matrix (eq 5, friction linearised at v0) with the slack
  links removed; with no link slack it is the steady design's, whose DARE solution is the
  observer's P, so the filter is then the steady Kalman filter of today.
- ``ekf-coulomb``: the Jacobian of the coulomb step itself (elastic ring's ZOH plus the held
  forces' derivative: -F_j / v_eps sech^2(v_j / v_eps), the speed hold, the slack links), and
  its own steady P (DARE at v0, where the Coulomb slope vanishes).

While A_k is the steady Jacobian the filter goes back to the steady gain: once P is within
``1e-3`` of the steady P (each entry relative to sqrt(P_ii P_jj)), or (``... at once``) at the
first such step.  Before the runs the script checks its filter: the steady P is a fixed point
of one correction and propagation, and A_k equals the coulomb step's finite-difference
Jacobian at a state with a slack link and low speeds.

Printed per plant (datasheet, scatter 401 tuning, 402 and 403 held out) and layout (15, 3
sensors), max zeta_F (eq 10, contacts 1..73) over [0.2, 1.0) s (the ramp) / [1.0, 1.6) s /
t >= 2 s and the mean over t >= 2 s, for today's linear update, the coulomb update and the
filters.  About 3 min on 2 cores; the 6 s recordings are shared with
``benchmarks/oracle_ramp.py``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/oracle_ekf.py [--workdir /tmp/ramp_rec]
        [--seeds 401,402,403] [--json FILE]
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from chainwatch.conveyor import load_conveyor
from chainwatch.coulomb_update import CoulombUpdate, estimate_coulomb
from chainwatch.discretise import zoh
from chainwatch.fileio import strict_json, write_text
from chainwatch.metrics import zeta_f
from chainwatch.model import ChainModel
from chainwatch.observer import Observer, solve_dare
from chainwatch.recording import read_recording
from chainwatch.tdea import build_observer, drive_inputs, estimate_recording, measured_chain_speed

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle_estimation import DATASHEET, LAYOUTS, TUNING_SEED
from oracle_ramp import _record, _score, ramp_args

SHOWN = ("ramp_0.2_1.0", "after_ramp_0.6s", "from_2", "mean_from_2")
#: An entry of P within this of the steady P (relative to sqrt(P_ii P_jj)) is steady.
TOLERANCE = 1e-3
#: A Coulomb slope F_j / v_eps sech^2(v_j / v_eps) below this share of F_j / v_eps is none
#: (|v_j| above ~10 v_eps).
SLOPE_SHARE = 1e-9


@dataclass(frozen=True)
class Ekf:
    """The extended Kalman filter of one chain loop (see the module docstring)."""

    coulomb: CoulombUpdate
    steady_jacobian: np.ndarray  # (2n, 2n)
    force_map: np.ndarray  # (2n, n) ZOH map of element forces held over a step
    q: np.ndarray  # (2n, 2n) per step
    h: np.ndarray  # (q, 2n)
    r: np.ndarray  # (q, q)
    steady_p: np.ndarray  # (2n, 2n) prior
    steady_gain: np.ndarray  # (2n, q)
    full_jacobian: bool  # the coulomb step's own (True) or the linear one with slack (False)
    tolerance: float

    @classmethod
    def make(cls, observer: Observer, model: ChainModel, v0: float, v_eps: float, *,
             full_jacobian: bool, tolerance: float = TOLERANCE) -> Ekf:
        n = model.n
        coul = CoulombUpdate.from_model(model, v0, observer.dt, v_eps)
        q = observer.process_covariance
        if full_jacobian:
            gf = coul.step_matrix[:, 2 * n:3 * n]
            hold = np.outer(gf @ coul.resistance_n_s_per_m, np.r_[np.zeros(n), coul.mass_share])
            a_s = coul.step_matrix[:, :2 * n] - hold
            p_s = solve_dare(a_s, observer.h, q, observer.r)[0]
        else:
            forces = np.vstack([np.zeros((n, n)), np.diag(1.0 / model.mass_kg)])
            a_s, gf = zoh(model.A, forces, observer.dt)
            p_s = observer.covariance
        p_s = 0.5 * (p_s + p_s.T)
        obj = cls(coul, a_s, gf, q, observer.h, observer.r, p_s, np.zeros(0), full_jacobian,
                  tolerance)
        gain = obj.correct(p_s, np.ones(observer.n_sensors, dtype=bool))[0]
        return cls(coul, a_s, gf, q, observer.h, observer.r, p_s, gain, full_jacobian, tolerance)

    def correct(self, p: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(gain, posterior) of prior ``p`` for the sensors flagged ``rows``."""
        hs = self.h[rows]
        ph = p @ hs.T
        gain = sla.solve(hs @ ph + self.r[np.ix_(rows, rows)], ph.T, assume_a="pos").T
        post = p - gain @ ph.T
        return gain, 0.5 * (post + post.T)

    def jacobian(self, z: np.ndarray, tensions: np.ndarray) -> np.ndarray | None:
        """A_k at z[k|k]; None: the steady Jacobian."""
        c = self.coulomb
        n = c.n
        a = None
        if self.full_jacobian:
            x = np.minimum(np.abs(z[n:]) / c.friction_speed_m_s, 300.0)
            slope = c.coulomb_n / c.friction_speed_m_s / np.cosh(x) ** 2
            if slope.max() > SLOPE_SHARE * (c.coulomb_n / c.friction_speed_m_s).max():
                a = self.steady_jacobian.copy()
                a[:, n:] -= self.force_map * slope
        for i in np.flatnonzero(tensions < 0.0):  # T_i no longer acts on elements i, i + 1
            if a is None:
                a = self.steady_jacobian.copy()
            nxt = (i + 1) % n
            col = self.force_map[:, nxt] - self.force_map[:, i]
            a[:, i] += col * c.stiffness_n_per_m[i]
            a[:, n + nxt] += col * c.damping_n_s_per_m[i]
            a[:, n + i] -= col * c.damping_n_s_per_m[i]
        return a

    def steady(self, p: np.ndarray) -> bool:
        s = np.sqrt(np.diag(self.steady_p))
        return bool(np.max(np.abs(p - self.steady_p) / np.outer(s, s)) < self.tolerance)

    def run(self, y: np.ndarray, u: np.ndarray, speed: np.ndarray,
            z0: np.ndarray) -> np.ndarray:
        """(T, n) tensions max(T, 0) (N) of z[k|k] over a series without missing readings."""
        c = self.coulomb
        z = z0.copy()
        p = None  # None: the steady prior
        out = np.empty((y.shape[0], c.n))
        rows = np.ones(y.shape[1], dtype=bool)
        for k in range(y.shape[0]):
            r = y[k] - self.h @ z
            if p is None:
                z = z + self.steady_gain @ r
                post = None
            else:
                gain, post = self.correct(p, rows)
                z = z + gain @ r
            tensions = c.tensions(z)
            out[k] = np.maximum(tensions, 0.0)
            a = self.jacobian(z, tensions)
            if a is None and (p is None or not np.isfinite(self.tolerance)):
                p = None
            else:
                if post is None:
                    post = self.correct(self.steady_p, rows)[1]
                aa = self.steady_jacobian if a is None else a
                p = aa @ post @ aa.T + self.q
                if a is None and self.steady(p):
                    p = None
            z = c.step(z, u[k], float(speed[k]), tensions)
        return out


def _self_check(conv, v0: float, v_eps: float) -> dict[str, float]:
    """The steady P's fixed-point residual and the finite-difference check of A_k."""
    setup = build_observer(conv, [19, 68, 117], 1e-3, cache=None)
    n = conv.n
    out = {}
    for full in (False, True):
        ekf = Ekf.make(setup.observer, setup.model, v0, v_eps, full_jacobian=full)
        post = ekf.correct(ekf.steady_p, np.ones(3, dtype=bool))[1]
        p1 = ekf.steady_jacobian @ post @ ekf.steady_jacobian.T + ekf.q
        out[f"dare_residual_full_{full}"] = float(np.abs(p1 - ekf.steady_p).max()
                                                  / np.abs(ekf.steady_p).max())
    z = setup.model.rest_state(conv.spec.tension.pretension_n)
    z[n:] = 0.02 + 0.005 * np.random.default_rng(0).standard_normal(n)  # the Coulomb slope acts
    z[0] = -50e3 / setup.model.stiffness_n_per_m[0]  # link 1 slack
    c = ekf.coulomb
    a = ekf.jacobian(z, c.tensions(z))
    u, speed = np.array([1e4, 1e4]), 0.02
    step = np.r_[np.full(n, 1e-9), np.full(n, 1e-6)]
    num = np.column_stack([(c.step(z + dz, u, speed) - c.step(z - dz, u, speed)) / (2 * h)
                           for dz, h in zip(np.diag(step), step, strict=True)])
    out["jacobian_relative_error"] = float(np.abs((a - num) * step).max()
                                           / np.abs(num * step).max())
    return out


def main(argv: list[str] | None = None) -> int:
    args = ramp_args(__doc__, argv)
    if args is None:
        return 1
    conv = load_conveyor(DATASHEET)
    v0 = conv.chain_speed_m_s
    v_eps = conv.spec.estimator.friction_speed_m_s
    check = _self_check(conv, v0, v_eps)
    print("self-check: " + ", ".join(f"{k} {v:.1e}" for k, v in check.items()), flush=True)
    results: dict = {"self_check": check, "closed": {}}
    filters = {"ekf-slack": (False, TOLERANCE), "ekf-coulomb": (True, TOLERANCE),
               "ekf-coulomb, at once": (True, np.inf)}
    print("max zeta_F [0.2,1.0) s (ramp) / [1.0,1.6) s / t >= 2 s / mean t >= 2 s")
    for s in [None] + [int(x) for x in args.seeds.split(",")]:
        name = "datasheet" if s is None else f"{s} ({'tuning' if s == TUNING_SEED else 'held out'})"
        for q in LAYOUTS:
            rec = read_recording(_record(args.workdir, s, q))
            t = rec.time - rec.time[0]
            true = rec.true_tensions("left")
            dt = 1.0 / rec.rate_hz
            setup = build_observer(conv, rec.sensor_points["left"], dt, cache=None)
            u = drive_inputs(rec, conv.spec.num_chains)
            _, y = rec.measured("left")
            y = y - conv.sensor_offsets_n("left", rec.sensor_points["left"])
            z0 = setup.model.rest_state(conv.spec.tension.pretension_n)
            speed = measured_chain_speed(rec, conv)
            row = {"linear": estimate_recording(conv, rec, cache=None).tensions["left"],
                   "coulomb": estimate_coulomb(
                       setup.observer, CoulombUpdate.from_model(setup.model, v0, dt, v_eps),
                       y, u, speed, z0=z0).tensions}
            for label, (full, tol) in filters.items():
                ekf = Ekf.make(setup.observer, setup.model, v0, v_eps, full_jacobian=full,
                               tolerance=tol)
                row[label] = ekf.run(y, u, speed, z0)
            key = f"{name}, {q} sensors"
            results["closed"][key] = {k: _score(zeta_f(v, true), t) for k, v in row.items()}
            print(key)
            for label, sc in results["closed"][key].items():
                print(f"   {label:22s} " + " / ".join(f"{sc[k]:.4f}" for k in SHOWN), flush=True)
    if args.json:
        write_text(args.json, strict_json(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
