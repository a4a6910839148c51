"""``chainwatch simulate``: run the virtual prototype and write a recording (declared here,
run by :func:`chainwatch.commands.simulate.cmd_simulate`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from chainwatch.lazycli import LazyCommand

__all__ = ["simulate_command"]


@click.command("simulate", cls=LazyCommand, target="chainwatch.commands.simulate:cmd_simulate")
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
def simulate_command(**params: Any) -> None:
    """Simulate CONVEYOR (a preset name or TOML file) with the nonlinear virtual prototype.

    Refused before any work: a description whose pretension leaves the steady running
    tension <= 0 somewhere, --duration, --rate or --step not positive, --rate above 20 kHz,
    a run needing more than half the available memory, a fault or speed change at or after
    the end of the run, a force without a unit.
    """

