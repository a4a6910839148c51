"""Command-line interface: ``chainwatch presets | info | demo | alarms | ...``.

The commands are declared here and in the CLI modules of the packages
(:mod:`chainwatch.prototype.cli`, :mod:`chainwatch.detection.cli`, :mod:`chainwatch.ingest_cli`,
:mod:`chainwatch.fit_cli`), found by name through :class:`~chainwatch.lazycli.LazyGroup`, and
their work is done by :mod:`chainwatch.commands` and :mod:`chainwatch.detection.commands`,
imported only when a command runs (:class:`~chainwatch.lazycli.LazyCommand`): ``--help``
loads no numerical library.

Every :class:`~chainwatch.errors.ChainwatchError` (bad configuration, bad SPEC, bad file) is printed
as one line ``error: <message>`` on stderr with exit status 2; no traceback.
"""

from __future__ import annotations

import signal
import sys
from typing import Any

import click

from chainwatch.errors import ChainwatchError
from chainwatch.lazycli import LazyCommand, LazyGroup, allow_other_conveyor

DEFAULT_CONVEYOR = "paper_lab"


#: Exit status of a command refused for bad input (a :class:`ChainwatchError`), as click's own
#: usage errors.
EXIT_BAD_INPUT = 2
#: Exit status of an internal error (a bug in chainwatch, reported with a hint).
EXIT_INTERNAL = 1
REPORT_HINT = ("this is a bug in chainwatch, not in your input: please report it with the "
               "command you ran and this line")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _Group(LazyGroup):
    """Click group that turns every error into one line on stderr: a chainwatch error (bad
    input) exits with status 2, anything else with status 1 and a hint to report it; an
    interrupt exits with 130.  No traceback reaches the user."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ChainwatchError as exc:
            click.echo(f"error: {_one_line(exc)}", err=True)
            ctx.exit(EXIT_BAD_INPUT)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except KeyboardInterrupt:
            click.echo("error: interrupted; no output file was left half-written", err=True)
            ctx.exit(130)
        except MemoryError:
            click.echo("error: out of memory: use a shorter recording, a lower rate or a "
                       "smaller conveyor", err=True)
            ctx.exit(EXIT_INTERNAL)
        except Exception as exc:
            click.echo(f"internal error: {type(exc).__name__}: {_one_line(exc)} ({REPORT_HINT})",
                       err=True)
            ctx.exit(EXIT_INTERNAL)


#: The commands declared outside this module, by name: "module:attr" of each click command.
COMMANDS = {
    "simulate": "chainwatch.prototype.cli:simulate_command",
    "calibrate": "chainwatch.detection.cli:calibrate_cmd",
    "detect": "chainwatch.detection.cli:detect_cmd",
    "limits": "chainwatch.detection.cli:limits_cmd",
    "campaign": "chainwatch.detection.cli:campaign_cmd",
    "import": "chainwatch.ingest_cli:import_cmd",
    "validate": "chainwatch.fit_cli:validate_cmd",
    "fit": "chainwatch.fit_cli:fit_cmd",
    "monitor": "chainwatch.monitor.cli:monitor_cmd",
    "replay": "chainwatch.monitor.cli:replay_cmd",
}


@click.group(cls=_Group, lazy_subcommands=COMMANDS,
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="chainwatch")
def cli() -> None:
    """chainwatch: tension distribution and chain-fault monitoring for scraper conveyors.

    CONVEYOR arguments take a preset name (see `chainwatch presets`) or a path to a TOML file.
    Contact points are numbered 1..n: 1..n/2 carrying strand (tail to head), n/2+1..n return.
    """


@cli.command("presets", cls=LazyCommand, target="chainwatch.commands.presets:cmd_presets")
def presets(**params: Any) -> None:
    """List the shipped conveyor presets."""


@cli.command("info", cls=LazyCommand, target="chainwatch.commands.info:cmd_info")
@click.argument("conveyor")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def info(**params: Any) -> None:
    """Summarise CONVEYOR: elements, natural frequencies, steady tension, strength."""


@cli.command("demo", cls=LazyCommand, target="chainwatch.commands.demo:cmd_demo")
@click.option("--conveyor", default=DEFAULT_CONVEYOR, show_default=True, help="Preset or TOML.")
@click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
              help="Folder for plots and files.")
def demo(**params: Any) -> None:
    """Run the main pipeline on the shipped default conveyor and write its plots to OUT."""


@cli.command("estimate", cls=LazyCommand, target="chainwatch.commands.estimate:cmd_estimate")
@click.argument("conveyor")
@click.argument("recording", type=click.Path(dir_okay=False))
@click.option("--sensors", "sensors", multiple=True, metavar="SPEC",
              help="Sensors to use, e.g. '2,4,6' or 'every:2' (left chain unless prefixed "
                   "'right:'); repeat for both chains.  Default: every recorded sensor.")
@click.option("--out", "out", type=click.Path(dir_okay=False), required=True,
              help="Output .parquet or .csv with time and tension_<side>_<i>, i = 1..n.")
@click.option("--i0", type=int, default=1, show_default=True,
              help="Elements lumped per group (1 = full observer; the paper's I0).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Also plot the estimated distribution at the last sample with its +-2 "
                   "sigma band, the sensors' readings and the truth (when the recording has "
                   "it) to this PNG.")
@allow_other_conveyor
def estimate(**params: Any) -> None:
    """Estimate the tension at every contact point of CONVEYOR from RECORDING."""


@cli.command("report", cls=LazyCommand, target="chainwatch.commands.report:cmd_report")
@click.argument("conveyor")
@click.argument("recording", type=click.Path(dir_okay=False))
@click.option("--alarms", "alarms_path", default=None, type=click.Path(dir_okay=False),
              help="Alarms as JSON lines (`chainwatch detect --out`); without it the detector "
                   "is run on RECORDING.")
@click.option("--calibration", default=None, type=click.Path(dir_okay=False),
              help="Calibration JSON for the detector (without --alarms); default the "
                   "cached simulation-based calibration of CONVEYOR.")
@click.option("--sensors", "sensors", multiple=True, metavar="SPEC",
              help="Sensors to use, as for `chainwatch estimate`; default every recorded one.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="The report: one self-contained .html file.")
@click.option("--png-dir", "png_dir", default=None, type=click.Path(file_okay=False),
              help="Folder for the figures as PNG files (OUT's stem + _<figure>.png) "
                   "[default: OUT's folder].")
@click.option("--at", "at", multiple=True, type=float, metavar="SECONDS",
              help="An instant (s) to show the distribution at; repeatable.  Default: just "
                   "before and after each of the first alarms, else evenly spaced.")
@click.option("--no-validation", is_flag=True,
              help="Leave out the validation of the description against RECORDING.")
@allow_other_conveyor
def report(**params: Any) -> None:
    """Write a one-file HTML report of RECORDING: tension map, distributions, alarms,
    validation, drive signals."""


@cli.group(cls=LazyGroup,
           lazy_subcommands={"faults": "chainwatch.detection.cli:reproduce_faults"})
def reproduce() -> None:
    """Reproduce the paper's results on the virtual prototype."""


@reproduce.command("table1", cls=LazyCommand, target="chainwatch.commands.table1:cmd_table1")
@click.option("--conveyor", default=DEFAULT_CONVEYOR, show_default=True, help="Preset or TOML.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--seed", type=int, default=1, show_default=True, help="Prototype noise seed.")
@click.option("--model-error", type=float, default=0.10, show_default=True,
              help="Relative error of the observer's stiffness and mass (both signs tried).")
@click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
              help="Folder for the Fig 9 plot.")
def reproduce_table1(**params: Any) -> None:
    """Table 1 (zeta_F per I0 and q, ARMA delta_F) and Fig 9."""


_store_option = click.option(
    "--store", required=True, envvar="CHAINWATCH_STORE", metavar="PATH_OR_URL",
    help="The monitor's alarm store: a SQLite file or a postgresql:// URL (default: "
         "$CHAINWATCH_STORE).")


@cli.group("alarms")
def alarms() -> None:
    """The alarms a monitor stored: list, show, acknowledge, clear.

    An alarm is raised, then acknowledged, then cleared; each change is kept with who made it
    and when, and published by the monitor.  ID is an alarm's id or its first 4+ digits.
    """


@alarms.command("list", cls=LazyCommand, target="chainwatch.commands.alarms:cmd_list")
@_store_option
@click.option("--conveyor", default=None, help="Only this conveyor's alarms.")
@click.option("--state", default=None, metavar="STATE",
              help="Only alarms in this state: raised, acknowledged or cleared.")
@click.option("--since", default=None, metavar="ISO",
              help="Only alarms at or after this time (ISO-8601; no zone means UTC).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object a line.")
def alarms_list(**params: Any) -> None:
    """List the stored alarms, oldest first, one a line."""


@alarms.command("show", cls=LazyCommand, target="chainwatch.commands.alarms:cmd_show")
@click.argument("alarm_id", metavar="ID")
@_store_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def alarms_show(**params: Any) -> None:
    """Show alarm ID: its fields and its life cycle."""


def _change_command(name: str, who: str) -> Any:
    """The declaration of a life-cycle command: ID, who makes the change, a note, the store."""
    def declare(f: Any) -> Any:
        for option in (_store_option,
                       click.option("--note", default=None, metavar="TEXT",
                                    help="A note kept with the change."),
                       click.option("--by", required=True, metavar="NAME", help=who),
                       click.argument("alarm_id", metavar="ID")):
            f = option(f)
        return alarms.command(name, cls=LazyCommand,
                              target=f"chainwatch.commands.alarms:cmd_{name}")(f)
    return declare


@_change_command("ack", "Who acknowledges it.")
def alarms_ack(**params: Any) -> None:
    """Acknowledge raised alarm ID."""


@_change_command("clear", "Who clears it.")
def alarms_clear(**params: Any) -> None:
    """Clear acknowledged alarm ID."""


def _terminate(signum: int, frame: Any) -> None:
    """SIGTERM as ``SystemExit``: output files being written are removed, old ones kept."""
    raise SystemExit(128 + signum)


def main() -> None:
    """Entry point of the ``chainwatch`` console script."""
    signal.signal(signal.SIGTERM, _terminate)
    cli(prog_name="chainwatch")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
