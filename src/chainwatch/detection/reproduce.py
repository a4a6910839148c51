"""Figs 10-12 of the paper on the virtual prototype, with our detector and the paper's rule.

Protocol (paper, "Detection process"): start-up 0-1 s, steady running, fault at 3.01 s, run to
4.1 s; breakage (k_i = 0) and jam (k_i = 1.1, 1.5, 2.0 k) at contact points 1, 37 and 73 (the
paper's 1, 19, 37 in its I0 = 2 numbering); the monitored point is n/2.  We observe both chains
with the conveyor's sensor layout mirrored onto the right chain, and report for every case our
alarm (type, side, point range, severity, delay) and the paper's trend rule at n/2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.detection.alarms import write_alarms
from chainwatch.detection.calibration import conveyor_hash
from chainwatch.detection.service import detect_recording, prepare_detector
from chainwatch.plots import _pyplot, save_figure
from chainwatch.points import to_index
from chainwatch.prototype.scenario import simulate

__all__ = ["OUTPUT_FILES", "reproduce_faults"]

POINTS = (1, 37, 73)
#: The files :func:`reproduce_faults` writes to its folder (besides the calibration it caches).
OUTPUT_FILES = ("fig10_breakage.png", "fig11_jam_factor.png", "fig12_jam_position.png",
                "faults_alarms.jsonl")
FACTORS = (1.1, 1.5, 2.0)
T_FAULT = 3.01


def reproduce_faults(conv: Conveyor, out: Path, *, seed: int = 1, echo=print) -> dict[str, Any]:
    """Run the Figs 10-12 cases; write figures and alarms to ``out``; return the results."""
    out.mkdir(parents=True, exist_ok=True)
    pts = list(conv.spec.sensors.left)
    sensors = {"left": pts, "right": pts}
    dt = 1.0 / conv.spec.sensors.sample_rate_hz
    cal_path = out / f"calibration_{conv.name}_{conveyor_hash(conv)}.json"
    det = prepare_detector(conv, sensors, dt,
                           calibration=str(cal_path) if cal_path.is_file() else None,
                           save_to=cal_path, echo=echo)
    n = conv.n
    mp = det.monitored_point
    points = [p for p in POINTS if p <= n]
    cases = [("nominal", None)]
    cases += [(f"breakage@{p}", f"breakage:left:{p}@{T_FAULT}") for p in points]
    cases += [(f"jam@{p}x{f:g}", f"jam:left:{p}@{T_FAULT}:x{f:g}") for p in points
              for f in FACTORS]
    results: dict[str, Any] = {"conveyor": conv.name, "monitored_point": mp, "cases": {}}
    traces = {}
    all_alarms = []
    i_mp = to_index(mp, conv.n)
    for name, spec in cases:
        rec = simulate(conv, 4.1, 1.0 / dt, seed, sensors=sensors, faults=[spec] if spec else [])
        res, base = detect_recording(det, rec)
        traces[name] = (rec.time, res.monitored["left"], rec.true_tensions("left")[:, i_mp],
                        res.alarms[0].time if res.alarms else None)
        first = res.alarms[0] if res.alarms else None
        trend = base["trend"][0] if base["trend"] else None
        results["cases"][name] = {
            "fault": spec,
            "alarm": first.as_json() if first else None,
            "delay_s": (first.time - T_FAULT) if first and spec else None,
            "trend_rule": trend.as_json() if trend else None,
            "true_change_at_monitored_n": float(
                rec.true_tensions("left")[(rec.time > 3.2), i_mp].mean()
                - rec.true_tensions("left")[(rec.time > 2.0) & (rec.time < 3.0), i_mp].mean()),
        }
        all_alarms += res.alarms
        line = first.line() if first else "no alarm"
        tl = (f"trend rule: {trend.type} at {trend.time:.3f} s" if trend else "trend rule: none")
        echo(f"{name:14s} {line} | {tl}")
    write_alarms(all_alarms, out / "faults_alarms.jsonl")
    plt = _pyplot()

    def panel(ax, names, title):
        t0, _, _tn, _ = traces["nominal"]
        keep = t0 >= 2.8
        ax.plot(t0[keep], traces["nominal"][1][keep] / 1e3, color="grey", lw=1,
                label="no fault (estimated)")
        for nm in names:
            t, e, _tr, ta = traces[nm]
            (line,) = ax.plot(t[keep], e[keep] / 1e3, lw=1, label=nm)
            if ta is not None:
                ax.axvline(ta, color=line.get_color(), ls=":", lw=1)
        ax.axvline(T_FAULT, color="tab:red", ls="--", lw=0.8)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"estimated tension at {mp} (kN)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    panel(ax, [f"breakage@{p}" for p in points],
          f"Fig 10: breakage, left chain, {conv.name} (dotted: our alarms)")
    save_figure(fig, out / "fig10_breakage.png", dpi=110)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    for ax, f in zip(axes, FACTORS, strict=True):
        panel(ax, [f"jam@{p}x{f:g}" for p in points], f"Fig 11: jam k_i = {f:g} k")
    save_figure(fig, out / "fig11_jam_factor.png", dpi=110)
    fig, axes = plt.subplots(1, len(points), figsize=(13, 4), constrained_layout=True)
    for ax, p in zip(np.atleast_1d(axes), points, strict=True):
        panel(ax, [f"jam@{p}x{f:g}" for f in FACTORS], f"Fig 12: jam at point {p}")
    save_figure(fig, out / "fig12_jam_position.png", dpi=110)
    results["files"] = [str(out / f) for f in OUTPUT_FILES]
    echo("wrote " + ", ".join(results["files"]))
    return results
