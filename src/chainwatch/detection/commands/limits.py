"""The work of ``chainwatch limits``."""

from __future__ import annotations

import math

import click

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.limits import calibrated_limits, limits_markdown
from chainwatch.detection.service import (
    load_calibration_and_bank,
)
from chainwatch.errors import ConfigError
from chainwatch.fileio import strict_json

__all__ = ["cmd_limits"]


def _numbers(text: str, name: str) -> tuple[float, ...]:
    """Comma-separated positive numbers of option ``name``."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"{name}: '{text}' is not a list of numbers like 20,50") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ConfigError(f"{name}: '{text}' must hold positive numbers")
    return vals


def cmd_limits(conveyor: str, calibration: str, stuck_kn: str, jam_factor: str,
                   as_json: bool) -> None:
    """What the calibrated sensor layout can see and place at best (physical limits)."""
    conv = load_conveyor(conveyor)
    cal, bank = load_calibration_and_bank(calibration)
    cal.check(conv, cal.sensors, cal.dt_s)
    res = calibrated_limits(bank, conv.n, cal.norm,
                            stuck_n=tuple(1e3 * v for v in _numbers(stuck_kn, "--stuck-kn")),
                            jam_factor=_numbers(jam_factor, "--jam-factor"),
                            target_mtbfa_s=cal.target_mtbfa_s)
    if as_json:
        click.echo(strict_json(res, indent=1))
        return
    sides = ", ".join(f"{s}: {','.join(map(str, p))}" for s, p in cal.sensors.items() if p)
    click.echo("\n".join(limits_markdown(res, f"{conv.name}, sensors {sides}")))
