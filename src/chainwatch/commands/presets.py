"""The work of ``chainwatch presets``."""

from __future__ import annotations

import click

from chainwatch.conveyor import list_presets

__all__ = ["cmd_presets"]


def cmd_presets() -> None:
    """List the shipped conveyor presets."""
    for name, text in list_presets().items():
        click.echo(f"{name:12s}  {text}")
