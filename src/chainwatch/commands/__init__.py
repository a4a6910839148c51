"""The work of chainwatch's commands outside the detection package, one module per command
(or pair of commands): each function takes its command's parameters (declared in
:mod:`chainwatch.cli`, :mod:`chainwatch.prototype.cli`, :mod:`chainwatch.ingest_cli` and
:mod:`chainwatch.fit_cli`) and prints its result.  A command imports its own module only, so
it loads only what it needs."""

from __future__ import annotations

import click

__all__ = ["echo_warnings"]


def echo_warnings(lines: list[str]) -> None:
    """Print each warning as one line ``warning: ...`` on stderr."""
    for line in lines:
        click.echo(f"warning: {line}", err=True)
