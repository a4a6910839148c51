"""Hypothesis bank: the innovation signature of every fault hypothesis, and its windowed GLR.

A hypothesis h is (type, side, point): a chain fault (``breakage``, ``stuck``, ``jam``) on one
chain at one contact point, or a ``sensor`` fault (bias step or drift ramp) on one channel.  Its
signature s_h(k), k = 0..W-1, is the response of *both* observers' whitened innovations (2q
channels for q sensors per side) to that fault starting at k = 0.

Chain-fault signatures are measured on the virtual prototype, not derived from the linear
single-chain model: the real plant is a double chain coupled by stiff scrapers, which moves a
breakage's load onto the other chain within metres, and the linear model gets that wrong.  Each
signature is the difference of the innovations of a faulty and a fault-free run with the same
noise seed; the observer is linear, so the noise cancels exactly and what is left is the fault's
response (including the plant's nonlinearity at that operating point).  The prototype used for
the bank may be given the observer's own model error (a "digital twin" no better than the
observer), see :func:`build_bank`.  Sensor signatures are exact: the observer's response to a
unit bias step / unit drift ramp in one channel, computed with the linear observer alone.

Windowed GLR with unknown magnitude (Willsky-Jones): for whitened innovations w(k) and a window
starting at tau,

    lambda_h(tau) = (sum_k s_h(k) . w(tau + k))^2 / sum_k |s_h(k)|^2,   m_h = num / den,

and the most likely hypothesis maximises lambda (chain faults are fitted with m >= 0: a
breakage cannot un-break; sensor faults with either sign).  The fitted magnitude m gives the
severity (template level x m).  Hypotheses whose signature energy over the window is below
``min_energy`` are *undetectable* in that window (their response hides in the noise) and are
listed, not fitted.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError

__all__ = ["Bank", "GlrFit", "build_bank", "glr_fit", "load_bank"]

BANK_VERSION = 1
#: Template severities of the measured chain-fault signatures.
TEMPLATE_JAM_FACTOR = 1.5
TEMPLATE_STUCK_N = 50e3
TEMPLATE_STUCK_RISE_S = 0.1
TEMPLATE_BIAS_N = 5e3
TEMPLATE_DRIFT_N_S = 50e3
CHAIN_TYPES = ("breakage", "stuck", "jam")


@dataclass
class Bank:
    """Signatures of every hypothesis (see the module docstring).

    Attributes
    ----------
    kind : (H,) str array: ``breakage``, ``stuck``, ``jam``, ``sensor-bias``, ``sensor-drift``.
    side : (H,) str array.
    point : (H,) int array, 1-based contact point (sensor point for sensor hypotheses).
    channel : (H,) int array, channel index in the stacked [left; right] layout (-1 for chain).
    signatures : (H, W, C) whitened signatures per unit magnitude.
    scale : (H,) physical value of magnitude 1 (tension at the point for breakage (N), template
        force (N) for stuck, template (1 - 1/factor) for jam, template bias (N) or drift rate (N/s)
        for sensors).
    dt : sample interval (s).
    meta : JSON-ready description (conveyor, sensors, model error, version).
    """

    kind: np.ndarray
    side: np.ndarray
    point: np.ndarray
    channel: np.ndarray
    signatures: np.ndarray
    scale: np.ndarray
    dt: float
    meta: dict[str, Any]

    @property
    def window(self) -> int:
        return int(self.signatures.shape[1])

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, kind=self.kind, side=self.side, point=self.point,
                            channel=self.channel, signatures=self.signatures, scale=self.scale,
                            dt=self.dt, meta=json.dumps(self.meta))
        tmp.replace(path)
        return path


def load_bank(path: str | Path) -> Bank:
    """Read a bank written by :meth:`Bank.save`."""
    with np.load(Path(path), allow_pickle=False) as f:
        return Bank(f["kind"].astype(str), f["side"].astype(str), f["point"], f["channel"],
                    f["signatures"], f["scale"], float(f["dt"]), json.loads(str(f["meta"])))


def bank_key(conveyor: Conveyor, sensors: dict[str, list[int]], dt: float, window: int,
             step: int, stiffness_factor: float, mass_factor: float) -> str:
    """Hash naming a bank: same description, layout, rate and settings give the same key."""
    text = json.dumps([BANK_VERSION, conveyor.spec.model_dump(mode="json"), sensors, dt, window,
                       step, stiffness_factor, mass_factor], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _twin(conveyor: Conveyor, stiffness_factor: float, mass_factor: float) -> Conveyor:
    if stiffness_factor == 1.0 and mass_factor == 1.0:
        return conveyor
    chain = conveyor.spec.chain.model_dump()
    chain["axial_stiffness_n"] *= stiffness_factor
    chain["mass_per_m_kg"] *= mass_factor
    return conveyor.replace(chain=chain)


def build_bank(detector: Any, *, window: int = 60, step: int = 2, onset_s: float | None = None,
               progress: bool = False, seed: int = 7,
               twin_speed: tuple[float, ...] = (1.0,)) -> Bank:
    """Measure the signature of every hypothesis for ``detector``'s conveyor and layout.

    Parameters
    ----------
    detector : :class:`chainwatch.detection.detector.Detector`
        Gives the conveyor, the sensors per side, the observers and their model error.
    window : int
        Signature length W (samples).
    step : int
        Spacing of the chain-fault positions (contact points 1, 1 + step, ...).
    onset_s : float, optional
        Fault onset in the bank's runs (default: start-up ramp + 0.6 s).
    progress : bool
        Show a rich progress bar.
    twin_speed : tuple of float
        Wave-speed factors of the twins the breakage and stuck signatures are measured on
        (relative to the observer's model; stiffness scaled by the square); several twins
        make the speed a nuisance parameter of the GLR (max over the twins).  Experimental:
        on paper_lab with -10 % model error (breakages located 6-11 points off) the twins
        (0.9, 1.0, 1.1) did not change the location errors, so the wave speed is not what
        limits location there; the default is one twin.
    """
    from chainwatch.prototype import simulate

    conv = detector.conveyor
    twin = _twin(conv, detector.stiffness_factor, detector.mass_factor)
    rate = 1.0 / detector.dt
    ramp = max(conv.spec.drives.head.ramp_s, conv.spec.drives.tail.ramp_s)
    t0 = float(onset_s if onset_s is not None else ramp + 0.6)
    k0 = round(t0 * rate)
    t0 = k0 / rate
    duration = (k0 + window + 1) / rate
    sensors = detector.sensors
    n = conv.n
    points = list(range(1, n + 1, step))
    twins = {1.0: twin}
    for f in twin_speed:
        if float(f) not in twins:
            twins[float(f)] = _twin(conv, detector.stiffness_factor * float(f) ** 2,
                                    detector.mass_factor)
    w_noms, truths = {}, {}
    for f, tw in twins.items():
        nominal = simulate(tw, duration, rate, seed, sensors=sensors)
        w_noms[f] = detector.whitened_stack(nominal)[k0:k0 + window]
        truths[f] = nominal.true_tension
    specs = []
    for kind in CHAIN_TYPES:
        for f in (sorted(twins) if kind != "jam" else [1.0]):
            for side in detector.sides:
                for p in points:
                    specs.append((kind, side, p, f))
    kinds, sides, pts, chans, sigs, scales = [], [], [], [], [], []
    bar = None
    if progress:
        from rich.progress import Progress
        bar = Progress(transient=True)
        bar.start()
        task = bar.add_task("measuring fault signatures", total=len(specs))
    try:
        for kind, side, p, f_tw in specs:
            truth = truths[f_tw]
            if kind == "breakage":
                f = f"breakage:{side}:{p}@{t0:.6f}"
                scale = float(truth[side][k0 - 1, p - 1])
            elif kind == "stuck":
                f = f"stuck:{side}:{p}@{t0:.6f}:{TEMPLATE_STUCK_N:g}N:{TEMPLATE_STUCK_RISE_S:g}s"
                scale = TEMPLATE_STUCK_N
            else:
                f = f"jam:{side}:{p}@{t0:.6f}:x{TEMPLATE_JAM_FACTOR:g}"
                scale = 1.0 - 1.0 / TEMPLATE_JAM_FACTOR
            rec = simulate(twins[f_tw], duration, rate, seed, sensors=sensors, faults=[f])
            sig = detector.whitened_stack(rec)[k0:k0 + window] - w_noms[f_tw]
            kinds.append(kind)
            sides.append(side)
            pts.append(p)
            chans.append(-1)
            sigs.append(sig)
            scales.append(scale)
            if bar is not None:
                bar.advance(task)
    finally:
        if bar is not None:
            bar.stop()
    # sensor hypotheses: exact linear responses of the observers
    for kind, level in (("sensor-bias", TEMPLATE_BIAS_N), ("sensor-drift", TEMPLATE_DRIFT_N_S)):
        for c, (side, p) in enumerate(detector.channels):
            sigs.append(level * detector.sensor_signature(c, window,
                                                          ramp=kind == "sensor-drift"))
            kinds.append(kind)
            sides.append(side)
            pts.append(p)
            chans.append(c)
            scales.append(level)
    meta = {"version": BANK_VERSION, "conveyor": conv.name, "sensors": sensors,
            "window": window, "step": step, "onset_s": t0, "seed": seed,
            "twin_speed": sorted(twins),
            "stiffness_factor": detector.stiffness_factor,
            "mass_factor": detector.mass_factor,
            "template": {"jam_factor": TEMPLATE_JAM_FACTOR, "stuck_n": TEMPLATE_STUCK_N,
                         "stuck_rise_s": TEMPLATE_STUCK_RISE_S}}
    return Bank(np.array(kinds), np.array(sides), np.array(pts, dtype=np.int64),
                np.array(chans, dtype=np.int64), np.stack(sigs), np.array(scales, dtype=float),
                detector.dt, meta)


@dataclass
class GlrFit:
    """Result of :func:`glr_fit` over a set of candidate window starts.

    Attributes
    ----------
    lam : (H,) best GLR statistic per hypothesis (over the window starts).
    magnitude : (H,) fitted magnitude at that start.
    start : (H,) best window start (sample index).
    energy : (H,) signature energy sum |s|^2 over the window used.
    detectable : (H,) energy >= min_energy.
    length : window length used (samples).
    """

    lam: np.ndarray
    magnitude: np.ndarray
    start: np.ndarray
    energy: np.ndarray
    detectable: np.ndarray
    length: int


def glr_fit(bank: Bank, w: np.ndarray, starts: np.ndarray, end: int, *,
            min_energy: float = 9.0) -> GlrFit:
    """Windowed GLR of every hypothesis of ``bank`` on whitened innovations ``w`` (T, C).

    Windows run from each candidate start tau in ``starts`` to ``end`` (exclusive), at most
    ``bank.window`` samples.  Chain hypotheses are fitted with magnitude >= 0.
    """
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size == 0:
        raise ConfigError("glr: no candidate window start")
    h_count = bank.kind.size
    best = np.full(h_count, -np.inf)
    mag = np.zeros(h_count)
    st = np.zeros(h_count, dtype=np.int64)
    en = np.zeros(h_count)
    chain = np.isin(bank.kind, CHAIN_TYPES)
    length = 0
    for tau in starts:
        length = int(min(end - tau, bank.window))
        if length <= 0:
            continue
        seg = np.nan_to_num(w[tau:tau + length])
        s = bank.signatures[:, :length, :]
        num = np.einsum("hkc,kc->h", s, seg)
        den = np.einsum("hkc,hkc->h", s, s)
        m = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
        lam = np.where(den > 0, num * m, 0.0)
        lam = np.where(chain & (m < 0), 0.0, lam)
        better = lam > best
        best = np.where(better, lam, best)
        mag = np.where(better, m, mag)
        st = np.where(better, tau, st)
        en = np.where(better, den, en)
    return GlrFit(best, mag, st, en, en >= min_energy, length)
