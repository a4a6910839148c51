"""Evaluation campaign: Monte Carlo of faults and long nominal runs, on Dask.

CONFIG (TOML or JSON) keys, with defaults::

    conveyor = "paper_lab"          # preset or TOML path
    q = [15, 3]                     # sensors per chain side (same points on both chains)
    rate_hz = 1000.0
    seed = 1
    faults = ["breakage", "stuck", "jam", "sensor-bias", "sensor-drift", "sensor-stuck",
              "sensor-noise", "sensor-dropout"]
    runs_per_cell = 4               # runs per (q, model error, fault type)
    stuck_n = [20e3, 50e3]          # holding forces drawn uniformly between
    jam_factor = [1.1, 1.5, 2.0]    # the paper's factors, one drawn per run
    bias_n = [5e3, 20e3]            # sensor bias magnitude (sign random)
    drift_n_s = [20e3, 100e3]
    noise_burst_n = [3e3, 10e3]
    onset_s = [1.8, 2.2]            # fault onset range (after start-up + arming)
    after_s = 0.3                   # simulated time after the onset
    coal_kg_per_m = [0.0, 200.0]    # coal load range (whole conveyor)
    sensor_noise_n = [500.0, 1000.0]
    model_error = [0.0, 0.1, -0.1]  # observer stiffness error (mass error of opposite sign)
    calibration_runs = 8            # nominal runs per setup used to calibrate
    nominal_runs = 8                # held-out nominal runs per setup counted for false alarms
    nominal_run_s = 30.0
    bank_step = 3
    bank_twin_speed = [1.0]         # wave-speed factors of the bank's twins (see build_bank)
    target_mtbfa_s = 86400.0

Each (q, model error) is a *setup*: a detector calibrated on its own nominal runs and with its
own hypothesis bank measured on a prototype given the same model error (a digital twin no better
than the observer).  Tasks write ``DIR/results/<task_id>.json`` atomically (temporary file +
rename), so an interrupted campaign rerun with the same DIR skips what is done.  The summary goes
to ``DIR/summary.json``, ``DIR/summary.md`` and plots in ``DIR/plots/``.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.errors import ConfigError
from chainwatch.recording import json_default

__all__ = ["load_config", "run_campaign", "summarise"]

CHAIN = ("breakage", "stuck", "jam")
SENSOR = ("sensor-bias", "sensor-drift", "sensor-stuck", "sensor-noise", "sensor-dropout")
DEFAULTS: dict[str, Any] = {
    "conveyor": "paper_lab", "q": [15, 3], "rate_hz": 1000.0, "seed": 1,
    "faults": list(CHAIN + SENSOR), "runs_per_cell": 4, "stuck_n": [20e3, 50e3],
    "jam_factor": [1.1, 1.5, 2.0], "bias_n": [5e3, 20e3], "drift_n_s": [20e3, 100e3],
    "noise_burst_n": [3e3, 10e3], "onset_s": [1.8, 2.2], "after_s": 0.3,
    "coal_kg_per_m": [0.0, 200.0], "sensor_noise_n": [500.0, 1000.0],
    "model_error": [0.0, 0.1, -0.1], "calibration_runs": 8, "nominal_runs": 8,
    "nominal_run_s": 30.0, "bank_step": 3, "target_mtbfa_s": 86400.0,
    "bank_twin_speed": [1.0],
}
DETECTORS = ("chainwatch", "trend", "zero_speed", "overload")


def load_config(path: str | Path) -> dict[str, Any]:
    """Read and validate a campaign CONFIG (TOML or JSON); unknown keys are errors."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"campaign config '{path}': no such file")
    try:
        raw = (json.loads(path.read_text()) if path.suffix.lower() == ".json"
               else tomllib.loads(path.read_text()))
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"campaign config '{path}': cannot be parsed: {exc}") from None
    bad = sorted(set(raw) - set(DEFAULTS))
    if bad:
        raise ConfigError(f"campaign config: unknown key '{bad[0]}' (known: "
                          f"{', '.join(sorted(DEFAULTS))})")
    cfg = {**DEFAULTS, **raw}
    for f in cfg["faults"]:
        if f not in CHAIN + SENSOR:
            raise ConfigError(f"campaign config faults: unknown fault type {f!r}")
    for key in ("q", "model_error", "faults"):
        if not isinstance(cfg[key], list) or not cfg[key]:
            raise ConfigError(f"campaign config {key}: must be a non-empty list")
    for key in ("runs_per_cell", "calibration_runs", "nominal_runs", "bank_step"):
        if not isinstance(cfg[key], int) or cfg[key] < 0 or (key != "nominal_runs"
                                                            and cfg[key] < 1):
            raise ConfigError(f"campaign config {key}: must be a positive integer")
    for q in cfg["q"]:
        if not isinstance(q, int) or q < 1:
            raise ConfigError(f"campaign config q: {q!r} must be a positive integer")
    for me in cfg["model_error"]:
        if not -0.5 < float(me) < 0.5:
            raise ConfigError(f"campaign config model_error: {me!r} must be within +-0.5")
    lo, hi = cfg["onset_s"]
    if not 0 < lo <= hi:
        raise ConfigError("campaign config onset_s: must be [low, high] with 0 < low <= high")
    return cfg


def layout(n: int, q: int) -> list[int]:
    """q sensor points spread evenly round the whole ring (both strands)."""
    pts = np.round(np.linspace(1, n, q + 1)[:-1] + (n / q) / 2).astype(int)
    return sorted({int(min(max(p, 1), n)) for p in pts})


def _setup_id(q: int, me: float) -> str:
    return f"q{q}_me{me:+.2f}"


def _atomic_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, default=json_default))
    tmp.replace(path)


# ---------------------------------------------------------------------- worker side
_CACHE: dict[str, Any] = {}


def _detector(cfg: dict[str, Any], q: int, me: float, sdir: str):
    from chainwatch.conveyor import load_conveyor
    from chainwatch.detection.bank import load_bank
    from chainwatch.detection.calibration import load_calibration
    from chainwatch.detection.detector import Detector

    key = sdir
    if key in _CACHE:
        return _CACHE[key]
    conv = load_conveyor(cfg["conveyor"])
    pts = layout(conv.n, q)
    det = Detector(conv, {"left": pts, "right": pts}, 1.0 / cfg["rate_hz"],
                   stiffness_factor=1.0 + me, mass_factor=1.0 - me)
    cal_path = Path(sdir) / "calibration.json"
    if cal_path.is_file():
        det.calibration = load_calibration(cal_path)
        det.bank = load_bank(det.calibration.bank_file)
    _CACHE[key] = det
    return det


def setup_task(cfg: dict[str, Any], q: int, me: float, sdir: str) -> dict[str, Any]:
    """Calibrate a setup on its nominal runs and measure its hypothesis bank."""
    from threadpoolctl import threadpool_limits

    from chainwatch.detection.bank import build_bank
    from chainwatch.detection.calibration import calibrate, nominal_recordings

    with threadpool_limits(1):
        det = _detector(cfg, q, me, sdir)
        recs = nominal_recordings(det.conveyor, det.sensors, cfg["calibration_runs"],
                                  cfg["nominal_run_s"], seed=cfg["seed"] * 100000 + 1000,
                                  rate_hz=cfg["rate_hz"],
                                  coal_kg_per_m=tuple(cfg["coal_kg_per_m"]),
                                  noise_n=tuple(cfg["sensor_noise_n"]))
        cal = calibrate(det, recs, target_mtbfa_s=cfg["target_mtbfa_s"])
        bank = build_bank(det, step=cfg["bank_step"],
                          twin_speed=tuple(float(f) for f in cfg["bank_twin_speed"]))
        bank.save(Path(sdir) / "bank.npz")
        cal.bank_file = "bank.npz"
        cal.save(Path(sdir) / "calibration.json")
        cal.bank_file = str(Path(sdir) / "bank.npz")
        det.bank = bank
    return {"setup": sdir, "threshold_energy": cal.energy.threshold,
            "threshold_channel": cal.channel.threshold,
            "extrapolated_mtbfa_s": cal.extrapolated_mtbfa_s(), "nominal_s": cal.nominal_s}


def _draw(cfg: dict[str, Any], kind: str, rng: np.random.Generator, n: int,
          sensors: list[int]) -> tuple[str, dict[str, Any]]:
    side = str(rng.choice(["left", "right"]))
    onset = float(np.round(rng.uniform(*cfg["onset_s"]), 3))
    if kind in CHAIN:
        point = int(rng.integers(1, n + 1))
    else:
        point = int(rng.choice(sensors))
    truth: dict[str, Any] = {"kind": kind, "side": side, "point": point, "onset": onset}
    if kind == "breakage":
        spec = f"breakage:{side}:{point}@{onset}"
    elif kind == "stuck":
        lvl = float(rng.uniform(*cfg["stuck_n"]))
        truth["severity"] = lvl
        spec = f"stuck:{side}:{point}@{onset}:{lvl:.0f}N"
    elif kind == "jam":
        fac = float(rng.choice(cfg["jam_factor"]))
        truth["severity"] = fac
        spec = f"jam:{side}:{point}@{onset}:x{fac:g}"
    elif kind == "sensor-bias":
        b = float(rng.uniform(*cfg["bias_n"])) * float(rng.choice([-1, 1]))
        truth["severity"] = b
        spec = f"sensor-bias:{side}:{point}@{onset}:{b:.0f}N"
    elif kind == "sensor-drift":
        r = float(rng.uniform(*cfg["drift_n_s"])) * float(rng.choice([-1, 1]))
        truth["severity"] = r
        spec = f"sensor-drift:{side}:{point}@{onset}:{r:.0f}N/s"
    elif kind == "sensor-noise":
        s = float(rng.uniform(*cfg["noise_burst_n"]))
        truth["severity"] = s
        spec = f"sensor-noise:{side}:{point}@{onset}:{s:.0f}N"
    else:
        spec = f"{kind}:{side}:{point}@{onset}"
    truth["spec"] = spec
    return spec, truth


def _run_all(det, rec) -> dict[str, Any]:
    from chainwatch.detection.baselines import run_baselines

    res = det.run(rec)
    omega0 = det.conveyor.spec.drives.head.speed_rad_s
    base = run_baselines(rec, res.monitored, res.arm_index, det.dt, omega0,
                         det.calibration.baselines, det.monitored_point)
    out = {"chainwatch": [a.as_json() for a in res.alarms]}
    for k, v in base.items():
        out[k] = [a.as_json() for a in v]
    return out


def fault_task(cfg: dict[str, Any], q: int, me: float, sdir: str, task_id: str,
               kind: str, index: int, out_path: str) -> str:
    """Simulate one faulty run, run every detector on it, write the result JSON."""
    from threadpoolctl import threadpool_limits

    from chainwatch.prototype import CoalProfile, SensorModel, simulate

    with threadpool_limits(1):
        det = _detector(cfg, q, me, sdir)
        rng = np.random.default_rng([cfg["seed"], q, round(me * 100) + 50,
                                     (CHAIN + SENSOR).index(kind), index])
        spec, truth = _draw(cfg, kind, rng, det.conveyor.n, det.sensors["left"])
        coal = float(rng.uniform(*cfg["coal_kg_per_m"]))
        noise = float(rng.uniform(*cfg["sensor_noise_n"]))
        seed = int(rng.integers(0, 2**31))
        rec = simulate(det.conveyor, truth["onset"] + cfg["after_s"], cfg["rate_hz"], seed,
                       sensors=det.sensors, faults=[spec], coal=CoalProfile.uniform(coal),
                       sensor_model=SensorModel(noise_n=noise))
        alarms = _run_all(det, rec)
        armed_s = max(0.0, truth["onset"] - rec.time[det.arm_index(rec.time)])
    _atomic_json(Path(out_path), {"task": task_id, "setup": _setup_id(q, me), "q": q,
                                  "model_error": me, "truth": truth, "coal_kg_per_m": coal,
                                  "sensor_noise_n": noise, "seed": seed, "alarms": alarms,
                                  "armed_before_onset_s": armed_s})
    return task_id


def nominal_task(cfg: dict[str, Any], q: int, me: float, sdir: str, task_id: str, index: int,
                 out_path: str) -> str:
    """One held-out nominal run with coal swings: every alarm is a false alarm."""
    from threadpoolctl import threadpool_limits

    from chainwatch.detection.calibration import nominal_recordings

    with threadpool_limits(1):
        det = _detector(cfg, q, me, sdir)
        rec = next(nominal_recordings(det.conveyor, det.sensors, 1, cfg["nominal_run_s"],
                                      seed=cfg["seed"] * 100000 + 50000 + 1000 * q + index
                                      + round(me * 100) * 7,
                                      rate_hz=cfg["rate_hz"],
                                      coal_kg_per_m=tuple(cfg["coal_kg_per_m"]),
                                      noise_n=tuple(cfg["sensor_noise_n"])))
        alarms = _run_all(det, rec)
        armed_s = float(rec.time[-1] - rec.time[det.arm_index(rec.time)])
    _atomic_json(Path(out_path), {"task": task_id, "setup": _setup_id(q, me), "q": q,
                                  "model_error": me, "nominal": True, "alarms": alarms,
                                  "armed_s": armed_s})
    return task_id


# ---------------------------------------------------------------------- driver
def run_campaign(cfg: dict[str, Any], out_dir: str | Path, *, scheduler: str | None = None,
                 n_workers: int = 2, processes: bool = True, progress: bool = True,
                 echo=print) -> dict[str, Any]:
    """Run (or resume) a campaign into ``out_dir``; return the summary."""
    from dask.distributed import Client, LocalCluster, as_completed

    out = Path(out_dir)
    (out / "results").mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg, indent=1))
    if scheduler:
        client = Client(scheduler)
        cluster = None
    else:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        setups = [(q, float(me)) for q in cfg["q"] for me in cfg["model_error"]]
        sdirs = {s: str((out / "setups" / _setup_id(*s)).resolve()) for s in setups}
        todo = [s for s in setups if not (Path(sdirs[s]) / "calibration.json").is_file()]
        tasks = []
        for q, me in setups:
            sid = _setup_id(q, me)
            for kind in cfg["faults"]:
                for i in range(cfg["runs_per_cell"]):
                    tid = f"{sid}_{kind}_{i:04d}"
                    tasks.append(("fault", q, me, tid, kind, i))
            for i in range(cfg["nominal_runs"]):
                tasks.append(("nominal", q, me, f"{sid}_nominal_{i:04d}", None, i))
        pending = [t for t in tasks if not (out / "results" / f"{t[3]}.json").is_file()]
        echo(f"campaign: {len(setups)} setups ({len(todo)} to calibrate), {len(tasks)} tasks "
             f"({len(tasks) - len(pending)} already done) -> {out}")
        bar = None
        if progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), TimeRemainingColumn())
            bar.start()
        try:
            if todo:
                t_s = bar.add_task("calibrating setups", total=len(todo)) if bar else None
                futs = [client.submit(setup_task, cfg, q, me, sdirs[(q, me)], pure=False)
                        for q, me in todo]
                for f in as_completed(futs):
                    f.result()
                    if bar:
                        bar.advance(t_s)
            t_r = bar.add_task("fault and nominal runs", total=len(pending)) if bar else None
            futs = []
            for kind_t, q, me, tid, kind, i in pending:
                path = str(out / "results" / f"{tid}.json")
                if kind_t == "fault":
                    futs.append(client.submit(fault_task, cfg, q, me, sdirs[(q, me)], tid, kind,
                                              i, path, pure=False))
                else:
                    futs.append(client.submit(nominal_task, cfg, q, me, sdirs[(q, me)], tid, i,
                                              path, pure=False))
            for f in as_completed(futs):
                f.result()
                if bar:
                    bar.advance(t_r)
        finally:
            if bar:
                bar.stop()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return summarise(out, cfg)


# ---------------------------------------------------------------------- summary
def _ring_dist(a: int, b: int, n: int) -> int:
    d = abs(a - b) % n
    return min(d, n - d)


def poisson_upper(k: int, conf: float = 0.95) -> float:
    """One-sided upper confidence bound of a Poisson mean given k events (chi-square)."""
    from scipy.stats import chi2

    return float(chi2.ppf(conf, 2 * (k + 1)) / 2)


def summarise(out_dir: str | Path, cfg: dict[str, Any]) -> dict[str, Any]:
    """Metrics per setup group (q) and detector from ``DIR/results``; writes summary + plots."""
    from chainwatch.conveyor import load_conveyor

    out = Path(out_dir)
    n = load_conveyor(cfg["conveyor"]).n
    rows = [json.loads(p.read_text()) for p in sorted((out / "results").glob("*.json"))]
    cals = {}
    for p in sorted((out / "setups").glob("*/calibration.json")):
        d = json.loads(p.read_text())
        cals[p.parent.name] = d
    summary: dict[str, Any] = {"conveyor": cfg["conveyor"], "groups": {}}
    for q in cfg["q"]:
        grp: dict[str, Any] = {}
        rq = [r for r in rows if r["q"] == q]
        faults = [r for r in rq if "truth" in r]
        noms = [r for r in rq if r.get("nominal")]
        mt = [c["extra"].get("extrapolated_mtbfa_s") for k, c in cals.items()
              if k.startswith(f"q{q}_")]
        for det in DETECTORS:
            d: dict[str, Any] = {"by_type": {}}
            fa = 0
            hours = 0.0
            for r in noms:
                fa += len(r["alarms"][det])
                hours += r["armed_s"] / 3600
            delays_all = {}
            for kind in cfg["faults"]:
                rk = [r for r in faults if r["truth"]["kind"] == kind]
                if not rk:
                    continue
                det_n = 0
                delays, correct, side_ok, loc_err, chain_for_sensor = [], 0, 0, [], 0
                by_sev: dict[str, list[int]] = {}
                for r in rk:
                    t = r["truth"]
                    hours += r["armed_before_onset_s"] / 3600
                    al = r["alarms"][det]
                    pre = [a for a in al if a["time"] < t["onset"]]
                    fa += len(pre)
                    post = [a for a in al if a["time"] >= t["onset"]]
                    sev_key = str(t.get("severity")) if kind == "jam" else "all"
                    by_sev.setdefault(sev_key, [0, 0])[1] += 1
                    if not post:
                        continue
                    a = post[0]
                    det_n += 1
                    by_sev[sev_key][0] += 1
                    delays.append(a["time"] - t["onset"])
                    want = "sensor" if kind.startswith("sensor") else kind
                    correct += a["type"] == want
                    if kind.startswith("sensor") and a["type"] != "sensor":
                        chain_for_sensor += 1
                    side_ok += a["side"] == t["side"]
                    if a.get("point") is not None and a["type"] == want:
                        loc_err.append(_ring_dist(int(a["point"]), t["point"], n))
                dl = np.array(delays)
                delays_all[kind] = delays
                d["by_type"][kind] = {
                    "runs": len(rk), "detected": det_n,
                    "detection_rate": det_n / len(rk),
                    "delay_median_s": float(np.median(dl)) if dl.size else None,
                    "delay_p95_s": float(np.percentile(dl, 95)) if dl.size else None,
                    "classification_accuracy": correct / det_n if det_n else None,
                    "side_accuracy": side_ok / det_n if det_n else None,
                    "located": len(loc_err),
                    "location_within_3": (float(np.mean(np.array(loc_err) <= 3))
                                          if loc_err else None),
                    "location_error_median": float(np.median(loc_err)) if loc_err else None,
                    "reported_as_chain_fault": chain_for_sensor if kind in SENSOR else None,
                    "detection_by_severity": {k: v[0] / v[1] for k, v in by_sev.items()},
                }
            d["false_alarms"] = fa
            d["hours_monitored"] = hours
            d["false_alarms_per_hour"] = fa / hours if hours else None
            d["false_alarms_per_hour_ucb95"] = poisson_upper(fa) / hours if hours else None
            d["delays"] = delays_all
            grp[det] = d
        grp["extrapolated_mtbfa_h"] = [m / 3600 for m in mt if m]
        summary["groups"][str(q)] = grp
        _plots(out / "plots", q, grp, faults, n)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=json_default))
    (out / "summary.md").write_text(summary_markdown(summary))
    return summary


def _fmt(x: Any, scale: float = 1.0, fmt: str = "{:.1f}") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return fmt.format(x * scale)


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary as markdown tables (one per q)."""
    lines = [f"# Campaign summary: {summary['conveyor']}", ""]
    for q, grp in summary["groups"].items():
        lines += [f"## q = {q} sensors per chain", ""]
        mt = grp.get("extrapolated_mtbfa_h") or []
        if mt:
            lines.append(f"Extrapolated mean time between false alarms of the calibrated "
                         f"detector (tail fit, per setup): {', '.join(f'{m:.1f}' for m in mt)} h")
            lines.append("")
        lines.append("| detector | fault | runs | detected | delay median (ms) | delay p95 (ms)"
                     " | class. acc. | side acc. | loc. within +-3 | sensor->chain |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        for det in DETECTORS:
            d = grp[det]
            for kind, m in d["by_type"].items():
                lines.append(
                    f"| {det} | {kind} | {m['runs']} | {m['detection_rate'] * 100:.0f} % | "
                    f"{_fmt(m['delay_median_s'], 1e3)} | {_fmt(m['delay_p95_s'], 1e3)} | "
                    f"{_fmt(m['classification_accuracy'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['side_accuracy'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['location_within_3'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['reported_as_chain_fault'], 1, '{:.0f}')} |")
        lines += ["", "| detector | false alarms | hours monitored | per hour | 95 % upper bound"
                  " per hour |", "|---|---|---|---|---|"]
        for det in DETECTORS:
            d = grp[det]
            lines.append(f"| {det} | {d['false_alarms']} | {d['hours_monitored']:.3f} | "
                         f"{_fmt(d['false_alarms_per_hour'], 1, '{:.2f}')} | "
                         f"{_fmt(d['false_alarms_per_hour_ucb95'], 1, '{:.2f}')} |")
        jam = grp["chainwatch"]["by_type"].get("jam")
        if jam:
            lines += ["", "Jam detection rate by stiffness factor (chainwatch): " + ", ".join(
                f"x{k}: {v * 100:.0f} %" for k, v in sorted(jam["detection_by_severity"].items()))]
        lines.append("")
    return "\n".join(lines) + "\n"


def _plots(pdir: Path, q: int, grp: dict[str, Any], faults: list[dict], n: int) -> None:
    from chainwatch.plots import _pyplot

    plt = _pyplot()
    pdir.mkdir(parents=True, exist_ok=True)
    kinds = list(grp["chainwatch"]["delays"])
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(3.2 * max(len(kinds), 1), 3),
                             constrained_layout=True, squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=False):
        for det in DETECTORS:
            dl = np.sort(np.array(grp[det]["delays"].get(kind, []))) * 1e3
            if dl.size:
                ax.step(dl, np.arange(1, dl.size + 1) / grp[det]["by_type"][kind]["runs"],
                        where="post", label=det)
        ax.set_title(kind, fontsize=9)
        ax.set_xscale("symlog", linthresh=10)
        ax.set_xlabel("delay (ms)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("fraction detected")
    axes[0][0].legend(fontsize=7)
    fig.savefig(pdir / f"delay_ecdf_q{q}.png", dpi=110)
    plt.close(fig)
    # confusion matrix of our detector
    labels = ["breakage", "jam", "stuck", "sensor", "missed"]
    true_l = ["breakage", "jam", "stuck", "sensor"]
    cm = np.zeros((len(true_l), len(labels)))
    errs = []
    for r in faults:
        t = r["truth"]
        want = "sensor" if t["kind"].startswith("sensor") else t["kind"]
        post = [a for a in r["alarms"]["chainwatch"] if a["time"] >= t["onset"]]
        got = post[0]["type"] if post else "missed"
        cm[true_l.index(want), labels.index(got)] += 1
        if post and got == want and want != "sensor" and post[0].get("point"):
            errs.append(_ring_dist(int(post[0]["point"]), t["point"], n))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5), constrained_layout=True)
    a1.imshow(cm, cmap="Blues")
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            a1.text(j, i, f"{cm[i, j]:.0f}", ha="center", va="center", fontsize=8)
    a1.set_xticks(range(len(labels)), labels, fontsize=8)
    a1.set_yticks(range(len(true_l)), true_l, fontsize=8)
    a1.set_xlabel("reported")
    a1.set_ylabel("true")
    a1.set_title(f"chainwatch confusion matrix, q = {q}")
    if errs:
        a2.hist(errs, bins=np.arange(-0.5, max(errs) + 1.5, 1))
    a2.axvline(3.5, color="tab:red", ls="--", label="+-3 points")
    a2.set_xlabel("location error (contact points)")
    a2.set_ylabel("chain faults")
    a2.legend(fontsize=8)
    a2.set_title("location error")
    fig.savefig(pdir / f"confusion_location_q{q}.png", dpi=110)
    plt.close(fig)
