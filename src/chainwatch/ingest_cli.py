"""``chainwatch import``: the command line of :mod:`chainwatch.ingest` (declared here, run by
:func:`chainwatch.commands.ingest.cmd_import`)."""

from __future__ import annotations

from typing import Any

import click

from chainwatch.lazycli import LazyCommand

__all__ = ["import_cmd"]


@click.command("import", cls=LazyCommand, target="chainwatch.commands.ingest:cmd_import")
@click.argument("conveyor")
@click.argument("source", type=click.Path(dir_okay=False))
@click.option("--map", "map_path", required=True, type=click.Path(dir_okay=False),
              help="TOML map of the source's columns to channels (units, calibration, "
                   "sensor places); see docs/input-checks.md.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Recording to write (.parquet, .pq or .csv); with --on-gap split, "
                   "OUT_1, OUT_2, ... one per segment.")
@click.option("--on-gap", type=click.Choice(["refuse", "split", "resample"]),
              default="refuse", show_default=True,
              help="What to do with gaps, repeated and irregular samples.")
@click.option("--max-gap-s", type=float, default=None,
              help="Longest gap (s) --on-gap resample may interpolate across.")
@click.option("--stuck-s", type=float, default=None,
              help="Report a channel constant for at least this long (s; default "
                   "chainwatch.ingest.STUCK_S, 0.5 s).")
def import_cmd(**params: Any) -> None:
    """Turn a logger's CSV or Parquet SOURCE into a recording of CONVEYOR (measured data,
    no truth), by the column map --map."""

