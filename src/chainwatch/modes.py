"""Modal analysis of the chain ring: undamped natural frequencies and damped eigen-modes.

Undamped: K phi = omega^2 M phi on the n displacements (K = D^T diag(k) D, the ring's stiffness
Laplacian).  The rigid-body translation (phi = 1, omega = 0) is deflated exactly: the problem is
solved on the M-orthogonal complement of 1, so the elastic frequencies keep full relative
accuracy and the rigid-body zero is reported as an exact 0.  For a uniform free ring,
f_j = (1/pi) sqrt(k/m) sin(pi j / n), j = 0..n-1 (tests/test_modes.py).

Damped: eigenvalues lambda of the 2n-state A; frequency |lambda| / 2 pi, damping ratio
-Re(lambda) / |lambda| (1 for real, overdamped eigenvalues; 0 is reported for lambda = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from chainwatch.model import ChainModel

__all__ = ["DampedModes", "UndampedModes", "damped_modes", "undamped_modes"]


@dataclass(frozen=True)
class UndampedModes:
    """Natural frequencies (Hz, ascending, rigid-body 0 first) and mass-normalised shapes.

    ``shapes[:, j]`` is the displacement shape of mode j over elements 1..n (0-based rows).
    """

    frequencies_hz: np.ndarray
    shapes: np.ndarray


@dataclass(frozen=True)
class DampedModes:
    """Eigenvalues of A (1/s), their frequencies (Hz) and damping ratios, and state shapes.

    Sorted by frequency, then by eigenvalue real part.  Complex pairs appear as both members.
    """

    eigenvalues: np.ndarray
    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    shapes: np.ndarray


def undamped_modes(model: ChainModel) -> UndampedModes:
    """Undamped natural frequencies of the free ring (c = f = 0), rigid-body mode included.

    Broken links (k = 0) split the ring; each extra zero-stiffness link adds a zero frequency,
    which the solver returns to round-off.
    """
    n = model.n
    d = model.D.toarray()
    k = d.T @ (model.stiffness_n_per_m[:, None] * d)
    m = model.mass_kg
    # Basis of the M-orthogonal complement of the translation: Q = null(1^T M), orthonormal.
    q = sla.null_space((m)[None, :])
    kr = q.T @ k @ q
    mr = q.T @ (m[:, None] * q)
    lam, y = sla.eigh(kr, mr)
    lam = np.clip(lam, 0.0, None)
    freqs = np.concatenate([[0.0], np.sqrt(lam) / (2 * np.pi)])
    rigid = np.full((n, 1), 1.0 / np.sqrt(m.sum()))
    shapes = np.hstack([rigid, q @ y])
    return UndampedModes(freqs, shapes)


def damped_modes(model: ChainModel) -> DampedModes:
    """Eigen-decomposition of the damped state matrix A (dense, O(n^3))."""
    lam, w = sla.eig(model.A.toarray())
    mag = np.abs(lam)
    zeta = np.divide(-lam.real, mag, out=np.zeros_like(mag), where=mag > 0)
    order = np.lexsort((lam.real, lam.imag, np.round(mag, 9)))
    return DampedModes(lam[order], mag[order] / (2 * np.pi), zeta[order], w[:, order])
