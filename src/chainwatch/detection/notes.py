"""Lines for the user on a calibration and a detection result: when the detector arms, the
split check of the tails, the false-alarm support, unfitted tails and stretches of low
tension.  Plain text, printed by the service (:mod:`.service`) and the CLI."""

from __future__ import annotations

import math
from typing import Any

from chainwatch.detection.calibration import SPLIT_CHECK_ALPHA, SUPPORTED_EXTRAPOLATION

__all__ = ["arming_line", "calibration_low_tension_lines", "low_tension_lines",
           "mtbfa_support_lines", "split_check_lines", "unfitted_tail_lines"]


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
    (:func:`chainwatch.detection.classify.low_tension_spans`): the first ``show`` of them and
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
