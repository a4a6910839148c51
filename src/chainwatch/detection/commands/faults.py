"""The work of ``chainwatch reproduce faults`` (Figs 10-12)."""

from __future__ import annotations

from pathlib import Path

import click

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.reproduce import OUTPUT_FILES, reproduce_faults
from chainwatch.fileio import check_command, existing_file, strict_json

__all__ = ["cmd_faults"]


def cmd_faults(conveyor: str, out_dir: str, seed: int, as_json: bool) -> None:
    """Figs 10-12: breakage and jam at points 1, 37, 73 at 3.01 s, monitored point n/2."""
    out = Path(out_dir)
    check_command([existing_file(conveyor)],
                  [("--out", out / name) for name in OUTPUT_FILES])
    res = reproduce_faults(load_conveyor(conveyor), out, seed=seed,
              echo=(lambda *_: None) if as_json else click.echo)
    if as_json:
        click.echo(strict_json(res))
