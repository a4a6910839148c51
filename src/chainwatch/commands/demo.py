"""The work of ``chainwatch demo``: the main pipeline on one conveyor, its plots and files."""

from __future__ import annotations

from pathlib import Path

import click

from chainwatch.checks import (
    check_running_tension,
)
from chainwatch.commands.info import _info_text
from chainwatch.conveyor import load_conveyor
from chainwatch.describe import describe
from chainwatch.detection.alarms import write_alarms
from chainwatch.detection.calibration import conveyor_hash
from chainwatch.detection.service import detect_recording, prepare_detector
from chainwatch.errors import ConfigError
from chainwatch.fileio import (
    check_command,
    existing_file,
    strict_json,
    write_text,
)
from chainwatch.plots import (
    monitored_point,
    plot_monitored,
    plot_steady_tension,
    save_figure,
)
from chainwatch.prototype.scenario import simulate
from chainwatch.recording import write_recording
from chainwatch.report import build_report, estimate_sigmas, instant_figure, write_report
from chainwatch.tdea import estimate_recording

__all__ = ["DEMO_FILES", "cmd_demo"]


#: The files `chainwatch demo` writes to its folder (besides the calibration it caches).
DEMO_FILES = ("steady_tension.png", "info.json", "demo_recording.parquet",
              "estimated_distribution.png", "monitored_tension.png", "alarms.jsonl",
              "report.html")


def cmd_demo(conveyor: str, out_dir: str) -> None:
    """Run the main pipeline on the shipped default conveyor and write its plots to OUT."""
    out = Path(out_dir)
    check_command([existing_file(conveyor)], [("--out", out / name) for name in DEMO_FILES])
    conv = load_conveyor(conveyor)
    check_running_tension(conv)
    click.echo("== 1. conveyor description, modes and steady tension distribution")
    rep = describe(conv)
    click.echo(_info_text(rep))
    path = plot_steady_tension(rep, out / "steady_tension.png", conv.contact_point_positions_m)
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
    pos = conv.contact_point_positions_m
    path = save_figure(instant_figure(conv, rec, est, k3, conv.name, estimate_sigmas(est)),
                       out / "estimated_distribution.png")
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
    first = res.alarms[0] if res.alarms else None
    path = plot_monitored(rec, est, monitored_point(first, n), out / "monitored_tension.png",
                          fault_time_s=3.01, alarm_time_s=first.time if first else None,
                          positions_m=pos)
    click.echo(f"wrote {path} (at the alarm's point)")

    click.echo("== 5. the report: one HTML file with the tension map, distributions, alarms, "
               "validation and drive signals")
    report = build_report(conv, rec, est, [a.as_json() for a in res.alarms],
                          name="demo_recording.parquet",
                          alarm_source="Alarms found by the detector calibrated on nominal "
                                       "simulations of the description (step 4).")
    paths = write_report(report, out / "report.html")
    click.echo(f"wrote {paths[0]} and {len(paths) - 1} PNG file(s)")
