"""Hypothesis bank: the innovation signature of every fault hypothesis, and its windowed GLR.

A hypothesis h is (type, side, point): a chain fault (``breakage``, ``stuck``, ``jam``) on one
chain at one contact point, or a ``sensor`` fault (bias step or drift ramp) on one channel.  Its
signature s_h(k), k = 0..W-1, is the response of *both* observers' whitened innovations (2q
channels for q sensors per side) to that fault starting at k = 0, and (``drive_signatures``) the
response of the four drive residual channels
(:func:`chainwatch.detection.streams.drive_stream`: torques and speeds of head and tail
minus their recent mean, physical units; zero for sensor faults, which cannot move the drives).
The detector scales the drive part by the calibration's nominal sd and fits both together
(:meth:`Bank.with_drive`): with few tension sensors a chain fault far from all of them is seen
by the drives first.

Here chain-fault signatures are measured on the virtual prototype, not derived from the linear
single-chain model: a twin-chain plant is coupled by stiff scrapers, which moves a breakage's
load onto the other chain within metres, and the linear model gets that wrong.  A single
chain's signatures come from its model instead (:mod:`chainwatch.detection.model_bank`).  Each
signature is the difference of the innovations of a faulty and a fault-free run with the same
noise seed; the observer is linear, so the noise cancels exactly and what is left is the fault's
response (including the plant's nonlinearity at that operating point).  The prototype used for
the bank may be given the observer's own model error (a "digital twin" no better than the
observer), see :func:`~chainwatch.detection.training.build_bank`.  Sensor signatures are
exact: the observer's response to a unit bias step / unit drift ramp in one channel, computed
with the linear observer alone.

Windowed GLR with unknown magnitude (Willsky-Jones): for whitened innovations w(k) and a window
starting at tau,

    lambda_h(tau) = (sum_k s_h(k) . w(tau + k))^2 / sum_k |s_h(k)|^2,   m_h = num / den,

and the most likely hypothesis maximises lambda (chain faults are fitted with m >= 0: a
breakage cannot un-break; sensor faults with either sign).  The fitted magnitude m gives the
severity (template level x m).  Hypotheses whose signature energy over the window is below
``min_energy`` are *undetectable* in that window (their response hides in the noise) and are
listed, not fitted.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.detection.streams import (
    ar_whiten,
)
from chainwatch.errors import ConfigError
from chainwatch.fileio import atomic_path, strict_json
from chainwatch.points import ring_distance, ring_offset

__all__ = ["Bank", "GlrCorrelation", "GlrFit", "detectability",
           "glr_fit", "glr_fit_long", "jam_detectability", "load_bank", "location_resolvability",
           "matched_filter", "severity_key", "side_resolvability", "signature_tail",
           "window_glr"]

BANK_VERSION = 3
#: Template severities of the measured chain-fault signatures.
TEMPLATE_JAM_FACTOR = 1.5
TEMPLATE_STUCK_N = 50e3
TEMPLATE_STUCK_RISE_S = 0.1
TEMPLATE_BIAS_N = 5e3
TEMPLATE_DRIFT_N_S = 50e3
CHAIN_TYPES = ("breakage", "stuck", "jam")


@dataclass
class Bank:
    """Signatures of every hypothesis (see the module docstring).

    Attributes
    ----------
    kind : (H,) str array: ``breakage``, ``stuck``, ``jam``, ``sensor-bias``, ``sensor-drift``.
    side : (H,) str array.
    point : (H,) int array, 1-based contact point (sensor point for sensor hypotheses).
    channel : (H,) int array, channel index in the stacked [left; right] layout (-1 for chain).
    signatures : (H, W, C) whitened signatures per unit magnitude.
    scale : (H,) physical value of magnitude 1 (tension at the point for breakage (N), template
        force (N) for stuck, template (1 - 1/factor) for jam, template bias (N) or drift rate (N/s)
        for sensors).
    dt : sample interval (s).
    meta : JSON-ready description (conveyor, sensors, model error, training configuration,
        version).
    phase : (H,) int array, index of the training onset (scraper phase) a chain signature was
        measured at (-1 for sensor hypotheses).
    drive_signatures : (H, W, 4) drive residual signatures per unit magnitude (N m, rad/s), or
        ``None`` (then the bank fits the tension channels only).
    magnitude_range : (H, 2) smallest and largest magnitude a chain hypothesis is fitted with
        (0, inf: none), or ``None`` (no bounds): where the fault's magnitude is known (the
        model bank's breakage releases about the model's tension there) or its signature holds
        only up to some severity (the model's stuck flight: while the chain behind it stays
        taut; :mod:`chainwatch.detection.model_bank`), a fit outside is fitted at the bound.
    """

    kind: np.ndarray
    side: np.ndarray
    point: np.ndarray
    channel: np.ndarray
    signatures: np.ndarray
    scale: np.ndarray
    dt: float
    meta: dict[str, Any]
    phase: np.ndarray | None = None
    drive_signatures: np.ndarray | None = None
    magnitude_range: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.phase is None:
            self.phase = np.full(self.kind.size, -1, dtype=np.int64)
        self._cum_energy: np.ndarray | None = None

    def with_drive(self, drive_sd: np.ndarray, ar: Any = None) -> Bank:
        """The bank whose signatures are the tension channels followed by the drive residual
        channels over ``drive_sd`` (4,), the nominal sd of the drive residuals: the layout of
        the detector's combined residuals [whitened innovations | drive residuals].  With
        ``ar`` (4, p), the drive residuals' whitening filters
        (:func:`~chainwatch.detection.streams.ar_whiten`), the drive signatures go
        through them first (exact: a signature is zero before its onset)."""
        if self.drive_signatures is None:
            raise ConfigError("bank: has no drive signatures (rebuild it)")
        sd = np.asarray(drive_sd, dtype=float)
        if sd.shape != (self.drive_signatures.shape[2],) or not np.all(sd > 0):
            raise ConfigError(f"bank.with_drive: drive_sd must be {self.drive_signatures.shape[2]}"
                              f" positive values (got {sd.tolist()})")
        ds = self.drive_signatures
        if ar is not None and len(ar):
            ds = ar_whiten(ds, ar, axis=1)
        sig = np.concatenate([self.signatures, ds / sd], axis=2)
        return Bank(self.kind, self.side, self.point, self.channel, sig, self.scale, self.dt,
                    {**self.meta, "drive_sd": sd.tolist()}, self.phase,
                    magnitude_range=self.magnitude_range)

    def projected(self, proj: Any) -> Bank:
        """The bank with every signature's tension channels through the nuisance projection
        ``proj`` (C, C), symmetric, block-diagonal over the chain sides
        (:attr:`chainwatch.detection.detector.Detector.innov_proj`); the drive signatures as
        they are."""
        p = np.asarray(proj, dtype=float)
        return Bank(self.kind, self.side, self.point, self.channel, self.signatures @ p,
                    self.scale, self.dt,
                    {**self.meta,
                     "innov_nuisance_removed": round(float(p.shape[0] - np.trace(p)))},
                    self.phase, self.drive_signatures, self.magnitude_range)

    def time_whitened(self, ar: Any, sd: Any) -> Bank:
        """The bank with every signature's tension channels through the innovations'
        time-whitening filters ``ar`` (C, p) over their sd ``sd`` (C,)
        (:attr:`chainwatch.detection.detector.Detector.innov_ar`; exact: a signature is zero
        before its onset); the drive signatures as they are."""
        sig = ar_whiten(self.signatures, ar, axis=1) / np.asarray(sd, dtype=float)
        return Bank(self.kind, self.side, self.point, self.channel, sig, self.scale, self.dt,
                    {**self.meta, "innov_ar_order": int(np.asarray(ar).shape[1])}, self.phase,
                    self.drive_signatures, self.magnitude_range)

    @property
    def cum_energy(self) -> np.ndarray:
        """(H, W) cumulative signature energy sum_{j<=k} |s_h(j)|^2."""
        if self._cum_energy is None:
            self._cum_energy = np.cumsum(np.einsum("hkc,hkc->hk", self.signatures,
                                                   self.signatures), axis=1)
        return self._cum_energy

    @property
    def channels(self) -> list[tuple[str, int]]:
        """(side, point) of the signatures' tension channels, left then right, as the
        detector orders them (from ``meta["sensors"]``)."""
        sides = self.meta.get("sensors") or {}
        return [(s, int(p)) for s in ("left", "right") for p in sides.get(s, [])]

    @property
    def window(self) -> int:
        return int(self.signatures.shape[1])

    def save(self, path: str | Path) -> Path:
        """Write the bank to ``path`` (a compressed ``.npz``; its meta as strict JSON), beside
        the target and renamed into place when complete (:mod:`chainwatch.fileio`): an
        interrupted or failed write leaves the old file as it was.  Returns the path."""
        path = Path(path)
        with atomic_path(path) as tmp:
            self.write_npz(tmp)
        return path

    def write_npz(self, path: str | Path) -> None:
        """Write the bank's arrays to ``path`` as it is (not atomic: :meth:`save` and
        :meth:`chainwatch.detection.calibration.Calibration.save_with_bank` write to a
        temporary file with it)."""
        with open(path, "wb") as f:  # a file object: numpy would add .npz to a name
            np.savez_compressed(f, kind=self.kind, side=self.side, point=self.point,
                                channel=self.channel, signatures=self.signatures,
                                scale=self.scale, dt=self.dt, meta=strict_json(self.meta),
                                phase=self.phase,
                                drive_signatures=(self.drive_signatures
                                                  if self.drive_signatures is not None
                                                  else np.zeros((0, 0, 0))),
                                magnitude_range=(self.magnitude_range
                                                 if self.magnitude_range is not None
                                                 else np.zeros((0, 2))))


#: The arrays of a bank file.
_BANK_ARRAYS = ("kind", "side", "point", "channel", "signatures", "scale", "dt", "meta", "phase",
                "drive_signatures")


def load_bank(path: str | Path) -> Bank:
    """Read a bank written by :meth:`Bank.save`.

    Raises
    ------
    ConfigError
        If the file is missing, is not a bank (garbage, truncated, an array missing or of the
        wrong shape), or was written by another bank version (rebuild it with ``calibrate``);
        the message names the file.
    """
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"bank '{path}': no such file (recalibrate to rebuild the bank)")
    bad = f"bank '{path}': not a readable chainwatch bank file"
    try:
        f = np.load(path, allow_pickle=False)
        if not isinstance(f, np.lib.npyio.NpzFile):
            raise ValueError("a single array, not a bank archive")
        with f:
            missing = [k for k in _BANK_ARRAYS if k not in f.files]
            if missing:
                raise ValueError(f"array '{missing[0]}' is missing")
            arrays = {k: f[k] for k in _BANK_ARRAYS}
            arrays["magnitude_range"] = (f["magnitude_range"] if "magnitude_range" in f.files
                                         else np.zeros((0, 2)))
        meta = json.loads(str(arrays["meta"]))
        if not isinstance(meta, dict):
            raise ValueError("its meta is not a JSON object")
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, ValueError, TypeError) as exc:
        raise ConfigError(f"{bad} ({type(exc).__name__}: {exc}); recalibrate to rebuild the "
                          "bank, or restore it") from None
    if meta.get("version") != BANK_VERSION:
        raise ConfigError(f"bank '{path}': version {meta.get('version')}, this chainwatch "
                          f"reads version {BANK_VERSION} (recalibrate to rebuild the bank)")
    ds = arrays["drive_signatures"]
    try:
        sig = np.asarray(arrays["signatures"], dtype=float)
        h = sig.shape[0] if sig.ndim == 3 else -1
        for k in ("kind", "side", "point", "channel", "scale", "phase"):
            if arrays[k].shape != (h,):
                raise ValueError(f"array '{k}' has shape {arrays[k].shape}, the signatures "
                                 f"{sig.shape}")
        mx = np.asarray(arrays["magnitude_range"], dtype=float)
        if mx.size and mx.shape != (h, 2):
            raise ValueError(f"array 'magnitude_range' has shape {mx.shape}, the signatures "
                             f"{sig.shape}")
        if ds.size and ds.shape[:2] != sig.shape[:2]:
            raise ValueError(f"array 'drive_signatures' has shape {ds.shape}, the signatures "
                             f"{sig.shape}")
        dt = float(arrays["dt"])
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt {dt} is not a sample period > 0 (s)")
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{bad} ({exc}); recalibrate to rebuild the bank, or restore it") \
            from None
    return Bank(arrays["kind"].astype(str), arrays["side"].astype(str), arrays["point"],
                arrays["channel"], sig, arrays["scale"], dt, meta, arrays["phase"],
                ds if ds.size else None, mx if mx.size else None)




















def sensor_hypotheses(detector: Any, window: int) -> tuple[list, ...]:
    """The sensor-fault hypotheses of a bank: a bias step and a drift ramp on every channel,
    the observers' exact linear responses (``detector.sensor_signature``).

    Returns
    -------
    (signatures (W, C) each, drive differences (W, 4) zeros, kinds, sides, points, channels,
    phases (-1), scales): one list per bank column, in the bank's order.
    """
    cols: tuple[list, ...] = ([], [], [], [], [], [], [], [])
    for kind, level in (("sensor-bias", TEMPLATE_BIAS_N), ("sensor-drift", TEMPLATE_DRIFT_N_S)):
        for c, (side, p) in enumerate(detector.channels):
            row = (level * detector.sensor_signature(c, window, ramp=kind == "sensor-drift"),
                   np.zeros((window, 4)), kind, side, p, c, -1, level)
            for col, x in zip(cols, row, strict=True):
                col.append(x)
    return cols




@dataclass
class GlrFit:
    """Result of :func:`glr_fit` over a set of candidate window starts.

    Attributes
    ----------
    lam : (H,) best GLR statistic per hypothesis (over the window starts).
    magnitude : (H,) fitted magnitude at that start.
    start : (H,) best window start (sample index).
    energy : (H,) signature energy sum |s|^2 over the window used.
    detectable : (H,) energy >= min_energy.
    length : window length used (samples).
    """

    lam: np.ndarray
    magnitude: np.ndarray
    start: np.ndarray
    energy: np.ndarray
    detectable: np.ndarray
    length: int


class GlrCorrelation:
    """Correlations G[h, k, t] = s_h(k) . w(t0 + t) of every signature sample with every
    innovation sample in [t0, t1): computed once (one matrix product), then windows of any
    start in that span are sums along diagonals of G (see :func:`glr_fit`)."""

    def __init__(self, bank: Bank, w: np.ndarray, t0: int, t1: int) -> None:
        self.t0, self.t1 = int(t0), int(t1)
        h, win, c = bank.signatures.shape
        seg = np.nan_to_num(w[self.t0:self.t1])
        self.g = (bank.signatures.reshape(h * win, c) @ seg.T).reshape(h, win, -1)

    def covers(self, t0: int, t1: int) -> bool:
        return self.t0 <= t0 and t1 <= self.t1


def _keep_best(num: np.ndarray, den: np.ndarray, chain: np.ndarray, tau: int,
               best: np.ndarray, mag: np.ndarray, st: np.ndarray, en: np.ndarray,
               bounds: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One window start's GLR, lambda = num^2 / den with magnitude m = num / den (m >= 0 for
    ``chain`` hypotheses), kept per hypothesis where it beats the best so far.  With
    ``bounds`` (H, 2) a magnitude outside them is fitted at the nearer bound: lambda =
    2 m num - m^2 den, the likelihood ratio at that magnitude."""
    m = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    lam = np.where(den > 0, num * m, 0.0)
    if bounds is not None:
        out = (m < bounds[:, 0]) | (m > bounds[:, 1])
        m = np.clip(m, bounds[:, 0], bounds[:, 1])
        lam = np.where(out & (den > 0), 2.0 * m * num - m * m * den, lam)
    lam = np.where(chain & (m < 0), 0.0, lam)
    better = lam > best
    return (np.where(better, lam, best), np.where(better, m, mag), np.where(better, tau, st),
            np.where(better, den, en))


def glr_fit(bank: Bank, w: np.ndarray, starts: np.ndarray, end: int, *,
            min_energy: float = 9.0, corr: GlrCorrelation | None = None) -> GlrFit:
    """Windowed GLR of every hypothesis of ``bank`` on whitened innovations ``w`` (T, C).

    Windows run from each candidate start tau in ``starts`` to ``end`` (exclusive), at most
    ``bank.window`` samples.  Chain hypotheses are fitted with magnitude >= 0.  ``corr`` (a
    :class:`GlrCorrelation` of the same ``w`` covering min(starts)..end) saves recomputing
    the correlations when the same span is fitted repeatedly.
    """
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size == 0:
        raise ConfigError("glr: no candidate window start")
    t_lo, t_hi = int(starts.min()), int(end)
    if corr is None or not corr.covers(t_lo, t_hi):
        corr = GlrCorrelation(bank, w, t_lo, max(t_hi, t_lo + 1))
    h_count = bank.kind.size
    best = np.full(h_count, -np.inf)
    mag = np.zeros(h_count)
    st = np.zeros(h_count, dtype=np.int64)
    en = np.zeros(h_count)
    chain = np.isin(bank.kind, CHAIN_TYPES)
    cum = bank.cum_energy
    length = 0
    for tau in starts:
        length = int(min(end - tau, bank.window))
        if length <= 0:
            continue
        k = np.arange(length)
        num = corr.g[:, k, tau - corr.t0 + k].sum(axis=1)
        den = cum[:, length - 1]
        best, mag, st, en = _keep_best(num, den, chain, tau, best, mag, st, en,
                                       bank.magnitude_range)
    return GlrFit(best, mag, st, en, en >= min_energy, length)


#: Samples at the end of a signature that give its tail level (and, for a drift, its slope).
TAIL_SAMPLES = 5


def signature_tail(bank: Bank, hyps: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """How the signatures of ``hyps`` go on past the bank's window: (level (h, C), slope
    (h, C), k_ref) with s_h(k) ~ level + slope (k - k_ref) for k >= W.

    A lasting fault's whitened innovations settle to a lasting pattern within the window: a
    sensor bias to a constant one (the observers do not absorb a step at one sensor), a jam to
    the constant redistribution of tension between the chains near it (on paper_lab's q = 15
    banks the last ten samples change by a median 7 %), a drift to a ramp.  The level is the
    mean of the last ``TAIL_SAMPLES`` samples, centred on k_ref = W - (TAIL_SAMPLES + 1) / 2;
    the slope (drift hypotheses only, zero for the rest) is the change of that mean from the
    ``TAIL_SAMPLES`` before, per sample.
    """
    hyps = np.asarray(hyps, dtype=np.int64)
    s = bank.signatures[hyps]
    win, n = s.shape[1], TAIL_SAMPLES
    if win < 2 * n:
        raise ConfigError(f"bank: window {win} too short for a signature tail (needs >= {2 * n})")
    level = s[:, win - n:].mean(axis=1)
    before = s[:, win - 2 * n:win - n].mean(axis=1)
    ramp = np.char.endswith(bank.kind[hyps].astype(str), "drift")[:, None]
    slope = np.where(ramp, (level - before) / n, 0.0)
    return level, slope, win - (n + 1) // 2


def _tail_energy(level: np.ndarray, slope: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(h,) sum over the tail samples of |level + slope j|^2 (``j`` = k - k_ref for the tail's
    k, see :func:`signature_tail`), in closed form."""
    return (j.size * np.einsum("hc,hc->h", level, level)
            + 2.0 * j.sum() * np.einsum("hc,hc->h", level, slope)
            + (j * j).sum() * np.einsum("hc,hc->h", slope, slope))


def glr_fit_long(bank: Bank, w: np.ndarray, hyps: np.ndarray, starts: np.ndarray, end: int,
                 *, channels: np.ndarray | None = None, signed: bool = False) -> GlrFit:
    """Windowed GLR of the hypotheses ``hyps`` over spans longer than the bank's window.

    Like :func:`glr_fit` (each span from a start tau in ``starts`` to ``end``, exclusive;
    chain hypotheses with magnitude >= 0), but a span may run past the window W: the
    signature goes on as its tail (:func:`signature_tail`), so a weak lasting change is
    judged on all the data it has left, not on W samples.  ``channels`` restricts the fit to
    those columns of ``w`` and of the signatures (the evidence one chain side gives alone);
    ``signed`` fits chain hypotheses with either sign too (for a null distribution).
    Returns a :class:`GlrFit` over all H hypotheses of the bank, -inf for those not in
    ``hyps``; ``length`` is the longest span.
    """
    hyps = np.asarray(hyps, dtype=np.int64)
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size == 0 or hyps.size == 0:
        raise ConfigError("glr: no hypothesis or window start")
    h_all, win, _ = bank.signatures.shape
    cols = (np.arange(w.shape[1]) if channels is None
            else np.asarray(channels, dtype=np.int64))
    s = bank.signatures[hyps][:, :, cols]
    level, slope, k_ref = signature_tail(bank, hyps)
    level, slope = level[:, cols], slope[:, cols]
    x = np.nan_to_num(w[:, cols])
    t_lo = int(starts.min())
    if t_lo < 0 or end > x.shape[0] or end <= t_lo:
        raise ConfigError(f"glr: span {t_lo}..{end} outside the innovations (0..{x.shape[0]})")
    seg = x[t_lo:end]
    c0 = np.vstack([np.zeros((1, seg.shape[1])), np.cumsum(seg, axis=0)])
    tt = np.arange(t_lo, end, dtype=float)[:, None]
    c1 = np.vstack([np.zeros((1, seg.shape[1])), np.cumsum(tt * seg, axis=0)])
    cum = np.cumsum(np.einsum("hkc,hkc->hk", s, s), axis=1)
    chain = np.isin(bank.kind[hyps], CHAIN_TYPES) & (not signed)
    best = np.full(hyps.size, -np.inf)
    mag = np.zeros(hyps.size)
    st = np.zeros(hyps.size, dtype=np.int64)
    en = np.zeros(hyps.size)
    longest = 0
    for tau in starts:
        length = int(end - tau)
        if length <= 0:
            continue
        longest = max(longest, length)
        head = min(length, win)
        num = np.einsum("hkc,kc->h", s[:, :head], seg[tau - t_lo:tau - t_lo + head])
        den = cum[:, head - 1].copy()
        n_tail = length - head
        if n_tail > 0:
            a0, a1 = tau - t_lo + win, end - t_lo  # tail samples k = W..length-1
            sum0 = c0[a1] - c0[a0]
            # sum of (k - k_ref) w(tau + k) = sum of (t - tau - k_ref) w(t)
            sum1 = c1[a1] - c1[a0] - (tau + k_ref) * sum0
            num = num + level @ sum0 + slope @ sum1
            den = den + _tail_energy(level, slope, np.arange(win, length, dtype=float) - k_ref)
        best, mag, st, en = _keep_best(num, den, chain, tau, best, mag, st, en,
                                       None if bank.magnitude_range is None or signed
                                       else bank.magnitude_range[hyps])
    out_lam = np.full(h_all, -np.inf)
    out_mag, out_st, out_en = np.zeros(h_all), np.zeros(h_all, dtype=np.int64), np.zeros(h_all)
    out_lam[hyps], out_mag[hyps], out_st[hyps], out_en[hyps] = best, mag, st, en
    return GlrFit(out_lam, out_mag, out_st, out_en, np.isfinite(out_lam), longest)


#: Samples per block of a travelling jam's template (its level is taken constant over a block).
TRAVEL_BLOCK = 10
#: Template elements (hypotheses x anchors x blocks x channels) a travelling-jam fit holds at
#: once: the hypotheses are taken in chunks of at most this size.
TRAVEL_CHUNK = 2_000_000


def jam_path_nodes(bank: Bank, rel: np.ndarray, travel: tuple[float, float], n: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Where a jam goes as the chain moves: per jam hypothesis h of ``bank`` and per lag
    ``rel`` (samples; negative: before), the jam hypothesis of the same side whose place and
    scraper phase are nearest those of h's link ``rel`` samples later.

    The jammed link moves on with the chain, and the scrapers with it, so its place advances
    ``travel[0]`` contact points a sample and the scraper phase by as much in units of the
    scraper spacing (``travel[1]`` points; the bank's ``phases`` onsets span one spacing), on
    a ring of ``n`` contact points.  A
    jam's lasting pattern in the innovations is that of the hypothesis at its current place
    (measured on the training prototype: a x1.5 jam's response over 2 s matches, block by
    block, the lasting level of the hypothesis at the link's moved place with cosine 0.99-1.00
    away from the instants it passes a sensor, and flips sign against its first pattern after
    it has passed one).  Returns ``(jam, idx)``: the bank indices of the jam hypotheses and
    ``idx`` (len(jam), len(rel)), positions in ``jam``.
    """
    jam = np.flatnonzero(bank.kind == "jam")
    rel = np.asarray(rel, dtype=float)
    step_pts, spacing_pts = float(travel[0]), float(travel[1])
    if not (step_pts > 0 and spacing_pts > 0):
        raise ConfigError(f"bank: travel must be positive (got {travel!r})")
    nph = max(1, len(bank.meta.get("onsets_s", [0])))
    pj, jj = bank.point[jam].astype(float), bank.phase[jam].astype(float)
    sd = bank.side[jam]
    idx = np.zeros((jam.size, rel.size), dtype=np.int64)
    d = step_pts * rel
    for side in np.unique(sd):
        own = np.flatnonzero(sd == side)
        for i in own:
            dp = ring_offset(pj[own][None, :] - d[:, None], pj[i], n)
            do = ((pj[own] - pj[i]) - (jj[own] - jj[i]) * spacing_pts / nph
                  + spacing_pts / 2) % spacing_pts - spacing_pts / 2
            idx[i] = own[np.argmin(dp * dp + do[None, :] ** 2, axis=1)]
    return jam, idx


def glr_fit_travelling_jam(bank: Bank, w: np.ndarray, base: tuple[int, int], fit_from: int,
                           end: int, anchors: np.ndarray, travel: tuple[float, float], n: int,
                           *, channels: np.ndarray | None = None,
                           hyps: np.ndarray | None = None, signed: bool = False,
                           cache: dict | None = None) -> GlrFit:
    """GLR of a jam that was there before the baseline and travels with the chain.

    For a jam found long after its onset (the long jam test's alarms, some of the jam test's),
    the innovations' baseline (``base``: samples [lo, hi), whose mean ``w`` has had removed)
    already holds the jam's lasting pattern, and what the test saw is that pattern changing as
    the link passed a sensor.  Hypothesis h anchored at sample tau: the link at h's place at
    tau, its pattern at every sample the lasting level (:func:`signature_tail`) of the
    hypothesis where the link then is (:func:`jam_path_nodes`: ``travel`` and ``n`` as there;
    blocks of ``TRAVEL_BLOCK`` samples), minus that template's own mean over the baseline;
    fitted (magnitude >= 0; with ``signed``, either sign, as the calibration measures the fit's
    nominal spread) over [fit_from, end).  ``channels`` restricts the fit to those columns (one
    side's evidence); ``hyps`` to those jam hypotheses.  The templates depend on the spans and
    anchors only relative to each other: ``cache`` (a dict kept by the caller) keeps them for
    the next call with the same relative spans, anchors, channels and hypotheses (the
    calibration's nominal instants).
    Returns a :class:`GlrFit` over all H hypotheses (-inf for the others), ``start`` the
    best anchor.
    """
    lo, hi = int(base[0]), int(base[1])
    if not (0 <= lo < hi <= fit_from < end <= w.shape[0]):
        raise ConfigError(f"glr: travelling-jam spans {lo}..{hi}, {fit_from}..{end} do not fit "
                          f"the innovations (0..{w.shape[0]})")
    anchors = np.asarray(anchors, dtype=np.int64)
    cols = np.arange(w.shape[1]) if channels is None else np.asarray(channels, dtype=np.int64)
    x = np.nan_to_num(w[lo:end, cols])  # the samples used, from lo on
    edges = np.unique(np.concatenate([np.arange(lo, hi, TRAVEL_BLOCK), [hi],
                                      np.arange(fit_from, end, TRAVEL_BLOCK), [end]]))
    keep = ~((edges[:-1] >= hi) & (edges[:-1] < fit_from))  # blocks between are not used
    a0, a1 = edges[:-1][keep], edges[1:][keep]
    cnt = (a1 - a0).astype(float)
    c0 = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    in_base, fb = a1 <= hi, a0 >= fit_from
    blk = (c0[a1 - lo] - c0[a0 - lo])[fb]  # (B', C) sums of w over each fitted block
    jam = np.flatnonzero(bank.kind == "jam")
    sel = np.arange(jam.size) if hyps is None else np.flatnonzero(np.isin(jam, hyps))
    key = (lo - int(anchors[0]), hi - lo, fit_from - lo, end - lo, tuple(anchors - anchors[0]),
           tuple(cols), tuple(sel), travel, n)
    chunks = cache.get(key) if cache is not None else None
    if chunks is None:
        # lags of every block from every anchor, on one grid of TRAVEL_BLOCK / 2 samples
        lag = 0.5 * (a0 + a1)[None, :] - anchors[:, None]
        grid = np.round(lag / (TRAVEL_BLOCK / 2)).astype(np.int64)
        g0 = int(grid.min())
        _, idx = jam_path_nodes(bank, np.arange(g0, int(grid.max()) + 1) * (TRAVEL_BLOCK / 2),
                                travel, n)
        level = signature_tail(bank, jam)[0][:, cols]  # (J, C)
        per = max(1, TRAVEL_CHUNK // max(1, anchors.size * a0.size * cols.size))
        chunks = []
        for c in range(0, sel.size, per):
            lv = level[idx[sel[c:c + per]][:, grid - g0]]  # (S, A, B, C)
            u = lv - (lv[:, :, in_base] * cnt[in_base, None]).sum(axis=2, keepdims=True) \
                / cnt[in_base].sum()
            u = u[:, :, fb]
            chunks.append((u, np.einsum("sabc,sabc,b->sa", u, u, cnt[fb])))
        if cache is not None:
            cache[key] = chunks
    h_all = bank.kind.size
    lam = np.full(h_all, -np.inf)
    mag, st, en = np.zeros(h_all), np.zeros(h_all, dtype=np.int64), np.zeros(h_all)
    done = 0
    for u, den in chunks:
        num = np.einsum("sabc,bc->sa", u, blk)
        m = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        lm = num * m if signed else np.where(m > 0, num * m, 0.0)
        k = np.argmax(lm, axis=1)
        r = np.arange(u.shape[0])
        h = jam[sel[done:done + u.shape[0]]]
        lam[h], mag[h], st[h], en[h] = lm[r, k], m[r, k], anchors[k], den[r, k]
        done += u.shape[0]
    return GlrFit(lam, mag, st, en, np.isfinite(lam), int(end - fit_from))


def _magnitude(kind: str, severity: float) -> float:
    """Signature magnitude of a chain fault of ``kind`` and ``severity`` relative to the bank's
    template (the signatures are linear in it): a breakage is one (severity ignored), a stuck
    scraper of holding force F (N, the template's rise time) F / TEMPLATE_STUCK_N, a jam of
    stiffness factor f (1 - 1/f) / (1 - 1/TEMPLATE_JAM_FACTOR)."""
    if kind == "breakage":
        return 1.0
    if kind == "stuck":
        if not (np.isfinite(severity) and severity > 0):
            raise ConfigError(f"detectability: a stuck scraper's force must be > 0 N "
                              f"(got {severity})")
        return float(severity) / TEMPLATE_STUCK_N
    if kind == "jam":
        if not severity > 1:
            raise ConfigError(f"detectability: a jam factor must be > 1 (got {severity})")
        return (1.0 - 1.0 / severity) / (1.0 - 1.0 / TEMPLATE_JAM_FACTOR)
    raise ConfigError(f"detectability: kind must be one of {', '.join(CHAIN_TYPES)} "
                      f"(got {kind!r})")


def severity_key(kind: str, severity: float) -> str:
    """Name of a chain fault's severity in results: ``"x1.5"`` (jam factor), ``"20kN"``
    (stuck scraper's force) or ``"breakage"``."""
    if kind == "jam":
        return f"x{float(severity)}"
    if kind == "stuck":
        return f"{severity / 1e3:g}kN"
    return "breakage"


def _span_energy(bank: Bank, sel: np.ndarray, kind: str, span_s: float | None,
                 who: str) -> tuple[np.ndarray, int]:
    """(h,) noise-free signature energy of the hypotheses ``sel`` over ``span_s`` from the
    onset (default the bank's window; shorter: the first samples; longer, for jams only: the
    signature continued by its tail), and the span in samples."""
    span = bank.window if span_s is None else round(span_s / bank.dt)
    if span < 1:
        raise ConfigError(f"{who}: span_s {span_s} s is shorter than one sample")
    if span <= bank.window:
        return bank.cum_energy[sel, span - 1], span
    if kind != "jam":
        raise ConfigError(f"{who}: span_s {span_s} s is longer than the bank's window "
                          f"({bank.window * bank.dt:g} s); only a jam's lasting tail is "
                          "extrapolated")
    level, slope, k_ref = signature_tail(bank, sel)
    energy = bank.cum_energy[sel, -1] + _tail_energy(
        level, slope, np.arange(bank.window, span, dtype=float) - k_ref)
    return energy, span


def detectability(bank: Bank, kind: str, severities: tuple[float, ...], *,
                  target_mtbfa_s: float = 86400.0,
                  span_s: float | None = None) -> dict[str, Any]:
    """Where chain faults of ``kind`` are physically detectable, from the bank's signatures.

    A fault of magnitude m (:func:`_magnitude` of its severity: 1 for a breakage, F / 50 kN
    for a stuck scraper, (1 - 1/f) / (1 - 1/1.5) for a jam) at a position has, without noise,
    the GLR energy E = m^2 |s|^2 over the span (s: the signature measured on the training
    prototype, in whitened units, tension and, if ``bank`` has them appended, drive
    channels).  In noise the GLR of the true hypothesis is about E + chi2(1), so even an
    ideal detector that knew every signature of that kind (a matched filter over all its
    hypotheses and window starts) detects it about half the time when E equals its threshold
    lambda*, the level the maximum over H hypotheses x (target / dt) starts exceeds once per
    target period (H (target / dt) P(chi2_1 > lambda*) = 1, independence assumed, which
    overstates lambda* a little).  A position is *physically detectable* when E >= lambda*
    (for its best scraper phase).

    ``span_s``: the data after the onset (default the bank's window).  A shorter span asks
    what the first ``span_s`` can show (a breakage within 20 ms); a longer one, for jams, is
    the signature continued by its lasting tail (:func:`signature_tail`): what a test
    integrating the jam's lasting change that long could see (the jammed link moves on with
    the chain meanwhile, which the tail ignores).

    Returns
    -------
    dict
        ``kind``, ``lambda_star``, ``window_s`` (the span), ``hypotheses``, and per severity
        (key ``"x1.5"`` for a jam, ``"20kN"`` for a stuck scraper, ``"breakage"``)
        ``{"share": fraction of (side, point) positions detectable, "energy_median": ...,
        "points": detectable positions as "side:point"}``.
    """
    from scipy.stats import chi2

    if not (target_mtbfa_s > 0):
        raise ConfigError("detectability: target_mtbfa_s must be > 0")
    sel = np.flatnonzero(bank.kind == kind)
    if sel.size == 0:
        raise ConfigError(f"detectability: the bank has no {kind} hypotheses")
    energy, span = _span_energy(bank, sel, kind, span_s, "detectability")
    lam_star = float(chi2.isf(1.0 / (sel.size * target_mtbfa_s / bank.dt), 1))
    keys = [f"{bank.side[i]}:{int(bank.point[i])}" for i in sel]
    best: dict[str, float] = {}
    for k, e in zip(keys, energy, strict=True):  # best scraper phase per position
        best[k] = max(best.get(k, 0.0), float(e))
    pos = sorted(best, key=lambda k: (k.split(":")[0], int(k.split(":")[1])))
    e_pos = np.array([best[k] for k in pos])
    out: dict[str, Any] = {"kind": kind, "lambda_star": lam_star, "window_s": span * bank.dt,
                           "hypotheses": int(sel.size)}
    for sev in (severities if kind != "breakage" else (1.0,)):
        e_f = e_pos * _magnitude(kind, sev) ** 2
        ok = e_f >= lam_star
        key = severity_key(kind, sev)
        out[key] = {"share": float(ok.mean()), "energy_median": float(np.median(e_f)),
                    "points": [k for k, o in zip(pos, ok, strict=True) if o]}
    return out


def jam_detectability(bank: Bank, factors: tuple[float, ...] = (1.1, 1.5, 2.0), *,
                      target_mtbfa_s: float = 86400.0,
                      span_s: float | None = None) -> dict[str, Any]:
    """:func:`detectability` of the paper's jams (stiffness ``factors``); ``span_s`` is at
    least the bank's window (the jam's lasting change integrated that long)."""
    if span_s is not None and round(span_s / bank.dt) < bank.window:
        raise ConfigError(f"jam_detectability: span_s {span_s} s is shorter than the bank's "
                          f"window ({bank.window * bank.dt:g} s)")
    for f in factors:
        if not f > 1:
            raise ConfigError(f"jam_detectability: a jam factor must be > 1 (got {f})")
    return detectability(bank, "jam", factors, target_mtbfa_s=target_mtbfa_s, span_s=span_s)


def location_resolvability(bank: Bank, kind: str, severity: float, *, n: int, span_s: float,
                           radius: int = 3, p_wrong: float = 0.1) -> dict[str, Any]:
    """How well the bank can tell a chain fault's position to within ``radius`` points.

    For a fault of magnitude m (:func:`_magnitude`) whose innovations are exactly m s_h plus
    white noise, over ``span_s`` from the onset, the GLR of a rival hypothesis g beats the
    truth's with probability Phi(-sqrt(D) / 2), D = m^2 (|s_h|^2 - (s_h . s_g)^2 / |s_g|^2)
    the part of the fault's response that g cannot fit (for large m: lambda_h - lambda_g is
    normal with mean D and variance 4 D; a rival correlated negatively with s_h fits nothing,
    chain faults being fitted with m >= 0, so D = m^2 |s_h|^2 then).  The nearest rival on
    the same chain side *more than* ``radius`` contact points away (over the ring of ``n``
    points, any scraper phase) gives, per true hypothesis, the probability that it fits better
    than the truth: about the share of an argmax detector's alarms it alone sends beyond
    ``radius`` (exactly that share when the hypotheses near the truth fit as the truth does; a
    detector can do better only by knowing more than the signatures), with the model error
    not counted (the bank is compared with itself) and the onset taken as known, so the real
    rate is rather higher.

    Returns
    -------
    dict
        ``kind``, ``severity``, ``window_s``, ``radius``, ``d_median`` (of the nearest rival's
        D over the true hypotheses, every position and scraper phase), ``p_wrong_mean`` (about
        the least share of faults located off by more than ``radius``, positions and phases
        equally likely), ``p_wrong_median``, ``share_resolved`` (share of true
        hypotheses with p_wrong below ``p_wrong``) and ``points`` (per side:point, the worst
        phase's p_wrong).
    """
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise ConfigError(f"location_resolvability: n must be the number of contact points "
                          f"(got {n!r})")
    if not (isinstance(radius, (int, np.integer)) and radius >= 0):
        raise ConfigError(f"location_resolvability: radius must be an integer >= 0 "
                          f"(got {radius!r})")
    sel = np.flatnonzero(bank.kind == kind)
    if sel.size < 2:
        raise ConfigError(f"location_resolvability: the bank has fewer than two {kind} "
                          "hypotheses")
    m = _magnitude(kind, severity)
    span = _window_span(bank, span_s, "location_resolvability")
    pts, sides = bank.point[sel].astype(np.int64), bank.side[sel]
    dist = ring_distance(pts[:, None], pts[None, :], n)
    rival = (dist > radius) & (sides[:, None] == sides[None, :])
    dd, pw = _rival_bound(bank, sel, m, span, rival)
    worst = _worst_by_point(bank, sel, pw)
    return {"kind": kind, "severity": float(severity), "window_s": span * bank.dt,
            "radius": radius, "d_median": float(np.median(dd)),
            "p_wrong_mean": float(np.mean(pw)), "p_wrong_median": float(np.median(pw)),
            "share_resolved": float(np.mean(pw < p_wrong)), "points": worst}


def _window_span(bank: Bank, span_s: float, who: str) -> int:
    """``span_s`` in samples, refused (naming ``who``) unless within the bank's window."""
    span = round(span_s / bank.dt)
    if span < 1:
        raise ConfigError(f"{who}: span_s {span_s} s is shorter than one sample")
    if span > bank.window:
        raise ConfigError(f"{who}: span_s {span_s} s is longer than the bank's window "
                          f"({bank.window * bank.dt:g} s)")
    return span


def _rival_bound(bank: Bank, sel: np.ndarray, m: float, span: int,
                 rival: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D and Phi(-sqrt(D) / 2) of the best rival of each true hypothesis ``sel[i]`` among the
    ``sel[j]`` with ``rival[i, j]`` (see :func:`location_resolvability`), for magnitude ``m``
    over the first ``span`` samples; D is inf (probability 0) where a hypothesis has no rival."""
    from scipy.stats import norm

    s = bank.signatures[sel, :span].reshape(sel.size, -1)
    gram = s @ s.T
    e = np.diag(gram).copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        # chain hypotheses are fitted with magnitude >= 0: a rival whose signature points
        # the other way fits nothing of the fault (its lambda is 0)
        fit = np.where(rival & (e[None, :] > 0) & (gram > 0), gram ** 2 / e[None, :],
                       np.where(rival, 0.0, -np.inf))
    dd = m * m * (e - fit.max(axis=1))
    dd = np.where(np.isfinite(dd), np.maximum(dd, 0.0), np.inf)
    return dd, norm.sf(np.sqrt(dd) / 2.0)


def _worst_by_point(bank: Bank, sel: np.ndarray, pw: np.ndarray) -> dict[str, float]:
    """Per side:point of the hypotheses ``sel``, the largest ``pw`` over their scraper phases."""
    worst: dict[str, float] = {}
    for i, h in enumerate(sel):
        k = f"{bank.side[h]}:{int(bank.point[h])}"
        worst[k] = max(worst.get(k, 0.0), float(pw[i]))
    return worst


def side_resolvability(bank: Bank, kind: str, severity: float, *, span_s: float
                       ) -> dict[str, Any]:
    """How well the bank can tell which chain side a chain fault is on.

    As :func:`location_resolvability`, with every hypothesis of the same type on the *other*
    chain side (any position, any scraper phase) as the rivals: per true hypothesis the
    probability Phi(-sqrt(D) / 2) that the best of them fits better than the truth: about the
    share of an argmax detector's alarms given the wrong side after ``span_s`` of data (model
    error not counted, onset known; a detector that waits longer for the side, as ours does
    for a stuck scraper, can do better: paper_lab q = 3, 20-33 % wrong measured against 30-39 %
    on 30 ms).  A stuck scraper holds both chains, so its side is the chain it loads more.

    Returns
    -------
    dict
        ``kind``, ``severity``, ``window_s``, ``d_median``, ``p_wrong_mean`` (positions and
        phases equally likely), ``p_wrong_median`` and ``points`` (per side:point, the worst
        phase's probability).
    """
    sel = np.flatnonzero(bank.kind == kind)
    sides = bank.side[sel]
    if np.unique(sides).size < 2:
        raise ConfigError(f"side_resolvability: the bank's {kind} hypotheses are of one chain "
                          "side only")
    m = _magnitude(kind, severity)
    span = _window_span(bank, span_s, "side_resolvability")
    dd, pw = _rival_bound(bank, sel, m, span, sides[:, None] != sides[None, :])
    worst = _worst_by_point(bank, sel, pw)
    return {"kind": kind, "severity": float(severity), "window_s": span * bank.dt,
            "d_median": float(np.median(dd)), "p_wrong_mean": float(np.mean(pw)),
            "p_wrong_median": float(np.median(pw)), "points": worst}


def matched_filter(bank: Bank, energy: float = 0.995, *, kind: str = "jam",
               window: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Low-rank matched filter of the bank's hypotheses of one ``kind`` (tension channels;
    the jam test's by default, the breakage and stuck-scraper tests' with ``kind``).

    The signatures S (H, W, C), their first ``window`` samples if given (default the bank's
    whole window), are factored by an SVD, S ~ A V with the r leading right singular vectors
    V (r, W, C) keeping ``energy`` of the total signature energy; the correlation of every
    hypothesis with a window of innovations is then A @ (V . window), r (not H) correlations
    per window.  At the default 99.5 % of the total the rank keeps at least ~82 % of every
    single jam signature's energy (paper_lab banks of the campaigns: r = 63-65 of 392), so a
    jam's GLR may be underestimated by up to ~18 %.  Returns ``(A (H, r), V (r, W, C),
    E (H,))`` with E the energy |A_h|^2 of each hypothesis's (projected) signature.
    """
    if not 0 < energy <= 1:
        raise ConfigError(f"matched_filter: energy must be in (0, 1] (got {energy})")
    sel = np.flatnonzero(bank.kind == kind)
    if sel.size == 0:
        raise ConfigError(f"matched_filter: the bank has no {kind} hypotheses")
    if window is not None and not (isinstance(window, int) and 1 <= window <= bank.window):
        raise ConfigError(f"matched_filter: window must be an integer 1..{bank.window} (the "
                          f"bank's window, samples; got {window!r})")
    s = bank.signatures[sel][:, :window]
    h, win, c = s.shape
    u, sv, vt = np.linalg.svd(s.reshape(h, win * c), full_matrices=False)
    cum = np.cumsum(sv ** 2) / max(float(np.sum(sv ** 2)), 1e-300)
    r = min(int(np.searchsorted(cum, energy - 1e-12)) + 1, sv.size)
    a = u[:, :r] * sv[:r]
    return a, vt[:r].reshape(r, win, c), np.einsum("hr,hr->h", a, a)


def window_glr(lag: np.ndarray, a: np.ndarray, vf: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """The filter statistic of windows of innovations ``lag`` (E, W C) (each window's rows
    flattened): max over the hypotheses of max(0, s_h . window)^2 / |s_h|^2, with the
    signatures in the low-rank form of :func:`matched_filter` (``a`` (H, r), ``vf`` (W C, r)
    its bases flattened, ``energy`` (H,) |s_h|^2).  Returns (E,)."""
    num = (lag @ vf) @ a.T
    return (np.maximum(num, 0.0) ** 2 / energy).max(axis=1)
