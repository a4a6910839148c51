"""Hypothesis bank from the conveyor's model: fault signatures without the prototype.

:func:`~chainwatch.detection.training.build_bank` measures the chain-fault signatures on the virtual
prototype, so they carry the prototype's own physics (its scrapers, teeth, drives and faults'
shapes).  :func:`build_model_bank` derives them from the observer's own model of the
description (:mod:`chainwatch.model`, eqs 1-4: its elements' masses, links and resistance)
instead, for a single-chain conveyor:

* **breakage** at contact point p: link p loses its stiffness and damping at the onset, from
  the model's steady running.  A sensor on the broken link reads zero from then on.  Scale:
  the model's steady tension T_p (N), fitted with a magnitude within ``BREAKAGE_MAGNITUDE``
  of it (``Bank.magnitude_range``): a breakage releases the tension there, which the model
  knows to within its own error, so a small sharp change (a stuck flight, or a weak early fit
  of the onset search) is not a breakage.
* **stuck** (a stuck scraper / flight) at p: a resisting force of ``TEMPLATE_STUCK_N`` at the
  contact (half on each of its two elements), rising linearly over each of ``stuck_rises_s``
  (the rise is a nuisance parameter, the bank's "phase"; a step by default as well as the
  prototype's 0.1 s); scale ``TEMPLATE_STUCK_N``, fitted with a force of at most
  ``STUCK_FORCE_MAX`` x T_p: the force sends a drop of F / 2 back along the chain behind the
  flight, which goes slack beyond that (as behind a breakage), where the template, scaled
  linearly, no longer holds.
* **jam** at p: link p's stiffness and damping x ``TEMPLATE_JAM_FACTOR`` from the steady state
  (its tension x the factor at once); scale 1 - 1 / factor.

The model's equations are linear; its signature runs add the one physical limit they lack: a
link carries no compression (a chain cannot push; T = max(0, k e + c (v_{i+1} - v_i)),
:func:`_slack_run`).  After a breakage the chain behind it, whose tension was below the
released one (on the carrying strand everything towards the tail), goes slack; the linear
equations put its tension below zero, and the piece between a breakage and a held sprocket
rang, so such a breakage fitted a stuck flight better than a breakage.

The drives are speed-controlled (:class:`chainwatch.conveyor.Drive`); over the signature's
window they are taken as *holding their speed*: each sprocket element gets a damper of
``DRIVE_HOLD_FACTOR`` x the chain's wave impedance at it, sqrt(k m) summed over the two strands
(a tension wave is reflected from it as from a held end), and the torque that damper needs is
the drive torque's change, which the observers are fed as they are fed the measured torques.
Held speed is the limit of a stiff speed loop; with the sprocket left free (torque held) the
drives' speeds swing several times what a speed-controlled drive shows, and the drive channels
then misplace a breakage near a sprocket.

Each signature is the observers' whitened innovation response to the runs' sensor-tension
and torque differences (:func:`~chainwatch.detection.training._linear_responses`, as for the
prototype's bank), and the drive residual channels' response
(:func:`~chainwatch.detection.streams.drive_stream`).  The runs are of the model's n
elements, all hypotheses at once, and take seconds, so every contact point gets its
hypotheses (``step`` 1) and the window can be as long as the conveyor needs
(:func:`model_window`).  The sensor hypotheses are the same exact ones as the prototype bank's.

A twin-chain conveyor is refused: the model is one chain loop, and the scrapers that couple
two chains (and move a breakage's load onto the other chain within metres) are not in it; its
bank is the prototype's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.detection.bank import (
    BANK_VERSION,
    TEMPLATE_JAM_FACTOR,
    TEMPLATE_STUCK_N,
    TEMPLATE_STUCK_RISE_S,
    Bank,
    sensor_hypotheses,
)
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.streams import DRIVE_GAP, DRIVE_REF, drive_stream
from chainwatch.detection.training import _PRE, TrainingConfig, _linear_responses
from chainwatch.errors import ConfigError
from chainwatch.points import to_index, to_indices
from chainwatch.tdea import observer_model

__all__ = ["BREAKAGE_MAGNITUDE", "DRIVE_HOLD_FACTOR", "MODEL_CLASSIFY_SAMPLES",
           "MODEL_PLACE_DEFER_S", "MODEL_SEARCH_MARGIN_S", "STUCK_FORCE_MAX", "blind_time_s",
           "build_model_bank", "model_settings", "model_window"]

#: The speed-holding damper of each drive, relative to the chain's wave impedance there.
DRIVE_HOLD_FACTOR = 100.0
#: Samples a signature runs past the longest time a fault can stay unseen (:func:`model_window`).
MODEL_CLASSIFY_SAMPLES = 60
#: Range of a model-bank breakage's magnitude (x the model's tension at its point).
BREAKAGE_MAGNITUDE = (0.5, 2.0)
#: Largest force of a model-bank stuck flight (x the model's tension at its point): beyond
#: it the chain behind the flight goes slack (its tension falls by F / 2).
STUCK_FORCE_MAX = 2.0
#: How long a model bank's classification may wait for the fault's type and place to settle
#: (``DetectorSettings.place_defer_s``, s).
MODEL_PLACE_DEFER_S = 0.02
#: Added to the blind time for a model bank's onset search (``cusum_search_s``, s).
MODEL_SEARCH_MARGIN_S = 0.01


def blind_time_s(conveyor: Any, sensors: dict[str, list[int]], *,
                 stiffness_factor: float = 1.0, mass_factor: float = 1.0) -> float:
    """Longest time (s) a chain fault can stay unseen: over the contact points, the wave
    travel time to the nearest witness, a tension sensor or a sprocket (the drives), along
    the ring either way, at the model's wave speed (link i takes sqrt(m_i / k_i) s)."""
    model = observer_model(conveyor, stiffness_factor=stiffness_factor, mass_factor=mass_factor)
    n = model.n
    k = model.stiffness_n_per_m
    if np.any(k <= 0):
        raise ConfigError("model bank: a link of the description has zero stiffness (a broken "
                          "link; --bank-source prototype)")
    hop = np.sqrt(model.mass_kg / k)  # across element j (0-based), about one link
    # witnesses as 0-based contact indices: the sensors, and the contacts beside each sprocket
    wit = {int(i) for pts in sensors.values() for i in to_indices(pts, n)}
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


def _slack_run(model: Any, z_ss: np.ndarray, k: np.ndarray, c: np.ndarray, force: np.ndarray,
               levels: np.ndarray, hold: np.ndarray, dt: float, window: int,
               sens_idx: dict[str, np.ndarray], drives: tuple[int, int]
               ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The model's elements from its steady state z_ss with per-run link stiffness and damping
    ``k``, ``c`` (B, n) and element forces ``force`` (B, n) x ``levels`` (B, W), links carrying
    no compression (a chain cannot push: T = max(0, k e + c (v_{i+1} - v_i))), the drives'
    holding dampers ``hold`` (n,) on their elements.  Symplectic Euler, the diagonal damping
    (resistance and the dampers) implicit, at a sub-step of a tenth of the fastest link's wave
    transit time.  Returns per side the sensor tensions (W, B, q) and the sprocket elements'
    speed changes (W, B, 2) at the samples 0..W-1 after the onset (before each step)."""
    n = model.n
    m = model.mass_kg
    f = model.resistance_n_s_per_m + hold
    e = np.tile(z_ss[:n], (k.shape[0], 1))
    v0 = z_ss[n:]
    v = np.tile(v0, (k.shape[0], 1))
    # the drives' steady forces: what balances the links and the resistance at z_ss
    t_ss = model.tensions(z_ss)
    drive = model.resistance_n_s_per_m * v0 - (t_ss - np.roll(t_ss, 1))
    transit = float(np.sqrt(np.min(m) / max(float(np.max(k)), 1e-300)))
    sub = max(1, int(np.ceil(dt / (0.1 * transit))))
    h = dt / sub
    ih, it = drives
    tens = {s: np.empty((window, k.shape[0], idx.size)) for s, idx in sens_idx.items()}
    vel = np.empty((window, k.shape[0], 2))
    for step_k in range(window):
        t_now = np.maximum(k * e + c * (np.roll(v, -1, axis=1) - v), 0.0)
        for s, idx in sens_idx.items():
            tens[s][step_k] = t_now[:, idx]
        vel[step_k, :, 0] = v[:, ih] - v0[ih]
        vel[step_k, :, 1] = v[:, it] - v0[it]
        fx = drive + force * levels[:, step_k:step_k + 1] + hold * v0
        for _ in range(sub):
            t_l = np.maximum(k * e + c * (np.roll(v, -1, axis=1) - v), 0.0)
            net = t_l - np.roll(t_l, 1, axis=1) + fx
            v = (m * v + h * net) / (m + h * f)
            e = e + h * (np.roll(v, -1, axis=1) - v)
    return tens, vel


def model_settings(conveyor: Any, sensors: dict[str, list[int]], **factors: float
                   ) -> dict[str, Any]:
    """Detector settings `chainwatch calibrate` gives a model bank unless told otherwise.

    * ``place_defer_s`` = ``MODEL_PLACE_DEFER_S``: the classification waits up to 20 ms for
      the fault's type and place to settle (the model's signatures fit a fault's first
      single-sensor milliseconds at several places, and as a breakage or a stuck flight,
      alike).
    * ``cusum_search_s`` = the blind time (:func:`blind_time_s`) + ``MODEL_SEARCH_MARGIN_S``,
      at least the default: a fault far from every witness is seen that long after its onset,
      so its onset is searched that far back (on the oracle plant's 400 m loop with 3 sensors,
      64 ms: breakages in the middle of the 49-point carrying-strand gap were placed 4-6
      points off with the default 40 ms, at their point with 74 ms).

    Chosen on the oracle plant's tuning runs (scatter seeds 321-323), see docs/decisions.md.
    """
    search = blind_time_s(conveyor, sensors, **factors) + MODEL_SEARCH_MARGIN_S
    return {"place_defer_s": MODEL_PLACE_DEFER_S,
            "cusum_search_s": round(max(DetectorSettings().cusum_search_s, search), 3)}


def build_model_bank(detector: Any, *, window: int | None = None, step: int = 1,
                     stuck_rises_s: tuple[float, ...] = (0.0, TEMPLATE_STUCK_RISE_S),
                     progress: bool = False) -> Bank:
    """The hypothesis bank of ``detector`` from its conveyor's model (module docstring).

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
    radius, radius_t = model.radius_head_m, model.radius_tail_m
    ih, it = model.head_element, model.tail_element
    z_ss = model.steady_state(model.steady_torques(conv.chain_speed_m_s, conv.torque_shares),
                              conv.spec.tension.pretension_n)
    t_ss = model.tensions(z_ss)
    k0, c0, m0 = model.stiffness_n_per_m, model.damping_n_s_per_m, model.mass_kg
    # the drives hold their speed: a stiff damper on each sprocket element
    hold = np.zeros(n)
    for j in (ih, it):
        hold[j] = DRIVE_HOLD_FACTOR * float(np.sqrt(k0[j] * m0[j]) + np.sqrt(k0[j - 1] * m0[j]))
    sens_idx = {s: np.array(detector.sensors[s], dtype=np.int64) - 1 for s in detector.sides}
    pts = list(range(1, n + 1, step))
    # every hypothesis of the batch: (kind, point, phase, scale, magnitude bound, link factor,
    # force level over the window)
    t_mid = (np.arange(window) + 0.5) * dt
    specs = []
    for p in pts:
        i = to_index(p, n)
        specs.append(("breakage", p, 0, float(t_ss[i]), BREAKAGE_MAGNITUDE, 0.0, None))
        specs.append(("jam", p, 0, 1.0 - 1.0 / TEMPLATE_JAM_FACTOR, (0.0, np.inf),
                      TEMPLATE_JAM_FACTOR, None))
        for ph, rise in enumerate(rises):
            level = np.ones(window) if rise <= 0 else np.minimum(1.0, t_mid / rise)
            specs.append(("stuck", p, ph, TEMPLATE_STUCK_N,
                          (0.0, STUCK_FORCE_MAX * max(float(t_ss[i]), 0.0) / TEMPLATE_STUCK_N), 1.0,
                          level))
    bar = None
    if progress:
        from rich.progress import Progress
        bar = Progress(transient=True)
        bar.start()
        task = bar.add_task("fault signatures from the conveyor's model", total=len(specs))
    out_t = {s: [] for s in detector.sides}
    out_v = []
    try:
        chunk = 256
        for c0_ in range(0, len(specs), chunk):
            part = specs[c0_:c0_ + chunk]
            kk = np.tile(k0, (len(part), 1))
            cc = np.tile(c0, (len(part), 1))
            force = np.zeros((len(part), n))
            levels = np.zeros((len(part), window))
            for r, (kind, p, _, _, _, factor, level) in enumerate(part):
                i = to_index(p, n)
                if kind == "stuck":
                    force[r, i] -= 0.5 * TEMPLATE_STUCK_N
                    force[r, (i + 1) % n] -= 0.5 * TEMPLATE_STUCK_N
                    levels[r] = level
                else:
                    kk[r, i] *= factor
                    cc[r, i] *= factor
            tens, vel = _slack_run(model, z_ss, kk, cc, force, levels, hold, dt, window,
                                   sens_idx, (ih, it))
            for s in detector.sides:
                out_t[s].append(tens[s])
            out_v.append(vel)
            if bar is not None:
                bar.advance(task, len(part))
    finally:
        if bar is not None:
            bar.stop()
    tens = {s: np.concatenate(out_t[s], axis=1) for s in detector.sides}  # (W, H, q)
    vel = np.concatenate(out_v, axis=1)  # (W, H, 2) sprocket chain speed changes (m/s)
    hist = DRIVE_GAP + DRIVE_REF
    kinds, points, phases, scales, caps = [], [], [], [], []
    dys: list[dict[str, np.ndarray]] = []
    dus: list[np.ndarray] = []
    dds: list[np.ndarray] = []
    for r, (kind, p, ph, scale, cap, _, _) in enumerate(specs):
        dy = {s: np.vstack([np.zeros((_PRE, tens[s].shape[2])),
                            tens[s][:, r] - t_ss[sens_idx[s]]]) for s in detector.sides}
        dv = np.vstack([np.zeros((_PRE, 2)), vel[:, r]])
        omega = dv / np.array([radius, radius_t])
        # the holding dampers' force -b dv on each sprocket element, as a drive torque
        du = np.column_stack([-hold[ih] * dv[:, 0] * radius, -hold[it] * dv[:, 1] * radius_t])
        dd = np.vstack([np.zeros((hist, 4)), np.column_stack([du, omega])])
        dys.append(dy)
        dus.append(du)
        dds.append(drive_stream(dd)[hist + _PRE:])
        kinds.append(kind)
        points.append(p)
        phases.append(ph)
        scales.append(scale)
        caps.append(cap)
    sigs = list(_linear_responses(detector, dys, dus))
    sides = [side] * len(kinds)
    chans = [-1] * len(kinds)
    sensor = sensor_hypotheses(detector, window)
    for acc, more in zip((sigs, dds, kinds, sides, points, chans, phases, scales), sensor,
                         strict=True):
        acc.extend(more)
    caps.extend([(-np.inf, np.inf)] * len(sensor[0]))
    meta = {"version": BANK_VERSION, "source": "conveyor model", "conveyor": conv.name,
            "sensors": detector.sensors, "window": window, "step": step,
            "onsets_s": [float(detector.arm_time_s)],
            "scraper_period_s": TrainingConfig().scraper_period_s(conv),
            "stiffness_factor": detector.stiffness_factor,
            "mass_factor": detector.mass_factor,
            "drives": f"speed held (damper {DRIVE_HOLD_FACTOR:g} x the wave impedance)",
            "stuck_rises_s": list(rises), "stuck_force_max": "twice the model's tension there",
            "breakage_magnitude": list(BREAKAGE_MAGNITUDE), "slack": "links carry no compression",
            "template": {"jam_factor": TEMPLATE_JAM_FACTOR, "stuck_n": TEMPLATE_STUCK_N}}
    return Bank(np.array(kinds), np.array(sides), np.array(points, dtype=np.int64),
                np.array(chans, dtype=np.int64), np.stack(sigs), np.array(scales, dtype=float),
                dt, meta, np.array(phases, dtype=np.int64), np.stack(dds),
                np.array(caps, dtype=float).reshape(-1, 2))
