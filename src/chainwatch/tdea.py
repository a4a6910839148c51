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

Initial state: a recording that starts at standstill (head speed below 1 % of the set-point)
starts from the rest state at the configured pretension; otherwise from the steady state at the
first sample's chain speed and the configured pretension.  Either way the observer converges
within its slowest time constant (reported by the design).

Output file (Parquet or CSV like :mod:`chainwatch.recording`): columns ``time`` (s) and
``tension_<side>_<i>`` (N) for i = 1..n of every estimated side, with the design summary in the
metadata (key ``chainwatch``; sidecar ``<file>.json`` for CSV).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.estimation import estimate
from chainwatch.model import ChainModel
from chainwatch.observer import DesignInfo, NoiseModel, Observer, design_observer
from chainwatch.points import check_points
from chainwatch.recording import Recording
from chainwatch.reduction import LumpedModel, design_lumped_observer

__all__ = [
    "Estimates",
    "ObserverSetup",
    "build_observer",
    "default_noise",
    "drive_inputs",
    "estimate_recording",
    "observer_model",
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
) -> ObserverSetup:
    """Design the observer of one chain of ``conveyor`` for sensors at ``points`` (1-based).

    ``i0 = 1`` is the full 2n-state observer; ``i0 > 1`` the paper's dimension-minimized one
    (I0 consecutive elements lumped; :func:`chainwatch.reduction.design_lumped_observer`, whose
    ``sensor_map`` it takes).  ``noise`` defaults to :func:`default_noise`.
    """
    pts = check_points(points, conveyor.n, field="sensors")
    if not pts:
        raise ConfigError("sensors: at least one tension sensor is needed")
    if isinstance(i0, bool) or not isinstance(i0, int) or i0 < 1:
        raise ConfigError(f"i0: must be an integer >= 1 (got {i0!r})")
    model = observer_model(conveyor, stiffness_factor=stiffness_factor, mass_factor=mass_factor)
    if noise is None:
        noise = default_noise(conveyor)
    if i0 == 1:
        obs, info = design_observer(model, dt, pts, noise=noise)
        lumped = None
    else:
        obs, info, lumped = design_lumped_observer(
            model, i0, dt, pts, sensor_map=sensor_map, noise=noise
        )
    return ObserverSetup(obs, info, tuple(pts), i0, model, lumped)


def drive_inputs(recording: Recording, num_chains: int) -> np.ndarray:
    """U = [T_h, T_t] per chain (N m), shape (T, 2): recorded shaft torques / ``num_chains``."""
    d = recording.drive
    return np.column_stack([d["torque_head"], d["torque_tail"]]) / num_chains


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


def estimate_recording(
    conveyor: Conveyor,
    recording: Recording,
    sensors: dict[str, list[int]] | None = None,
    *,
    i0: int = 1,
    stiffness_factor: float = 1.0,
    mass_factor: float = 1.0,
    noise: NoiseModel | None = None,
) -> Estimates:
    """Estimate every contact tension of each observed chain in ``recording``.

    Parameters
    ----------
    sensors : dict side -> 1-based points, optional
        Which recorded sensors to use; default every recorded sensor.  A point the recording
        has no ``tension_<side>_<i>`` column for is an error naming the column.
    i0, stiffness_factor, mass_factor, noise : see :func:`build_observer`.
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
    dt = 1.0 / recording.rate_hz
    u = drive_inputs(recording, conveyor.spec.num_chains)
    out: dict[str, np.ndarray] = {}
    setups: dict[str, ObserverSetup] = {}
    meta: dict[str, Any] = {"format": "chainwatch-estimates", "conveyor_name": conveyor.name,
                            "i0": i0, "stiffness_factor": stiffness_factor,
                            "mass_factor": mass_factor, "sides": {}}
    for side, points in sensors.items():
        if not points:
            continue
        have, measured = recording.measured(side)
        missing = [p for p in points if p not in have]
        if missing:
            raise ConfigError(
                f"recording: no column 'tension_{side}_{missing[0]}' (sensors recorded on the "
                f"{side} chain: {have or 'none'})"
            )
        y = measured[:, [have.index(p) for p in points]]
        setup = build_observer(conveyor, points, dt, i0=i0, stiffness_factor=stiffness_factor,
                               mass_factor=mass_factor, noise=noise)
        z0 = _start_state(setup, conveyor, recording, u)
        res = estimate(setup.observer, y, u, z0=z0)
        out[side] = res.tensions
        setups[side] = setup
        meta["sides"][side] = {
            "sensors": list(points),
            "order": setup.order,
            "spectral_radius": setup.info.spectral_radius,
            "slowest_time_constant_s": setup.info.slowest_time_constant_s,
            "riccati_residual": setup.info.riccati_residual,
            "weak_modes": len(setup.info.weak_modes),
        }
    return Estimates(recording.time, out, setups, meta)


def write_estimates(est: Estimates, path: str | Path) -> Path:
    """Write :class:`Estimates` to Parquet (``.parquet``/``.pq``) or CSV (+ ``.json`` sidecar)."""
    import pyarrow as pa

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".pq", ".csv"):
        raise ConfigError(f"--out '{path}': use a .parquet, .pq or .csv file name")
    table = pa.table({k: pa.array(np.ascontiguousarray(v, dtype=float))
                      for k, v in est.columns().items()})
    text = json.dumps(est.metadata, sort_keys=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".csv":
        import pyarrow.csv as pcsv

        pcsv.write_csv(table, path)
        Path(f"{path}.json").write_text(text + "\n", encoding="utf-8")
    else:
        import pyarrow.parquet as pq

        pq.write_table(table.replace_schema_metadata({b"chainwatch": text.encode()}), path,
                       compression="zstd")
    return path
