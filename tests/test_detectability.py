"""Detectability from the Kalman design's closed loop against the dense modal (PBH) test.

The design's check (:func:`chainwatch.observer.closed_loop_detectable`) must give the same
verdict as :func:`chainwatch.observer.observability` on systems whose answer is known by
construction: an observable part and an unobservable part of chosen stability, mixed by a
random change of coordinates; and on small chain rings with random layouts, where the design
refuses a layout exactly when the modal test finds it undetectable.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from chainwatch.errors import DesignError, NotDetectableError
from chainwatch.model import ChainModel
from chainwatch.observer import (
    closed_loop_detectable,
    design_observer,
    model_observability,
    observability,
    solve_dare,
)

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])

#: Continuous eigenvalues of the hidden part: decaying, on the imaginary axis, growing.
STABLE = (-0.8, -2.0 + 3.0j, -5.0)
MARGINAL = (0.0, 4.0j)
UNSTABLE = (0.6, 0.3 + 2.0j)


def _block(lams: list[complex]) -> np.ndarray:
    """A real matrix with the eigenvalues ``lams`` (a complex one stands for its pair)."""
    blocks = []
    for lam in lams:
        if lam.imag == 0:
            blocks.append(np.array([[lam.real]]))
        else:
            blocks.append(np.array([[lam.real, lam.imag], [-lam.imag, lam.real]]))
    return sla.block_diag(*blocks) if blocks else np.zeros((0, 0))


def _system(seed: int, n_obs: int, hidden: list[complex], q: int):
    """(A, H) with a generic observable part of size ``n_obs`` and an unobservable part with
    eigenvalues ``hidden``; H never sees the hidden part, which the observable part drives."""
    rng = np.random.default_rng(seed)
    a_o = rng.normal(size=(n_obs, n_obs))
    a_u = _block(hidden)
    n_u = a_u.shape[0]
    a = np.block([[a_o, np.zeros((n_obs, n_u))], [rng.normal(size=(n_u, n_obs)), a_u]])
    h = np.hstack([rng.normal(size=(q, n_obs)), np.zeros((q, n_u))])
    t, _ = np.linalg.qr(rng.normal(size=(n_obs + n_u,) * 2))  # orthogonal: a new basis
    return t.T @ a @ t, h @ t


def _dare_verdict(a: np.ndarray, h: np.ndarray, dt: float, riccati: str) -> bool:
    """The design's verdict: a stabilising steady Kalman gain for (expm(A dt), H)."""
    n, q = a.shape[0], h.shape[0]
    ad = sla.expm(a * dt)
    try:
        p, _, _ = solve_dare(ad, h, np.eye(n) * dt, np.eye(q), method=riccati)
    except DesignError:
        return False
    if not np.all(np.isfinite(p)):
        return False
    gain = sla.solve(h @ p @ h.T + np.eye(q), h @ p, assume_a="pos").T
    rho = float(np.abs(np.linalg.eigvals(ad - ad @ gain @ h)).max())
    return closed_loop_detectable(rho, dt, float(np.abs(a).sum(axis=1).max()))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n_obs=st.integers(1, 5), q=st.integers(1, 2),
       hidden=st.lists(st.sampled_from(STABLE + MARGINAL + UNSTABLE), max_size=2),
       riccati=st.sampled_from(["sda", "scipy"]))
@example(seed=0, n_obs=1, q=2, hidden=[0.6], riccati="sda")  # SDA ends on a singular H P H^T
def test_closed_loop_verdict_equals_the_dense_pbh_test(seed, n_obs, q, hidden, riccati):
    a, h = _system(seed, n_obs, hidden, q)
    expect = all(complex(lam).real < 0 for lam in hidden)  # by construction
    pbh = observability(a, h)
    assert pbh.detectable == expect
    with np.errstate(all="ignore"), _quiet():
        fast = _dare_verdict(a, h, 0.01, riccati)
    assert fast == pbh.detectable


class _quiet:
    """Silence the solvers' convergence warnings on undetectable pairs."""

    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("ignore")
        return self

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), n=st.sampled_from([6, 8, 10, 12, 16]),
       n_sensors=st.integers(1, 4), frictionless=st.booleans(), scatter=st.booleans(),
       speeds=st.booleans())
def test_design_refuses_exactly_the_layouts_pbh_finds_undetectable(
        seed, n, n_sensors, frictionless, scatter, speeds):
    rng = np.random.default_rng(seed)
    spread = rng.uniform(0.8, 1.25, size=(3, n)) if scatter else np.ones((3, n))
    model = ChainModel(100.0 * spread[0], 5e7 * spread[1], 1e4 * spread[2],
                       np.zeros(n) if frictionless else np.full(n, 300.0), 0.39, 0.39)
    pts = sorted(int(p) for p in rng.choice(np.arange(1, n + 1), size=n_sensors,
                                            replace=False))
    pbh = model_observability(model, pts, include_speeds=speeds)
    with _quiet():
        try:
            _, info = design_observer(model, 1e-3, pts, include_speeds=speeds)
        except NotDetectableError:
            refused = True
        else:
            refused = False
    assert refused == (not pbh.detectable)
    if not refused:
        assert info.spectral_radius < 1
        # a stabilising design settles it without the modal test whenever it can
        assert info.detectability in ("closed loop", "pbh")
        assert info.observability.detectable


def test_the_design_settles_a_detectable_layout_without_the_modal_test():
    from _observer_helpers import uniform_ring

    _, info = design_observer(uniform_ring(12), 1e-3, [1, 5, 9])
    assert info.detectability == "closed loop" and not info.report_computed


def test_closed_loop_bound_is_the_pbh_stable_margin():
    # a hidden mode at Re(lambda) = -margin * bound sits exactly on the bound
    dt, bound = 1e-3, 1e4
    edge = float(np.exp(-1e-9 * bound * dt))
    assert not closed_loop_detectable(edge, dt, bound)
    assert closed_loop_detectable(np.nextafter(edge, 0.0), dt, bound)
    assert not closed_loop_detectable(float("nan"), dt, bound)
    assert not closed_loop_detectable(1.0, dt, bound)
