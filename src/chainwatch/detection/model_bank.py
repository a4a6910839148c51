"""Hypothesis bank from the conveyor's linear model: fault signatures without the prototype.

:func:`~chainwatch.detection.bank.build_bank` measures the chain-fault signatures on the virtual
prototype, so they carry the prototype's own physics (its scrapers, teeth, drives and faults'
shapes).  :func:`build_model_bank` derives them from the observer's own linear model of the
description (:mod:`chainwatch.model`, eqs 1-6) instead, for a single-chain conveyor:

* **breakage** at contact point p: link p loses its stiffness and damping at the onset, from
  the model's steady running (its tension T_p goes to zero); the plant's state difference obeys
  z' = A_f z + (A_f - A) z_ss, exactly, with A_f the model with the broken link.  A sensor on
  the broken link reads zero from then on.  Scale: the model's steady tension T_p (N).
* **stuck** (a stuck scraper / flight) at p: a resisting force of ``TEMPLATE_STUCK_N`` at the
  contact (half on each of its two elements), rising linearly over each of ``stuck_rises_s``
  (the rise is a nuisance parameter, the bank's "phase"; a step by default as well as the
  prototype's 0.1 s); scale ``TEMPLATE_STUCK_N``.
* **jam** at p: link p's stiffness and damping x ``TEMPLATE_JAM_FACTOR`` from the steady state
  (its tension x the factor at once); scale 1 - 1 / factor.

The drives are speed-controlled (:class:`chainwatch.conveyor.Drive`); over the signature's
window they are taken as *holding their speed*: each sprocket element gets a damper of
``DRIVE_HOLD_FACTOR`` x the chain's wave impedance at it, sqrt(k m) summed over the two strands
(a tension wave is reflected from it as from a held end), and the torque that damper needs is
the drive torque's change, which the observers are fed as they are fed the measured torques.
Held speed is the limit of a stiff speed loop; with the sprocket left free (torque held) the
drives' speeds swing several times what a speed-controlled drive shows, and the drive channels
then misplace a breakage near a sprocket (the oracle plant: a breakage at point 10 fitted with
a fifth of its magnitude, dominated by the tail drive's speed channel).

Each signature is the observers' whitened innovation response to the plant's sensor-tension
and torque differences (:func:`~chainwatch.detection.bank._linear_responses`, as for the
prototype's bank), and the drive residual channels' response
(:func:`~chainwatch.detection.calibration.drive_stream`).  No simulation is run: the bank costs
one matrix exponential per breakage and jam position and takes seconds, so every contact point
gets its hypotheses (``step`` 1) and the window can be as long as the conveyor needs
(:func:`model_window`).  The sensor hypotheses are the same exact ones as the prototype bank's.

A twin-chain conveyor is refused: the linear model is one chain loop, and the scrapers that
couple two chains (and move a breakage's load onto the other chain within metres) are not in
it; its bank is the prototype's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.detection.bank import (
    _PRE,
    BANK_VERSION,
    TEMPLATE_BIAS_N,
    TEMPLATE_DRIFT_N_S,
    TEMPLATE_JAM_FACTOR,
    TEMPLATE_STUCK_N,
    TEMPLATE_STUCK_RISE_S,
    Bank,
    TrainingConfig,
    _linear_responses,
)
from chainwatch.errors import ConfigError

__all__ = ["DRIVE_HOLD_FACTOR", "MODEL_CLASSIFY_SAMPLES", "MODEL_SETTINGS", "blind_time_s",
           "build_model_bank", "model_window"]

#: The speed-holding damper of each drive, relative to the chain's wave impedance there.
DRIVE_HOLD_FACTOR = 100.0
#: Samples a signature runs past the longest time a fault can stay unseen (:func:`model_window`).
MODEL_CLASSIFY_SAMPLES = 60
#: Detector settings `chainwatch calibrate` gives a model bank unless told otherwise: the
#: classification waits up to 40 ms after the fitted onset for the place to settle
#: (:class:`~chainwatch.detection.detector.DetectorSettings`, ``place_defer_s``; the model's
#: signatures fit a fault's first single-sensor milliseconds at several places alike).
MODEL_SETTINGS: dict[str, Any] = {"place_defer_s": 0.04}


def blind_time_s(conveyor: Any, sensors: dict[str, list[int]], *,
                 stiffness_factor: float = 1.0, mass_factor: float = 1.0) -> float:
    """Longest time (s) a chain fault can stay unseen: over the contact points, the wave
    travel time to the nearest witness, a tension sensor or a sprocket (the drives), along
    the ring either way, at the model's wave speed (link i takes sqrt(m_i / k_i) s)."""
    from chainwatch.tdea import observer_model

    model = observer_model(conveyor, stiffness_factor=stiffness_factor, mass_factor=mass_factor)
    n = model.n
    k = model.stiffness_n_per_m
    if np.any(k <= 0):
        raise ConfigError("model bank: a link of the description has zero stiffness")
    hop = np.sqrt(model.mass_kg / k)  # across element j (0-based), about one link
    # witnesses as 0-based contact indices: the sensors, and the contacts beside each sprocket
    wit = {p - 1 for pts in sensors.values() for p in pts}
    wit |= {n - 1, 0, model.head_element - 1, model.head_element}
    # cum[i]: time from contact 0 to contact i, across elements 1..i (0-based contact i joins
    # elements i and i + 1)
    cum = np.concatenate([[0.0], np.cumsum(np.roll(hop, -1))])
    total = float(cum[n])
    worst = 0.0
    for i in range(n):
        best = np.inf
        for j in wit:
            d = abs(cum[i] - cum[j])
            best = min(best, d, total - d)
        worst = max(worst, best)
    return float(worst)


def model_window(conveyor: Any, sensors: dict[str, list[int]], dt: float, **factors: float
                 ) -> int:
    """Signature length (samples) of the model bank: the longest time a fault stays unseen
    (:func:`blind_time_s`) plus ``MODEL_CLASSIFY_SAMPLES``, so that a fault anywhere has that
    much of its response at a witness inside the window."""
    return int(np.ceil(blind_time_s(conveyor, sensors, **factors) / dt)) + MODEL_CLASSIFY_SAMPLES


def build_model_bank(detector: Any, *, window: int | None = None, step: int = 1,
                     stuck_rises_s: tuple[float, ...] = (0.0, TEMPLATE_STUCK_RISE_S),
                     progress: bool = False) -> Bank:
    """The hypothesis bank of ``detector`` from its conveyor's linear model (module docstring).

    Parameters
    ----------
    detector : :class:`chainwatch.detection.detector.Detector`
        Of a single-chain conveyor; gives the observers (their model, with any deliberate
        model error, is the plant the signatures are computed on) and the sensors.
    window : int, optional
        Signature length W (samples); default :func:`model_window`.
    step : int
        Spacing of the chain-fault positions (contact points 1, 1 + step, ...).
    stuck_rises_s : tuple of float
        Rise times (s, >= 0) of the stuck hypotheses' force, one "phase" each.
    progress : bool
        Show a rich progress bar.

    Raises
    ------
    ConfigError
        For a twin-chain conveyor, a window under 10 samples, a step under 1 or a negative
        rise time.
    """
    from chainwatch.detection.calibration import DRIVE_GAP, DRIVE_REF, drive_stream
    from chainwatch.discretise import zoh
    from chainwatch.model import ChainModel

    conv = detector.conveyor
    if conv.spec.num_chains != 1:
        raise ConfigError("model bank: the linear model is one chain loop, without the scrapers "
                          "that couple two chains; a twin-chain conveyor's bank is the "
                          "prototype's (--bank-source prototype)")
    if not (isinstance(step, int) and step >= 1):
        raise ConfigError(f"model bank: step must be an integer >= 1 (got {step!r})")
    rises = tuple(float(r) for r in stuck_rises_s)
    if not rises or any(not (np.isfinite(r) and r >= 0) for r in rises):
        raise ConfigError(f"model bank: stuck_rises_s must be rise times >= 0 s (got "
                          f"{stuck_rises_s!r})")
    dt = float(detector.dt)
    if window is None:
        window = model_window(conv, detector.sensors, dt,
                              stiffness_factor=detector.stiffness_factor,
                              mass_factor=detector.mass_factor)
    if not (isinstance(window, (int, np.integer)) and window >= 10):
        raise ConfigError(f"model bank: window must be an integer >= 10 samples (got {window!r})")
    window = int(window)
    side = detector.sides[0]
    model = detector.observers[side].setup.model
    n = model.n
    radius = model.radius_head_m
    ih, it = model.head_element, model.tail_element
    z_ss = model.steady_state(model.steady_torques(conv.chain_speed_m_s, conv.torque_shares),
                              conv.spec.tension.pretension_n)
    t_ss = model.tensions(z_ss)
    k0, c0, m0 = model.stiffness_n_per_m, model.damping_n_s_per_m, model.mass_kg
    # the drives hold their speed: a stiff damper on each sprocket element
    hold = np.zeros(n)
    for j in (ih, it):
        hold[j] = DRIVE_HOLD_FACTOR * float(np.sqrt(k0[j] * m0[j]) + np.sqrt(k0[j - 1] * m0[j]))
    res = model.resistance_n_s_per_m + hold
    plant = ChainModel(m0, k0, c0, res, radius, model.radius_tail_m)
    a_plant = plant.A.toarray()
    per_force = np.zeros((2 * n, n))
    per_force[n:, :] = np.diag(1.0 / m0)
    ad, gd = zoh(a_plant, per_force, dt)
    h_sens = {s: model.tension_output(detector.sensors[s]).toarray() for s in detector.sides}
    h_speed = model.speed_output().toarray()  # (2, 2n): omega_head, omega_tail
    hist = DRIVE_GAP + DRIVE_REF
    on = (np.arange(window + _PRE) >= _PRE)[:, None]
    kinds: list[str] = []
    points: list[int] = []
    phases: list[int] = []
    scales: list[float] = []
    dys: list[dict[str, np.ndarray]] = []
    dus: list[np.ndarray] = []
    dds: list[np.ndarray] = []

    def record(kind: str, p: int, phase: int, scale: float, traj: np.ndarray,
               h_out: dict[str, np.ndarray] | None = None) -> None:
        z = np.vstack([np.zeros((_PRE, 2 * n)), traj])
        dy = {}
        for s in detector.sides:
            if h_out is None:
                dy[s] = z @ h_sens[s].T
            else:  # the faulty plant's sensor map, its steady part changed from the onset
                dy[s] = z @ h_out[s].T + np.where(on, (h_out[s] - h_sens[s]) @ z_ss, 0.0)
        omega = z @ h_speed.T
        # the holding dampers' force -b v on each sprocket element, as a drive torque
        du = np.column_stack([-hold[ih] * omega[:, 0] * radius * radius,
                              -hold[it] * omega[:, 1] * model.radius_tail_m ** 2])
        dd = np.vstack([np.zeros((hist, 4)), np.column_stack([du, omega])])
        dys.append(dy)
        dus.append(du)
        dds.append(drive_stream(dd)[hist + _PRE:])
        kinds.append(kind)
        points.append(p)
        phases.append(phase)
        scales.append(scale)

    def run(a_d: np.ndarray, drive: np.ndarray) -> np.ndarray:
        x = np.zeros(2 * n)
        out = np.empty((window, 2 * n))
        for k in range(window):
            out[k] = x
            x = a_d @ x + drive[k]
        return out

    pts = list(range(1, n + 1, step))
    bar = None
    if progress:
        from rich.progress import Progress
        bar = Progress(transient=True)
        bar.start()
        task = bar.add_task("fault signatures from the linear model", total=len(pts))
    try:
        for p in pts:
            i = p - 1
            for kind, factor in (("breakage", 0.0), ("jam", TEMPLATE_JAM_FACTOR)):
                k, c = k0.copy(), c0.copy()
                k[i] *= factor
                c[i] *= factor
                faulty = ChainModel(m0, k, c, res, radius, model.radius_tail_m)
                a_f = faulty.A.toarray()
                ad_f, bd_f = zoh(a_f, ((a_f - a_plant) @ z_ss)[:, None], dt)
                traj = run(ad_f, np.broadcast_to(bd_f[:, 0], (window, 2 * n)))
                h_out = {s: faulty.tension_output(detector.sensors[s]).toarray()
                         for s in detector.sides}
                scale = float(t_ss[i]) if kind == "breakage" else 1.0 - 1.0 / factor
                record(kind, p, 0, scale, traj, h_out)
            force = np.zeros(n)
            force[i] -= 0.5
            force[(i + 1) % n] -= 0.5
            g = gd @ force * TEMPLATE_STUCK_N
            for ph, rise in enumerate(rises):
                t = (np.arange(window) + 0.5) * dt
                level = np.ones(window) if rise <= 0 else np.minimum(1.0, t / rise)
                record("stuck", p, ph, TEMPLATE_STUCK_N, run(ad, level[:, None] * g[None, :]))
            if bar is not None:
                bar.advance(task)
    finally:
        if bar is not None:
            bar.stop()
    sigs = list(_linear_responses(detector, dys, dus))
    sides = [side] * len(kinds)
    chans = [-1] * len(kinds)
    for kind, level in (("sensor-bias", TEMPLATE_BIAS_N), ("sensor-drift", TEMPLATE_DRIFT_N_S)):
        for ch, (sd, p) in enumerate(detector.channels):
            sigs.append(level * detector.sensor_signature(ch, window,
                                                          ramp=kind == "sensor-drift"))
            dds.append(np.zeros((window, 4)))
            kinds.append(kind)
            sides.append(sd)
            points.append(p)
            chans.append(ch)
            phases.append(-1)
            scales.append(level)
    meta = {"version": BANK_VERSION, "source": "linear model", "conveyor": conv.name,
            "sensors": detector.sensors, "window": window, "step": step,
            "onsets_s": [float(detector.arm_time_s)],
            "scraper_period_s": TrainingConfig().scraper_period_s(conv),
            "stiffness_factor": detector.stiffness_factor,
            "mass_factor": detector.mass_factor,
            "drives": f"speed held (damper {DRIVE_HOLD_FACTOR:g} x the wave impedance)",
            "stuck_rises_s": list(rises),
            "template": {"jam_factor": TEMPLATE_JAM_FACTOR, "stuck_n": TEMPLATE_STUCK_N}}
    return Bank(np.array(kinds), np.array(sides), np.array(points, dtype=np.int64),
                np.array(chans, dtype=np.int64), np.stack(sigs), np.array(scales, dtype=float),
                dt, meta, np.array(phases, dtype=np.int64), np.stack(dds))
