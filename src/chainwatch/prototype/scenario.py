"""Scenarios and the :func:`simulate` entry point of the virtual prototype."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from chainwatch.checks import check_size
from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.points import check_points, to_index
from chainwatch.prototype import integrator
from chainwatch.prototype.drives import DriveGains, DriveOptions, drive_gains
from chainwatch.prototype.faults import ChainFault, SensorFault, parse_fault
from chainwatch.prototype.physics import PhysicsOptions, PrototypeParams, build_params
from chainwatch.prototype.sensors import SensorModel, measure_drive, measure_tensions
from chainwatch.recording import Recording

__all__ = ["CoalProfile", "Scenario", "simulate"]

_FAULT_CODES = {"breakage": integrator.FAULT_BREAK, "jam": integrator.FAULT_JAM,
                "stuck": integrator.FAULT_STUCK}


@dataclass(frozen=True)
class CoalProfile:
    """Coal on the carrying strand (kg/m, whole conveyor, shared equally by the chains).

    Piecewise linear in the position x along the carrying strand (m, 0 at the tail sprocket,
    L/2 at the head) and, if ``times_s`` is given, in time; held constant outside the grid.

    Attributes
    ----------
    positions_m : (P,) increasing positions along the carrying strand (m).
    kg_per_m : (P,) values, or (T, P) when ``times_s`` is given.
    times_s : (T,) increasing times (s), or ``None`` for a profile constant in time.
    """

    positions_m: tuple[float, ...]
    kg_per_m: tuple
    times_s: tuple[float, ...] | None = None

    @classmethod
    def uniform(cls, kg_per_m: float) -> CoalProfile:
        return cls((0.0,), (float(kg_per_m),))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, positions, values[T, P]) for the integrator; values in kg/m for ALL chains."""
        pos = np.asarray(self.positions_m, dtype=float)
        val = np.asarray(self.kg_per_m, dtype=float)
        times = np.zeros(1) if self.times_s is None else np.asarray(self.times_s, dtype=float)
        if val.ndim == 1:
            val = val[None, :]
        if pos.ndim != 1 or pos.size == 0 or np.any(np.diff(pos) <= 0):
            raise ConfigError("coal.positions_m: must be a non-empty increasing list (m)")
        if times.ndim != 1 or np.any(np.diff(times) <= 0):
            raise ConfigError("coal.times_s: must be an increasing list (s)")
        if val.shape != (times.size, pos.size):
            raise ConfigError(
                f"coal.kg_per_m: shape must be ({times.size}, {pos.size}) for the given "
                f"times and positions (got {val.shape})"
            )
        if not np.all(np.isfinite(val)) or np.any(val < 0):
            raise ConfigError("coal.kg_per_m: values must be finite and >= 0 (kg/m)")
        return times, pos, val


@dataclass
class Scenario:
    """Everything that defines one simulated run besides the conveyor.

    Attributes
    ----------
    duration_s : simulated time (s); samples at t = 0, 1/rate, ..., duration.
    rate_hz : output (sensor) sample rate (Hz).
    seed : seed of all measurement noise (the physics is deterministic).
    sensors : 1-based sensor contact points per side; ``None`` uses the conveyor's layout.
    faults : chain and sensor faults (objects or SPEC strings, see :mod:`.faults`).
    physics, drives, sensor_model : modelling options.
    coal : coal profile; ``None`` uses the description's uniform ``load.coal_kg_per_m``.
    max_step_s : largest integrator step (s); the step divides the sample interval.
    """

    duration_s: float
    rate_hz: float = 1000.0
    seed: int = 0
    sensors: Mapping[str, Sequence[int]] | None = None
    faults: Sequence[ChainFault | SensorFault | str] = field(default_factory=list)
    physics: PhysicsOptions = field(default_factory=PhysicsOptions)
    drives: DriveOptions = field(default_factory=DriveOptions)
    sensor_model: SensorModel = field(default_factory=SensorModel)
    coal: CoalProfile | None = None
    max_step_s: float = 1.0e-3


def _check_scenario(sc: Scenario) -> None:
    for name in ("duration_s", "rate_hz", "max_step_s"):
        v = getattr(sc, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"scenario.{name}: must be a positive number (got {v!r})")
    if isinstance(sc.seed, bool) or not isinstance(sc.seed, int | np.integer) or sc.seed < 0:
        raise ConfigError(f"scenario.seed: must be an integer >= 0 (got {sc.seed!r})")
    if sc.duration_s * sc.rate_hz < 1:
        raise ConfigError("scenario.duration_s: shorter than one sample interval")
    if sc.duration_s * sc.rate_hz > 5e7:
        raise ConfigError("scenario.duration_s: more than 5e7 samples requested")


def _resolve_sensors(conveyor: Conveyor, sc: Scenario) -> dict[str, list[int]]:
    n = conveyor.n
    spec = conveyor.spec.sensors
    if sc.sensors is None:
        pts = {"left": list(spec.left), "right": list(spec.right)}
    else:
        bad = set(sc.sensors) - {"left", "right"}
        if bad:
            raise ConfigError(f"scenario.sensors: unknown side {sorted(bad)[0]!r}")
        pts = {s: list(sc.sensors.get(s, [])) for s in ("left", "right")}
    out = {s: check_points(p, n, field=f"sensors.{s}") for s, p in pts.items()}
    if out["right"] and conveyor.spec.num_chains < 2:
        raise ConfigError("sensors.right: the conveyor has a single chain")
    return out


def _resolve_faults(conveyor: Conveyor, sc: Scenario,
                    sensors: dict[str, list[int]]) -> list[ChainFault | SensorFault]:
    faults = []
    for f in sc.faults:
        if isinstance(f, str):
            f = parse_fault(f, conveyor.n, conveyor.spec.num_chains)
        elif isinstance(f, ChainFault | SensorFault):
            f.check(conveyor.n, conveyor.spec.num_chains)
        else:
            raise ConfigError(f"scenario.faults: {f!r} is neither a fault nor a SPEC string")
        if isinstance(f, SensorFault) and f.point not in sensors[f.side]:
            raise ConfigError(
                f"fault {f.to_spec()!r}: no {f.side} tension sensor at point {f.point} "
                f"(sensors: {sensors[f.side]})"
            )
        if f.time_s >= sc.duration_s:
            raise ConfigError(
                f"fault {f.to_spec()!r}: at {f.time_s:g} s, at or after the end of the run "
                f"(duration {sc.duration_s:g} s), so it would never happen: give a time "
                "before the end, or a longer duration"
            )
        faults.append(f)
    return faults


def _check_speed_changes(sc: Scenario) -> None:
    for i, (t, fac, ramp) in enumerate(sc.drives.speed_changes):
        if float(t) >= sc.duration_s:
            raise ConfigError(
                f"drives.speed_changes[{i}] ({float(t):g}:{float(fac):g}:{float(ramp):g}): "
                f"starts at {float(t):g} s, at or after the end of the run (duration "
                f"{sc.duration_s:g} s), so it would never happen: give a time before the "
                "end, or a longer duration"
            )


def _check_memory(conveyor: Conveyor, sc: Scenario, sensors: dict[str, list[int]]) -> None:
    n_samples = math.floor(sc.duration_s * sc.rate_hz + 1e-9) + 1
    columns = 10 + sum(len(p) for p in sensors.values()) + conveyor.spec.num_chains * conveyor.n
    check_size(float(n_samples) * columns,
               what=f"simulate ({n_samples} samples x {columns} columns)",
               options="scenario.rate_hz or scenario.duration_s")


def _progress_callback(progress: bool | Callable[[float, float], None]):
    if callable(progress):
        return progress, None
    if not progress:
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.fields[t]}"),
                   TimeRemainingColumn(), transient=True)
    bar.start()
    task = bar.add_task("sim", total=1.0, t="")

    def update(done_s: float, total_s: float) -> None:
        bar.update(task, completed=done_s / total_s, t=f"{done_s:.2f}/{total_s:.2f} s")

    return update, bar


def simulate(
    conveyor: Conveyor,
    duration_s: float,
    rate_hz: float | None = None,
    seed: int = 0,
    *,
    sensors: Mapping[str, Sequence[int]] | None = None,
    faults: Sequence[ChainFault | SensorFault | str] = (),
    physics: PhysicsOptions | None = None,
    drives: DriveOptions | None = None,
    sensor_model: SensorModel | None = None,
    coal: CoalProfile | None = None,
    max_step_s: float = 1.0e-3,
    progress: bool | Callable[[float, float], None] = False,
) -> Recording:
    """Run the nonlinear double-chain prototype; return a :class:`~chainwatch.recording.Recording`.

    Parameters
    ----------
    conveyor : the conveyor description.
    duration_s : simulated time (s).
    rate_hz : sample rate of the recording (Hz); every row is one sample.  ``None``: the
        description's ``sensors.sample_rate_hz``.
    seed : seed of the measurement noise.
    sensors : ``{"left": [...], "right": [...]}`` 1-based sensor points; default the conveyor's.
    faults : faults, as objects or SPEC strings (``"breakage:left:37@3.01"``, ...).
    physics, drives, sensor_model, coal : options (see their classes); defaults if ``None``.
    max_step_s : largest integrator step (s).
    progress : ``True`` for a rich progress bar, or a callback ``f(done_s, total_s)``.

    Returns
    -------
    Recording
        Measured and true signals, with the configuration, scenario and seed in ``metadata``,
        and the drives' speed set point (``speed_setpoint``: the start-up ramp, then
        ``drives.speed_changes``).

    Raises
    ------
    ConfigError
        For any invalid input; the message names the field or SPEC.
    """
    if rate_hz is None:
        rate_hz = conveyor.spec.sensors.sample_rate_hz if isinstance(conveyor, Conveyor) else 0.0
    sc = Scenario(
        duration_s=duration_s, rate_hz=rate_hz, seed=seed, sensors=sensors, faults=list(faults),
        physics=physics or PhysicsOptions(), drives=drives or DriveOptions(),
        sensor_model=sensor_model or SensorModel(), coal=coal, max_step_s=max_step_s,
    )
    return run_scenario(conveyor, sc, progress=progress)


@dataclass
class _Run:
    params: PrototypeParams
    gains: DriveGains
    dt: float
    sub: int
    n_samples: int


def run_scenario(conveyor: Conveyor, sc: Scenario,
                 progress: bool | Callable[[float, float], None] = False) -> Recording:
    """Run a :class:`Scenario` (see :func:`simulate`)."""
    if not isinstance(conveyor, Conveyor):
        raise ConfigError("simulate: conveyor must be a chainwatch.conveyor.Conveyor")
    _check_scenario(sc)
    sensors = _resolve_sensors(conveyor, sc)
    faults = _resolve_faults(conveyor, sc, sensors)
    _check_speed_changes(sc)
    _check_memory(conveyor, sc, sensors)
    p = build_params(conveyor, sc.physics)
    nc, nb = p.num_chains, p.n_bodies
    coal = sc.coal or CoalProfile.uniform(conveyor.spec.load.coal_kg_per_m)
    c_times, c_pos, c_val = coal.arrays()
    c_val = c_val / nc
    mean_coal = float(c_val.mean())
    total_mass = nc * (float(p.base_mass_kg.sum()) + mean_coal * p.head_position_m)
    gains = drive_gains(conveyor, sc.drives, total_mass)

    h_out = 1.0 / sc.rate_hz
    sub = max(1, math.ceil(h_out / sc.max_step_s - 1e-9))
    dt = h_out / sub
    n_samples = math.floor(sc.duration_s * sc.rate_hz + 1e-9) + 1
    n_steps = (n_samples - 1) * sub

    # state
    s = np.tile(p.rest_positions_m, (nc, 1))
    v = np.zeros((nc, nb))
    xi = np.zeros((2, nc))
    theta = np.zeros(2)
    omega = np.zeros(2)
    yst = np.zeros(2)
    ctrl = np.zeros(1)
    active = np.tile(p.link_k > 0, 1) & (p.pretension_n > 0)
    link_k = p.link_k.copy()
    link_c = p.link_c.copy()
    chain_faults = [f for f in faults if isinstance(f, ChainFault)]
    sensor_faults = [f for f in faults if isinstance(f, SensorFault)]
    f_type = np.array([_FAULT_CODES[f.kind] for f in chain_faults], dtype=np.int64)
    f_side = np.array([0 if f.side == "left" else 1 for f in chain_faults], dtype=np.int64)
    f_pos = np.array([p.point_positions_m[to_index(f.point, conveyor.n)] for f in chain_faults],
                     dtype=float)
    f_time = np.array([f.time_s for f in chain_faults], dtype=float)
    f_val = np.array([f.factor if f.kind == "jam" else (f.level_n or 0.0)
                      for f in chain_faults], dtype=float)
    f_rise = np.array([f.rise_s for f in chain_faults], dtype=float)
    f_res = np.full(len(chain_faults), -1, dtype=np.int64)
    counters = np.zeros(3, dtype=np.int64)

    out_t = np.zeros(n_samples)
    out_drive = np.zeros((n_samples, 4))
    out_tension = np.zeros((nc, n_samples, p.n))
    out_tension[:, 0, :] = p.pretension_n

    update, bar = _progress_callback(progress)
    chunk = sub * max(1, round(0.05 * sc.rate_hz))
    done = 0
    written = 1
    try:
        while done < n_steps:
            k = min(chunk, n_steps - done)
            got = integrator.advance(
                k, done, dt, sub, written,
                s, v, xi, theta, omega, yst, ctrl, active, link_k, link_c, f_res, counters,
                p.base_mass_kg, p.friction_mass_kg, p.link_l0, p.scraper_k, p.scraper_c,
                p.tooth_k, p.tooth_c,
                p.pitch_radius_m, p.teeth, p.mu_chain, p.mu_chain_return, p.mu_coal,
                p.v_eps_m_s, p.gravity, p.body_length_m, p.loop_length_m, p.body_lengths_m,
                p.head_position_m, p.resistance_edges_m, p.resistance_per_m,
                p.takeup_k, p.takeup_c, p.takeup_m, p.takeup_f0,
                c_times, c_pos, c_val,
                gains.mode_code, gains.omega0, gains.ramp_head_s, gains.ramp_tail_s,
                gains.shape_head, gains.shape_tail,
                gains.inertia, gains.kp, gains.ki, gains.kd_tail, gains.share,
                gains.torque_limit, gains.j_total,
                gains.change_t, gains.change_w, gains.change_r,
                f_type, f_side, f_pos, f_time, f_val, f_rise,
                p.point_positions_m,
                out_t, out_drive, out_tension,
            )
            if counters[2]:
                raise ConfigError(
                    "simulate: the implicit step matrix lost positive definiteness; reduce "
                    "max_step_s or check the description"
                )
            written += got
            done += k
            if not np.all(np.isfinite(s)):
                raise ConfigError(
                    f"simulate: the solution diverged at t = {done * dt:.4f} s; reduce "
                    "max_step_s or check the description"
                )
            if update is not None:
                update(done * dt, n_steps * dt)
    finally:
        if bar is not None:
            bar.stop()
    time = np.arange(n_samples) / sc.rate_hz
    true_drive = {"torque_head": out_drive[:, 0], "torque_tail": out_drive[:, 1],
                  "speed_head": out_drive[:, 2], "speed_tail": out_drive[:, 3]}
    sides = ["left", "right"][:nc]
    true = {side: out_tension[c] for c, side in enumerate(sides)}

    resolved = sc.sensor_model.resolved(conveyor)
    rng = np.random.default_rng(np.random.SeedSequence(int(sc.seed)))
    measured = {}
    for side in ("left", "right"):
        pts = sensors[side]
        truth = true[side][:, [q - 1 for q in pts]] if pts else np.empty((n_samples, 0))
        measured[side] = measure_tensions(time, truth, pts, side, sensor_faults, resolved, rng)
    drive = measure_drive(true_drive, resolved, rng)

    resolved_faults = []
    for f, res in zip(chain_faults, f_res, strict=True):
        what = "body" if f.kind == "stuck" else "link"
        resolved_faults.append({
            "spec": f.to_spec(), **asdict(f),
            f"{what}_index_0based": int(res),
            "triggered": bool(res >= 0),
        })
    meta = {
        "source": "chainwatch.prototype",
        "seed": int(sc.seed),
        "rate_hz": float(sc.rate_hz),
        "conveyor_name": conveyor.name,
        "conveyor": conveyor.spec.model_dump(mode="json"),
        "scenario": {
            "duration_s": float(sc.duration_s),
            "rate_hz": float(sc.rate_hz),
            "step_s": dt,
            "steps_per_sample": sub,
            "sensors": sensors,
            "faults": resolved_faults + [{"spec": f.to_spec(), **asdict(f)}
                                         for f in sensor_faults],
            "physics": {**asdict(sc.physics), **p.summary()},
            "drives": {**asdict(sc.drives), **gains.summary()},
            "sensor_model": resolved,
            "coal": {"times_s": c_times.tolist(), "positions_m": c_pos.tolist(),
                     "kg_per_m_all_chains": (c_val * nc).tolist()},
            "tension_at_point": "tension of the link passing the spatial contact point, "
                                "linear between link midpoints",
        },
        "diagnostics": {
            "negative_link_force_events": int(counters[0]),
            "max_active_set_iterations": int(counters[1]),
        },
    }
    return Recording(
        time=time,
        drive=drive,
        sensor_points=sensors,
        measured_tension=measured,
        true_tension=true,
        metadata=meta,
        true_drive=true_drive,
        speed_setpoint=integrator.speed_reference_series(
            time, gains.omega0, gains.ramp_head_s, gains.change_t, gains.change_w,
            gains.change_r, gains.shape_head),
    )
