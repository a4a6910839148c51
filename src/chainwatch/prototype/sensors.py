"""Measurement models of the prototype: tension sensors and drive signals.

Tension sensors are spatially fixed at contact points: a sensor at point i reads the true
tension of the chain passing that place (:func:`physics.contact_point_positions`).  A reading is

    measured = Q(true + offset + noise + additive sensor faults),  noise ~ N(0, noise_n^2)

with Q a uniform quantiser of step ``quantum_n`` (default: a 16-bit converter over the chain's
breaking force).  With ``mode = "strain"`` the gauge reads strain eps = T / (E A) (two link legs,
A = 2 pi d^2 / 4, E = 206 GPa), the noise and quantiser act in strain, and the value is converted
back to newtons with the calibration factor ``E A (1 + calibration_error)``; a calibration error
shows as a gain error.  ``sensor-stuck`` then holds the last good reading and ``sensor-dropout``
gives NaN.  Drive torques and speeds get Gaussian noise (``torque_noise_nm``,
``speed_noise_rad_s``).  All noise comes from one ``numpy.random.Generator`` seeded by the run's
seed, drawn in a fixed order, so a seed gives identical readings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.prototype.faults import SensorFault
from chainwatch.prototype.physics import STEEL_E_PA

__all__ = ["SensorModel", "measure_drive", "measure_tensions"]


@dataclass(frozen=True)
class SensorModel:
    """Sensor noise, quantisation and conversion.

    Attributes
    ----------
    noise_n : tension noise standard deviation (N); ``None`` takes ``sensors.noise_n``.
    quantum_n : quantisation step (N); ``None`` = breaking force / 2**16; 0 disables it.
    mode : ``"force"`` (load cell) or ``"strain"`` (strain gauge with a calibration factor).
    calibration_error : relative error of the strain calibration factor (strain mode).
    torque_noise_nm : drive torque noise standard deviation (N m) [A].
    speed_noise_rad_s : sprocket speed noise standard deviation (rad/s) [A].
    """

    noise_n: float | None = None
    quantum_n: float | None = None
    mode: Literal["force", "strain"] = "force"
    calibration_error: float = 0.0
    torque_noise_nm: float = 500.0
    speed_noise_rad_s: float = 0.002

    def __post_init__(self) -> None:
        if self.mode not in ("force", "strain"):
            raise ConfigError(f"sensors.mode: must be 'force' or 'strain' (got {self.mode!r})")
        for name in ("noise_n", "quantum_n", "torque_noise_nm", "speed_noise_rad_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"sensors.{name}: must be a number >= 0 (got {v!r})")
        if not (math.isfinite(self.calibration_error) and abs(self.calibration_error) < 0.5):
            raise ConfigError("sensors.calibration_error: must be within +-0.5")

    def resolved(self, conveyor: Conveyor) -> dict:
        """The effective values for ``conveyor`` (JSON-friendly)."""
        c = conveyor.spec.chain
        noise = conveyor.spec.sensors.noise_n if self.noise_n is None else self.noise_n
        quantum = c.mbf_n / 2**16 if self.quantum_n is None else self.quantum_n
        area = 2 * math.pi * c.wire_diameter_m**2 / 4
        return {
            "noise_n": noise,
            "quantum_n": quantum,
            "mode": self.mode,
            "calibration_n_per_strain": STEEL_E_PA * area,
            "calibration_error": self.calibration_error,
            "torque_noise_nm": self.torque_noise_nm,
            "speed_noise_rad_s": self.speed_noise_rad_s,
            "offset_n": dict(conveyor.spec.sensors.offset_n),
        }


def _quantise(x: np.ndarray, q: float) -> np.ndarray:
    return np.round(x / q) * q if q > 0 else x


def measure_tensions(
    time: np.ndarray,
    true_at_points: np.ndarray,
    points: Sequence[int],
    side: str,
    faults: Sequence[SensorFault],
    resolved: dict,
    rng: np.random.Generator,
) -> np.ndarray:
    """(T, q) measured tensions (N) from the (T, q) true tensions at ``points`` on ``side``."""
    noise = resolved["noise_n"]
    quantum = resolved["quantum_n"]
    cal = resolved["calibration_n_per_strain"]
    out = np.empty_like(true_at_points)
    for k, p in enumerate(points):
        mine = [f for f in faults if f.side == side and f.point == p]
        additive = (rng.standard_normal(time.size) * noise
                    + resolved.get("offset_n", {}).get(f"tension_{side}_{p}", 0.0))
        for f in mine:
            on = (time >= f.time_s) & (
                time < (np.inf if f.duration_s is None else f.time_s + f.duration_s))
            if f.kind == "sensor-bias":
                additive = additive + np.where(on, f.value, 0.0)
            elif f.kind == "sensor-drift":
                additive = additive + np.where(on, f.value * (time - f.time_s), 0.0)
            elif f.kind == "sensor-noise":
                additive = additive + np.where(on, rng.standard_normal(time.size) * f.value, 0.0)
        raw = true_at_points[:, k] + additive
        if resolved["mode"] == "strain":
            strain = _quantise(raw / cal, quantum / cal)
            value = strain * cal * (1 + resolved["calibration_error"])
        else:
            value = _quantise(raw, quantum)
        for f in mine:
            on = (time >= f.time_s) & (
                time < (np.inf if f.duration_s is None else f.time_s + f.duration_s))
            if f.kind == "sensor-stuck" and on.any():
                first = int(np.argmax(on))
                held = value[first - 1] if first > 0 else value[0]
                value = np.where(on, held, value)
            elif f.kind == "sensor-dropout":
                value = np.where(on, np.nan, value)
        out[:, k] = value
    return out


def measure_drive(true_drive: dict[str, np.ndarray], resolved: dict,
                  rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Measured drive signals: the true ones plus Gaussian noise."""
    out = {}
    for key in ("torque_head", "torque_tail", "speed_head", "speed_tail"):
        sd = resolved["torque_noise_nm"] if key.startswith("torque") else resolved[
            "speed_noise_rad_s"]
        x = true_drive[key]
        out[key] = x + rng.standard_normal(x.size) * sd
    return out
