"""The work of the detection commands (``calibrate``, ``detect``, ``limits``, ``campaign``,
``reproduce faults``): each function takes its command's parameters (declared in
:mod:`chainwatch.detection.cli`), calls the service layer (:mod:`.service`) and prints the
result."""

from __future__ import annotations

import math
from pathlib import Path

import click
import numpy as np

from chainwatch.checks import check_same_rate, read_screened
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.alarms import write_alarms
from chainwatch.detection.calibration import (
    bank_path_for,
    uncalibrated_speed_range,
    unreferenced_speed_range,
)
from chainwatch.detection.campaign import check_workers, load_config, run_campaign
from chainwatch.detection.detector import Detector
from chainwatch.detection.limits import calibrated_limits, limits_markdown
from chainwatch.detection.notes import (
    arming_line,
    calibration_low_tension_lines,
    low_tension_lines,
    mtbfa_support_lines,
    split_check_lines,
    unfitted_tail_lines,
)
from chainwatch.detection.reproduce import OUTPUT_FILES, reproduce_faults
from chainwatch.detection.service import (
    calibrate_detector,
    calibration_inputs,
    detect_recording,
    load_calibration_and_bank,
    parse_settings,
    prepare_detector,
)
from chainwatch.errors import ConfigError
from chainwatch.fileio import check_command, check_suffix, existing_file, strict_json
from chainwatch.plots import plot_monitored
from chainwatch.points import parse_layout
from chainwatch.recording import recording_inputs

__all__ = ["cmd_calibrate", "cmd_campaign", "cmd_detect", "cmd_faults",
           "cmd_limits", "plot_detection"]


def _sensors_from(specs: tuple[str, ...], n: int, rec_points: dict[str, list[int]] | None):
    layout = parse_layout(specs, n)
    if layout is not None:
        return layout
    if rec_points is None:
        raise ConfigError("--sensors: give the sensor layout, e.g. --sensors 5,15,25 "
                          "--sensors right:5,15,25")
    return {s: list(p) for s, p in rec_points.items() if p}


def _numbers(text: str, name: str) -> tuple[float, ...]:
    """Comma-separated positive numbers of option ``name``."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"{name}: '{text}' is not a list of numbers like 20,50") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ConfigError(f"{name}: '{text}' must hold positive numbers")
    return vals


def plot_detection(rec, res, path) -> Path:
    """Monitored tension (estimated and true, both chains) with the first alarm marked."""
    class _Est:
        pass

    est = _Est()
    est.time = res.time
    est.tensions = {s: np.repeat(v[:, None], res.monitored_point, axis=1)
                    for s, v in res.monitored.items()}
    first = next(iter(res.alarms), None)
    faults = rec.metadata.get("scenario", {}).get("faults", [])
    t_f = faults[0]["time_s"] if faults else None
    return plot_monitored(rec, est, res.monitored_point, path, fault_time_s=t_f,
                          alarm_time_s=first.time if first else None)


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
    sens = _sensors_from(sensors, conv.n, recs[0].sensor_points)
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
    sens = _sensors_from(sensors, conv.n, rec.sensor_points)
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
        p = plot_detection(rec, res, plot_path)
        click.echo(f"wrote {p}")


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


def cmd_campaign(config: str, out: str, scheduler: str | None, workers: int) -> None:
    """Run the evaluation campaign of CONFIG (Monte Carlo of faults + nominal runs)."""
    check_workers(workers)
    cfg = load_config(config)
    summary = run_campaign(cfg, out, scheduler=scheduler, n_workers=workers,
                           echo=click.echo)
    click.echo((Path(out) / "summary.md").read_text())
    click.echo(f"wrote {Path(out) / 'summary.json'}, summary.md and plots/ "
               f"({len(summary['groups'])} sensor layouts)")


def cmd_faults(conveyor: str, out_dir: str, seed: int, as_json: bool) -> None:
    """Figs 10-12: breakage and jam at points 1, 37, 73 at 3.01 s, monitored point n/2."""
    out = Path(out_dir)
    check_command([existing_file(conveyor)],
                  [("--out", out / name) for name in OUTPUT_FILES])
    res = reproduce_faults(load_conveyor(conveyor), out, seed=seed,
              echo=(lambda *_: None) if as_json else click.echo)
    if as_json:
        click.echo(strict_json(res))

