"""The work of ``chainwatch simulate``."""

from __future__ import annotations

from pathlib import Path

import click

from chainwatch.checks import (
    check_running_tension,
    check_simulation,
)
from chainwatch.conveyor import load_conveyor
from chainwatch.fileio import (
    check_command,
    check_suffix,
    existing_file,
)
from chainwatch.points import parse_layout
from chainwatch.prototype.drives import DriveOptions, parse_speed_change
from chainwatch.prototype.physics import PhysicsOptions
from chainwatch.prototype.scenario import simulate
from chainwatch.recording import sidecar_path, write_recording

__all__ = ["cmd_simulate"]


def cmd_simulate(conveyor: str, duration_s: float, rate_hz: float | None, seed: int,
                 out: Path,
                 sensors: tuple[str, ...], faults: tuple[str, ...], drive_mode: str,
                 speed_changes: tuple[str, ...], refine: int | None, max_step_s: float,
                 no_progress: bool) -> None:
    """Simulate CONVEYOR (a preset name or TOML file) with the nonlinear virtual prototype.

    Refused before any work: a description whose pretension leaves the steady running
    tension <= 0 somewhere, --duration, --rate or --step not positive, --rate above 20 kHz,
    a run needing more than half the available memory, a fault or speed change at or after
    the end of the run, a force without a unit.
    """
    check_suffix(out, (".parquet", ".pq", ".csv"), what="recording")
    side = sidecar_path(out) if out.suffix.lower() == ".csv" else None
    check_command([existing_file(conveyor)], [("--out", out), ("--out (its sidecar)", side)])
    cv = load_conveyor(conveyor)
    check_running_tension(cv)
    layout = parse_layout(sensors, cv.n)
    if rate_hz is None:
        rate_hz = cv.spec.sensors.sample_rate_hz
    check_simulation(cv, duration_s, rate_hz, max_step_s, sensors=layout)
    rec = simulate(
        cv, duration_s, rate_hz, seed,
        sensors=layout, faults=list(faults),
        physics=PhysicsOptions(refine=refine),
        drives=DriveOptions(mode=drive_mode,
                            speed_changes=tuple(parse_speed_change(x) for x in speed_changes)),
        max_step_s=max_step_s,
        progress=not no_progress and duration_s >= 1.0,
    )
    rec.metadata["command"] = "chainwatch simulate"
    path = write_recording(rec, out)
    click.echo(f"wrote {path} ({rec.time.size} samples, {len(rec.columns())} columns)")
