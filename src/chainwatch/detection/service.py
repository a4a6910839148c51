"""Services of the detection package: the steps the CLI, ``reproduce``, ``demo`` and the
campaigns share, as library functions.

Load a calibration and its hypothesis bank, read ``--setting`` values, prepare a calibrated
detector (from a calibration file or the cached simulation-based calibration), calibrate one
on nominal recordings, and run it with the baselines on a recording.  Lines for the user go
to the ``echo`` and ``note`` callables given (stdout and stderr by default).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import click

from chainwatch.detection.baselines import run_baselines
from chainwatch.detection.calibration import (
    calibrate,
    calibration_files,
    load_calibrated_bank,
    load_calibration,
)
from chainwatch.detection.default_calibration import default_detector
from chainwatch.detection.detector import Detector
from chainwatch.detection.model_bank import build_model_bank, model_settings
from chainwatch.detection.notes import (
    arming_line,
    calibration_low_tension_lines,
    split_check_lines,
)
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.training import build_bank
from chainwatch.errors import ConfigError

__all__ = ["calibrate_detector", "calibration_inputs", "detect_recording",
           "load_calibration_and_bank", "parse_settings", "prepare_detector"]


def _note(text: str) -> None:
    """Print ``text`` as one line on stderr."""
    click.echo(text, err=True)


def load_calibration_and_bank(path: str, note=_note):
    """A calibration file and the hypothesis bank it names, its values checked and the bank
    refused when it is missing, unreadable or not the one the calibration was made with
    (:func:`~chainwatch.detection.calibration.load_calibrated_bank`; ``note`` says when an
    older calibration has no hash to check the bank by; on stderr by default)."""
    cal = load_calibration(path)
    return cal, load_calibrated_bank(cal, path, note=note)


def calibration_inputs(path: str | None) -> list[Path]:
    """The files of a ``--calibration`` option (none without it), for the check that no output
    of a command is one of its inputs."""
    return calibration_files(path) if path else []


def parse_settings(items: tuple[str, ...] | list[str]):
    """:class:`~chainwatch.detection.settings.DetectorSettings` from ``NAME=VALUE`` strings
    (``--setting``), each value read as its field's type (int, float, bool; the arming instant
    ``arm_time_s`` in s, over the calibration's measurement)."""
    fields = DetectorSettings.settable()
    kw: dict[str, Any] = {}
    for item in items:
        name, eq, text = item.partition("=")
        name = name.strip()
        if not eq or not name:
            raise ConfigError(f"--setting: {item!r} is not NAME=VALUE")
        if name not in fields:
            raise ConfigError(f"--setting: unknown setting '{name}' (known: "
                              f"{', '.join(sorted(fields))})")
        kind = fields[name]
        try:
            if kind == "bool":
                if text.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                kw[name] = text.strip().lower() in ("true", "1")
            elif kind == "int":
                kw[name] = int(text)
            else:
                kw[name] = float(text)
        except ValueError:
            what = {"bool": "true or false", "int": "an integer"}.get(kind, "a number")
            raise ConfigError(f"--setting {name}: {text!r} is not {what}") from None
    return DetectorSettings(**kw)


def prepare_detector(conv, sensors: dict[str, list[int]], dt: float, *,
                     calibration: str | None = None, save_to: Path | None = None,
                     echo=click.echo, progress: bool = True, use_cache: bool = True):
    """A calibrated detector with its bank: from a calibration file, or the simulation-based
    start, calibrated on nominal prototype simulations of ``conv`` and cached
    (:func:`chainwatch.detection.default_calibration.default_detector`; said so on stderr,
    its other lines on ``echo``)."""
    if calibration:
        cal, bank = load_calibration_and_bank(calibration)
        cal.check(conv, sensors, dt)
        return Detector.from_calibration(conv, sensors, dt, cal, bank)
    det = default_detector(conv, sensors, dt, note=_note, progress=progress,
                           use_cache=use_cache)
    echo(arming_line(det.calibration))
    echo(f"jam test {det.calibration.extra.get('jam_test', 'off')}")
    for line in split_check_lines(det.calibration, warnings_only=True):
        echo(line)
    for line in calibration_low_tension_lines(det.calibration):
        echo(line)
    if save_to is not None:
        det.calibration.save_with_bank(save_to, det.raw_bank)
    return det


def detect_recording(det, rec) -> tuple[Any, dict[str, list]]:
    """Run our detector and the baselines on a recording."""
    res = det.run(rec)
    base = run_baselines(rec, res.monitored, res.arm_index, det.dt,
                         det.conveyor.spec.drives.head.speed_rad_s, det.calibration.baselines,
                         det.monitored_point)
    return res, base


def calibrate_detector(conv, recordings: list, sensors: dict[str, list[int]], *,
                       settings: DetectorSettings, given: frozenset[str] | set[str] = frozenset(),
                       target_mtbfa_s: float, bank_step: int | None = None,
                       bank_source: str = "auto", progress: bool = True):
    """A detector of ``conv`` for ``sensors``, calibrated on the fault-free ``recordings`` (all
    at one rate) with its hypothesis bank built (:func:`~.calibration.calibrate`).

    ``bank_source`` "model" builds the bank from the conveyor's model
    (:func:`~.model_bank.build_model_bank`, fault positions every ``bank_step`` points, 1 by
    default) and takes the model bank's settings (:func:`~.model_bank.model_settings`) over
    ``settings`` except the ``given`` names; "prototype" simulates the virtual prototype
    (:func:`~.training.build_bank`, every 3 points by default); "auto" picks the model for a
    single-chain conveyor.  Returns (detector, calibration); the detector holds both.
    """
    source = bank_source
    if source == "auto":
        source = "model" if conv.spec.num_chains == 1 else "prototype"
    if source == "model":
        settings = settings.replace(**{k: v for k, v in model_settings(conv, sensors).items()
                                       if k not in given})
    det = Detector(conv, sensors, 1.0 / recordings[0].rate_hz, settings=settings)
    workers = min(2, os.cpu_count() or 1)  # training runs at once (same bank for any)
    if source == "model":
        def make_bank(d):
            return build_model_bank(d, step=bank_step or 1, progress=progress)
    else:
        def make_bank(d):
            return build_bank(d, step=bank_step or 3, onset_s=d.arm_time_s, progress=progress,
                              workers=workers)
    cal = calibrate(det, recordings, target_mtbfa_s=target_mtbfa_s, bank=make_bank)
    return det, cal
