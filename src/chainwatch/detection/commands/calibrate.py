"""The work of ``chainwatch calibrate``."""

from __future__ import annotations

import math
from pathlib import Path

import click

from chainwatch.checks import check_same_rate, read_screened
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.calibration import (
    bank_path_for,
)
from chainwatch.detection.commands import sensors_from
from chainwatch.detection.notes import (
    arming_line,
    calibration_low_tension_lines,
    mtbfa_support_lines,
    split_check_lines,
    unfitted_tail_lines,
)
from chainwatch.detection.service import (
    calibrate_detector,
    parse_settings,
)
from chainwatch.errors import ConfigError
from chainwatch.fileio import check_command, existing_file
from chainwatch.recording import recording_inputs

__all__ = ["cmd_calibrate"]


def cmd_calibrate(conveyor: str, nominal: tuple[str, ...], sensors: tuple[str, ...],
                      out: str, mtbfa_h: float, bank_step: int | None, bank_source: str,
                      settings: tuple[str, ...], allow_other_conveyor: bool) -> None:
    """Calibrate the detector of CONVEYOR on fault-free NOMINAL recordings."""
    if not (math.isfinite(mtbfa_h) and mtbfa_h > 0):
        raise ConfigError(f"--mtbfa-h: must be a finite number of hours > 0 (got {mtbfa_h})")
    path = Path(out)
    check_command([existing_file(conveyor), *recording_inputs(*nominal)],
                  [("--out", path), ("--out (its bank)", bank_path_for(path))])
    chosen = parse_settings(settings)
    conv = load_conveyor(conveyor)
    recs = []
    for p in nominal:
        rec, warned = read_screened(p, conv, allow_other=allow_other_conveyor)
        for line in warned:
            click.echo(f"warning: {line}", err=True)
        recs.append(rec)
    check_same_rate(recs, [f"recording '{p}'" for p in nominal])
    sens = sensors_from(sensors, conv.n, recs[0].sensor_points)
    det, cal = calibrate_detector(conv, recs, sens, settings=chosen,
                                  given={item.partition("=")[0].strip() for item in settings},
                                  target_mtbfa_s=mtbfa_h * 3600, bank_step=bank_step,
                                  bank_source=bank_source)
    _, bank_path = cal.save_with_bank(path, det.raw_bank)
    click.echo(arming_line(cal))
    click.echo(f"calibrated on {cal.n_recordings} recordings ({cal.nominal_s:.1f} s armed): "
               f"energy CUSUM h = {cal.energy.threshold:.2f}, channel CUSUM h = "
               f"{cal.channel.threshold:.2f}; extrapolated mean time between false alarms "
               f"{cal.extrapolated_mtbfa_s() / 3600:.3g} h by the tail fits (target "
               f"{mtbfa_h:g} h at the thresholds' {cal.channel.confidence * 100:.0f} % "
               "confidence bound)")
    for line in mtbfa_support_lines(cal):
        click.echo(line)
    glr = [f"{name} GLR h = {getattr(cal, name).threshold:.2f} above its nominal median "
           f"{cal.norm[f'{name}_base']:.2f}"
           for name in ("jam", "jam_long", "breakage", "stuck")
           if getattr(cal, name) is not None]
    click.echo(f"jam test {cal.extra.get('jam_test', 'off')}"
               + ("; " + ", ".join(glr) if glr else ""))
    for line in split_check_lines(cal):
        click.echo(line)
    for line in calibration_low_tension_lines(cal):
        click.echo(line)
    for line in unfitted_tail_lines(cal):
        click.echo(line)
    for key in ("trend_down", "trend_up"):
        why = cal.baselines.get(f"{key}_tail", {}).get("not_calibrated")
        if why:
            click.echo(f"baseline {key} not calibrated, it will not run ({why})")
    if "speed_range" in cal.norm:
        lo, hi = cal.norm["speed_range"]
        click.echo(f"speed set point {lo:.2f}-{hi:.2f} x the steady speed in the nominal "
                   "running: the thresholds hold at these speeds")
    else:
        click.echo("no speed_setpoint column in the nominal recordings: the thresholds hold "
                   "at the steady speed")
    click.echo(f"wrote {path} and {bank_path}")
