"""The work of chainwatch's commands outside the detection package (``presets``, ``info``,
``demo``, ``estimate``, ``reproduce table1``, ``simulate``, ``import``, ``validate``, ``fit``):
each function takes its command's parameters (declared in :mod:`chainwatch.cli`,
:mod:`chainwatch.prototype.cli`, :mod:`chainwatch.ingest_cli` and :mod:`chainwatch.fit_cli`)
and prints its result."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import click

from chainwatch.checks import (
    check_running_tension,
    check_simulation,
    read_screened,
    screen_recording,
)
from chainwatch.conveyor import list_presets, load_conveyor
from chainwatch.describe import describe
from chainwatch.detection.alarms import write_alarms
from chainwatch.detection.calibration import conveyor_hash
from chainwatch.detection.service import detect_recording, prepare_detector
from chainwatch.errors import ConfigError
from chainwatch.fileio import (
    check_command,
    check_suffix,
    existing_file,
    sha256_file,
    strict_json,
    write_text,
)
from chainwatch.fit import description_toml, fit_description
from chainwatch.ingest import STUCK_S, analyse, build_recordings, load_map, segment_paths
from chainwatch.plots import plot_distribution, plot_monitored, plot_steady_tension
from chainwatch.points import parse_layout
from chainwatch.prototype.drives import DriveOptions, parse_speed_change
from chainwatch.prototype.physics import PhysicsOptions
from chainwatch.prototype.scenario import simulate
from chainwatch.recording import recording_inputs, sidecar_path, write_recording
from chainwatch.reproduce import plot_fig9, table1
from chainwatch.tdea import estimate_recording, write_estimates
from chainwatch.validate import plot_validation, validate_recording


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


#: The files `chainwatch demo` writes to its folder (besides the calibration it caches).
DEMO_FILES = ("steady_tension.png", "info.json", "demo_recording.parquet",
              "estimated_distribution.png", "monitored_tension.png", "alarms.jsonl")


def _read(conveyor: str, recordings: tuple[str, ...], allow_other: bool):
    conv = load_conveyor(conveyor)
    recs = []
    for p in recordings:
        rec, warned = read_screened(p, conv, allow_other=allow_other)
        echo_warnings(warned)
        recs.append(rec)
    return conv, recs


def cmd_presets() -> None:
    """List the shipped conveyor presets."""
    for name, text in list_presets().items():
        click.echo(f"{name:12s}  {text}")


def cmd_info(conveyor: str, as_json: bool) -> None:
    """Summarise CONVEYOR: elements, natural frequencies, steady tension, strength."""
    rep = describe(load_conveyor(conveyor))
    echo_warnings(rep.get("warnings", []))
    if as_json:
        click.echo(strict_json(rep))
    else:
        click.echo(_info_text(rep))


def cmd_demo(conveyor: str, out_dir: str) -> None:
    """Run the main pipeline on the shipped default conveyor and write its plots to OUT."""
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


def cmd_estimate(conveyor: str, recording: str, sensors: tuple[str, ...], out: str, i0: int,
                 plot_path: str | None, allow_other_conveyor: bool) -> None:
    """Estimate the tension at every contact point of CONVEYOR from RECORDING."""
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
        truth = {s: rec.true_tensions(s)[-1] for s in est.tensions if s in rec.true_tension}
        p = plot_distribution({s: a[-1] for s, a in est.tensions.items()}, truth,
                              float(est.time[-1]), conv.name, plot_path,
                              sensors={s: m["sensors"] for s, m in est.metadata["sides"].items()})
        click.echo(f"wrote {p}")


def cmd_table1(conveyor: str, as_json: bool, seed: int, model_error: float,
               out_dir: str) -> None:
    """Table 1 (zeta_F per I0 and q, ARMA delta_F) and Fig 9."""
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


def cmd_simulate(conveyor: str, duration_s: float, rate_hz: float | None, seed: int,
                 out: Path,
                 sensors: tuple[str, ...], faults: tuple[str, ...], drive_mode: str,
                 speed_changes: tuple[str, ...], refine: int | None, max_step_s: float,
                 no_progress: bool) -> None:
    """Simulate CONVEYOR (a preset name or TOML file) with the nonlinear virtual prototype.

    Refused before any work: a description whose pretension leaves the steady running
    tension <= 0 somewhere, --duration, --rate or --step not positive, --rate above 20 kHz,
    a run needing more than half the available memory, a fault or speed change at or after
    the end of the run, a force without a unit.
    """
    check_suffix(out, (".parquet", ".pq", ".csv"), what="recording")
    side = sidecar_path(out) if out.suffix.lower() == ".csv" else None
    check_command([existing_file(conveyor)], [("--out", out), ("--out (its sidecar)", side)])
    cv = load_conveyor(conveyor)
    check_running_tension(cv)
    layout = parse_layout(sensors, cv.n)
    if rate_hz is None:
        rate_hz = cv.spec.sensors.sample_rate_hz
    check_simulation(cv, duration_s, rate_hz, max_step_s, sensors=layout)
    rec = simulate(
        cv, duration_s, rate_hz, seed,
        sensors=layout, faults=list(faults),
        physics=PhysicsOptions(refine=refine),
        drives=DriveOptions(mode=drive_mode,
                            speed_changes=tuple(parse_speed_change(x) for x in speed_changes)),
        max_step_s=max_step_s,
        progress=not no_progress and duration_s >= 1.0,
    )
    rec.metadata["command"] = "chainwatch simulate"
    path = write_recording(rec, out)
    click.echo(f"wrote {path} ({rec.time.size} samples, {len(rec.columns())} columns)")


def cmd_import(conveyor: str, source: str, map_path: str, out: str, on_gap: str,
               max_gap_s: float | None, stuck_s: float | None) -> None:
    """Turn a logger's CSV or Parquet SOURCE into a recording of CONVEYOR (measured data,
    no truth), by the column map --map."""
    check_suffix(out, (".parquet", ".pq", ".csv"), what="recording")
    inputs = [existing_file(conveyor), Path(source), Path(map_path)]
    if Path(source).suffix.lower() == ".csv":
        inputs.append(sidecar_path(source))

    def outputs(paths: list[Path]) -> list[tuple[str, Path | None]]:
        pairs: list[tuple[str, Path | None]] = []
        for p in paths:
            pairs.append(("--out", p))
            if p.suffix.lower() == ".csv":
                pairs.append(("--out (its sidecar)", sidecar_path(p)))
        return pairs

    check_command(inputs, outputs([Path(out)]))
    if max_gap_s is not None and on_gap != "resample":
        raise ConfigError("--max-gap-s: only --on-gap resample uses it")
    conv = load_conveyor(conveyor)
    imap = load_map(map_path)
    an = analyse(conv, source, imap, stuck_s=STUCK_S if stuck_s is None else stuck_s)
    for line in an.report_lines():
        click.echo(line)
    for line in an.notes:
        click.echo(f"note: {line}")
    for run in an.stuck:
        click.echo(f"warning: {run.text()}", err=True)
    extra = {"import": {"source": str(source), "source_sha256": sha256_file(source),
                        "map": imap.model_dump(mode="json", exclude_none=True),
                        "on_gap": on_gap,
                        "stuck": [[r.column, r.t0_s, r.t1_s] for r in an.stuck]}}
    recs, done = build_recordings(an, conv, on_gap=on_gap, max_gap_s=max_gap_s,
                                  extra_metadata=extra)
    for line in done:
        click.echo(line)
    paths = segment_paths(out, len(recs)) if on_gap == "split" and an.irregular \
        else [Path(out)]
    check_command(inputs, outputs(paths))
    screened = []
    for rec, p in zip(recs, paths, strict=True):
        _, warned = screen_recording(rec, conv, name=f"imported recording '{p}'")
        for line in warned:
            click.echo(f"warning: {line}", err=True)
        screened.append(rec)
    for rec, p in zip(screened, paths, strict=True):
        write_recording(rec, p)
        sens = ", ".join(f"{s} {pts}" for s, pts in rec.sensor_points.items() if pts)
        click.echo(f"wrote {p} ({rec.time.size} samples at {rec.rate_hz:.6g} Hz, t = "
                   f"{rec.time[0]:.6f}..{rec.time[-1]:.6f} s; sensors {sens or 'none'})")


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

