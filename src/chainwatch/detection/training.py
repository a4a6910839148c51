"""The prototype runs the calibration needs: fault-free nominal recordings to fit the
thresholds on (:func:`nominal_recordings`), and the training runs that measure the chain-fault
signatures of the hypothesis bank (:func:`build_bank`, on a prototype deliberately unlike the
evaluation runs, :class:`TrainingConfig`).

Fit-time only: the detector that runs on a recording never imports this module.  The bank
these runs fill is :class:`~chainwatch.detection.bank.Bank`; a single chain's signatures come
from its model instead (:mod:`chainwatch.detection.model_bank`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.detection.bank import (
    BANK_VERSION,
    CHAIN_TYPES,
    TEMPLATE_JAM_FACTOR,
    TEMPLATE_STUCK_N,
    TEMPLATE_STUCK_RISE_S,
    Bank,
    sensor_hypotheses,
)
from chainwatch.detection.streams import DRIVE_GAP, DRIVE_REF, drive_columns, drive_stream
from chainwatch.errors import ConfigError
from chainwatch.estimation import estimate
from chainwatch.points import to_index
from chainwatch.prototype.drives import DriveOptions
from chainwatch.prototype.physics import PhysicsOptions, build_params
from chainwatch.prototype.scenario import CoalProfile, simulate
from chainwatch.prototype.sensors import SensorModel
from chainwatch.tdea import drive_inputs

__all__ = ["TrainingConfig", "bank_step_within", "build_bank", "nominal_recordings",
           "training_cost_body_s", "training_onsets"]


@dataclass(frozen=True)
class TrainingConfig:
    """The configuration the chain-fault signatures are measured on (the "training" prototype).

    Deliberately unlike any evaluation run, so that a campaign on the prototype is an
    independent check and not a replay of the bank's own runs: the prototype's modelling
    choices that the conveyor description does not fix are all off by a stated factor, the
    coal load is one constant value, and the noise seed is of its own family.

    Attributes
    ----------
    scraper_stiffness_factor : scraper (left-right coupling) stiffness relative to the
        prototype's default EA / (2 p).
    tooth_stiffness_factor : sprocket tooth contact stiffness relative to the default EA / (2 p).
    v_eps_factor : friction smoothing speed relative to the default ``v_eps_m_s``.
    takeup_stiffness_factor : take-up cylinder stiffness relative to the default.
    coal_kg_per_m : constant coal load of the training runs (kg/m, whole conveyor).
    seed : noise seed of the training runs (cancels in the signatures; stated for
        reproducibility).
    phases : onsets per scraper period: the signature of a fault depends on where the scrapers
        are relative to the fault and the sensors when it happens (the chain moves them one
        scraper spacing every spacing / speed seconds), so each chain hypothesis is measured at
        ``phases`` onsets evenly spread over one scraper period and the phase is a nuisance
        parameter of the GLR (max over the phases).
    """

    scraper_stiffness_factor: float = 0.8
    tooth_stiffness_factor: float = 1.25
    v_eps_factor: float = 2.0
    takeup_stiffness_factor: float = 0.8
    coal_kg_per_m: float = 100.0
    seed: int = 880_001
    phases: int = 4

    def __post_init__(self) -> None:
        for name in ("scraper_stiffness_factor", "tooth_stiffness_factor", "v_eps_factor",
                     "takeup_stiffness_factor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"bank training.{name}: must be a positive number (got {v!r})")
        if not (np.isfinite(self.coal_kg_per_m) and self.coal_kg_per_m >= 0):
            raise ConfigError("bank training.coal_kg_per_m: must be >= 0")
        if not isinstance(self.phases, int) or self.phases < 1:
            raise ConfigError("bank training.phases: must be a positive integer")

    def as_json(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def physics(self, conveyor: Conveyor) -> Any:
        """The :class:`~chainwatch.prototype.physics.PhysicsOptions` of the training runs."""
        ref = PhysicsOptions()
        k_default = conveyor.spec.chain.ea_n / (2 * conveyor.spec.chain.pitch_m)
        return PhysicsOptions(
            refine=ref.refine,
            v_eps_m_s=ref.v_eps_m_s * self.v_eps_factor,
            scraper_stiffness_n_per_m=(ref.scraper_stiffness_n_per_m or k_default)
            * self.scraper_stiffness_factor,
            tooth_stiffness_n_per_m=(ref.tooth_stiffness_n_per_m or k_default)
            * self.tooth_stiffness_factor,
            takeup_stiffness_n_per_m=ref.takeup_stiffness_n_per_m * self.takeup_stiffness_factor,
            takeup_mass_kg=ref.takeup_mass_kg,
            takeup_damping_ratio=ref.takeup_damping_ratio,
        )

    def scraper_period_s(self, conveyor: Conveyor) -> float:
        """Time the chain takes to move one scraper spacing at its nominal speed (s)."""
        n_scr = max(1, round(conveyor.loop_length_m / conveyor.spec.load.scraper_spacing_m))
        return conveyor.loop_length_m / n_scr / conveyor.chain_speed_m_s


def _twin(conveyor: Conveyor, stiffness_factor: float, mass_factor: float) -> Conveyor:
    if stiffness_factor == 1.0 and mass_factor == 1.0:
        return conveyor
    chain = conveyor.spec.chain.model_dump()
    chain["axial_stiffness_n"] *= stiffness_factor
    chain["mass_per_m_kg"] *= mass_factor
    return conveyor.replace(chain=chain)


#: samples before the onset included in a signature run (the difference there must be zero)
_PRE = 2


def _difference_inputs(detector: Any, faulty: Any, nominal: Any, k0: int,
                       window: int) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Per side the measured-tension difference, the drive-input difference, and the drive
    residuals' response (window, 4) over samples k0 - _PRE .. k0 + window - 1 (faulty minus
    nominal run, same noise seed)."""
    sl = slice(k0 - _PRE, k0 + window)
    dy = {}
    for s in detector.sides:
        have_f, mf = faulty.measured(s)
        have_n, mn = nominal.measured(s)
        cols = [have_f.index(p) for p in detector.sensors[s]]
        dy[s] = mf[sl][:, cols] - mn[sl][:, [have_n.index(p) for p in detector.sensors[s]]]
    nc = detector.conveyor.spec.num_chains
    du = drive_inputs(faulty, nc)[sl] - drive_inputs(nominal, nc)[sl]
    dd = drive_columns(faulty)[sl] - drive_columns(nominal)[sl]
    pre = max([float(np.max(np.abs(v[:_PRE]))) for v in dy.values()]
              + [float(np.max(np.abs(du[:_PRE]))), float(np.max(np.abs(dd[:_PRE])))])
    if pre > 1e-6:
        raise ConfigError(f"bank: the faulty and nominal training runs differ before the onset "
                          f"({pre:g}); the signature would not be the fault's response")
    # the drive residual operator is linear and the difference is zero before the window:
    # applied to the window behind a zero history as long as its reference it gives the
    # fault's contribution exactly
    hist = DRIVE_GAP + DRIVE_REF
    dd = np.vstack([np.zeros((hist, dd.shape[1])), dd])
    return dy, du, drive_stream(dd)[hist + _PRE:]


def _linear_responses(detector: Any, dy: list[dict[str, np.ndarray]],
                      du: list[np.ndarray]) -> np.ndarray:
    """(B, L - _PRE, C) whitened innovation responses of the observers to input differences.

    The observers are linear, so the difference of the whitened innovations of a faulty and a
    nominal run equals the observers' response, from a zero state difference, to the
    differences of their inputs; the zero-input response (an affine part, if any) is removed.
    """
    b = len(du)
    if b == 0:
        return np.zeros((0, 0, detector.n_channels))
    u = np.stack(du)
    out = []
    for s in detector.sides:
        obs = detector.observers[s]
        y = np.stack([d[s] for d in dy])
        nz = obs.setup.observer.n_states
        res = estimate(obs.compiled, y, u, z0=np.zeros((b, nz)))
        zero = estimate(obs.compiled, np.zeros(y.shape[1:]), np.zeros(u.shape[1:]),
                        z0=np.zeros(nz))
        out.append((res.innovations - zero.innovations[None]) @ obs.s_inv_sqrt.T)
    return np.concatenate(out, axis=2)[:, _PRE:]


def training_onsets(conveyor: Conveyor, rate_hz: float, onset_s: float,
                    training: TrainingConfig | None = None) -> list[int]:
    """Sample indices of the training runs' fault onsets: ``onset_s`` and the others of
    ``training.phases`` spread over one scraper period after it."""
    tr = training or TrainingConfig()
    period = tr.scraper_period_s(conveyor)
    return sorted({round((onset_s + j * period / tr.phases) * rate_hz)
                   for j in range(tr.phases)})


def training_cost_body_s(conveyor: Conveyor, sensors: dict[str, list[int]], rate_hz: float,
                         onset_s: float, step: int, *, window: int = 60,
                         training: TrainingConfig | None = None) -> float:
    """What the training runs of :func:`build_bank` cost: prototype bodies x simulated
    seconds, summed over the runs (the simulation time is about proportional to it).

    One run per chain-fault hypothesis (kind, side, position every ``step`` points, phase),
    from start-up to the last onset + ``window``; the right chain's are mirrored from the
    left's where the layout allows (as :func:`build_bank` does).
    """
    tr = training or TrainingConfig()
    k0s = training_onsets(conveyor, rate_hz, onset_s, tr)
    duration = (max(k0s) + window + 1) / rate_hz
    bodies = build_params(conveyor, tr.physics(conveyor)).n_bodies * conveyor.spec.num_chains
    sides = [s for s, p in sensors.items() if p]
    mirror = (len(sides) == 2 and conveyor.spec.num_chains == 2
              and sensors["left"] == sensors["right"])
    runs = len(CHAIN_TYPES) * (1 if mirror else len(sides)) * len(range(1, conveyor.n + 1, step))
    return float(runs * len(k0s) * duration * bodies)


def bank_step_within(conveyor: Conveyor, sensors: dict[str, list[int]], rate_hz: float,
                     onset_s: float, budget_body_s: float, *, least: int = 3,
                     window: int = 60, training: TrainingConfig | None = None) -> int:
    """The finest spacing of the bank's chain-fault positions, no finer than ``least``,
    whose training runs cost at most ``budget_body_s`` (:func:`training_cost_body_s`; at
    most n / 2, one position a strand, whatever the cost)."""
    step = max(1, int(least))
    while (step < conveyor.n // 2 and training_cost_body_s(
            conveyor, sensors, rate_hz, onset_s, step, window=window, training=training)
           > budget_body_s):
        step += 1
    return step


def build_bank(detector: Any, *, window: int = 60, step: int = 2, onset_s: float | None = None,
               progress: bool = False, seed: int | None = None,
               twin_speed: tuple[float, ...] = (1.0,),
               training: TrainingConfig | None = None, workers: int = 1) -> Bank:
    """Measure the signature of every hypothesis for ``detector``'s conveyor and layout.

    The chain-fault signatures are measured on a *training* prototype that is deliberately
    unlike the evaluation runs (:class:`TrainingConfig`, stated in the bank's ``meta``):

    * the conveyor with the **observer's believed** chain stiffness and mass (its model error,
      a digital twin no better than the observer);
    * prototype physics the description does not fix off by stated factors (default: scraper
      coupling stiffness x0.8 and sprocket tooth stiffness x1.25 of EA / (2 p), friction
      smoothing speed x2, take-up stiffness x0.8);
    * one constant coal load (default 100 kg/m; evaluation runs draw theirs, and the nominal
      runs swing it);
    * a seed of its own family (880001; the noise cancels in the signatures anyway);
    * onsets spread over one scraper period (``phases``), the scraper phase a nuisance
      parameter.

    Each signature is the faulty minus the nominal run of the same seed, fed through the
    (linear) observers as an input difference from a zero state difference, which equals the
    difference of the two runs' whitened innovations and costs a few samples of observer.

    Parameters
    ----------
    detector : :class:`chainwatch.detection.detector.Detector`
        Gives the conveyor, the sensors per side, the observers and their model error.
    window : int
        Signature length W (samples).
    step : int
        Spacing of the chain-fault positions (contact points 1, 1 + step, ...).
    onset_s : float, optional
        First fault onset of the training runs (default: the detector's arming instant,
        ``detector.arm_time_s``: signatures of faults in steady running); the others follow at
        scraper period / phases.
    progress : bool
        Show a rich progress bar.
    seed : int, optional
        Overrides ``training.seed``.
    twin_speed : tuple of float
        Wave-speed factors of the twins the breakage and stuck signatures are measured on
        (relative to the observer's model; stiffness scaled by the square); several twins
        make the speed a nuisance parameter of the GLR (max over the twins).  Experimental:
        on paper_lab with -10 % model error the twins (0.9, 1.0, 1.1) did not change the
        location errors; the default is one twin.
    training : TrainingConfig, optional
        The training configuration (default :class:`TrainingConfig`).
    workers : int
        Training runs simulated at once, in threads (the prototype's integrator runs without
        the interpreter lock); the bank is the same for any number.
    """
    tr = training or TrainingConfig()
    if seed is not None:
        tr = TrainingConfig(**{**tr.as_json(), "seed": int(seed)})
    conv = detector.conveyor
    physics = tr.physics(conv)
    coal = CoalProfile.uniform(tr.coal_kg_per_m)
    twin = _twin(conv, detector.stiffness_factor, detector.mass_factor)
    rate = 1.0 / detector.dt
    t_first = float(onset_s if onset_s is not None else detector.arm_time_s)
    period = tr.scraper_period_s(conv)
    k0s = training_onsets(conv, rate, t_first, tr)
    sensors = detector.sensors
    n = conv.n
    points = list(range(1, n + 1, step))
    twins = {1.0: twin}
    for f in twin_speed:
        if float(f) not in twins:
            twins[float(f)] = _twin(conv, detector.stiffness_factor * float(f) ** 2,
                                    detector.mass_factor)
    duration = (max(k0s) + window + 1) / rate
    nominals = {f: simulate(tw, duration, rate, tr.seed, sensors=sensors, physics=physics,
                            coal=coal) for f, tw in twins.items()}
    # left-right symmetry: the prototype's chains are alike (faults aside), so with the same
    # sensor points on both sides a right-chain fault's input differences are a left-chain
    # fault's with the sides swapped (the drives are shared); measured once, used twice
    mirror = (len(detector.sides) == 2 and conv.spec.num_chains == 2
              and sensors["left"] == sensors["right"])
    run_sides = ["left"] if mirror else list(detector.sides)
    specs = []
    for kind in CHAIN_TYPES:
        for f in (sorted(twins) if kind != "jam" else [1.0]):
            for side in run_sides:
                for p in points:
                    for ph, k0 in enumerate(k0s):
                        specs.append((kind, side, p, f, ph, k0))
    kinds, sides, pts, chans, phases, scales = [], [], [], [], [], []
    dys, dus, dds = [], [], []
    bar = None
    if progress:
        from rich.progress import Progress
        bar = Progress(transient=True)
        bar.start()
        task = bar.add_task("measuring fault signatures", total=len(specs))

    def measure(spec: tuple) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, float]:
        kind, side, p, f_tw, _, k0 = spec
        nominal = nominals[f_tw]
        t0 = k0 / rate
        if kind == "breakage":
            f = f"breakage:{side}:{p}@{t0:.6f}"
            scale = float(nominal.true_tension[side][k0 - 1, to_index(p, nominal.n)])
        elif kind == "stuck":
            f = f"stuck:{side}:{p}@{t0:.6f}:{TEMPLATE_STUCK_N:g}N:{TEMPLATE_STUCK_RISE_S:g}s"
            scale = TEMPLATE_STUCK_N
        else:
            f = f"jam:{side}:{p}@{t0:.6f}:x{TEMPLATE_JAM_FACTOR:g}"
            scale = 1.0 - 1.0 / TEMPLATE_JAM_FACTOR
        rec = simulate(twins[f_tw], duration, rate, tr.seed,
                       sensors=sensors, faults=[f], physics=physics, coal=coal)
        return (*_difference_inputs(detector, rec, nominal, k0, window), scale)

    pool = None
    if workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(max_workers=int(workers))
    try:
        results = pool.map(measure, specs) if pool is not None else map(measure, specs)
        for (kind, side, p, _, ph, _), (dy, du, dd, scale) in zip(specs, results,
                                                                         strict=True):
            both = [(side, dy)]
            if mirror:
                both.append(("right", {"left": dy["right"], "right": dy["left"]}))
            for sd, d in both:
                dys.append(d)
                dus.append(du)
                dds.append(dd)
                kinds.append(kind)
                sides.append(sd)
                pts.append(p)
                chans.append(-1)
                phases.append(ph)
                scales.append(scale)
            if bar is not None:
                bar.advance(task)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        if bar is not None:
            bar.stop()
    sigs = list(_linear_responses(detector, dys, dus))
    for acc, more in zip((sigs, dds, kinds, sides, pts, chans, phases, scales),
                         sensor_hypotheses(detector, window), strict=True):
        acc.extend(more)
    meta = {"version": BANK_VERSION, "conveyor": conv.name, "sensors": sensors,
            "window": window, "step": step, "onsets_s": [k / rate for k in k0s],
            "scraper_period_s": period, "twin_speed": sorted(twins),
            "stiffness_factor": detector.stiffness_factor,
            "mass_factor": detector.mass_factor,
            "training": tr.as_json(),
            "training_physics": {k: v for k, v in physics.__dict__.items()},
            "right_mirrored_from_left": mirror,
            "template": {"jam_factor": TEMPLATE_JAM_FACTOR, "stuck_n": TEMPLATE_STUCK_N,
                         "stuck_rise_s": TEMPLATE_STUCK_RISE_S}}
    return Bank(np.array(kinds), np.array(sides), np.array(pts, dtype=np.int64),
                np.array(chans, dtype=np.int64), np.stack(sigs), np.array(scales, dtype=float),
                detector.dt, meta, np.array(phases, dtype=np.int64), np.stack(dds))


def nominal_recordings(conveyor: Conveyor, sensors: dict[str, list[int]], count: int,
                       duration_s: float, *, seed: int = 1000, rate_hz: float | None = None,
                       coal_kg_per_m: tuple[float, float] | None = None,
                       swing_period_s: float = 4.0, swing_ramp_s: float = 1.0,
                       noise_n: tuple[float, float] | None = None,
                       speed_changes: Any = ()):
    """Yield ``count`` fault-free prototype recordings with coal-load swings.

    The coal load (whole conveyor, kg/m) changes every ``swing_period_s`` to a value drawn
    uniformly from ``coal_kg_per_m`` (default the description's value +-50 %), ramping over
    ``swing_ramp_s`` (at most half the period).
    The start-up loads of ``count`` > 1 runs are spread evenly over the range, both ends
    included, so that the arming measurement sees the lightest and the heaviest start-up.
    ``noise_n`` (low, high), if given, draws each run's tension-sensor noise (N) uniformly.
    ``speed_changes``: the drives' speed changes of every run
    (:class:`chainwatch.prototype.drives.DriveOptions`; default the steady speed throughout),
    or a function of the run's index 0..count-1 giving them.
    """
    if not (swing_period_s > 0 and swing_ramp_s > 0):
        raise ConfigError("coal swing: swing_period_s and swing_ramp_s must be > 0 (s)")
    rate = rate_hz or conveyor.spec.sensors.sample_rate_hz
    base = conveyor.spec.load.coal_kg_per_m
    lo, hi = coal_kg_per_m if coal_kg_per_m is not None else (0.5 * base, 1.5 * base)
    for i in range(count):
        rng = np.random.default_rng(seed + i)
        times = np.arange(0.0, duration_s + swing_period_s, swing_period_s)
        levels = rng.uniform(lo, hi, times.size)
        if count > 1:
            levels[0] = lo + (hi - lo) * i / (count - 1)
        ramp = min(swing_ramp_s, 0.5 * swing_period_s)
        t_pts, v_pts = [0.0], [levels[0]]
        for j in range(1, times.size):
            t_pts += [times[j] - ramp, times[j]]
            v_pts += [levels[j - 1], levels[j]]
        coal = None
        if hi > 0:
            coal = CoalProfile((0.0,), tuple((float(v),) for v in v_pts),
                               tuple(float(t) for t in t_pts))
        model = SensorModel(noise_n=float(rng.uniform(*noise_n))) if noise_n else None
        yield simulate(conveyor, duration_s, rate, seed + i, sensors=sensors, coal=coal,
                       sensor_model=model,
                       drives=DriveOptions(speed_changes=(speed_changes(i) if callable(
                           speed_changes) else speed_changes)))
