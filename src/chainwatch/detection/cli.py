"""CLI commands of the detection package: calibrate, detect, limits, campaign, reproduce
faults."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import click

from chainwatch.errors import ConfigError

__all__ = ["detect_recording", "load_calibration_and_bank", "prepare_detector", "register",
           "register_reproduce"]


def _sensors_from(specs: tuple[str, ...], n: int, rec_points: dict[str, list[int]] | None):
    from chainwatch.points import parse_layout

    layout = parse_layout(specs, n)
    if layout is not None:
        return layout
    if rec_points is None:
        raise ConfigError("--sensors: give the sensor layout, e.g. --sensors 5,15,25 "
                          "--sensors right:5,15,25")
    return {s: list(p) for s, p in rec_points.items() if p}


def _note(text: str) -> None:
    click.echo(text, err=True)


def load_calibration_and_bank(path: str, note=_note):
    """A calibration file and the hypothesis bank it names, its values checked and the bank
    refused when it is missing, unreadable or not the one the calibration was made with
    (:func:`~chainwatch.detection.calibration.load_calibrated_bank`; ``note`` says when an
    older calibration has no hash to check the bank by; on stderr by default)."""
    from chainwatch.detection.calibration import load_calibrated_bank, load_calibration

    cal = load_calibration(path)
    return cal, load_calibrated_bank(cal, path, note=note)


def calibration_inputs(path: str | None) -> list[Path]:
    """The files of a ``--calibration`` option (none without it), for the check that no output
    of a command is one of its inputs."""
    from chainwatch.detection.calibration import calibration_files

    return calibration_files(path) if path else []


def recording_inputs(*paths: str | Path) -> list[Path]:
    """The files recordings bring into a command: each file and, for a CSV, its sidecar."""
    from chainwatch.recording import sidecar_path

    out: list[Path] = []
    for p in paths:
        out.append(Path(p))
        if Path(p).suffix.lower() == ".csv":
            out.append(sidecar_path(p))
    return out


def parse_settings(items: tuple[str, ...] | list[str]):
    """:class:`~chainwatch.detection.detector.DetectorSettings` from ``NAME=VALUE`` strings
    (``--setting``), each value read as its field's type (int, float, bool; the arming instant
    ``arm_time_s`` in s, over the calibration's measurement)."""
    from chainwatch.detection.detector import DetectorSettings

    fields = DetectorSettings.settable()
    kw: dict[str, Any] = {}
    for item in items:
        name, eq, text = item.partition("=")
        name = name.strip()
        if not eq or not name:
            raise ConfigError(f"--setting: {item!r} is not NAME=VALUE")
        if name not in fields:
            raise ConfigError(f"--setting: unknown setting '{name}' (known: "
                              f"{', '.join(sorted(fields))})")
        kind = fields[name]
        try:
            if kind == "bool":
                if text.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                kw[name] = text.strip().lower() in ("true", "1")
            elif kind == "int":
                kw[name] = int(text)
            else:
                kw[name] = float(text)
        except ValueError:
            what = {"bool": "true or false", "int": "an integer"}.get(kind, "a number")
            raise ConfigError(f"--setting {name}: {text!r} is not {what}") from None
    return DetectorSettings(**kw)


def prepare_detector(conv, sensors: dict[str, list[int]], dt: float, *,
                     calibration: str | None = None, save_to: Path | None = None,
                     echo=click.echo, progress: bool = True, use_cache: bool = True):
    """A calibrated detector with its bank: from a calibration file, or the simulation-based
    start, calibrated on nominal prototype simulations of ``conv`` and cached
    (:func:`chainwatch.detection.default_calibration.default_detector`; said so on stderr,
    its other lines on ``echo``)."""
    from chainwatch.detection.default_calibration import default_detector
    from chainwatch.detection.detector import Detector, DetectorSettings

    if calibration:
        cal, bank = load_calibration_and_bank(calibration)
        cal.check(conv, sensors, dt)
        det = Detector(conv, sensors, dt, stiffness_factor=cal.stiffness_factor,
                       mass_factor=cal.mass_factor, settings=DetectorSettings(**cal.settings))
        det.calibration = cal
        det.bank = bank
        return det
    det = default_detector(conv, sensors, dt, note=_note, progress=progress,
                           use_cache=use_cache)
    echo(arming_line(det.calibration))
    echo(f"jam test {det.calibration.extra.get('jam_test', 'off')}")
    for line in split_check_lines(det.calibration, warnings_only=True):
        echo(line)
    for line in calibration_low_tension_lines(det.calibration):
        echo(line)
    if save_to is not None:
        det.calibration.save_with_bank(save_to, det.raw_bank)
    return det


def arming_line(cal) -> str:
    """The line saying when a calibration's detector arms and on what that rests: the
    measured settling of the tension innovations and of the drive residuals with the margin,
    a value given by hand, or the conveyor's estimate where nothing could be measured."""
    a = cal.arming
    parts = []
    for name, m in (("tension innovations", a), ("drive residuals", a.get("drive", {}))):
        if m.get("source") == "conveyor estimate" or m.get("measured_s") is None:
            parts.append(f"{name} not measurable (conveyor estimate "
                         f"{m.get('conveyor_estimate_s', float('nan')):.2f} s used)")
        elif m.get("runs_with_excess") == 0:
            parts.append(f"{name} within their nominal envelope from the start")
        else:
            margin = m.get("margin_s")
            extra = f" + {margin:.2f} s margin" if margin is not None else ""
            parts.append(f"{name} settled by {m['measured_s']:.2f} s{extra}")
    head = f"armed at {a['arm_time_s']:.2f} s after start-up"
    if a.get("given_s") is not None:
        head += (f" (given by settings.arm_time_s; measured "
                 f"{a.get('measured_arm_time_s', float('nan')):.2f} s)")
    est = a.get("conveyor_estimate_s")
    tail = ("" if est is None else f"; the conveyor model's estimate {est:.2f} s"
            + (" is a floor (settings.arm_time_constants)"
               if cal.settings.get("arm_time_constants", 0) else " is not used"))
    return f"{head}: {', '.join(parts)} on the nominal runs{tail}"


def split_check_lines(cal, warnings_only: bool = False) -> list[str]:
    """Lines on the calibration's split check of each test's tail (``extra.split_check``): a
    warning for each test whose tail the nominal runs do not pin (p below
    ``SPLIT_CHECK_ALPHA``), and unless ``warnings_only`` the counts of every test."""
    from chainwatch.detection.calibration import SPLIT_CHECK_ALPHA

    checks = cal.extra.get("split_check") or {}
    lines, seen = [], []
    for name, c in checks.items():
        if c is None:
            seen.append(f"{name} too few runs or excursions to check")
            continue
        counts = " and ".join("/".join(f"{e:.3g}" for e in fold) for fold in c["expected"])
        got = " and ".join("/".join(str(o) for o in fold) for fold in c["observed"])
        seen.append(f"{name} {got} seen where {counts} expected (p = {c['p_value']:.2g})")
        if c["p_value"] < SPLIT_CHECK_ALPHA:
            lines.append(f"warning: the {name} test's false-alarm tail differs between the "
                         f"nominal runs (half of them fitted, the other half seen: {got} "
                         f"excursions where {counts} expected, p = {c['p_value']:.2g}); its "
                         "threshold is not false-alarm-calibrated: record more nominal running, "
                         "of every operating condition (coal-load changes, speeds)")
    if not warnings_only and seen:
        lines.insert(0, "tail split check (alternate runs fitted, the others counted): "
                     + "; ".join(seen))
    return lines


def _hours(seconds: float) -> str:
    return "an unbounded" if math.isinf(seconds) else f"{seconds / 3600:.3g} h"


def mtbfa_support_lines(cal) -> list[str]:
    """A warning when the mean time between false alarms (MTBFA) the calibration's tail fits
    extrapolate to, or its target, lies beyond what its nominal running supports
    (:meth:`~chainwatch.detection.calibration.Calibration.false_alarm_support`); none
    otherwise."""
    from chainwatch.detection.calibration import SUPPORTED_EXTRAPOLATION

    f = cal.false_alarm_support()
    supported, target = f["supported_mtbfa_s"], f["target_mtbfa_s"]
    if max(f["extrapolated_mtbfa_s"], target) <= supported:
        return []
    ratio = f["extrapolation"]
    times = "" if math.isinf(ratio) else f" ~{float(f'{ratio:.2g}'):g} x beyond it,"
    head = (f"warning: the thresholds were fitted on {f['nominal_s'] / 3600:.2g} h of nominal "
            f"running; {_hours(f['extrapolated_mtbfa_s'])} between false alarms, extrapolated "
            f"by the tail fits, is{times} not a measured rate (that running shows more than "
            f"{f['shown_mtbfa_s'] / 3600:.2g} h at 95 % by itself, and supports "
            f"{supported / 3600:.2g} h, {SUPPORTED_EXTRAPOLATION:g} x it)")
    if target > supported:
        return [f"{head}: calibrate on at least {f['needed_nominal_s'] / 3600:.3g} h of "
                f"nominal running for a {target / 3600:g} h target"]
    return [f"{head}; the {target / 3600:g} h target is within what it supports"]


def unfitted_tail_lines(cal) -> list[str]:
    """A warning per test whose nominal excursions were too few to fit a tail (its threshold
    set on the nominal data alone, :func:`chainwatch.sequential.calibrate_threshold`)."""
    out = []
    for name in ("energy", "channel", "jam", "jam_long", "breakage", "stuck"):
        c = getattr(cal, name)
        if c is not None and not c.tail_fitted:
            out.append(f"warning: the {name} test's nominal statistic had too few excursions "
                       f"for a tail fit in {c.nominal_s:.0f} s; its threshold "
                       f"{c.threshold:.3g} is twice the nominal maximum "
                       f"({c.max_nominal:.3g}, at least 5 drift units) and it is left out of the "
                       "extrapolated time between false alarms: record longer nominal running "
                       "for a fitted false-alarm rate")
    return out


def calibration_low_tension_lines(cal) -> list[str]:
    """A warning when nominal recordings of the calibration ran armed with an estimated
    tension below the low-tension level (``extra.low_tension``, see
    :func:`chainwatch.detection.calibration.low_tension_summary`); none otherwise."""
    lt = cal.extra.get("low_tension")
    if not lt or not lt["runs"]:
        return []
    return [f"warning: in {lt['runs']} of {lt['of']} nominal recordings the estimated tension "
            f"falls below {lt['level_n'] / 1e3:.1f} kN while armed ({lt['seconds']:.2f} s in "
            f"all, lowest {lt['lowest_n'] / 1e3:.1f} kN): the chain may have gone slack there, "
            "outside the linear model, and the thresholds are fitted on that running too; "
            "calibrate on running the pretension carries, or raise the pretension"]


def low_tension_lines(spans: list[dict[str, Any]], det, show: int = 3) -> list[str]:
    """`chainwatch detect`'s note lines on the stretches of low estimated tension
    (:func:`chainwatch.detection.detector.low_tension_spans`): the first ``show`` of them and
    how many more."""
    if not spans:
        return []
    frac = det.settings.low_tension_fraction
    level = det.low_tension_level_n
    lines = [f"note: the estimated tension falls below {level / 1e3:.1f} kN ({frac * 100:g} % "
             f"of the pretension) in {len(spans)} stretch(es) while armed: the chain may be "
             "slack there, outside the linear model, and the false-alarm rate is not "
             "calibrated for it (alarms then are uncertain)"]
    for e in spans[:show]:
        lines.append(f"note: {e['side']} chain {e['start_s']:.2f}-{e['end_s']:.2f} s, lowest "
                     f"{e['min_n'] / 1e3:.1f} kN at point {e['point']}")
    if len(spans) > show:
        lines.append(f"note: ... and {len(spans) - show} more")
    return lines


def detect_recording(det, rec) -> tuple[Any, dict[str, list]]:
    """Run our detector and the baselines on a recording."""
    from chainwatch.detection.baselines import run_baselines

    res = det.run(rec)
    base = run_baselines(rec, res.monitored, res.arm_index, det.dt,
                         det.conveyor.spec.drives.head.speed_rad_s, det.calibration.baselines,
                         det.monitored_point)
    return res, base


def register(group: click.Group) -> None:
    """Add ``calibrate``, ``detect``, ``limits`` and ``campaign`` to ``group``."""

    @group.command("calibrate")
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
    @click.option("--allow-other-conveyor", is_flag=True,
                  help="Use CONVEYOR even if a recording was made on another description "
                       "(e.g. one fitted to this face); a warning says so.")
    def calibrate_cmd(conveyor: str, nominal: tuple[str, ...], sensors: tuple[str, ...],
                      out: str, mtbfa_h: float, bank_step: int | None, bank_source: str,
                      settings: tuple[str, ...], allow_other_conveyor: bool) -> None:
        """Calibrate the detector of CONVEYOR on fault-free NOMINAL recordings."""
        from chainwatch.checks import check_same_rate, read_screened
        from chainwatch.conveyor import load_conveyor
        from chainwatch.detection.bank import build_bank
        from chainwatch.detection.calibration import bank_path_for, calibrate
        from chainwatch.detection.detector import Detector
        from chainwatch.fileio import check_command, existing_file

        if not (math.isfinite(mtbfa_h) and mtbfa_h > 0):
            raise ConfigError(f"--mtbfa-h: must be a finite number of hours > 0 (got {mtbfa_h})")
        path = Path(out)
        check_command([existing_file(conveyor), *recording_inputs(*nominal)],
                      [("--out", path), ("--out (its bank)", bank_path_for(path))])
        chosen = parse_settings(settings)
        conv = load_conveyor(conveyor)
        recs = []
        for p in nominal:
            rec, warned = read_screened(p, conv, allow_other=allow_other_conveyor)
            for line in warned:
                click.echo(f"warning: {line}", err=True)
            recs.append(rec)
        check_same_rate(recs, [f"recording '{p}'" for p in nominal])
        sens = _sensors_from(sensors, conv.n, recs[0].sensor_points)
        source = bank_source
        if source == "auto":
            source = "model" if conv.spec.num_chains == 1 else "prototype"
        if source == "model":
            from chainwatch.detection.model_bank import build_model_bank, model_settings

            given = {item.partition("=")[0].strip() for item in settings}
            chosen = chosen.replace(**{k: v for k, v in model_settings(conv, sens).items()
                                       if k not in given})
        det = Detector(conv, sens, 1.0 / recs[0].rate_hz, settings=chosen)
        workers = min(2, os.cpu_count() or 1)  # training runs at once (same bank for any)
        if source == "model":
            def make_bank(d):
                return build_model_bank(d, step=bank_step or 1, progress=True)
        else:
            def make_bank(d):
                return build_bank(d, step=bank_step or 3, onset_s=d.arm_time_s, progress=True,
                                  workers=workers)
        cal = calibrate(det, recs, target_mtbfa_s=mtbfa_h * 3600, bank=make_bank)
        _, bank_path = cal.save_with_bank(path, det.raw_bank)
        click.echo(arming_line(cal))
        click.echo(f"calibrated on {cal.n_recordings} recordings ({cal.nominal_s:.1f} s armed): "
                   f"energy CUSUM h = {cal.energy.threshold:.2f}, channel CUSUM h = "
                   f"{cal.channel.threshold:.2f}; extrapolated mean time between false alarms "
                   f"{cal.extrapolated_mtbfa_s() / 3600:.3g} h by the tail fits (target "
                   f"{mtbfa_h:g} h at the thresholds' {cal.channel.confidence * 100:.0f} % "
                   "confidence bound)")
        for line in mtbfa_support_lines(cal):
            click.echo(line)
        glr = [f"{name} GLR h = {getattr(cal, name).threshold:.2f} above its nominal median "
               f"{cal.norm[f'{name}_base']:.2f}"
               for name in ("jam", "jam_long", "breakage", "stuck")
               if getattr(cal, name) is not None]
        click.echo(f"jam test {cal.extra.get('jam_test', 'off')}"
                   + ("; " + ", ".join(glr) if glr else ""))
        for line in split_check_lines(cal):
            click.echo(line)
        for line in calibration_low_tension_lines(cal):
            click.echo(line)
        for line in unfitted_tail_lines(cal):
            click.echo(line)
        for key in ("trend_down", "trend_up"):
            why = cal.baselines.get(f"{key}_tail", {}).get("not_calibrated")
            if why:
                click.echo(f"baseline {key} not calibrated, it will not run ({why})")
        if "speed_range" in cal.norm:
            lo, hi = cal.norm["speed_range"]
            click.echo(f"speed set point {lo:.2f}-{hi:.2f} x the steady speed in the nominal "
                       "running: the thresholds hold at these speeds")
        else:
            click.echo("no speed_setpoint column in the nominal recordings: the thresholds hold "
                       "at the steady speed")
        click.echo(f"wrote {path} and {bank_path}")

    @group.command("detect")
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
    @click.option("--allow-other-conveyor", is_flag=True,
                  help="Use CONVEYOR even if the recording was made on another description "
                       "(e.g. one fitted to this face); a warning says so.")
    def detect_cmd(conveyor: str, recording: str, calibration: str | None,
                   sensors: tuple[str, ...], out: str, baselines: bool,
                   plot_path: str | None, allow_other_conveyor: bool) -> None:
        """Detect, classify and locate chain faults in RECORDING."""
        from chainwatch.checks import read_screened
        from chainwatch.conveyor import load_conveyor
        from chainwatch.detection.alarms import write_alarms
        from chainwatch.fileio import check_command, check_suffix, existing_file

        check_suffix(plot_path, (".png",), label="--plot", what="plot (PNG)")
        check_command([existing_file(conveyor), *recording_inputs(recording),
                       *calibration_inputs(calibration)],
                      [("--out", out), ("--plot", plot_path)])
        conv = load_conveyor(conveyor)
        rec, warned = read_screened(recording, conv, allow_other=allow_other_conveyor)
        sens = _sensors_from(sensors, conv.n, rec.sensor_points)
        if calibration is None:  # before the long calibration; else once it is validated
            for line in warned:
                click.echo(f"warning: {line}", err=True)
            from chainwatch.detection.detector import Detector

            Detector(conv, sens, 1.0 / rec.rate_hz).check_armed(rec)
        det = prepare_detector(conv, sens, 1.0 / rec.rate_hz, calibration=calibration)
        if calibration is not None:
            for line in warned:
                click.echo(f"warning: {line}", err=True)
        res, base = detect_recording(det, rec)
        from chainwatch.detection.calibration import (
            uncalibrated_speed_range,
            unreferenced_speed_range,
        )

        w0 = conv.spec.drives.head.speed_rad_s
        varies = unreferenced_speed_range(rec, w0, res.arm_index)
        if varies is not None:
            click.echo(f"note: {recording} has no speed_setpoint column and its head drive "
                       f"speed ranges {varies[0]:.2f}-{varies[1]:.2f} x the steady speed while "
                       "armed; a commanded speed change then looks like a fault to the drive "
                       "residuals (false alarms): record the drives' speed set point")
        outside = uncalibrated_speed_range(rec, det.calibration.norm, w0, res.arm_index)
        if outside is not None:
            c_lo, c_hi = det.calibration.norm.get("speed_range", (1.0, 1.0))
            click.echo(f"note: {recording}'s speed set point ranges {outside[0]:.2f}-"
                       f"{outside[1]:.2f} x the steady speed while armed, the calibration's "
                       f"nominal running {c_lo:.2f}-{c_hi:.2f} x; the false-alarm rate is not "
                       "calibrated at the other speeds (the drive residuals' tails change "
                       "with the speed): calibrate on nominal running at these speeds")
        for line in low_tension_lines(res.info.get("low_tension", []), det):
            click.echo(line)
        alarms = list(res.alarms)
        if baselines:
            for v in base.values():
                alarms += v
        for a in alarms:
            click.echo(a.line())
        if not res.alarms:
            armed = rec.time[-1] - rec.time[res.arm_index]
            click.echo(f"no fault detected by chainwatch ({armed:.2f} s monitored)")
        path = write_alarms(alarms, out)
        click.echo(f"wrote {path} ({len(alarms)} alarm(s))")
        if plot_path:
            p = plot_detection(rec, res, plot_path)
            click.echo(f"wrote {p}")

    @group.command("limits")
    @click.argument("conveyor")
    @click.option("--calibration", required=True, type=click.Path(dir_okay=False),
                  help="Calibration JSON from `chainwatch calibrate` (its bank next to it).")
    @click.option("--stuck-kn", default="20,50", show_default=True, metavar="F,...",
                  help="Stuck scrapers' holding forces (kN).")
    @click.option("--jam-factor", default="1.1,1.5,2.0", show_default=True, metavar="X,...",
                  help="Jam stiffness factors.")
    @click.option("--json", "as_json", is_flag=True, help="Print the limits as JSON.")
    def limits_cmd(conveyor: str, calibration: str, stuck_kn: str, jam_factor: str,
                   as_json: bool) -> None:
        """What the calibrated sensor layout can see and place at best (physical limits)."""
        from chainwatch.conveyor import load_conveyor
        from chainwatch.detection.limits import calibrated_limits, limits_markdown
        from chainwatch.fileio import strict_json

        conv = load_conveyor(conveyor)
        cal, bank = load_calibration_and_bank(calibration)
        cal.check(conv, cal.sensors, cal.dt_s)
        res = calibrated_limits(bank, conv.n, cal.norm,
                                stuck_n=tuple(1e3 * v for v in _numbers(stuck_kn, "--stuck-kn")),
                                jam_factor=_numbers(jam_factor, "--jam-factor"),
                                target_mtbfa_s=cal.target_mtbfa_s)
        if as_json:
            click.echo(strict_json(res, indent=1))
            return
        sides = ", ".join(f"{s}: {','.join(map(str, p))}" for s, p in cal.sensors.items() if p)
        click.echo("\n".join(limits_markdown(res, f"{conv.name}, sensors {sides}")))

    @group.command("campaign")
    @click.argument("config", type=click.Path(dir_okay=False))
    @click.option("--out", "out", required=True, type=click.Path(file_okay=False),
                  help="Output folder (results survive an interrupted run; rerun to resume).")
    @click.option("--scheduler", default=None, metavar="ADDRESS",
                  help="Dask scheduler address (default: an in-process local cluster).")
    @click.option("--workers", type=int, default=2, show_default=True,
                  help="Local cluster worker processes (at least 1).")
    def campaign_cmd(config: str, out: str, scheduler: str | None, workers: int) -> None:
        """Run the evaluation campaign of CONFIG (Monte Carlo of faults + nominal runs)."""
        from chainwatch.detection.campaign import check_workers, load_config, run_campaign

        check_workers(workers)
        cfg = load_config(config)
        summary = run_campaign(cfg, out, scheduler=scheduler, n_workers=workers,
                               echo=click.echo)
        click.echo((Path(out) / "summary.md").read_text())
        click.echo(f"wrote {Path(out) / 'summary.json'}, summary.md and plots/ "
                   f"({len(summary['groups'])} sensor layouts)")


def _numbers(text: str, name: str) -> tuple[float, ...]:
    """Comma-separated positive numbers of option ``name``."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"{name}: '{text}' is not a list of numbers like 20,50") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ConfigError(f"{name}: '{text}' must hold positive numbers")
    return vals


def plot_detection(rec, res, path) -> Path:
    """Monitored tension (estimated and true, both chains) with the first alarm marked."""
    import numpy as np

    from chainwatch.plots import plot_monitored

    class _Est:
        pass

    est = _Est()
    est.time = res.time
    est.tensions = {s: np.repeat(v[:, None], res.monitored_point, axis=1)
                    for s, v in res.monitored.items()}
    first = next(iter(res.alarms), None)
    faults = rec.metadata.get("scenario", {}).get("faults", [])
    t_f = faults[0]["time_s"] if faults else None
    return plot_monitored(rec, est, res.monitored_point, path, fault_time_s=t_f,
                          alarm_time_s=first.time if first else None)


def register_reproduce(reproduce_group: click.Group) -> None:
    """Add ``faults`` (Figs 10-12) to the ``reproduce`` group."""

    @reproduce_group.command("faults")
    @click.option("--conveyor", default="paper_lab", show_default=True, help="Preset or TOML.")
    @click.option("--out", "out_dir", default="out", show_default=True, type=click.Path(),
                  help="Folder for the figures and alarms.")
    @click.option("--seed", type=int, default=1, show_default=True)
    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
    def reproduce_faults(conveyor: str, out_dir: str, seed: int, as_json: bool) -> None:
        """Figs 10-12: breakage and jam at points 1, 37, 73 at 3.01 s, monitored point n/2."""
        from chainwatch.conveyor import load_conveyor
        from chainwatch.detection.reproduce import OUTPUT_FILES
        from chainwatch.detection.reproduce import reproduce_faults as run
        from chainwatch.fileio import check_command, existing_file, strict_json

        out = Path(out_dir)
        check_command([existing_file(conveyor)],
                      [("--out", out / name) for name in OUTPUT_FILES])
        res = run(load_conveyor(conveyor), out, seed=seed,
                  echo=(lambda *_: None) if as_json else click.echo)
        if as_json:
            click.echo(strict_json(res))
