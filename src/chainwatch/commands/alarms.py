"""The work of ``chainwatch alarms list | show | ack | clear``: the alarm store a monitor
writes (:mod:`chainwatch.monitor.store`), read and changed by hand."""

from __future__ import annotations

import click

from chainwatch.fileio import strict_json
from chainwatch.monitor.store import AlarmStore, StoredAlarm

__all__ = ["cmd_ack", "cmd_clear", "cmd_list", "cmd_show", "show_text"]


def _open(store: str) -> AlarmStore:
    """The existing store (never created here: a mistyped path is an error)."""
    return AlarmStore(store, create=False)


def show_text(alarm: StoredAlarm) -> str:
    """An alarm on several lines: its fields, then its life cycle, one change a line."""
    a = alarm.alarm
    where = "unknown" if alarm.tail_distance_m is None else f"{alarm.tail_distance_m:.1f} m"
    lines = [
        f"id            {alarm.alarm_id}",
        f"conveyor      {alarm.conveyor}",
        f"state         {alarm.state}",
        f"alarm         {alarm.summary()}",
        f"from tail     {where}",
        f"onset sample  {alarm.onset_sample}",
    ]
    if a.get("extra"):
        lines.append(f"extra         {strict_json(a['extra'])}")
    for state, when, who, note in alarm.history():
        lines.append(f"{state:<14}{when} by {who}" + (f": {note}" if note else ""))
    return "\n".join(lines)


def cmd_list(store: str, conveyor: str | None, state: str | None, since: str | None,
             as_json: bool) -> None:
    """List the stored alarms, oldest first, one a line."""
    with _open(store) as s:
        found = s.alarms(conveyor=conveyor, state=state, since=since)
    for alarm in found:
        click.echo(strict_json(alarm.as_json()) if as_json else alarm.line())
    if not found and not as_json:
        click.echo("no alarm matches", err=True)


def cmd_show(alarm_id: str, store: str, as_json: bool) -> None:
    """Show alarm ID: its fields and its life cycle."""
    with _open(store) as s:
        alarm = s.get(s.resolve(alarm_id))
    click.echo(strict_json(alarm.as_json()) if as_json else show_text(alarm))


def cmd_ack(alarm_id: str, by: str, note: str | None, store: str) -> None:
    """Acknowledge raised alarm ID."""
    with _open(store) as s:
        click.echo(s.acknowledge(s.resolve(alarm_id), by=by, note=note).line())


def cmd_clear(alarm_id: str, by: str, note: str | None, store: str) -> None:
    """Clear acknowledged alarm ID."""
    with _open(store) as s:
        click.echo(s.clear(s.resolve(alarm_id), by=by, note=note).line())
