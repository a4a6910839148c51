"""The work of ``chainwatch estimate``."""

from __future__ import annotations

from pathlib import Path

import click

from chainwatch.checks import (
    read_screened,
)
from chainwatch.commands import echo_warnings
from chainwatch.conveyor import load_conveyor
from chainwatch.fileio import (
    check_command,
    check_suffix,
    existing_file,
)
from chainwatch.plots import save_figure
from chainwatch.points import parse_layout
from chainwatch.recording import recording_inputs, sidecar_path
from chainwatch.report import estimate_sigmas, instant_figure
from chainwatch.tdea import estimate_recording, write_estimates

__all__ = ["cmd_estimate"]


def cmd_estimate(conveyor: str, recording: str, sensors: tuple[str, ...], out: str, i0: int,
                 plot_path: str | None, allow_other_conveyor: bool) -> None:
    """Estimate the tension at every contact point of CONVEYOR from RECORDING."""
    check_suffix(out, (".parquet", ".pq", ".csv"), what="file of estimates")
    check_suffix(plot_path, (".png",), label="--plot", what="plot (PNG)")
    out_side = sidecar_path(out) if Path(out).suffix.lower() == ".csv" else None
    check_command([existing_file(conveyor), *recording_inputs(recording)],
                  [("--out", out), ("--out (its sidecar)", out_side), ("--plot", plot_path)])
    conv = load_conveyor(conveyor)
    rec, warned = read_screened(recording, conv, allow_other=allow_other_conveyor)
    echo_warnings(warned)
    est = estimate_recording(conv, rec, parse_layout(sensors, conv.n), i0=i0)
    echo_warnings(est.metadata.get("warnings", []))
    path = write_estimates(est, out)
    for side, meta in est.metadata["sides"].items():
        click.echo(
            f"{side}: {len(meta['sensors'])} sensors, observer order {meta['order']}, "
            f"spectral radius {meta['spectral_radius']:.5f} (slowest time constant "
            f"{meta['slowest_time_constant_s']:.3f} s)"
        )
    click.echo(f"wrote {path} ({est.time.size} samples x {conv.n} points per side)")
    if plot_path:
        fig = instant_figure(conv, rec, est, est.time.size - 1, conv.name, estimate_sigmas(est))
        click.echo(f"wrote {save_figure(fig, plot_path)}")
