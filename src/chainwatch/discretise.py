"""Exact zero-order-hold discretisation of a linear model.

With realistic chain stiffness the fastest eigenvalue of A is 1e3-1e5 1/s, so explicit RK4 at the
paper's h = 0.01 s diverges.  The ZOH map is exact for inputs held over each sample, at any h:

    z[k+1] = Ad z[k] + Bd u[k],   [[Ad, Bd], [0, I]] = expm(h [[A, B], [0, 0]]).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

__all__ = ["zoh"]


def zoh(a: np.ndarray | sp.spmatrix, b: np.ndarray | sp.spmatrix, dt: float) -> tuple[
    np.ndarray, np.ndarray
]:
    """Zero-order-hold discretisation ``(Ad, Bd)`` of ``z' = A z + B u`` at step ``dt`` (s).

    Parameters
    ----------
    a : (N, N) array or sparse matrix
    b : (N, m) array or sparse matrix
    dt : float
        Sample interval (s), > 0.

    Returns
    -------
    Ad : (N, N) ndarray
    Bd : (N, m) ndarray
        Dense: the matrix exponential of a sparse ring is dense.
    """
    if not dt > 0:
        raise ValueError(f"dt: sample interval must be > 0 (got {dt})")
    a = a.toarray() if sp.issparse(a) else np.asarray(a, dtype=float)
    b = b.toarray() if sp.issparse(b) else np.asarray(b, dtype=float)
    n, m = b.shape
    if a.shape != (n, n):
        raise ValueError(f"a: expected shape ({n}, {n}) to match b, got {a.shape}")
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a * dt
    aug[:n, n:] = b * dt
    phi = sla.expm(aug)
    return phi[:n, :n], phi[:n, n:]
