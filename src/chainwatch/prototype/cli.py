"""``chainwatch simulate``: run the virtual prototype and write a recording."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["register", "simulate_command"]


@click.command("simulate")
@click.argument("conveyor")
@click.option("--duration", "duration_s", type=float, default=4.1, show_default=True,
              help="Simulated time (s).")
@click.option("--rate", "rate_hz", type=float, default=None,
              help="Sample rate of the recording (Hz).  Default: the description's "
                   "sensors.sample_rate_hz.")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Output file: .parquet (or .pq) or .csv (+ .csv.json metadata sidecar).")
@click.option("--sensors", "sensors", multiple=True, metavar="SPEC",
              help="Sensor points, e.g. '2,4,6', 'every:2', 'right:every:9@1'; repeat for "
                   "left and right.  Default: the conveyor's layout.")
@click.option("--fault", "faults", multiple=True, metavar="SPEC",
              help="Fault, e.g. 'breakage:left:37@3.01', 'jam:left:19@3.01:x1.5', "
                   "'stuck:right:1@3.01:50kN', 'sensor-stuck:left:24@2.0'; repeatable.")
@click.option("--drive-mode", type=click.Choice(["pi", "prescribed"]), default="pi",
              show_default=True, help="PI speed-controlled drives, or the paper's prescribed "
                                      "sprocket speeds.")
@click.option("--speed-change", "speed_changes", multiple=True, metavar="T:FACTOR:RAMP",
              help="Drive speed change: at T s the set point goes smoothly to FACTOR x the "
                   "steady speed over RAMP s, e.g. '20:0.7:2'; repeatable, in time order.")
@click.option("--refine", type=int, default=None,
              help="Prototype bodies per observer element (default 2, or 1 for short elements).")
@click.option("--step", "max_step_s", type=float, default=1e-3, show_default=True,
              help="Largest integrator step (s).")
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
def simulate_command(conveyor: str, duration_s: float, rate_hz: float | None, seed: int,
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
    from chainwatch.checks import check_running_tension, check_simulation
    from chainwatch.conveyor import load_conveyor
    from chainwatch.fileio import check_command, check_suffix, existing_file
    from chainwatch.points import parse_layout
    from chainwatch.prototype.drives import DriveOptions, parse_speed_change
    from chainwatch.prototype.physics import PhysicsOptions
    from chainwatch.prototype.scenario import simulate
    from chainwatch.recording import sidecar_path, write_recording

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


def register(group: click.Group) -> None:
    """Add the ``simulate`` command to the main CLI group."""
    group.add_command(simulate_command)
