"""Command-line interface: ``chainwatch presets | info | demo | ...``.

Every :class:`~chainwatch.errors.ChainwatchError` (bad configuration, bad SPEC, bad file) is printed
as one line ``error: <message>`` on stderr with exit status 2; no traceback.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Any

import click

from chainwatch.errors import ChainwatchError, ConfigError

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


class _Group(click.Group):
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
        f"elements      n = {rep['n']}, element length "
        + (f"{rep['element_length_m']:.3f} m" if rep["element_length_min_m"]
           == rep["element_length_max_m"] else
           f"{rep['element_length_min_m']:.3f} .. {rep['element_length_max_m']:.3f} m")
        + f", loop {rep['loop_length_m']:.1f} m, {rep['num_chains']} chain(s)",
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
        f"{rep['breaking_force_n'] / 1e3:.0f} kN: "
        + (f"safety factor {rep['safety_factor']:.2f}" if rep.get("safety_factor") is not None
           else "no safety factor (the steady tension is not positive everywhere)"),
    ]
    return "\n".join(lines)


def echo_warnings(lines: list[str]) -> None:
    """Print each warning as one line ``warning: ...`` on stderr."""
    for line in lines:
        click.echo(f"warning: {line}", err=True)


@cli.command()
@click.argument("conveyor")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def info(conveyor: str, as_json: bool) -> None:
    """Summarise CONVEYOR: elements, natural frequencies, steady tension, strength."""
    from chainwatch.conveyor import load_conveyor
    from chainwatch.describe import describe

    rep = describe(load_conveyor(conveyor))
    echo_warnings(rep.get("warnings", []))
    if as_json:
        from chainwatch.fileio import strict_json

        click.echo(strict_json(rep))
    else:
        click.echo(_info_text(rep))


#: The files `chainwatch demo` writes to its folder (besides the calibration it caches).
DEMO_FILES = ("steady_tension.png", "info.json", "demo_recording.parquet",
              "estimated_distribution.png", "monitored_tension.png", "alarms.jsonl")


@cli.command()
@click.option("--conveyor", default=DEFAULT_CONVEYOR, show_default=True, help="Preset or TOML.")
@click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
              help="Folder for plots and files.")
def demo(conveyor: str, out_dir: str) -> None:
    """Run the main pipeline on the shipped default conveyor and write its plots to OUT."""
    from chainwatch.checks import check_running_tension
    from chainwatch.conveyor import load_conveyor
    from chainwatch.describe import describe
    from chainwatch.fileio import check_command, existing_file, strict_json, write_text
    from chainwatch.plots import plot_steady_tension

    out = Path(out_dir)
    check_command([existing_file(conveyor)], [("--out", out / name) for name in DEMO_FILES])
    conv = load_conveyor(conveyor)
    check_running_tension(conv)
    click.echo("== 1. conveyor description, modes and steady tension distribution")
    rep = describe(conv)
    click.echo(_info_text(rep))
    path = plot_steady_tension(rep, out / "steady_tension.png")
    write_text(out / "info.json", strict_json(rep, indent=1))
    click.echo(f"wrote {path} and {out / 'info.json'}")

    from chainwatch.plots import plot_distribution, plot_monitored
    from chainwatch.prototype import simulate
    from chainwatch.recording import write_recording
    from chainwatch.tdea import estimate_recording

    n = conv.n
    fault = f"breakage:left:{n // 2}@3.01"
    click.echo(f"== 2. virtual prototype: 4.1 s with a fault ({fault}), sensors of the "
               "description")
    rec = simulate(conv, 4.1, conv.spec.sensors.sample_rate_hz, seed=1, faults=[fault],
                   progress=True)
    rec_path = write_recording(rec, out / "demo_recording.parquet")
    click.echo(f"wrote {rec_path} ({rec.time.size} samples)")

    click.echo("== 3. TDEA: tension at every contact point from the sensors and drive torques")
    est = estimate_recording(conv, rec)
    k3 = int(abs(rec.time - 3.0).argmin())
    for side, meta in est.metadata["sides"].items():
        truth, e = rec.true_tensions(side)[k3], est.tensions[side][k3]
        carry = slice(0, n // 2)
        zeta = float(((e[carry] - truth[carry]) ** 2).mean() ** 0.5
                     / (truth[carry] ** 2).mean() ** 0.5)
        click.echo(f"{side}: q = {len(meta['sensors'])} sensors, observer order "
                   f"{meta['order']}; at t = 3 s zeta_F (eq 10, carrying strand) = {zeta:.4f}")
    path = plot_distribution({s: a[k3] for s, a in est.tensions.items()},
                             {s: rec.true_tensions(s)[k3] for s in est.tensions},
                             float(rec.time[k3]), conv.name, out / "estimated_distribution.png",
                             sensors={s: m["sensors"] for s, m in est.metadata["sides"].items()})
    click.echo(f"wrote {path}")
    path = plot_monitored(rec, est, n // 2, out / "monitored_tension.png", fault_time_s=3.01)
    click.echo(f"wrote {path}")

    click.echo("== 4. fault detection: calibrated detector on the demo recording")
    from chainwatch.detection.alarms import write_alarms
    from chainwatch.detection.calibration import conveyor_hash
    from chainwatch.detection.cli import detect_recording, prepare_detector

    sensors = {s: p for s, p in rec.sensor_points.items() if p}
    cal_path = out / f"calibration_{conv.name}_{conveyor_hash(conv)}.json"
    det = None
    if cal_path.is_file():
        try:
            det = prepare_detector(conv, sensors, 1.0 / rec.rate_hz, calibration=str(cal_path))
        except ConfigError as exc:  # e.g. a bank of an older version: said, then rebuilt
            click.echo(f"cached calibration {cal_path.name} not usable ({exc}); recalibrating")
    if det is None:
        det = prepare_detector(conv, sensors, 1.0 / rec.rate_hz, calibration=None,
                               save_to=cal_path)
    res, _ = detect_recording(det, rec)
    for a in res.alarms:
        click.echo(a.line())
    if not res.alarms:
        click.echo("no alarm")
    click.echo(f"wrote {write_alarms(res.alarms, out / 'alarms.jsonl')}")
    path = plot_monitored(rec, est, n // 2, out / "monitored_tension.png", fault_time_s=3.01,
                          alarm_time_s=res.alarms[0].time if res.alarms else None)
    click.echo(f"wrote {path} (alarm marked)")


@cli.command()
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
              help="Also plot the estimated distribution at the last sample (and the truth "
                   "when the recording has it) to this PNG.")
@click.option("--allow-other-conveyor", is_flag=True,
              help="Use CONVEYOR even if the recording was made on another description "
                   "(e.g. one fitted to this face); a warning says so.")
def estimate(conveyor: str, recording: str, sensors: tuple[str, ...], out: str, i0: int,
             plot_path: str | None, allow_other_conveyor: bool) -> None:
    """Estimate the tension at every contact point of CONVEYOR from RECORDING."""
    from chainwatch.checks import read_screened
    from chainwatch.conveyor import load_conveyor
    from chainwatch.detection.cli import recording_inputs
    from chainwatch.fileio import check_command, check_suffix, existing_file
    from chainwatch.points import parse_layout
    from chainwatch.recording import sidecar_path
    from chainwatch.tdea import estimate_recording, write_estimates

    check_suffix(out, (".parquet", ".pq", ".csv"), what="file of estimates")
    check_suffix(plot_path, (".png",), label="--plot", what="plot (PNG)")
    out_side = sidecar_path(out) if Path(out).suffix.lower() == ".csv" else None
    check_command([existing_file(conveyor), *recording_inputs(recording)],
                  [("--out", out), ("--out (its sidecar)", out_side), ("--plot", plot_path)])
    conv = load_conveyor(conveyor)
    rec, warned = read_screened(recording, conv, allow_other=allow_other_conveyor)
    echo_warnings(warned)
    est = estimate_recording(conv, rec, parse_layout(sensors, conv.n), i0=i0)
    echo_warnings(est.metadata.get("warnings", []))
    path = write_estimates(est, out)
    for side, meta in est.metadata["sides"].items():
        click.echo(
            f"{side}: {len(meta['sensors'])} sensors, observer order {meta['order']}, "
            f"spectral radius {meta['spectral_radius']:.5f} (slowest time constant "
            f"{meta['slowest_time_constant_s']:.3f} s)"
        )
    click.echo(f"wrote {path} ({est.time.size} samples x {conv.n} points per side)")
    if plot_path:
        from chainwatch.plots import plot_distribution

        truth = {s: rec.true_tensions(s)[-1] for s in est.tensions if s in rec.true_tension}
        p = plot_distribution({s: a[-1] for s, a in est.tensions.items()}, truth,
                              float(est.time[-1]), conv.name, plot_path,
                              sensors={s: m["sensors"] for s, m in est.metadata["sides"].items()})
        click.echo(f"wrote {p}")


@cli.group()
def reproduce() -> None:
    """Reproduce the paper's results on the virtual prototype."""


@reproduce.command("table1")
@click.option("--conveyor", default=DEFAULT_CONVEYOR, show_default=True, help="Preset or TOML.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--seed", type=int, default=1, show_default=True, help="Prototype noise seed.")
@click.option("--model-error", type=float, default=0.10, show_default=True,
              help="Relative error of the observer's stiffness and mass (both signs tried).")
@click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
              help="Folder for the Fig 9 plot.")
def reproduce_table1(conveyor: str, as_json: bool, seed: int, model_error: float,
                     out_dir: str) -> None:
    """Table 1 (zeta_F per I0 and q, ARMA delta_F) and Fig 9."""
    import warnings

    from chainwatch.conveyor import load_conveyor
    from chainwatch.fileio import check_command, existing_file, strict_json
    from chainwatch.reproduce import plot_fig9, table1

    if not 0 <= model_error < 1:
        raise ConfigError(f"--model-error: must be in [0, 1) (got {model_error})")
    fig9 = Path(out_dir) / "fig9_tension_distribution.png"
    check_command([existing_file(conveyor)], [("--out", fig9)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = table1(load_conveyor(conveyor), seed=seed, model_error=model_error)
    path = plot_fig9(res, fig9)
    if as_json:
        payload = res.as_json()
        payload["warnings"] = sorted({str(w.message) for w in caught})
        payload["fig9"] = str(path)
        click.echo(strict_json(payload))
        return
    click.echo(res.text())
    for msg in sorted({str(w.message) for w in caught}):
        click.echo(f"note: {msg}")
    click.echo(f"wrote {path}")


def _register_commands() -> None:
    from chainwatch.prototype.cli import register as register_simulate

    register_simulate(cli)
    from chainwatch.detection.cli import register as register_detection
    from chainwatch.detection.cli import register_reproduce

    register_detection(cli)
    register_reproduce(reproduce)
    from chainwatch.ingest_cli import register as register_import

    register_import(cli)
    from chainwatch.fit_cli import register as register_fit

    register_fit(cli)


_register_commands()


def _terminate(signum: int, frame: Any) -> None:
    """SIGTERM as ``SystemExit``: output files being written are removed, old ones kept."""
    raise SystemExit(128 + signum)


def main() -> None:
    """Entry point of the ``chainwatch`` console script."""
    signal.signal(signal.SIGTERM, _terminate)
    cli(prog_name="chainwatch")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
