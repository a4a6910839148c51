"""The work of ``chainwatch report``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from chainwatch.checks import read_screened
from chainwatch.commands import echo_warnings
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.alarms import read_alarms
from chainwatch.detection.commands import sensors_from
from chainwatch.detection.detector import Detector
from chainwatch.detection.service import calibration_inputs, detect_recording, prepare_detector
from chainwatch.errors import ConfigError
from chainwatch.fileio import check_command, check_suffix, existing_file
from chainwatch.points import parse_layout
from chainwatch.recording import recording_inputs
from chainwatch.report import build_report, png_paths, write_report
from chainwatch.tdea import estimate_recording

__all__ = ["cmd_report", "figure_names", "load_alarms"]


def figure_names(n_instants: int, validate: bool = True) -> list[str]:
    """The names of a report's figures (its PNG files end in ``_<name>.png``) with
    ``n_instants`` distribution figures; ``validation`` may be left out when not judged."""
    return (["tension_map"] + [f"distribution_{j}" for j in range(1, n_instants + 1)]
            + (["validation"] if validate else []) + ["drives"])


def load_alarms(path: str) -> list[dict[str, Any]]:
    """The alarms of a JSON-lines file of ``chainwatch detect --out``, each checked to have a
    numeric ``time``."""
    try:
        alarms = read_alarms(path)
    except ValueError as exc:
        raise ConfigError(f"--alarms '{path}': not JSON lines of alarms ({exc})") from None
    for j, a in enumerate(alarms, start=1):
        if not isinstance(a, dict) or not isinstance(a.get("time"), int | float):
            raise ConfigError(f"--alarms '{path}': line {j} is not an alarm with a numeric "
                              "'time' (s)")
    return alarms


def cmd_report(conveyor: str, recording: str, alarms_path: str | None, calibration: str | None,
               sensors: tuple[str, ...], out: str, png_dir: str | None, at: tuple[float, ...],
               no_validation: bool, allow_other_conveyor: bool) -> None:
    """Write the report of RECORDING on CONVEYOR to OUT (HTML) and its figures as PNG files."""
    check_suffix(out, (".html", ".htm"), what="report (HTML)")
    if alarms_path is not None and calibration is not None:
        raise ConfigError("--alarms and --calibration: give one (the alarms are read from "
                          "--alarms, or found by the detector calibrated by --calibration)")
    # every file the report may write; `validation` is the most there can be
    n_max = len(at) if at else 6
    pngs = png_paths(out, png_dir, figure_names(n_max))
    check_command([existing_file(conveyor), *recording_inputs(recording),
                   *calibration_inputs(calibration),
                   Path(alarms_path) if alarms_path else None],
                  [("--out", out), *[("--png-dir", p) for p in pngs]])
    conv = load_conveyor(conveyor)
    rec, warned = read_screened(recording, conv, allow_other=allow_other_conveyor)
    echo_warnings(warned)
    if alarms_path is not None:
        alarms = load_alarms(alarms_path)
        source = f"Alarms read from {alarms_path}."
    else:
        sens = sensors_from(sensors, conv.n, rec.sensor_points)
        dt = 1.0 / rec.rate_hz
        if calibration is None:  # refused before the long calibration
            Detector(conv, sens, dt).check_armed(rec)
        det = prepare_detector(conv, sens, dt, calibration=calibration,
                               echo=lambda line: click.echo(line, err=True))
        res, _ = detect_recording(det, rec)
        alarms = [a.as_json() for a in res.alarms]
        source = ("Alarms found by the detector calibrated by " + calibration + "."
                  if calibration else "Alarms found by the detector with the simulation-based "
                                      "calibration of the description (cached).")
    est = estimate_recording(conv, rec, parse_layout(sensors, conv.n))
    echo_warnings(est.metadata.get("warnings", []))
    rep = build_report(conv, rec, est, alarms, name=recording, at=at,
                       validate=not no_validation, alarm_source=source)
    paths = write_report(rep, out, png_dir)
    click.echo(f"{len(alarms)} alarm(s); distribution at "
               + ", ".join(f"{t:.3f} s" for t, _ in rep.instants))
    if "error" in rep.validation:
        click.echo(f"validation not judged: {rep.validation['error']}")
    click.echo(f"wrote {paths[0]} and {len(paths) - 1} PNG file(s) in {paths[1].parent}")
