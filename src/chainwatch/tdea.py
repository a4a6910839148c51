"""The TDEA pipeline: a conveyor description and a recording in, the tension distribution out.

This glues the stages together for files and the CLI: it builds the observer's linear model from
the conveyor description (optionally with a deliberate model error, to measure robustness),
designs the full or the dimension-minimized (lumped, I0 > 1) observer for a sensor layout, feeds
it the recording's measured tensions and drive torques, and returns the estimated tension at
every contact point 1..n.

Inputs to the observer (eq 7): U = [T_h, T_t] per chain, the recorded shaft torques divided by
the number of chains (the two chains of a double-chain conveyor share each sprocket shaft
equally in the model); Y = the measured tensions (N) at the chosen sensor points.  The observer
runs at the recording's sample interval with exact ZOH matrices.

Prediction between samples: the linear model of eq (5) (default), or with
``[estimator] time_update = "coulomb"`` in the description each element's own smoothed
Coulomb friction and tension-only links (:mod:`chainwatch.coulomb_update`, full observer only;
it uses the measured drive speeds as well).

Initial state: a recording that starts at standstill (head speed below 1 % of the set-point)
starts from the rest state at the configured pretension; otherwise from the steady state at the
first sample's chain speed and the configured pretension.  Either way the observer converges
within its slowest time constant (reported by the design).

Output file (Parquet or CSV like :mod:`chainwatch.recording`): columns ``time`` (s) and
``tension_<side>_<i>`` (N) for i = 1..n of every estimated side, with the design summary in the
metadata (key ``chainwatch``; sidecar ``<file>.json`` for CSV).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.cache import DesignCache, default_cache
from chainwatch.conveyor import Conveyor
from chainwatch.coulomb_update import CoulombUpdate, estimate_coulomb
from chainwatch.errors import ConfigError
from chainwatch.estimation import estimate
from chainwatch.fileio import atomic_path, strict_json
from chainwatch.model import ChainModel
from chainwatch.observer import DesignInfo, NoiseModel, Observer, design_observer
from chainwatch.points import check_points
from chainwatch.recording import Recording, arrow_float64, write_csv_pair
from chainwatch.reduction import LumpedModel, design_lumped_observer

__all__ = [
    "Estimates",
    "ObserverSetup",
    "build_observer",
    "default_noise",
    "drive_inputs",
    "estimate_recording",
    "measured_chain_speed",
    "observer_model",
    "outlier_gate_n",
    "write_estimates",
]


def observer_model(
    conveyor: Conveyor, *, stiffness_factor: float = 1.0, mass_factor: float = 1.0
) -> ChainModel:
    """The observer's linear model of one chain loop, with optional deliberate model error.

    ``stiffness_factor`` scales every k_j and c_j (damping is stiffness-proportional),
    ``mass_factor`` every m_j: e.g. 1.1 and 0.9 give an observer whose chain is 10 % stiffer and
    10 % lighter than the description (and than the virtual prototype built from it).
    """
    for name, val in (("stiffness_factor", stiffness_factor), ("mass_factor", mass_factor)):
        if not (np.isfinite(val) and val > 0):
            raise ConfigError(f"{name}: must be a finite number > 0 (got {val!r})")
    a = conveyor.element_arrays()
    r = conveyor.pitch_radius_m
    return ChainModel(
        a.mass_kg * mass_factor,
        a.stiffness_n_per_m * stiffness_factor,
        a.damping_n_s_per_m * stiffness_factor,
        a.resistance_n_s_per_m,
        r,
        r,
    )


#: Density of the white force disturbance per metre of chain (N^2 s / m) in the default noise
#: model: a sweep on the virtual prototype with +-10 % model error put the best per-element value
#: at 3e3 N^2 s for field_300m (4.12 m elements) and 30-300 N^2 s for paper_lab (0.152 m).
FORCE_PSD_PER_M = 750.0


def default_noise(conveyor: Conveyor) -> NoiseModel:
    """The observer noise model used unless one is given.

    Force noise ``FORCE_PSD_PER_M`` x element length on every element (N^2 s), the conveyor's
    sensor noise ``sensors.noise_n`` (at least 1 N), and the stated defaults of
    :class:`chainwatch.observer.NoiseModel` for the pretension random walk and speed noise.
    """
    return NoiseModel(
        force_psd_n2_s=FORCE_PSD_PER_M * conveyor.element_length_m,
        sensor_noise_n=max(conveyor.spec.sensors.noise_n, 1.0),
    )


@dataclass(frozen=True)
class ObserverSetup:
    """A designed observer with what is needed to run it on one chain.

    Attributes
    ----------
    observer, info : the design (see :func:`chainwatch.observer.design_observer`).
    points : 1-based sensor contact points, in measurement order.
    i0 : elements per lumped group (1 = the full observer).
    model : the observer's full-ring model (with any deliberate error).
    lumped : the lumped model for i0 > 1, else None.
    """

    observer: Observer
    info: DesignInfo
    points: tuple[int, ...]
    i0: int
    model: ChainModel
    lumped: LumpedModel | None

    def initial_state(self, full_state: np.ndarray) -> np.ndarray:
        """The observer's state for a full-ring state [e; v] (reduced when lumped)."""
        return full_state if self.lumped is None else self.lumped.reduce_state(full_state)

    @property
    def order(self) -> int:
        """Number of observer states."""
        return self.observer.n_states


def build_observer(
    conveyor: Conveyor,
    points: list[int],
    dt: float,
    *,
    i0: int = 1,
    stiffness_factor: float = 1.0,
    mass_factor: float = 1.0,
    noise: NoiseModel | None = None,
    sensor_map: str = "interpolate",
    cache: DesignCache | str | None = "default",
) -> ObserverSetup:
    """Design the observer of one chain of ``conveyor`` for sensors at ``points`` (1-based).

    ``i0 = 1`` is the full 2n-state observer; ``i0 > 1`` the paper's dimension-minimized one
    (I0 consecutive elements lumped; :func:`chainwatch.reduction.design_lumped_observer`, whose
    ``sensor_map`` it takes).  ``noise`` defaults to :func:`default_noise`.  ``cache`` is the
    design cache (:mod:`chainwatch.cache`): ``"default"`` the one the environment names
    (:func:`chainwatch.cache.default_cache`), None none.
    """
    pts = check_points(points, conveyor.n, field="sensors")
    if not pts:
        raise ConfigError("sensors: at least one tension sensor is needed")
    if isinstance(i0, bool) or not isinstance(i0, int) or i0 < 1:
        raise ConfigError(f"i0: must be an integer >= 1 (got {i0!r})")
    model = observer_model(conveyor, stiffness_factor=stiffness_factor, mass_factor=mass_factor)
    if noise is None:
        noise = default_noise(conveyor)
    if isinstance(cache, str):
        if cache != "default":
            raise ConfigError(f"cache: expected a DesignCache, None or 'default' (got {cache!r})")
        cache = default_cache()
    if i0 == 1:
        obs, info = design_observer(model, dt, pts, noise=noise, cache=cache)
        lumped = None
    else:
        obs, info, lumped = design_lumped_observer(
            model, i0, dt, pts, sensor_map=sensor_map, noise=noise, cache=cache
        )
    return ObserverSetup(obs, info, tuple(pts), i0, model, lumped)


def drive_inputs(recording: Recording, num_chains: int) -> np.ndarray:
    """U = [T_h, T_t] per chain (N m), shape (T, 2): recorded shaft torques / ``num_chains``."""
    d = recording.drive
    return np.column_stack([d["torque_head"], d["torque_tail"]]) / num_chains


def measured_chain_speed(recording: Recording, conveyor: Conveyor) -> np.ndarray:
    """(T,) the measured chain speed (m/s): the mean of the head and tail sprocket speeds
    times the pitch radius."""
    d = recording.drive
    return 0.5 * (np.asarray(d["speed_head"]) + np.asarray(d["speed_tail"])) \
        * conveyor.pitch_radius_m


def _time_update(conveyor: Conveyor, recording: Recording, i0: int,
                 dt: float) -> Callable[[ChainModel], CoulombUpdate] | None:
    """None for the linear time update; for ``estimator.time_update = "coulomb"`` the maker of
    the :class:`CoulombUpdate` of an observer's model (full observer only, measured drive
    speeds needed)."""
    est = conveyor.spec.estimator
    if est.time_update == "linear":
        return None
    if i0 != 1:
        raise ConfigError(f"estimator.time_update = 'coulomb' runs the full observer only (i0 = "
                          f"1, got i0 = {i0}); use time_update = 'linear' for a lumped one")
    speed = measured_chain_speed(recording, conveyor)
    bad = np.flatnonzero(~np.isfinite(speed))
    if bad.size:
        raise ConfigError(f"recording: speed_head / speed_tail not finite at row {int(bad[0])}: "
                          "estimator.time_update = 'coulomb' needs the measured drive speeds at "
                          "every sample")

    def make(model: ChainModel) -> CoulombUpdate:
        return CoulombUpdate.from_model(model, conveyor.chain_speed_m_s, dt,
                                        est.friction_speed_m_s)

    return make


def _start_state(setup: ObserverSetup, conveyor: Conveyor, recording: Recording,
                 u: np.ndarray) -> np.ndarray:
    model = setup.model
    pretension = conveyor.spec.tension.pretension_n
    speed0 = float(recording.drive["speed_head"][0]) * conveyor.pitch_radius_m
    if abs(speed0) < 0.01 * conveyor.chain_speed_m_s:
        return setup.initial_state(model.rest_state(pretension))
    torques = model.steady_torques(speed0, conveyor.torque_shares)
    return setup.initial_state(model.steady_state(torques, pretension))


@dataclass
class Estimates:
    """Estimated tensions from :func:`estimate_recording`.

    Attributes
    ----------
    time : (T,) s.
    tensions : per side, (T, n) N at contact points 1..n (column j is point j + 1).
    setups : per side, the observer used.
    metadata : JSON-ready summary (design, sensors, source).
    """

    time: np.ndarray
    tensions: dict[str, np.ndarray]
    setups: dict[str, ObserverSetup]
    metadata: dict[str, Any] = field(default_factory=dict)

    def columns(self) -> dict[str, np.ndarray]:
        """File columns: ``time`` then ``tension_<side>_<i>``, i = 1..n."""
        cols: dict[str, np.ndarray] = {"time": self.time}
        for side, arr in self.tensions.items():
            for j in range(arr.shape[1]):
                cols[f"tension_{side}_{j + 1}"] = arr[:, j]
        return cols


#: The outlier gate of the observers run on recordings, in multiples of the chain's minimum
#: breaking force (:func:`outlier_gate_n`).
GATE_MBF_FACTOR = 2.0


def outlier_gate_n(conveyor: Conveyor) -> float:
    """The outlier gate (N) of the observers run on recordings: ``GATE_MBF_FACTOR`` x the
    chain's minimum breaking force.

    A reading whose innovation exceeds it is refused as implausible and treated as missing
    (:mod:`chainwatch.estimation`).  No real reading comes near it: a breakage or a stuck
    scraper moves a tension by at most the chain's tension, which stays below its breaking
    force, so the gate refuses only a corrupted sample or a wrong scale.
    """
    return GATE_MBF_FACTOR * float(conveyor.spec.chain.mbf_n)


def _listing(names: list[str]) -> str:
    """Column names for a message: all of up to three, else the first and last and how many."""
    if len(names) <= 3:
        return ", ".join(names)
    return f"{names[0]} ... {names[-1]}, {len(names)} sensors"


def estimate_recording(
    conveyor: Conveyor,
    recording: Recording,
    sensors: dict[str, list[int]] | None = None,
    *,
    i0: int = 1,
    stiffness_factor: float = 1.0,
    mass_factor: float = 1.0,
    noise: NoiseModel | None = None,
    cache: DesignCache | str | None = "default",
) -> Estimates:
    """Estimate every contact tension of each observed chain in ``recording``.

    A reading that is not finite (NaN, inf) is a missing sample; a reading whose innovation
    exceeds :func:`outlier_gate_n` is refused as implausible and treated as missing too.  A
    sensor that delivered no sample at all is left out of its side's observer with a warning;
    a side none of whose sensors delivered one is an error.  The description's
    ``estimator.time_update`` chooses the prediction between samples: the linear model's
    (default) or ``"coulomb"`` (each element's own Coulomb friction and tension-only links,
    :mod:`chainwatch.coulomb_update`; full observer only, with the measured drive speeds).

    Parameters
    ----------
    sensors : dict side -> 1-based points, optional
        Which recorded sensors to use; default every recorded sensor.  A point the recording
        has no ``tension_<side>_<i>`` column for is an error naming the column.
    i0, stiffness_factor, mass_factor, noise, cache : see :func:`build_observer`; the notes
        of the default cache (an entry ignored or not stored) join the warnings.

    Returns
    -------
    Estimates
        Its metadata holds ``time_update``, ``gate_n`` (N), ``warnings`` (one line each: a
        sensor left out, or readings refused or not finite, and what to do) and per side
        ``sensors`` (the points used), ``sensors_without_data`` (points left out: no
        sample), ``samples`` (T) and, per sensor used (``tension_<side>_<i>``),
        ``missing_samples`` (NaN), ``non_finite_samples`` (inf) and ``gated_samples``
        (refused by the gate), with the observer's design summary.

    Raises
    ------
    ConfigError
        For a recording of another conveyor, a sensor without its column, a side whose
        sensors all delivered no sample (nothing to estimate from), or the ``coulomb`` time
        update asked of a lumped observer (i0 > 1) or without finite drive speeds.
    """
    if recording.n != conveyor.n:
        raise ConfigError(
            f"recording: has {recording.n} contact points, conveyor '{conveyor.name}' has "
            f"{conveyor.n}"
        )
    if sensors is None:
        sensors = {s: list(p) for s, p in recording.sensor_points.items() if p}
    if not any(sensors.values()):
        raise ConfigError("sensors: the recording has no tension sensor to estimate from")
    t_len = recording.time.size
    gate = outlier_gate_n(conveyor)
    warnings: list[str] = []
    chosen: dict[str, tuple[list[int], list[int], np.ndarray]] = {}
    for side, points in sensors.items():  # every side checked before any observer is designed
        if not points:
            continue
        have, measured = recording.measured(side)
        missing = [p for p in points if p not in have]
        if missing:
            raise ConfigError(
                f"recording: no column 'tension_{side}_{missing[0]}' (sensors recorded on the "
                f"{side} chain: {have or 'none'})"
            )
        y = measured[:, [have.index(p) for p in points]] - conveyor.sensor_offsets_n(side, points)
        alive = np.isfinite(y).any(axis=0)
        if not alive.any():
            names = [f"tension_{side}_{p}" for p in points]
            raise ConfigError(f"{side} chain: no tension sensor delivered a sample "
                              f"({_listing(names)}: all {t_len} samples missing): nothing to "
                              "estimate from")
        dead = [p for p, ok in zip(points, alive, strict=True) if not ok]
        for p in dead:
            warnings.append(f"{side} chain: tension_{side}_{p} delivered no sample (all "
                            f"{t_len} missing): left out of the estimate; check that sensor")
        chosen[side] = ([p for p, ok in zip(points, alive, strict=True) if ok], dead,
                        y[:, alive])
    dt = 1.0 / recording.rate_hz
    u = drive_inputs(recording, conveyor.spec.num_chains)
    update = _time_update(conveyor, recording, i0, dt)
    out: dict[str, np.ndarray] = {}
    setups: dict[str, ObserverSetup] = {}
    meta: dict[str, Any] = {"format": "chainwatch-estimates", "conveyor_name": conveyor.name,
                            "time_update": conveyor.spec.estimator.time_update,
                            "i0": i0, "stiffness_factor": stiffness_factor,
                            "mass_factor": mass_factor, "gate_n": gate, "sides": {},
                            "warnings": warnings}
    if isinstance(cache, str):  # its notes go with the estimate's warnings
        if cache != "default":
            raise ConfigError(f"cache: expected a DesignCache, None or 'default' (got {cache!r})")
        cache = default_cache(on_note=warnings.append)
    for side, (points, dead, y) in chosen.items():
        setup = build_observer(conveyor, points, dt, i0=i0, stiffness_factor=stiffness_factor,
                               mass_factor=mass_factor, noise=noise, cache=cache)
        z0 = _start_state(setup, conveyor, recording, u)
        if update is None:
            res = estimate(setup.observer, y, u, z0=z0, gate_n=gate)
        else:
            res = estimate_coulomb(setup.observer, update(setup.model), y, u,
                                   measured_chain_speed(recording, conveyor), z0=z0,
                                   gate_n=gate)
        out[side] = res.tensions
        setups[side] = setup
        names = [f"tension_{side}_{p}" for p in points]
        nan = np.isnan(y).sum(axis=0)
        inf = np.isinf(y).sum(axis=0)
        for name, n_inf, n_gated, n_finite in zip(names, inf, res.gated,
                                                  np.isfinite(y).sum(axis=0), strict=True):
            if n_inf:
                warnings.append(f"{side} chain: {name} has {n_inf} infinite reading(s), "
                                "treated as missing: check that sensor")
            if n_gated:
                every = "every reading" if n_gated == n_finite else f"{n_gated} reading(s)"
                warnings.append(f"{side} chain: {every} of {name} refused as implausible (its "
                                f"innovation above {gate / 1e3:.0f} kN, {GATE_MBF_FACTOR:g} x "
                                "the chain's breaking force) and treated as missing: check its "
                                "scale and units (N)")
        meta["sides"][side] = {
            "sensors": list(points),
            "sensors_without_data": dead,
            "samples": int(t_len),
            "missing_samples": {k: int(v) for k, v in zip(names, nan, strict=True)},
            "non_finite_samples": {k: int(v) for k, v in zip(names, inf, strict=True)},
            "gated_samples": {k: int(v) for k, v in zip(names, res.gated, strict=True)},
            "order": setup.order,
            "spectral_radius": setup.info.spectral_radius,
            "slowest_time_constant_s": setup.info.slowest_time_constant_s,
            "riccati_residual": setup.info.riccati_residual,
            "detectability": setup.info.detectability,
            "design_cached": setup.info.cached,
            "weak_modes": (len(setup.info.weak_modes) if setup.info.report_computed
                           else None),
        }
    return Estimates(recording.time, out, setups, meta)


def write_estimates(est: Estimates, path: str | Path) -> Path:
    """Write :class:`Estimates` to Parquet (``.parquet``/``.pq``) or CSV (+ ``.json`` sidecar).

    Written beside the target and renamed into place when complete (the CSV and its sidecar
    as one unit, the sidecar holding the CSV's SHA-256 under ``csv_sha256``): an interrupted
    or failed write leaves the old file as it was.  The metadata is strict JSON.

    Raises
    ------
    ConfigError
        If the suffix is not .parquet, .pq or .csv.
    chainwatch.fileio.OutputError
        If the file cannot be written (the old file is kept).
    """
    import pyarrow as pa

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".pq", ".csv"):
        raise ConfigError(f"--out '{path}': use a .parquet, .pq or .csv file name")
    table = pa.table({k: arrow_float64(v) for k, v in est.columns().items()})
    if suffix == ".csv":
        write_csv_pair(table, dict(est.metadata), path)
    else:
        import pyarrow.parquet as pq

        text = strict_json(est.metadata, sort_keys=True)
        with atomic_path(path) as tmp:
            pq.write_table(table.replace_schema_metadata({b"chainwatch": text.encode()}), tmp,
                           compression="zstd")
    return path
