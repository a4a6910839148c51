"""Residuals of the chain observers: whitened innovations, chi-square energy, monitored tension.

One steady-state Kalman observer (:func:`chainwatch.tdea.build_observer`) per observed chain side,
fed the recording's measured tensions of that side and the drive torques (U = [T_h, T_t] per
chain).  Its innovations r_k = y_k - H z_{k|k-1} (N) are whitened with the design's steady-state
innovation covariance S = H P H^T + R:

    w_k = S^{-1/2} r_k   (symmetric inverse square root),

and summarised by the normalised chi-square energy

    c_k = (||w_k||^2 - q) / sqrt(2 q),

zero-mean and unit-variance for white Gaussian innovations.  On the virtual prototype they are
neither (the plant is a nonlinear double chain, the model a linear single ring), which is why
every threshold is calibrated on nominal recordings (:mod:`.calibration`).  Missing samples
(sensor dropout: NaN or inf) and readings refused by the observers' outlier gate
(:func:`chainwatch.tdea.outlier_gate_n`, twice the chain's breaking force: implausible) have
no innovation; the others are whitened with the sub-block of S of the sensors present.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.estimation import compiled_observer, estimate
from chainwatch.recording import Recording
from chainwatch.tdea import ObserverSetup, build_observer, drive_inputs, outlier_gate_n

__all__ = ["SideResiduals", "build_side_observer", "inv_sqrt", "side_residuals"]

def inv_sqrt(s: np.ndarray) -> np.ndarray:
    """Symmetric inverse square root S^{-1/2} of a symmetric positive definite matrix."""
    vals, vecs = np.linalg.eigh(0.5 * (s + s.T))
    if np.any(vals <= 0):
        raise ConfigError("innovation_covariance: not positive definite")
    return (vecs / np.sqrt(vals)) @ vecs.T


@dataclass
class SideObserver:
    """An observer of one chain side with what the detector needs from its design.

    Attributes
    ----------
    setup : the :class:`chainwatch.tdea.ObserverSetup`.
    compiled : the compiled observer (reused across recordings).
    s : (q, q) innovation covariance S (N^2).
    s_inv_sqrt : (q, q) S^{-1/2} (1/N).
    """

    setup: ObserverSetup
    compiled: object
    s: np.ndarray
    s_inv_sqrt: np.ndarray

    @property
    def points(self) -> tuple[int, ...]:
        return self.setup.points


def build_side_observer(conveyor: Conveyor, points: list[int], dt: float, *,
                        stiffness_factor: float = 1.0, mass_factor: float = 1.0) -> SideObserver:
    """Design the observer of one side for sensors at 1-based ``points`` (full order)."""
    setup = build_observer(conveyor, list(points), dt, stiffness_factor=stiffness_factor,
                           mass_factor=mass_factor)
    s = setup.info.innovation_covariance
    if s is None:
        raise ConfigError("observer: the design has no innovation covariance (not a Kalman "
                          "design)")
    return SideObserver(setup, compiled_observer(setup.observer), np.asarray(s),
                        inv_sqrt(np.asarray(s)))


@dataclass
class SideResiduals:
    """Residual streams of one side over a recording (time along axis 0).

    Attributes
    ----------
    side : ``left`` or ``right``.
    points : 1-based sensor points (channel order).
    innovations : (T, q) r_k (N), NaN where missing.
    whitened : (T, q) w_k = S^{-1/2} r_k (missing channels 0).
    energy : (T,) normalised chi-square energy c_k.
    tensions : (T, n) estimated tensions at contact points 1..n (N).
    """

    side: str
    points: tuple[int, ...]
    innovations: np.ndarray
    whitened: np.ndarray
    energy: np.ndarray
    tensions: np.ndarray


def _whiten(r: np.ndarray, s: np.ndarray, s_is: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = r.shape[1]
    missing = np.isnan(r)
    if not missing.any():
        w = r @ s_is.T
        return w, ((w * w).sum(axis=1) - q) / np.sqrt(2 * q)
    w = np.zeros_like(r)
    energy = np.zeros(r.shape[0])
    masks, inv = np.unique(~missing, axis=0, return_inverse=True)
    for j, mask in enumerate(masks):
        rows = np.flatnonzero(inv.ravel() == j)
        m = int(mask.sum())
        if m == 0:
            energy[rows] = np.nan
            continue
        sub = inv_sqrt(s[np.ix_(mask, mask)])
        wm = r[np.ix_(rows, np.flatnonzero(mask))] @ sub.T
        w[np.ix_(rows, np.flatnonzero(mask))] = wm
        energy[rows] = ((wm * wm).sum(axis=1) - m) / np.sqrt(2 * m)
    return w, energy


def side_residuals(obs: SideObserver, conveyor: Conveyor, recording: Recording,
                   side: str) -> SideResiduals:
    """Run ``obs`` over ``recording``'s sensors on ``side``; return its residual streams.

    The observer starts from the rest state at the configured pretension (recordings start at
    standstill; a start-up transient is excluded by arming later, see :mod:`.detector`).  A
    reading whose innovation exceeds :func:`~chainwatch.tdea.outlier_gate_n` is refused
    (treated as missing).
    """
    have, measured = recording.measured(side)
    missing = [p for p in obs.points if p not in have]
    if missing:
        raise ConfigError(f"recording: no column 'tension_{side}_{missing[0]}' (sensors "
                          f"recorded on the {side} chain: {have or 'none'})")
    y = measured[:, [have.index(p) for p in obs.points]]
    y = y - conveyor.sensor_offsets_n(side, obs.points)
    u = drive_inputs(recording, conveyor.spec.num_chains)
    model = obs.setup.model
    pretension = conveyor.spec.tension.pretension_n
    speed0 = float(recording.drive["speed_head"][0]) * conveyor.pitch_radius_m
    if abs(speed0) < 0.01 * conveyor.chain_speed_m_s:
        z0 = model.rest_state(pretension)
    else:
        z0 = model.steady_state(model.steady_torques(speed0, conveyor.torque_shares), pretension)
    res = estimate(obs.compiled, y, u, z0=obs.setup.initial_state(z0),
                   gate_n=outlier_gate_n(conveyor))
    w, energy = _whiten(res.innovations, obs.s, obs.s_inv_sqrt)
    return SideResiduals(side, obs.points, res.innovations, w, energy, res.tensions)
