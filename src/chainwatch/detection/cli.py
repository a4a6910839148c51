"""Command line of the detection package: ``calibrate``, ``detect``, ``limits``,
``campaign`` and ``reproduce faults``, declared here (options and help) and run by
:mod:`chainwatch.detection.commands` when invoked, so that their help loads no numerical
library."""

from __future__ import annotations

from typing import Any

import click

from chainwatch.lazycli import LazyCommand, allow_other_conveyor

__all__ = ["calibrate_cmd", "campaign_cmd", "detect_cmd", "limits_cmd", "reproduce_faults"]


@click.command("calibrate", cls=LazyCommand,
               target="chainwatch.detection.commands.calibrate:cmd_calibrate")
@click.argument("conveyor")
@click.argument("nominal", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--sensors", multiple=True, metavar="SPEC",
              help="Sensors per side ('5,15,25', 'right:5,15,25'); default every recorded "
                   "sensor of the first recording.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Calibration JSON (the hypothesis bank goes next to it, .bank.npz).")
@click.option("--mtbfa-h", type=float, default=24.0, show_default=True,
              help="Target mean time between false alarms (h).")
@click.option("--bank-step", type=click.IntRange(min=1), default=None,
              help="Spacing of the chain-fault positions in the hypothesis bank "
                   "[default: 3 for the prototype's bank, 1 for the model's].")
@click.option("--bank-source", type=click.Choice(["auto", "model", "prototype"]),
              default="auto", show_default=True,
              help="Where the fault signatures come from: the conveyor's model "
                   "(single-chain conveyors), or simulations of the virtual prototype "
                   "(twin chains: the model has no scrapers coupling them); auto picks "
                   "by the number of chains.")
@click.option("--setting", "settings", multiple=True, metavar="NAME=VALUE",
              help="A detector setting over its default (DetectorSettings), e.g. "
                   "innov_ar_order=50; repeatable.  Stored in the calibration.")
@allow_other_conveyor
def calibrate_cmd(**params: Any) -> None:
    """Calibrate the detector of CONVEYOR on fault-free NOMINAL recordings."""


@click.command("detect", cls=LazyCommand, target="chainwatch.detection.commands.detect:cmd_detect")
@click.argument("conveyor")
@click.argument("recording", type=click.Path(dir_okay=False))
@click.option("--calibration", default=None, type=click.Path(dir_okay=False),
              help="Calibration JSON from `chainwatch calibrate`; without it the detector "
                   "is calibrated on nominal simulations of CONVEYOR.")
@click.option("--sensors", multiple=True, metavar="SPEC",
              help="Sensors per side; default every recorded sensor.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Alarms as JSON lines.")
@click.option("--baselines/--no-baselines", default=True, show_default=True,
              help="Also run the baselines (their alarms go to OUT with their name).")
@click.option("--plot", "plot_path", default=None, type=click.Path(dir_okay=False),
              help="Plot the monitored tension with the alarm to this PNG.")
@allow_other_conveyor
def detect_cmd(**params: Any) -> None:
    """Detect, classify and locate chain faults in RECORDING."""


@click.command("limits", cls=LazyCommand, target="chainwatch.detection.commands.limits:cmd_limits")
@click.argument("conveyor")
@click.option("--calibration", required=True, type=click.Path(dir_okay=False),
              help="Calibration JSON from `chainwatch calibrate` (its bank next to it).")
@click.option("--stuck-kn", default="20,50", show_default=True, metavar="F,...",
              help="Stuck scrapers' holding forces (kN).")
@click.option("--jam-factor", default="1.1,1.5,2.0", show_default=True, metavar="X,...",
              help="Jam stiffness factors.")
@click.option("--json", "as_json", is_flag=True, help="Print the limits as JSON.")
def limits_cmd(**params: Any) -> None:
    """What the calibrated sensor layout can see and place at best (physical limits)."""


@click.command("campaign", cls=LazyCommand,
               target="chainwatch.detection.commands.campaign:cmd_campaign")
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False),
              help="Output folder (results survive an interrupted run; rerun to resume).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Dask scheduler address (default: an in-process local cluster).")
@click.option("--workers", type=int, default=2, show_default=True,
              help="Local cluster worker processes (at least 1).")
def campaign_cmd(**params: Any) -> None:
    """Run the evaluation campaign of CONFIG (Monte Carlo of faults + nominal runs)."""


@click.command("faults", cls=LazyCommand, target="chainwatch.detection.commands.faults:cmd_faults")
@click.option("--conveyor", default="paper_lab", show_default=True, help="Preset or TOML.")
@click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
              help="Folder for the figures and alarms.")
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def reproduce_faults(**params: Any) -> None:
    """Figs 10-12: breakage and jam at points 1, 37, 73 at 3.01 s, monitored point n/2."""

