"""Lazy loading for the command line: a click group whose subcommands are named by
``"module:attr"`` strings and imported on first use (click's documented ``LazyGroup``
pattern), and a click command whose work is a function named the same way, imported only when
the command runs.

Together they let ``chainwatch --help`` and every command's ``--help`` answer from the option
declarations alone, while the modules doing the work import what they need at their top.
"""

from __future__ import annotations

import importlib
from typing import Any

import click

__all__ = ["LazyCommand", "LazyGroup", "allow_other_conveyor", "resolve"]

#: ``--allow-other-conveyor``, the option of every command that reads recordings with a
#: description.
allow_other_conveyor = click.option(
    "--allow-other-conveyor", is_flag=True,
    help="Use CONVEYOR even if a recording was made on another description (e.g. one fitted "
         "to this face); a warning says so.")


def resolve(target: str) -> Any:
    """The object ``"package.module:attr"`` names, its module imported."""
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"lazy target {target!r} is not 'module:attr'")
    return getattr(importlib.import_module(module), attr)


class LazyGroup(click.Group):
    """A click group with subcommands ``lazy_subcommands`` (name -> ``"module:attr"`` of a
    :class:`click.Command`), each imported when first looked up.  Listed in name order with
    the group's own commands, as click lists a group's commands."""

    def __init__(self, *args: Any, lazy_subcommands: dict[str, str] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lazy_subcommands = dict(lazy_subcommands or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy_subcommands})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = self.lazy_subcommands.get(cmd_name)
        if target is None:
            return super().get_command(ctx, cmd_name)
        cmd = resolve(target)
        if not isinstance(cmd, click.Command):
            raise TypeError(f"lazy subcommand {cmd_name!r}: {target} is not a click command")
        return cmd


class LazyCommand(click.Command):
    """A click command whose callback is the function ``target`` (``"module:function"``),
    imported when the command is invoked and called with the command's parameters.  The
    decorated function only declares the command: its docstring is the help."""

    def __init__(self, *args: Any, target: str, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.target = target

    def invoke(self, ctx: click.Context) -> Any:
        return ctx.invoke(resolve(self.target), **ctx.params)
