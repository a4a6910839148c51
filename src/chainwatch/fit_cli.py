"""The ``chainwatch validate`` and ``chainwatch fit`` commands (see :mod:`chainwatch.validate`
and :mod:`chainwatch.fit`), declared here and run by :mod:`chainwatch.commands.fit`."""

from __future__ import annotations

from typing import Any

import click

from chainwatch.lazycli import LazyCommand, allow_other_conveyor

__all__ = ["fit_cmd", "validate_cmd"]


@click.command("validate", cls=LazyCommand, target="chainwatch.commands.fit:cmd_validate")
@click.argument("conveyor")
@click.argument("recording", type=click.Path(dir_okay=False))
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Write the comparison (profile, torques, spectrum, innovations) to this PNG.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
@allow_other_conveyor
def validate_cmd(**params: Any) -> None:
    """Compare CONVEYOR's model with the nominal running in RECORDING; a verdict per group."""


@click.command("fit", cls=LazyCommand, target="chainwatch.commands.fit:cmd_fit")
@click.argument("conveyor")
@click.argument("recordings", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(dir_okay=False), required=True,
              help="The fitted description (.toml).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the fit's values, uncertainties and notes to this JSON file.")
@click.option("--no-dynamics", is_flag=True,
              help="Fit pretension, frictions and offsets only (no stiffness/damping search).")
@allow_other_conveyor
def fit_cmd(**params: Any) -> None:
    """Fit CONVEYOR to nominal RECORDINGS: pretension, frictions, stiffness and damping
    scales, sensor offsets, with uncertainties; write the fitted description to OUT."""

