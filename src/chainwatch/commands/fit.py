"""The work of ``chainwatch validate`` and ``chainwatch fit``."""

from __future__ import annotations

import click

from chainwatch.checks import (
    read_screened,
)
from chainwatch.commands import echo_warnings
from chainwatch.conveyor import load_conveyor
from chainwatch.fileio import (
    check_command,
    check_suffix,
    existing_file,
    strict_json,
    write_text,
)
from chainwatch.fit import description_toml, fit_description
from chainwatch.recording import recording_inputs
from chainwatch.validate import plot_validation, validate_recording

__all__ = ["cmd_fit", "cmd_validate"]


def _read(conveyor: str, recordings: tuple[str, ...], allow_other: bool):
    conv = load_conveyor(conveyor)
    recs = []
    for p in recordings:
        rec, warned = read_screened(p, conv, allow_other=allow_other)
        echo_warnings(warned)
        recs.append(rec)
    return conv, recs


def cmd_validate(conveyor: str, recording: str, plot_path: str | None, as_json: bool,
                 allow_other_conveyor: bool) -> None:
    """Compare CONVEYOR's model with the nominal running in RECORDING; a verdict per group."""
    check_suffix(plot_path, (".png",), label="--plot", what="plot (PNG)")
    check_command([existing_file(conveyor), *recording_inputs(recording)],
                  [("--plot", plot_path)])
    conv, (rec,) = _read(conveyor, (recording,), allow_other_conveyor)
    rep = validate_recording(conv, rec, name=recording)
    if plot_path:
        rep["plot"] = str(plot_validation(rep, plot_path))
    if as_json:
        click.echo(strict_json({k: v for k, v in rep.items() if k != "arrays"}))
        return
    t = rep["torques"]
    click.echo(f"steady running from {rep['steady_from_s']:.2f} s ({rep['steady_samples']} "
               f"samples), {rep['standstill_samples']} standstill samples")
    for d in rep["profile"]:
        click.echo(f"  {d['column']:>20s}: measured {d['measured_n'] / 1e3:9.3f} kN, model "
                   f"{d['model_n'] / 1e3:9.3f} kN, {d['difference_n']:+8.0f} N")
    click.echo(f"torques: head {t['measured_head_n_m']:.4g} N m (model "
               f"{t['model_head_n_m']:.4g}), tail {t['measured_tail_n_m']:.4g} N m (model "
               f"{t['model_tail_n_m']:.4g}); sum {t['ratio_sum']:.3f} x the model's")
    for pk in rep["spectrum"]["peaks"]:
        click.echo(f"  peak {pk['frequency_hz']:7.2f} Hz: {pk['label']}")
    for group, v in rep["verdicts"].items():
        click.echo(f"{group}: {v['verdict'].upper()}: {v['reason']}")
    if plot_path:
        click.echo(f"wrote {rep['plot']}")


def cmd_fit(conveyor: str, recordings: tuple[str, ...], out: str, json_path: str | None,
            no_dynamics: bool, allow_other_conveyor: bool) -> None:
    """Fit CONVEYOR to nominal RECORDINGS: pretension, frictions, stiffness and damping
    scales, sensor offsets, with uncertainties; write the fitted description to OUT."""
    check_suffix(out, (".toml",), what="conveyor description (TOML)")
    check_suffix(json_path, (".json",), label="--json", what="fit report (JSON)")
    check_command([existing_file(conveyor), *recording_inputs(*recordings)],
                  [("--out", out), ("--json", json_path)])
    conv, recs = _read(conveyor, recordings, allow_other_conveyor)
    res = fit_description(conv, recs, list(recordings), dynamics=not no_dynamics)
    rep = res.as_json()
    for name, p in rep["parameters"].items():
        sd = "" if p["sigma"] is None else f"+- {p['sigma']:.3g}"
        kept = "" if p["fitted"] else " (kept: see the notes)"
        click.echo(f"{name:16s} {p['value']:.6g} {sd}{kept}")
    for col, o in rep["offsets_n"].items():
        click.echo(f"offset {col:>20s} {o['value']:+8.0f} N +- {o['sigma']:.0f}")
    click.echo(f"static fit: reduced chi-square {rep['chi2_per_dof']:.2f}, steady-profile "
               f"misfit {rep['residuals']['profile_misfit_n']:.0f} N rms")
    for note in rep["notes"]:
        click.echo(f"note: {note}")
    header = [f"fitted by chainwatch fit from {conv.source} on {', '.join(recordings)}"]
    header += [f"{k} = {p['value']:.6g} +- {p['sigma'] if p['sigma'] is not None else 'n/a'}"
               for k, p in rep["parameters"].items()]
    text = description_toml(res.conveyor, header)
    write_text(out, text)
    load_conveyor(out)
    click.echo(f"wrote {out}")
    if json_path:
        write_text(json_path, strict_json(rep, indent=1))
        click.echo(f"wrote {json_path}")
