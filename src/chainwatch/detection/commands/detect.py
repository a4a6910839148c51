"""The work of ``chainwatch detect``."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import click

from chainwatch.checks import read_screened
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.alarms import write_alarms
from chainwatch.detection.calibration import (
    uncalibrated_speed_range,
    unreferenced_speed_range,
)
from chainwatch.detection.commands import sensors_from
from chainwatch.detection.detector import Detector
from chainwatch.detection.notes import (
    low_tension_lines,
)
from chainwatch.detection.service import (
    calibration_inputs,
    detect_recording,
    prepare_detector,
)
from chainwatch.fileio import check_command, check_suffix, existing_file
from chainwatch.plots import monitored_point, plot_monitored
from chainwatch.recording import recording_inputs

__all__ = ["cmd_detect", "plot_detection"]


def cmd_detect(conveyor: str, recording: str, calibration: str | None,
                   sensors: tuple[str, ...], out: str, baselines: bool,
                   plot_path: str | None, allow_other_conveyor: bool) -> None:
    """Detect, classify and locate chain faults in RECORDING."""
    check_suffix(plot_path, (".png",), label="--plot", what="plot (PNG)")
    check_command([existing_file(conveyor), *recording_inputs(recording),
                   *calibration_inputs(calibration)],
                  [("--out", out), ("--plot", plot_path)])
    conv = load_conveyor(conveyor)
    rec, warned = read_screened(recording, conv, allow_other=allow_other_conveyor)
    sens = sensors_from(sensors, conv.n, rec.sensor_points)
    if calibration is None:  # before the long calibration; else once it is validated
        for line in warned:
            click.echo(f"warning: {line}", err=True)

        Detector(conv, sens, 1.0 / rec.rate_hz).check_armed(rec)
    det = prepare_detector(conv, sens, 1.0 / rec.rate_hz, calibration=calibration)
    if calibration is not None:
        for line in warned:
            click.echo(f"warning: {line}", err=True)
    res, base = detect_recording(det, rec)

    w0 = conv.spec.drives.head.speed_rad_s
    varies = unreferenced_speed_range(rec, w0, res.arm_index)
    if varies is not None:
        click.echo(f"note: {recording} has no speed_setpoint column and its head drive "
                   f"speed ranges {varies[0]:.2f}-{varies[1]:.2f} x the steady speed while "
                   "armed; a commanded speed change then looks like a fault to the drive "
                   "residuals (false alarms): record the drives' speed set point")
    outside = uncalibrated_speed_range(rec, det.calibration.norm, w0, res.arm_index)
    if outside is not None:
        c_lo, c_hi = det.calibration.norm.get("speed_range", (1.0, 1.0))
        click.echo(f"note: {recording}'s speed set point ranges {outside[0]:.2f}-"
                   f"{outside[1]:.2f} x the steady speed while armed, the calibration's "
                   f"nominal running {c_lo:.2f}-{c_hi:.2f} x; the false-alarm rate is not "
                   "calibrated at the other speeds (the drive residuals' tails change "
                   "with the speed): calibrate on nominal running at these speeds")
    for line in low_tension_lines(res.info.get("low_tension", []), det):
        click.echo(line)
    alarms = list(res.alarms)
    if baselines:
        for v in base.values():
            alarms += v
    for a in alarms:
        click.echo(a.line())
    if not res.alarms:
        armed = rec.time[-1] - rec.time[res.arm_index]
        click.echo(f"no fault detected by chainwatch ({armed:.2f} s monitored)")
    path = write_alarms(alarms, out)
    click.echo(f"wrote {path} ({len(alarms)} alarm(s))")
    if plot_path:
        p = plot_detection(rec, res, plot_path, conv.contact_point_positions_m)
        click.echo(f"wrote {p}")


def plot_detection(rec, res, path, positions_m=None) -> Path:
    """The estimated (and true) tension of both chains at the first alarm's point (n/2
    without an alarm, :func:`~chainwatch.plots.monitored_point`) over time, with the fault's
    time (from the recording's scenario, where it has one) and the alarm's marked;
    ``positions_m``: the (n,) positions (m) of the contact points, for the title."""
    first = next(iter(res.alarms), None)
    faults = rec.metadata.get("scenario", {}).get("faults", [])
    t_f = faults[0]["time_s"] if faults else None
    est = SimpleNamespace(time=res.time, tensions=res.tensions)
    return plot_monitored(rec, est, monitored_point(first, rec.n), path, fault_time_s=t_f,
                          alarm_time_s=first.time if first else None, positions_m=positions_m)
