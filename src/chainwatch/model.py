"""The paper's linear chain model, eqs (1)-(6): a ring of n Kelvin elements driven at two sprockets.

Equations (1)-(4) of the paper, for element j with displacement x_j (m) in the direction of travel:

    m_j x_j'' + (c_{j-1} + c_j + f_j) x_j' - c_{j-1} x_{j-1}' - c_j x_{j+1}'
              + (k_{j-1} + k_j) x_j - k_{j-1} x_{j-1} - k_j x_{j+1} = F_j            (eqs 1-4)

with indices cyclic (element 0 is element n), F_1 = T_t / R_t (tail sprocket, eq 1),
F_{n/2+1} = T_h / R_h (head sprocket, eq 2) and F_j = 0 otherwise (eqs 3, 4).  Contact point i
joins element i and i+1 and carries the tension

    T_i = k_i (x_{i+1} - x_i) + c_i (x_{i+1}' - x_i') + T0.

Coordinates (the rigid-body mode)
---------------------------------
In the paper's state Z = [x; x'] the whole ring translating as one body (x = 1, x' = 0) has
eigenvalue 0 and produces no tension anywhere: it is unobservable from any number of tension
sensors, and the discrete Riccati equation then has no stabilising solution.  The paper's state
also cannot hold the pretension T0, which is most of what a sensor reads.

We therefore use **elongation-velocity coordinates** z = [e; v] (still 2n states, still sparse):
e_i is the total stretch of link i *including the pre-stretch*, so
T_i = k_i e_i + c_i (v_{i+1} - v_i).
Writing D for the cyclic difference operator, (D v)_i = v_{i+1} - v_i, eqs (1)-(4) become

    e' = D v                                                                      (eq 5, top)
    M v' = -D^T (K e + C D v) - F_res v + B_f U                                   (eq 5, bottom)
    Y = H z,  H = [K, C D] restricted to the sensed contact points                 (eq 6)

The translation drops out (x = 1 gives e = 0).  In its place is the *pretension mode*
(e proportional to 1/k, v = 0, eigenvalue 0): the loop conserves its total stretch sum(e), so the
pretension is a conserved quantity the dynamics cannot change; it is observable (a uniform
tension), but an observer must treat it as a slow random walk.  The eigenvalues of A are exactly
those of the paper's [x; x'] model (the translation's 0 is replaced by the pretension's 0); the
transfer functions from torques to tensions are identical (tests/test_model.py checks both).

Drive speeds are outputs too (:meth:`ChainModel.speed_output`), so a measured sprocket speed can
be fed to an observer, which makes the uniform-velocity mode observable as well.

Frame of reference: as in the paper, the drive forces act permanently on elements 1 and n/2+1 and
the coal load on elements 1..n/2, i.e. the elements are treated as space-fixed control volumes.
Over the paper's 4.1 s the chain moves about 4 m; the virtual prototype (Lagrangian) does not
make this assumption.

Input U = [T_h, T_t]: head and tail sprocket torques (N m).  State z = [e (m); v (m/s)].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from chainwatch.conveyor import Conveyor, ElementArrays
from chainwatch.errors import ModelError
from chainwatch.points import to_indices

__all__ = ["ChainModel", "difference_operator"]

#: Names of the model's inputs, in order.
INPUT_NAMES = ("torque_head", "torque_tail")


def difference_operator(n: int) -> sp.csr_matrix:
    """Cyclic forward difference D (n x n): (D v)_i = v_{i+1} - v_i, with v_{n+1} = v_1."""
    main = -np.ones(n)
    upper = np.ones(n - 1)
    d = sp.diags([main, upper], [0, 1], shape=(n, n), format="lil")
    d[n - 1, 0] = 1.0
    return d.tocsr()


def _as_array(name: str, values: np.ndarray | float, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"{name}: expected {n} values, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name}: values must be finite")
    return arr


@dataclass(frozen=True)
class ChainModel:
    """Linear Kelvin-ring model of one chain loop (paper eqs 1-6), in [e; v] coordinates.

    Parameters
    ----------
    mass_kg, stiffness_n_per_m, damping_n_s_per_m, resistance_n_s_per_m : array_like, shape (n,)
        m_j (> 0), k_j (>= 0, 0 is a broken link), c_j (>= 0), f_j (>= 0), 0-based element order.
    radius_head_m, radius_tail_m : float
        Sprocket pitch radii R_h, R_t (m).

    Notes
    -----
    Use :meth:`from_conveyor` for a described conveyor.  Matrices are ``scipy.sparse`` CSR.
    """

    mass_kg: np.ndarray
    stiffness_n_per_m: np.ndarray
    damping_n_s_per_m: np.ndarray
    resistance_n_s_per_m: np.ndarray
    radius_head_m: float
    radius_tail_m: float

    def __post_init__(self) -> None:
        m = np.asarray(self.mass_kg, dtype=float)
        n = m.size
        if m.ndim != 1 or n < 4 or n % 2:
            raise ModelError(f"n: the ring needs an even number >= 4 of elements (got {n})")
        arrays = {
            "mass_kg": m,
            "stiffness_n_per_m": self.stiffness_n_per_m,
            "damping_n_s_per_m": self.damping_n_s_per_m,
            "resistance_n_s_per_m": self.resistance_n_s_per_m,
        }
        for name, val in arrays.items():
            arr = _as_array(name, val, n)
            if name == "mass_kg" and np.any(arr <= 0):
                raise ModelError(f"mass_kg: element {int(np.argmin(arr)) + 1} must be > 0")
            if np.any(arr < 0):
                raise ModelError(f"{name}: element {int(np.argmin(arr)) + 1} must be >= 0")
            object.__setattr__(self, name, arr)
        for name in ("radius_head_m", "radius_tail_m"):
            if not getattr(self, name) > 0:
                raise ModelError(f"{name}: must be > 0 (got {getattr(self, name)})")

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_arrays(cls, arrays: ElementArrays, radius_m: float) -> ChainModel:
        """Model from per-element arrays and one sprocket radius for both drives."""
        return cls(
            arrays.mass_kg,
            arrays.stiffness_n_per_m,
            arrays.damping_n_s_per_m,
            arrays.resistance_n_s_per_m,
            radius_m,
            radius_m,
        )

    @classmethod
    def from_conveyor(cls, conveyor: Conveyor) -> ChainModel:
        """Model of one chain loop of a described conveyor (overrides applied)."""
        return cls.from_arrays(conveyor.element_arrays(), conveyor.pitch_radius_m)

    # ----------------------------------------------------------------- sizes
    @property
    def n(self) -> int:
        """Number of elements (= contact points)."""
        return int(self.mass_kg.size)

    @property
    def n_states(self) -> int:
        """2n: stretches then velocities."""
        return 2 * self.n

    @property
    def head_element(self) -> int:
        """0-based index of the element on the head sprocket (element n/2 + 1)."""
        return self.n // 2

    @property
    def tail_element(self) -> int:
        """0-based index of the element on the tail sprocket (element 1)."""
        return 0

    # ----------------------------------------------------------------- matrices (eqs 5, 6)
    @property
    def D(self) -> sp.csr_matrix:
        """Cyclic difference operator, (D v)_i = v_{i+1} - v_i."""
        return difference_operator(self.n)

    @property
    def A(self) -> sp.csr_matrix:
        """System matrix of eq (5), 2n x 2n sparse, for z = [e; v]."""
        n = self.n
        d = self.D
        minv = sp.diags(1.0 / self.mass_kg)
        k = sp.diags(self.stiffness_n_per_m)
        c = sp.diags(self.damping_n_s_per_m)
        f = sp.diags(self.resistance_n_s_per_m)
        top = sp.hstack([sp.csr_matrix((n, n)), d])
        bottom = sp.hstack([-minv @ d.T @ k, -minv @ (d.T @ c @ d + f)])
        return sp.vstack([top, bottom]).tocsr()

    @property
    def B(self) -> sp.csr_matrix:
        """Input matrix of eq (5), 2n x 2: columns T_h (eq 2) and T_t (eq 1), in N m."""
        n = self.n
        rows = [n + self.head_element, n + self.tail_element]
        vals = [
            1.0 / (self.mass_kg[self.head_element] * self.radius_head_m),
            1.0 / (self.mass_kg[self.tail_element] * self.radius_tail_m),
        ]
        return sp.csr_matrix((vals, (rows, [0, 1])), shape=(2 * n, 2))

    def tension_output(self, points: list[int] | np.ndarray | None = None) -> sp.csr_matrix:
        """Output map of eq (6): tensions (N) at 1-based contact ``points`` (all n if None).

        Row r gives T_i = k_i e_i + c_i (v_{i+1} - v_i) for the r-th point i.
        """
        n = self.n
        full = sp.hstack(
            [sp.diags(self.stiffness_n_per_m), sp.diags(self.damping_n_s_per_m) @ self.D]
        ).tocsr()
        if points is None:
            return full
        return full[to_indices(points, n)]

    def speed_output(self) -> sp.csr_matrix:
        """Output map for the sprocket angular speeds [omega_head, omega_tail] (rad/s)."""
        n = self.n
        rows = [0, 1]
        cols = [n + self.head_element, n + self.tail_element]
        vals = [1.0 / self.radius_head_m, 1.0 / self.radius_tail_m]
        return sp.csr_matrix((vals, (rows, cols)), shape=(2, 2 * n))

    # ----------------------------------------------------------------- states
    def stretch_sum(self, pretension_n: float) -> float:
        """Conserved total stretch sum(e) (m) of a loop at rest under uniform ``pretension_n``."""
        k = self.stiffness_n_per_m
        return float(np.sum(pretension_n / k[k > 0]))

    def rest_state(self, pretension_n: float) -> np.ndarray:
        """State at standstill with uniform tension ``pretension_n`` (N); broken links slack."""
        k = self.stiffness_n_per_m
        e = np.divide(pretension_n, k, out=np.zeros(self.n), where=k > 0)
        return np.concatenate([e, np.zeros(self.n)])

    def tensions(self, z: np.ndarray) -> np.ndarray:
        """Tensions (N) at all contact points for state(s) ``z`` of shape (..., 2n)."""
        z = np.asarray(z, dtype=float)
        n = self.n
        e, v = z[..., :n], z[..., n:]
        return self.stiffness_n_per_m * e + self.damping_n_s_per_m * (np.roll(v, -1, axis=-1) - v)

    def energy(self, z: np.ndarray) -> np.ndarray:
        """Mechanical energy (J): kinetic 1/2 sum m v^2 plus elastic 1/2 sum k e^2."""
        z = np.asarray(z, dtype=float)
        n = self.n
        e, v = z[..., :n], z[..., n:]
        return 0.5 * np.sum(self.mass_kg * v**2, axis=-1) + 0.5 * np.sum(
            self.stiffness_n_per_m * e**2, axis=-1
        )

    def steady_torques(self, speed_m_s: float, shares: tuple[float, float]) -> np.ndarray:
        """Drive torques U = [T_h, T_t] (N m) that hold the ring at chain speed ``speed_m_s``.

        The drives together balance the total resistance, F_h + F_t = v0 * sum(f_j), split by
        ``shares`` = (head, tail) fractions summing to 1.
        """
        total = speed_m_s * float(np.sum(self.resistance_n_s_per_m))
        return np.array(
            [shares[0] * total * self.radius_head_m, shares[1] * total * self.radius_tail_m]
        )

    def steady_state(self, u: np.ndarray, pretension_n: float) -> np.ndarray:
        """Equilibrium state z with A z + B u = 0 and the stretch of a loop pretensioned at rest.

        Solves the bordered sparse system [[A, w], [w^T, 0]] [z; l] = [-B u; s0], w = [1; 0] (the
        left null vector of A: the stretch sum is conserved), s0 = :meth:`stretch_sum`.  When no
        element has resistance the uniform velocity is free as well; it is then fixed at rest.
        """
        n = self.n
        a, b = self.A, self.B
        w = sp.csr_matrix(np.concatenate([np.ones(n), np.zeros(n)])[:, None])
        borders = [w]
        rhs_extra = [self.stretch_sum(pretension_n)]
        if not np.any(self.resistance_n_s_per_m > 0):
            p = sp.csr_matrix(np.concatenate([np.zeros(n), self.mass_kg])[:, None])
            borders.append(p)
            rhs_extra.append(0.0)
        cols = sp.hstack(borders)
        k = len(borders)
        big = sp.bmat([[a, cols], [cols.T, None]]).tocsc()
        rhs = np.concatenate([-(b @ np.asarray(u, dtype=float)), rhs_extra])
        import scipy.sparse.linalg as spla

        sol = spla.spsolve(big, rhs)
        z = sol[: 2 * n]
        resid = np.abs(a @ z + b @ u).max()
        scale = max(np.abs(b @ u).max(), 1e-300)
        if not np.isfinite(resid) or resid > 1e-6 * scale + 1e-9 or np.any(
            np.abs(sol[2 * n : 2 * n + k]) > 1e-6 * (1 + np.abs(rhs_extra).max())
        ):
            raise ModelError(
                "steady_state: no equilibrium (the drive torques do not balance the resistance)"
            )
        return z
