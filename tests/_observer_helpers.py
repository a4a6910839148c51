"""Shared builders for the observer / estimation / reduction tests (not collected by pytest)."""

from __future__ import annotations

import numpy as np

from chainwatch.model import ChainModel


def uniform_ring(n: int, m: float = 100.0, k: float = 5e7, c: float = 1e4, f: float = 300.0,
                 r: float = 0.39) -> ChainModel:
    return ChainModel(np.full(n, m), np.full(n, k), np.full(n, c), np.full(n, f), r, r)


def spread_points(n: int, q: int, start: int = 5) -> list[int]:
    """q 1-based points spread round the ring."""
    pts = sorted({(start - 1 + round(j * n / q)) % n + 1 for j in range(q)})
    assert len(pts) == q
    return pts


def simulate_linear(observer, model: ChainModel, steps: int, seed: int, *,
                    force_psd: float = 3e3, sensor_noise: float = 500.0,
                    pretension: float = 250e3, speed: float = 1.3):
    """ZOH simulation of the linear model with force noise and sensor noise.

    Returns (y, u, true_tensions) with y in the observer's sensor order (tensions only).
    """
    from chainwatch.discretise import zoh

    rng = np.random.default_rng(seed)
    n = model.n
    import scipy.sparse as sp

    minv = sp.vstack([sp.csr_matrix((n, n)), sp.diags(1.0 / model.mass_kg)]).tocsr()
    ad, bdg = zoh(model.A, sp.hstack([model.B, minv]).tocsr(), observer.dt)
    bd, gd = bdg[:, :2], bdg[:, 2:]
    u0 = model.steady_torques(speed, (2 / 3, 1 / 3))
    z = model.steady_state(u0, pretension)
    u = np.tile(u0, (steps, 1))
    truth = np.empty((steps, n))
    y = np.empty((steps, observer.n_sensors))
    sig = np.sqrt(force_psd / observer.dt)
    for k in range(steps):
        truth[k] = model.tensions(z)
        y[k] = observer.h @ z + rng.normal(0.0, sensor_noise, observer.n_sensors)
        z = ad @ z + bd @ u[k] + gd @ rng.normal(0.0, sig, n)
    return y, u, truth
