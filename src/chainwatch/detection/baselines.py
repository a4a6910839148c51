"""Baseline detectors run on the same recordings as ours, for comparison.

* ``trend`` - the paper's rule (Figs 10-12) made operational: the estimated tension at
  the monitored point n/2 (each observed side), averaged over the paper's h = 10 ms, standardised
  by its mean and standard deviation frozen over ``ref_s`` (0.2 s) after arming (a running mean
  would chase the very shift being detected); a one-sided CUSUM down = breakage ("marked downward
  trend"), up = jam ("marked upward trend").  Thresholds are calibrated on nominal recordings for
  the same target mean time between false alarms as our detector.  No location.
* ``zero_speed`` - the classic chain-break switch: the tail sprocket speed falls behind the
  running head drive, (omega_head - omega_tail) / omega_set (10 ms mean) above a threshold, and
  the head running above half speed.  Threshold: the larger of 5 % slip and 1.2 x the largest
  nominal value.  Type breakage, no side, no location.
* ``overload`` - a drive overload trip: either shaft torque (10 ms mean) above 1.2 x its largest
  nominal value (the calibration's nominal data).  Type jam, no side, no location.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.detection.alarms import Alarm, iso_time
from chainwatch.errors import ConfigError
from chainwatch.recording import Recording
from chainwatch.sequential import calibrate_threshold, cusum_path

__all__ = ["BASELINES", "baseline_paths", "calibrate_baselines", "run_baselines"]

BASELINES = ("trend", "zero_speed", "overload")
_H = 0.010


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    c = np.cumsum(np.concatenate([[0.0], x]))
    out = np.empty_like(x)
    k = np.arange(x.size)
    lo = np.maximum(k - n + 1, 0)
    out[:] = (c[k + 1] - c[lo]) / (k + 1 - lo)
    return out


def _trend_streams(monitored: dict[str, np.ndarray], k_arm: int, dt: float,
                   ref_s: float) -> dict[str, np.ndarray]:
    n = max(1, round(_H / dt))
    nref = max(10, round(ref_s / dt))
    out = {}
    for side, f in monitored.items():
        sm = _smooth(f[k_arm:], n)
        if sm.size <= nref:  # no data after the reference
            out[side] = np.zeros(0)
            continue
        ref = sm[:nref]
        mu, sd = float(ref.mean()), float(ref.std()) + 1.0
        out[side] = (sm[nref:] - mu) / sd
    return out


def baseline_paths(rec: Recording, monitored: dict[str, np.ndarray], k_arm: int, dt: float,
                   omega0: float, drift: float = 0.5, ref_s: float = 0.2) -> dict[str, Any]:
    """Baseline statistics of a recording from the arming index on (see module docstring).

    The trend paths start after the ``ref_s`` reference: empty when the recording ends
    within it (the trend baseline then cannot alarm)."""
    n = max(1, round(_H / dt))
    x = _trend_streams(monitored, k_arm, dt, ref_s)
    down = [cusum_path(v, drift, "down") if v.size else v for v in x.values()]
    up = [cusum_path(v, drift, "up") if v.size else v for v in x.values()]
    slip = _smooth((rec.drive["speed_head"] - rec.drive["speed_tail"]) / omega0, n)[k_arm:]
    running = _smooth(rec.drive["speed_head"], n)[k_arm:] > 0.5 * omega0
    slip = np.where(running, slip, 0.0)
    th = _smooth(rec.drive["torque_head"], n)[k_arm:]
    tt = _smooth(rec.drive["torque_tail"], n)[k_arm:]
    return {"trend_down": np.max(down, axis=0), "trend_up": np.max(up, axis=0),
            "trend_offset": round(ref_s / dt) if ref_s / dt >= 10 else 10,
            "slip": slip, "torque_head": th, "torque_tail": tt}


def calibrate_baselines(paths: list[dict[str, Any]], dt: float, target_mtbfa_s: float,
                        drift: float = 0.5) -> dict[str, Any]:
    """Thresholds of the baselines from nominal :func:`baseline_paths`.

    A trend direction whose nominal CUSUM has too few excursions to fit its tail gets no
    threshold (``None``, the reason in ``trend_<dir>_tail["not_calibrated"]``): the trend
    baseline then does not run in that direction, and the calibration says so."""
    trend: dict[str, Any] = {}
    for key, mode in (("trend_down", "down"), ("trend_up", "up")):
        try:
            c = calibrate_threshold([p[key] for p in paths], dt, drift, mode,
                                    2 * target_mtbfa_s, min_excursions=5)
            trend[f"{key}_threshold"], trend[f"{key}_tail"] = c.threshold, c.__dict__
        except ConfigError as e:
            trend[f"{key}_threshold"] = None
            trend[f"{key}_tail"] = {"not_calibrated": str(e)}
    slip_max = max(float(np.max(p["slip"])) for p in paths)
    th = max(float(np.max(p["torque_head"])) for p in paths)
    tt = max(float(np.max(p["torque_tail"])) for p in paths)
    return {"drift": drift, **trend,
            "slip_threshold": max(0.05, 1.2 * slip_max), "slip_nominal_max": slip_max,
            "torque_head_threshold": 1.2 * th, "torque_tail_threshold": 1.2 * tt,
            "torque_nominal_max": [th, tt]}


def run_baselines(rec: Recording, monitored: dict[str, np.ndarray], k_arm: int, dt: float,
                  omega0: float, cal: dict[str, Any], monitored_point: int) -> dict[str, list]:
    """First alarm of each baseline (a list with 0 or 1 :class:`Alarm`) per baseline name.

    ``k_arm`` is the detector's first armed sample; the alarms are in ``rec``'s own time axis,
    with ``time_iso`` where it has an absolute start (:attr:`Recording.start_epoch_s`)."""
    p = baseline_paths(rec, monitored, k_arm, dt, omega0, cal["drift"])
    t = rec.time[k_arm:]
    out: dict[str, list] = {b: [] for b in BASELINES}
    off = p["trend_offset"]
    hits = []
    for key, typ in (("trend_down", "breakage"), ("trend_up", "jam")):
        thr = cal[f"{key}_threshold"]
        if thr is None:  # not calibrated (too few nominal excursions)
            continue
        k = np.flatnonzero(p[key] >= thr)
        if k.size:
            hits.append((int(k[0]), typ, float(p[key][k[0]]), thr, key))
    if hits:
        k, typ, val, thr, key = min(hits)
        sides = {}
        x = _trend_streams(monitored, k_arm, dt, 0.2)
        for s, v in x.items():
            sides[s] = abs(float(v[k]))
        side = max(sides, key=sides.get) if sides else None
        out["trend"].append(Alarm(float(t[k + off]), typ, side, monitored_point, None, None,
                                  None, None, 1.0, {"name": key, "value": val,
                                                    "threshold": thr}, detector="trend"))
    k = np.flatnonzero(p["slip"] >= cal["slip_threshold"])
    if k.size:
        out["zero_speed"].append(Alarm(float(t[k[0]]), "breakage", None, None, None, None, None,
                                       None, 1.0, {"name": "slip", "value": float(p["slip"][k[0]]),
                                                   "threshold": cal["slip_threshold"]},
                                       detector="zero_speed"))
    kh = np.flatnonzero(p["torque_head"] >= cal["torque_head_threshold"])
    kt = np.flatnonzero(p["torque_tail"] >= cal["torque_tail_threshold"])
    first = [(int(kh[0]), "torque_head")] if kh.size else []
    first += [(int(kt[0]), "torque_tail")] if kt.size else []
    if first:
        k, key = min(first)
        out["overload"].append(Alarm(float(t[k]), "jam", None, None, None, None, None, None, 1.0,
                                     {"name": key, "value": float(p[key][k]),
                                      "threshold": cal[f"{key}_threshold"]},
                                     detector="overload"))
    start = rec.start_epoch_s
    if start is not None:
        for alarms in out.values():
            for a in alarms:
                a.time_iso = iso_time(start + rec.time_offset_s + a.time)
    return out
