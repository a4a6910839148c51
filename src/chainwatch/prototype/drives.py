"""Drives of the prototype: speed-controlled (PI, torque-limited) or prescribed sprocket speeds.

Speed reference (both modes): the start-up omega_ref(t) = omega0 w(t / ramp) for 0 <= t < ramp,
then omega0 (``drives.<head|tail>.speed_rad_s``, ``ramp_s`` and ``ramp_shape``: w(x) =
(1 - cos(pi x)) / 2 for ``smooth``, x for ``linear``, 10 x^3 - 15 x^4 + 6 x^5 for ``s-curve``,
see :func:`chainwatch.conveyor.ramp_fraction`); then, if
``DriveOptions.speed_changes`` asks for them, speed changes of the same smooth shape: from
``t_i`` over ``ramp_i`` seconds the reference goes from its level to ``factor_i`` x omega0
(both drives; a variable-speed face drive slowing down for a light load, say).

``mode = "pi"`` (default): each sprocket shaft is a rotating body of inertia ``inertia_kg_m2``
(motor, coupling and gearbox reflected to the sprocket shaft).  Load sharing is master-slave,
as CST/VFD face drives do it: one PI speed loop on the head (master) sprocket speed computes a
total torque demand

    tau = J_total domega_ref/dt + Kp (omega_ref - omega_head) + Ki integral(omega_ref - omega_head)

(J_total = both drive inertias plus all moving mass x R^2: acceleration feed-forward), split by
the description's torque shares; the tail (slave) adds a collocated speed damping
Kd (omega_ref - omega_tail) (zero on average in steady running, so the split holds on average).
Each torque is clamped to its limit; the integrator stops while a clamp acts in the error's
direction (anti-windup).  Defaults: bandwidth ``bandwidth_rad_s`` -> Kp = J_total w_c,
Ki = Kp w_c / 2, Kd = share_tail Kp; limit = ``breakdown_ratio`` (2.4, Coal Age: motor breakdown
torque ratio) x share x (steady friction torque + peak start-up acceleration torque).

``mode = "prescribed"``: the paper's mode; the sprocket speeds follow omega_ref(t) exactly and the
shaft torques are outputs.

The reported shaft torque is R_eff x (sum over chains of the tooth contact force), i.e. the torque
the chains take from the sprocket; it balances the motor torque in steady running.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from chainwatch.conveyor import Conveyor, ramp_peak_rate
from chainwatch.errors import ConfigError
from chainwatch.prototype.integrator import SHAPE_CODES

__all__ = ["DriveGains", "DriveOptions", "drive_gains", "parse_speed_change"]


@dataclass(frozen=True)
class DriveOptions:
    """Drive model choices.

    Attributes
    ----------
    mode : ``"pi"`` (speed loop with torque limit) or ``"prescribed"`` (paper's mode).
    inertia_kg_m2 : rotating inertia of each drive at the sprocket shaft (kg m^2) [A].
    bandwidth_rad_s : speed-loop crossover w_c (rad/s).
    breakdown_ratio : torque limit over the expected peak torque.
    torque_limit_nm : explicit (head, tail) torque limits (N m); overrides the ratio.
    speed_changes : ``((t_s, factor, ramp_s), ...)``: at ``t_s`` (s, after the start-up ramp)
        the speed reference starts a smooth change to ``factor`` (0 < factor <= 2) x the
        steady speed, lasting ``ramp_s`` (s, > 0); in time order, each ending before the next.
    """

    mode: Literal["pi", "prescribed"] = "pi"
    inertia_kg_m2: float = 2000.0
    bandwidth_rad_s: float = 10.0
    breakdown_ratio: float = 2.4
    torque_limit_nm: tuple[float, float] | None = None
    speed_changes: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("pi", "prescribed"):
            raise ConfigError(f"drives.mode: must be 'pi' or 'prescribed' (got {self.mode!r})")
        for name in ("inertia_kg_m2", "bandwidth_rad_s", "breakdown_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"drives.{name}: must be a positive number (got {v!r})")
        if self.torque_limit_nm is not None:
            lim = self.torque_limit_nm
            if len(lim) != 2 or not all(math.isfinite(x) and x > 0 for x in lim):
                raise ConfigError("drives.torque_limit_nm: must be two positive numbers (N m)")
        end = -math.inf
        for i, ch in enumerate(self.speed_changes):
            try:
                t, fac, ramp = (float(x) for x in ch)
            except (TypeError, ValueError):
                raise ConfigError(f"drives.speed_changes[{i}]: must be (time s, speed factor, "
                                  f"ramp s) (got {ch!r})") from None
            if not (math.isfinite(t) and t >= 0):
                raise ConfigError(f"drives.speed_changes[{i}]: time {t!r} must be >= 0 (s)")
            if not (math.isfinite(fac) and 0 < fac <= 2):
                raise ConfigError(f"drives.speed_changes[{i}]: speed factor {fac!r} must be in "
                                  "(0, 2]")
            if not (math.isfinite(ramp) and ramp > 0):
                raise ConfigError(f"drives.speed_changes[{i}]: ramp {ramp!r} must be > 0 (s)")
            if t < end:
                raise ConfigError(f"drives.speed_changes[{i}]: starts at {t:g} s, before the "
                                  f"previous change ends ({end:g} s)")
            end = t + ramp


def parse_speed_change(spec: str) -> tuple[float, float, float]:
    """``"T:FACTOR:RAMP"`` (e.g. ``"20:0.7:2"``: at 20 s, to 70 % of the steady speed, over
    2 s) -> (time s, factor, ramp s); checked by :class:`DriveOptions`."""
    parts = str(spec).split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        t, fac, ramp = (float(x) for x in parts)
    except ValueError:
        raise ConfigError(f"--speed-change {spec!r}: expected TIME:FACTOR:RAMP, e.g. 20:0.7:2 "
                          "(s, x steady speed, s)") from None
    return t, fac, ramp


@dataclass(frozen=True)
class DriveGains:
    """Numbers the integrator uses (SI)."""

    mode_code: int
    omega0: float
    ramp_head_s: float
    ramp_tail_s: float
    shape_head: int  # integrator code of the head's ramp_shape
    shape_tail: int
    inertia: np.ndarray  # (2,) head, tail
    kp: float
    ki: float
    kd_tail: float
    share: np.ndarray  # (2,)
    torque_limit: np.ndarray  # (2,)
    j_total: float
    change_t: np.ndarray  # (m,) speed changes: start (s)
    change_w: np.ndarray  # (m,) target speed (rad/s)
    change_r: np.ndarray  # (m,) ramp (s)

    def summary(self) -> dict:
        return {
            "mode": "pi" if self.mode_code == 0 else "prescribed",
            "omega0_rad_s": self.omega0,
            "ramp_head_s": self.ramp_head_s,
            "ramp_tail_s": self.ramp_tail_s,
            "ramp_shape_head": next(k for k, v in SHAPE_CODES.items() if v == self.shape_head),
            "ramp_shape_tail": next(k for k, v in SHAPE_CODES.items() if v == self.shape_tail),
            "inertia_kg_m2": self.inertia.tolist(),
            "kp_nm_s": self.kp,
            "ki_nm": self.ki,
            "kd_tail_nm_s": self.kd_tail,
            "torque_share": self.share.tolist(),
            "torque_limit_nm": self.torque_limit.tolist(),
            "j_total_kg_m2": self.j_total,
            "speed_changes": [{"time_s": float(t), "speed_rad_s": float(w), "ramp_s": float(r)}
                              for t, w, r in zip(self.change_t, self.change_w, self.change_r,
                                                 strict=True)],
        }


def _peak_acceleration(drive, omega0: float) -> float:
    """Peak start-up angular acceleration (rad/s^2) of a drive's ramp; a step counts as 0.1 s."""
    if drive.ramp_s <= 0:
        return omega0 / 0.1
    return omega0 * ramp_peak_rate(drive.ramp_shape) / drive.ramp_s


def drive_gains(conveyor: Conveyor, options: DriveOptions, total_mass_kg: float) -> DriveGains:
    """Controller gains and limits from the conveyor and the moving mass (kg, all chains+coal)."""
    spec = conveyor.spec
    r = conveyor.pitch_radius_m
    omega0 = spec.drives.head.speed_rad_s
    j_total = 2 * options.inertia_kg_m2 + total_mass_kg * r**2
    kp = j_total * options.bandwidth_rad_s
    ki = kp * options.bandwidth_rad_s / 2
    share = np.array(conveyor.torque_shares)
    nc = spec.num_chains
    # steady Coulomb resistance of all chains: v0 sum(f_j), overrides and lengths included
    f_steady = nc * conveyor.chain_speed_m_s * float(
        np.sum(conveyor.element_arrays().resistance_n_s_per_m))
    alpha = max(_peak_acceleration(d, omega0) for d in (spec.drives.head, spec.drives.tail))
    peak = f_steady * r + j_total * alpha
    ch = np.array(options.speed_changes, dtype=float).reshape(-1, 3)
    start_up = max(spec.drives.head.ramp_s, spec.drives.tail.ramp_s)
    if ch.size and ch[0, 0] < start_up:
        raise ConfigError(f"drives.speed_changes[0]: starts at {ch[0, 0]:g} s, before the "
                          f"start-up ramp ends ({start_up:g} s)")
    if options.torque_limit_nm is not None:
        limit = np.array(options.torque_limit_nm, dtype=float)
    else:
        limit = options.breakdown_ratio * share * peak
    return DriveGains(
        mode_code=0 if options.mode == "pi" else 1,
        omega0=omega0,
        ramp_head_s=spec.drives.head.ramp_s,
        ramp_tail_s=spec.drives.tail.ramp_s,
        shape_head=SHAPE_CODES[spec.drives.head.ramp_shape],
        shape_tail=SHAPE_CODES[spec.drives.tail.ramp_shape],
        inertia=np.full(2, options.inertia_kg_m2),
        kp=kp,
        ki=ki,
        kd_tail=share[1] * kp,
        share=share,
        torque_limit=limit,
        j_total=j_total,
        change_t=np.ascontiguousarray(ch[:, 0]),
        change_w=np.ascontiguousarray(ch[:, 1] * omega0),
        change_r=np.ascontiguousarray(ch[:, 2]),
    )
