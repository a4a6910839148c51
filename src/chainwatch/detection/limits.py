"""Physical limits of a sensor layout, read off its hypothesis bank.

For every chain fault type, severity and span after the onset: the share of positions where an
ideal matched filter over all hypotheses of the type sees the fault at the target false-alarm
rate (:func:`~chainwatch.detection.bank.detectability`), and about the least share of alarms an
ideal detector would place more than 3 points off
(:func:`~chainwatch.detection.bank.location_resolvability`) or on the wrong chain side
(:func:`~chainwatch.detection.bank.side_resolvability`).  All assume white innovations and
a bank that is the plant's: the model error, and nominal running that leaves the innovations
coloured (field_300m), make the real limits tighter.  Printed by ``chainwatch limits`` and in
every campaign summary.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.detection.bank import (
    CHAIN_TYPES,
    Bank,
    detectability,
    location_resolvability,
    severity_key,
    side_resolvability,
)
from chainwatch.detection.streams import jam_test_bank, nuisance_projection

__all__ = ["LIMIT_SPANS", "calibrated_limits", "limits_markdown", "physical_limits"]

#: Spans (s) after the onset at which the limits are stated: a breakage's 20 ms target, the
#: 20-30 ms a stuck scraper's alarm is classified on (paper_lab: fitted onset + the CUSUM's
#: 10-25 ms) and the bank's 60 ms window.  Spans longer than the bank's window are left out.
LIMIT_SPANS = {"breakage": (0.010, 0.020), "stuck": (0.020, 0.030, 0.060), "jam": (0.060,)}


def physical_limits(bank: Bank, n: int, *, drive_sd: np.ndarray | None = None,
                    drive_ar: Any = None, stuck_n: tuple[float, ...] = (20e3, 50e3),
                    jam_factor: tuple[float, ...] = (1.1, 1.5, 2.0),
                    kinds: tuple[str, ...] = CHAIN_TYPES,
                    target_mtbfa_s: float = 86400.0) -> dict[str, Any]:
    """Detectability and location resolvability of the chain faults ``kinds`` of ``bank``.

    Parameters
    ----------
    bank : the layout's hypothesis bank (tension signatures; with ``drive_sd``, the nominal
        sd of the drive residuals, the drive signatures are appended at that scale, through
        the drive residuals' whitening filters ``drive_ar`` when given, as the detector
        takes them).
    n : contact points of the conveyor.
    stuck_n : stuck scrapers' holding forces (N); jam_factor : jam stiffness factors.
    kinds : chain fault types to state (those the bank has).
    target_mtbfa_s : the false-alarm target the ideal matched filter is held to (s).

    Returns
    -------
    dict
        ``target_mtbfa_s`` and ``rows``: per (kind, severity, span) ``kind``, ``severity``
        (:func:`~chainwatch.detection.bank.severity_key`), ``span_s``, ``detectable_share``,
        ``lambda_star``, ``location_error_bound``, ``location_d_median``, ``side_error_bound``
        (None when the bank's hypotheses are of one chain side).
    """
    if drive_sd is not None and bank.drive_signatures is not None:
        bank = bank.with_drive(np.asarray(drive_sd), ar=drive_ar)
    sev = {"breakage": (1.0,), "stuck": tuple(float(f) for f in stuck_n),
           "jam": tuple(float(f) for f in jam_factor)}
    rows = []
    for kind in CHAIN_TYPES:
        if kind not in kinds or not np.any(bank.kind == kind):
            continue
        two_sides = np.unique(bank.side[bank.kind == kind]).size > 1
        for span in LIMIT_SPANS[kind]:
            if round(span / bank.dt) > bank.window:  # location: within the window only
                continue
            det = detectability(bank, kind, sev[kind], target_mtbfa_s=target_mtbfa_s,
                                span_s=span)
            for v in sev[kind]:
                key = severity_key(kind, v)
                loc = location_resolvability(bank, kind, v, n=n, span_s=span)
                side = (side_resolvability(bank, kind, v, span_s=span)["p_wrong_mean"]
                        if two_sides else None)
                rows.append({"kind": kind, "severity": key, "span_s": span,
                             "detectable_share": det[key]["share"],
                             "lambda_star": det["lambda_star"],
                             "location_error_bound": loc["p_wrong_mean"],
                             "location_d_median": loc["d_median"],
                             "side_error_bound": side})
    return {"target_mtbfa_s": float(target_mtbfa_s), "rows": rows}


def calibrated_limits(bank: Bank, n: int, norm: dict[str, Any], **kw: Any) -> dict[str, Any]:
    """:func:`physical_limits` of a calibrated layout, its bank as the detector tests it: the
    tension signatures through the calibration's innovation whitening filters
    (``norm["innov_ar"]``, if any) after the nuisance projection (``norm["innov_nuisance"]``,
    if any), the drive signatures at their nominal sd (``norm["drive_stream_sd"]``) through
    their filters (``norm["drive_ar"]``, if any).  The jam rows are of the bank as the jam
    test sees it: with its own nuisance directions (``norm["jam_nuisance"]``, if any)
    projected out as well."""
    if norm.get("innov_nuisance"):
        bank = bank.projected(nuisance_projection(norm["innov_nuisance"], bank.channels))
    if norm.get("innov_ar"):
        bank = bank.time_whitened(norm["innov_ar"], norm["innov_ar_sd"])
    drive = {"drive_sd": norm.get("drive_stream_sd"), "drive_ar": norm.get("drive_ar")}
    if not norm.get("jam_nuisance"):
        return physical_limits(bank, n, **drive, **kw)
    kinds = kw.pop("kinds", CHAIN_TYPES)
    out = physical_limits(bank, n, **drive, kinds=tuple(k for k in kinds if k != "jam"), **kw)
    if "jam" in kinds:
        out["rows"] += physical_limits(jam_test_bank(bank, norm), n, **drive, kinds=("jam",),
                                       **kw)["rows"]
    return out


def limits_markdown(limits: dict[str, Any], label: str) -> list[str]:
    """Lines of a markdown paragraph and table of :func:`physical_limits` (``label`` names the
    layout or setup)."""
    if not limits.get("rows"):
        return []
    lines = [f"Physical limits ({label}, from the bank's signatures against white innovations, "
             "tension and drive channels; the model error comes on top, and where nominal "
             "running leaves the innovations coloured, as on field_300m, the real limits are "
             "tighter): *detectable* is the share of positions an ideal matched filter over all "
             "hypotheses of the type sees within the span at the target false-alarm rate; "
             "*location error bound* the mean over positions and scraper phases of the "
             "probability that the nearest rival hypothesis more than 3 points away fits better "
             "than the truth (Phi(-sqrt(D) / 2), onset known): about the least share of alarms "
             "placed more than 3 points off; *side error bound* the same with every hypothesis "
             "of the other chain side as the rivals: about the least share given the wrong "
             "side.", "",
             "| fault | severity | span (ms) | detectable | location error bound "
             "| side error bound |",
             "|---|---|---|---|---|---|"]
    for r in limits["rows"]:
        lines.append(f"| {r['kind']} | {r['severity']} | {r['span_s'] * 1e3:.0f} | "
                     f"{r['detectable_share'] * 100:.0f} % | "
                     f"{r['location_error_bound'] * 100:.0f} % | "
                     + ("-" if r.get("side_error_bound") is None
                        else f"{r['side_error_bound'] * 100:.0f} %") + " |")
    return lines
