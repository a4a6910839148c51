"""Residual streams besides the observers' innovations (:mod:`.residuals`): the drive residual
stream, the drive witness, the AR whitening filters and the nuisance projection.

Plain array functions of a recording's signals, with no state and nothing fitted here: the
filters and directions they apply are fitted by :mod:`.calibration` and held by the
calibration; the detector (:mod:`.detector`), the hypothesis bank (:mod:`.bank`) and the
calibration all apply them the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.errors import ConfigError
from chainwatch.recording import DRIVE_COLUMNS, Recording

__all__ = ["DRIVE_GAP", "DRIVE_RECENT", "DRIVE_REF", "SIDE_WINDOW", "ar_whiten", "drive_columns",
           "drive_shift", "drive_stream", "jam_test_bank", "nuisance_projection"]


#: Window (samples) of the per-side excess innovation energy whose nominal sd the calibration
#: measures (:meth:`~chainwatch.detection.detector.Detector.side_excess_z`).
SIDE_WINDOW = 20
#: Drive witness (see :func:`drive_shift`): samples averaged now, reference samples before the
#: onset, and the gap between the reference and the onset.
DRIVE_RECENT = 10
DRIVE_REF = 200
DRIVE_GAP = 5


def drive_columns(rec: Recording) -> np.ndarray:
    """(T, 4) recorded drive signals (torques and speeds of head and tail) as the detector
    takes them: with the recording's speed set point (``speed_setpoint``) the two speeds are
    taken relative to it (measured minus set point, rad/s), so that a commanded speed change
    is not a change of the drive residuals (:func:`drive_stream` removes a constant level, so
    at a constant set point nothing changes).  Without it the speeds as measured: a speed
    change then moves the speed residuals like a fault (paper_lab: a false alarm 0.2 s into a
    2 s change to 70 % of the speed)."""
    cols = np.column_stack([np.asarray(rec.drive[c], dtype=float) for c in DRIVE_COLUMNS])
    sp = getattr(rec, "speed_setpoint", None)
    if sp is not None:
        cols[:, 2] -= sp
        cols[:, 3] -= sp
    return cols


def drive_shift(drive: np.ndarray, k0: np.ndarray | int, k1: np.ndarray | int) -> np.ndarray:
    """Shift of each drive signal: mean of the DRIVE_RECENT samples ending at k1 minus the mean
    of the DRIVE_REF samples ending DRIVE_GAP before k0 (arrays of k0, k1 broadcast)."""
    c = np.vstack([np.zeros((1, drive.shape[1])), np.cumsum(drive, axis=0)])
    k0 = np.atleast_1d(np.asarray(k0, dtype=np.int64))
    k1 = np.atleast_1d(np.asarray(k1, dtype=np.int64))
    r1 = np.clip(k0 - DRIVE_GAP, 1, drive.shape[0])
    r0 = np.clip(r1 - DRIVE_REF, 0, None)
    a1 = np.clip(k1 + 1, 1, drive.shape[0])
    a0 = np.clip(a1 - DRIVE_RECENT, 0, None)
    now = (c[a1] - c[a0]) / (a1 - a0)[:, None]
    ref = (c[r1] - c[r0]) / np.maximum(r1 - r0, 1)[:, None]
    return now - ref


def drive_stream(drive: np.ndarray) -> np.ndarray:
    """Drive residual stream (T, 4): each drive signal minus its mean over the DRIVE_REF
    samples ending DRIVE_GAP samples before (fewer at the start of a recording; 0 at sample 0).

    Physical units (N m, rad/s).  A linear operator of the signals, so a fault's contribution
    to it is the same operator applied to the fault's change of the drive signals (the bank
    measures that on its training prototype, :func:`chainwatch.detection.training.build_bank`);
    :meth:`~chainwatch.detection.detector.Detector.drive_residuals` divides it by its nominal
    standard deviation.  A missing (non-finite) sample has residual 0 (no evidence) and is held
    at the signal's last finite value inside the later references.
    """
    d = np.array(drive, dtype=float)
    bad = ~np.isfinite(d)
    if bad.any():
        for j in np.flatnonzero(bad.any(axis=0)):
            ok = np.flatnonzero(~bad[:, j])
            if ok.size == 0:
                d[:, j] = 0.0
                continue
            # index of the last finite sample at or before each sample (the first one before it)
            last = np.maximum.accumulate(np.where(bad[:, j], -1, np.arange(d.shape[0])))
            d[:, j] = d[np.where(last < 0, ok[0], last), j]
    c = np.vstack([np.zeros((1, d.shape[1])), np.cumsum(d, axis=0)])
    k = np.arange(d.shape[0])
    r1 = np.clip(k - DRIVE_GAP + 1, 0, None)
    r0 = np.clip(r1 - DRIVE_REF, 0, None)
    cnt = (r1 - r0)[:, None]
    ref = np.divide(c[r1] - c[r0], cnt, out=d.copy(), where=cnt > 0)
    out = d - ref
    out[bad] = 0.0
    return out


def nuisance_projection(bases: dict[str, Any], channels: list[tuple[str, int]]) -> np.ndarray:
    """(C, C) projection I - U U^T, block-diagonal over the chain sides, of the nuisance
    directions ``bases`` ({side: (q, r)} from
    :func:`~chainwatch.detection.calibration.fit_innov_nuisance`) for the detector's
    ``channels``."""
    c = len(channels)
    proj = np.eye(c)
    for side, basis in bases.items():
        cols = [i for i, (s, _) in enumerate(channels) if s == side]
        u = np.asarray(basis, dtype=float)
        if u.ndim != 2 or u.shape[0] != len(cols):
            raise ConfigError(f"calibration norm.innov_nuisance: {side} basis of shape "
                              f"{u.shape}, the detector has {len(cols)} {side} channels")
        proj[np.ix_(cols, cols)] -= u @ u.T
    return proj


def jam_test_bank(bank: Any, norm: dict[str, Any]) -> Any:
    """``bank`` as the jam test of a calibration with ``norm`` sees it: its tension signatures
    with the test's own nuisance directions (``norm["jam_nuisance"]``) projected out, or
    ``bank`` itself where there are none (as
    :attr:`~chainwatch.detection.detector.Detector.jam_bank` for a detector)."""
    if not norm.get("jam_nuisance"):
        return bank
    return bank.projected(nuisance_projection(norm["jam_nuisance"], bank.channels))


def ar_whiten(x: np.ndarray, ar: Any, axis: int = 0) -> np.ndarray:
    """Streams ``x`` (time along ``axis``, the D channels last: drive residuals, innovations,
    or signatures of either) through the whitening filters e_k = x_k - sum_i a_i x_(k-i)
    (``ar`` (D, p) from :func:`~chainwatch.detection.calibration.fit_channel_ar`), from a zero
    history.  Linear and causal: a fault's signature (zero before its onset) goes through the
    same filter exactly."""
    from scipy.signal import lfilter  # scipy.signal takes ~1 s to import: only when used

    ar = np.asarray(ar, dtype=float)
    out = np.empty_like(np.asarray(x, dtype=float))
    for j in range(ar.shape[0]):
        sl = (Ellipsis, j)
        out[sl] = lfilter(np.r_[1.0, -ar[j]], [1.0], x[sl], axis=axis if axis >= 0 else axis + 1)
    return out
