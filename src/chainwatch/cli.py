"""Command-line interface: ``chainwatch presets | info | demo | ...``.

Every :class:`~chainwatch.errors.ChainwatchError` (bad configuration, bad SPEC, bad file) is printed
as one line ``error: <message>`` on stderr with exit status 2; no traceback.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from chainwatch.errors import ChainwatchError

DEFAULT_CONVEYOR = "paper_lab"


class _Group(click.Group):
    """Click group that turns chainwatch errors into one-line messages."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ChainwatchError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="chainwatch")
def cli() -> None:
    """chainwatch: tension distribution and chain-fault monitoring for scraper conveyors.

    CONVEYOR arguments take a preset name (see `chainwatch presets`) or a path to a TOML file.
    Contact points are numbered 1..n: 1..n/2 carrying strand (tail to head), n/2+1..n return.
    """


@cli.command()
def presets() -> None:
    """List the shipped conveyor presets."""
    from chainwatch.conveyor import list_presets

    for name, text in list_presets().items():
        click.echo(f"{name:12s}  {text}")


def _info_text(rep: dict[str, Any]) -> str:
    m = rep["element_mass_kg"]
    k = rep["element_stiffness_n_per_m"]
    lines = [
        f"conveyor      {rep['name']}  ({rep['source']})",
        f"elements      n = {rep['n']}, element length {rep['element_length_m']:.3f} m, "
        f"loop {rep['loop_length_m']:.1f} m, {rep['num_chains']} chain(s)",
        f"element mass  {min(m):.2f} .. {max(m):.2f} kg",
        f"stiffness     {min(k):.4g} .. {max(k):.4g} N/m  (EA {rep['axial_stiffness_n']:.3g} N)",
        f"sprocket      R = {rep['pitch_radius_m']:.4f} m, chain speed "
        f"{rep['chain_speed_m_s']:.3f} m/s",
        f"frequencies   lowest elastic {rep['lowest_elastic_frequency_hz']:.3f} Hz, highest "
        f"{rep['highest_frequency_hz']:.2f} Hz (undamped); fastest eigenvalue "
        f"{rep['max_eigenvalue_magnitude_1_per_s']:.4g} 1/s",
        f"steady        tension {rep['min_tension_n'] / 1e3:.2f} kN (point "
        f"{rep['min_tension_point']}) .. {rep['max_tension_n'] / 1e3:.2f} kN (point "
        f"{rep['max_tension_point']}); torques head {rep['steady_torque_head_n_m'] / 1e3:.2f} "
        f"kN m, tail {rep['steady_torque_tail_n_m'] / 1e3:.2f} kN m",
        f"strength      max tension {rep['max_tension_n'] / 1e3:.1f} kN vs breaking force "
        f"{rep['breaking_force_n'] / 1e3:.0f} kN: safety factor {rep['safety_factor']:.2f}",
    ]
    return "\n".join(lines)


@cli.command()
@click.argument("conveyor")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def info(conveyor: str, as_json: bool) -> None:
    """Summarise CONVEYOR: elements, natural frequencies, steady tension, strength."""
    from chainwatch.conveyor import load_conveyor
    from chainwatch.describe import describe

    rep = describe(load_conveyor(conveyor))
    if as_json:
        click.echo(json.dumps(rep))
    else:
        click.echo(_info_text(rep))


@cli.command()
@click.option("--conveyor", default=DEFAULT_CONVEYOR, show_default=True, help="Preset or TOML.")
@click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
              help="Folder for plots and files.")
def demo(conveyor: str, out_dir: str) -> None:
    """Run the main pipeline on the shipped default conveyor and write its plots to OUT."""
    from chainwatch.conveyor import load_conveyor
    from chainwatch.describe import describe
    from chainwatch.plots import plot_steady_tension

    out = Path(out_dir)
    conv = load_conveyor(conveyor)
    click.echo("== 1. conveyor description, modes and steady tension distribution")
    rep = describe(conv)
    click.echo(_info_text(rep))
    path = plot_steady_tension(rep, out / "steady_tension.png")
    (out / "info.json").write_text(json.dumps(rep, indent=1))
    click.echo(f"wrote {path} and {out / 'info.json'}")


def _register_commands() -> None:
    from chainwatch.prototype.cli import register as register_simulate

    register_simulate(cli)


_register_commands()


def main() -> None:
    """Entry point of the ``chainwatch`` console script."""
    cli(prog_name="chainwatch")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
