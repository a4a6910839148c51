"""Classification and health helpers of the detector: which test's hit starts an alarm, the
likelihood shares of the best chain side and place among the bank's hypotheses, the runs of
a sensor's missing or repeated readings, and the armed stretches of low estimated tension an
alarm may come in.

Plain functions of the statistics' outputs (lambda per hypothesis of a
:class:`~chainwatch.detection.bank.Bank`, masks, tensions); the decisions that use them are
the :class:`~chainwatch.detection.detector.Detector`'s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.detection.bank import Bank
from chainwatch.points import ring_distance, to_point

__all__ = ["JAM_TESTS", "LOW_TENSION_HOLD_S", "first_trigger", "low_tension_spans",
           "slack_before"]


#: the jam tests' names in the run loop: over the jam span, and the long one
JAM_TESTS = ("jam", "jam-long")


def first_trigger(cands: list[tuple], jam_stride: int) -> tuple | None:
    """The test hit that starts an alarm: the earliest of ``cands`` ((sample, test name, ...)),
    where a CUSUM hit (``energy``, ``channel``, ``drive``) within ``jam_stride`` - 1 samples
    after the jam test's counts as first.

    The jam test is evaluated every ``jam_stride`` samples, the CUSUMs every sample, so a
    CUSUM hit within one stride of the jam test's is the same instant, and the sharp change it
    stands for is classified on the CUSUMs' path (every hypothesis; the jam path weighs only
    the slow chain faults against the sensor ones).  A breakage next to a sensor moves both at
    the same sample: given to the jam test it was reported a jam, 0.25 s late.
    """
    if not cands:
        return None
    stride = max(1, int(jam_stride))
    return min(cands, key=lambda c: c[0] + (stride if c[1] in JAM_TESTS else 0))


def _side_share(bank: Bank, lam: np.ndarray, is_chain: np.ndarray) -> float:
    """Likelihood share of the best chain side among the chain hypotheses of the best chain
    fault type (weights exp(lambda / 2), as the alarm's confidence)."""
    lc = np.where(is_chain & np.isfinite(lam), lam, -np.inf)
    if not np.isfinite(lc).any():
        return 1.0
    h = int(np.argmax(lc))
    group = is_chain & (bank.kind == bank.kind[h]) & np.isfinite(lam)
    wts = np.where(group, np.exp(0.5 * (np.where(group, lam, lc[h]) - lc[h])), 0.0)
    return float(wts[bank.side == bank.side[h]].sum() / wts.sum())


def _place_share(bank: Bank, lam: np.ndarray, is_chain: np.ndarray, n: int,
                 radius: int, rel: float = 0.0) -> float:
    """Likelihood share of the chain hypotheses of the best one's fault type within
    ``radius`` contact points (on the ring of ``n``) of it, among all chain hypotheses of its
    side (weights exp(lambda / 2), as the alarm's confidence): low while another place *or*
    another fault type fits about as well (a breakage on one side of a sensor and a stuck
    scraper on the other send it the same first wave).  With ``rel`` > 0 the differences of
    lambda count in units of max(1, ``rel`` x the best lambda): the signatures are a model's, so
    the true hypothesis' misfit grows with the signal (``DetectorSettings.range_rel``)."""
    lc = np.where(is_chain & np.isfinite(lam), lam, -np.inf)
    if not np.isfinite(lc).any():
        return 1.0
    h = int(np.argmax(lc))
    group = is_chain & (bank.side == bank.side[h]) & np.isfinite(lam)
    unit = max(1.0, rel * float(lc[h]))
    wts = np.where(group, np.exp(0.5 * (np.where(group, lam, lc[h]) - lc[h]) / unit), 0.0)
    near = (ring_distance(bank.point, bank.point[h], n) <= radius) & (bank.kind == bank.kind[h])
    return float(wts[near].sum() / wts.sum())


def low_tension_spans(tensions: dict[str, np.ndarray], time: np.ndarray, k_arm: int,
                      level_n: float, *, merge_s: float = 0.5) -> list[dict[str, Any]]:
    """Armed stretches where an estimated tension falls below ``level_n`` (N), per side.

    ``tensions`` maps a side to its (T, n) estimated tensions (N, contact points 1..n at
    indices 0..n-1).  Samples at or after ``k_arm`` whose smallest tension over the ring is
    below the level form the stretches; stretches less than ``merge_s`` apart are one.  Each
    is ``{"side", "start_s", "end_s", "point", "min_n"}``: its first and last sample's times
    (s), the contact point (1-based) and value (N) of its smallest tension.  Empty when
    ``level_n`` <= 0.
    """
    out: list[dict[str, Any]] = []
    if not level_n > 0:
        return out
    for side, t in tensions.items():
        lo = t[k_arm:].min(axis=1)
        hit = np.flatnonzero(lo < level_n) + k_arm
        if hit.size == 0:
            continue
        gap = np.flatnonzero(np.diff(time[hit]) > merge_s)
        for a, b in zip(np.r_[0, gap + 1], np.r_[gap, hit.size - 1], strict=True):
            ks = hit[a:b + 1]
            j = ks[int(np.argmin(t[ks].min(axis=1)))]
            p = int(np.argmin(t[j]))
            out.append({"side": side, "start_s": float(time[ks[0]]),
                        "end_s": float(time[ks[-1]]), "point": to_point(p),
                        "min_n": float(t[j, p])})
    return sorted(out, key=lambda e: e["start_s"])


#: An alarm whose onset comes in a stretch of low estimated tension begun before it, or at
#: most this long (s) after such a stretch ended, carries the stretch (``extra["low_tension"]``).
LOW_TENSION_HOLD_S = 1.0


def slack_before(spans: list[dict[str, Any]], onset_s: float,
                 hold_s: float = LOW_TENSION_HOLD_S) -> dict[str, Any] | None:
    """The low-tension stretch (:func:`low_tension_spans`) an alarm with onset ``onset_s`` (s)
    comes in or at most ``hold_s`` after, begun before the onset; None if there is none.

    The estimated tension was low before the alarm's onset: the chain may have been slack,
    outside the linear model, so the alarm may be the slack's and not a fault's.  A fault's
    own fall in tension (a breakage) begins at its onset and does not count.  Of several, the
    one with the lowest tension.
    """
    hits = [e for e in spans if e["start_s"] < onset_s and e["end_s"] >= onset_s - hold_s]
    return min(hits, key=lambda e: e["min_n"]) if hits else None


def _run_lengths(mask: np.ndarray) -> np.ndarray:
    """Length of the run of True ending at each sample (0 where False)."""
    out = np.zeros(mask.size, dtype=np.int64)
    run = 0
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return out
    prev = -2
    for i in idx:
        run = run + 1 if i == prev + 1 else 1
        out[i] = run
        prev = i
    return out
