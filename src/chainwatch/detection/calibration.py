"""Calibration of the detector's thresholds on nominal recordings, stored as JSON and reused.

Procedure (:func:`calibrate`): run the detector's observers over fault-free recordings, measure
the arming instant (when the start-up transient has settled, in the whitened innovations,
:func:`measure_arming`, and in the drive residuals, :func:`measure_drive_arming`; the later of
the two), keep the armed samples, estimate the nominal mean and standard
deviation of the chi-square energy and of each channel's squared whitened innovation (the
standardisation; accumulated run by run, and only what the tests use is kept of each
recording, so hours of nominal running fit in memory), scale the drive residual channels
(:func:`drive_stream`) by their nominal sd, compute the CUSUM paths and fit each threshold with
:func:`chainwatch.sequential.calibrate_threshold` for (number of tests) x the target mean time
between false alarms each (the energy, channel and, with a bank, jam and (opt-in) breakage
and stuck-scraper tests share the budget:
their rates add up to the target), each at the 90 % upper confidence bound of a bootstrap over
the nominal runs (the per-channel weights of the channel test excepted, see :func:`calibrate`).
The baselines are calibrated on the same recordings, in the same way.  Each test's tail is then
checked across the runs (:func:`chainwatch.sequential.split_check`: alternate runs fitted, the
others counted; ``extra.split_check``): a small ``p_value`` says the nominal runs do not pin
that test's tail (too few of them, or of some operating condition), whatever its fit says.

The JSON file holds: ``format``, ``conveyor`` (name) and ``conveyor_hash``, ``sensors``,
``dt_s``, ``observer`` (stiffness/mass factors), ``settings``, ``target_mtbfa_s``,
``nominal_s`` and ``n_recordings``, ``norm``, ``arming`` (the arming measurement; the arming
instant itself is ``settings.arm_time_s``), ``energy`` / ``channel`` / ``jam`` (threshold,
drift and the tail fit; ``jam`` is null without a bank at calibration, and its threshold is on
the jam statistic minus ``norm.jam_base``; ``breakage`` and ``stuck`` likewise, null unless
``settings.break_window_s`` / ``stuck_window_s`` > 0), ``baselines``, ``bank_file`` (the hypothesis
bank, ``.npz`` next to it) and ``bank_sha256`` (the SHA-256 of that bank file as it was
written with the calibration: a bank from another calibration is refused), and ``extra``
(notes of the calibration; ``extra.supported_mtbfa_s``: the mean time between false alarms
its nominal running supports, :meth:`Calibration.false_alarm_support`).  The file is strict
JSON, written atomically (:mod:`chainwatch.fileio`), and every value is checked when it is
read (:func:`load_calibration`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.detection.bank import glr_fit_long, jam_detectability, load_bank
from chainwatch.detection.baselines import baseline_paths, calibrate_baselines
from chainwatch.detection.settings import (
    FAULT_TEST_WINDOWS,
    LEGACY_SAMPLE_SETTINGS,
    RETIRED_SETTINGS,
    DetectorSettings,
)
from chainwatch.detection.streams import (
    DRIVE_GAP,
    DRIVE_REF,
    SIDE_WINDOW,
    ar_whiten,
    drive_columns,
    drive_shift,
    drive_stream,
    nuisance_projection,
)
from chainwatch.errors import ConfigError
from chainwatch.fileio import atomic_paths, sha256_file, strict_json, write_text
from chainwatch.points import to_index
from chainwatch.recording import DRIVE_COLUMNS, Recording
from chainwatch.sequential import (
    CusumCalibration,
    calibrate_threshold,
    cusum_path,
    excursion_maxima,
    split_check,
)

if TYPE_CHECKING:
    from chainwatch.detection.detector import Detector

__all__ = ["Calibration", "bank_path_for", "calibrate", "calibration_files", "conveyor_hash",
           "load_calibrated_bank", "load_calibration", "measure_arming",
           "measure_drive_arming", "settling_estimate_s"]

FORMAT = "chainwatch-calibration"
#: Quantile of the nominal excursion maxima above which the tail is fitted.  The
#: median (the generic default) fits the bulk of small noise excursions, whose tail is lighter
#: than that of the rare large ones (coal-load swings, model error): the extrapolated threshold
#: was too low and nominal runs alarmed.  The top 10 % fit the tail that matters.
TAIL_QUANTILE = 0.9
#: Margin over the nominal maximum for a channel whose tail fit does not extrapolate.
CHANNEL_MARGIN = 1.25
DEFAULT_MTBFA_S = 86400.0
#: The jam test runs only when a jam of this stiffness factor (the paper's stiffest) is
#: physically detectable (:func:`chainwatch.detection.bank.jam_detectability`) at no less than
#: this share of the positions; paper_lab: 98 % with 15 sensors per chain, 2 % with 3.
JAM_TEST_FACTOR = 2.0
JAM_TEST_MIN_SHARE = 0.1
#: The jam factor the long jam test is judged by (``settings.jam_long_span_s``): the faintest
#: of the paper's jams, which it is for; it runs where that is detectable at
#: JAM_TEST_MIN_SHARE of the positions over its span.
JAM_LONG_FACTOR = 1.1
#: The longer span (s) suggested (``settings.jam_span_s``) when the bank's window cannot see
#: that jam but this span can: on paper_lab q = 3 nominal running the jam statistic over it
#: stays near white noise's, over 0.5 s it doubles and over 1 s the coal swings dominate it.
JAM_LONG_SPAN_S = 0.25
#: The auto jam span (``settings.jam_auto_span``) projects a side's slowest direction out of
#: the jam test only where it is a nuisance: its variance in ``innov_nuisance_window``-sample
#: means at least this many times white noise's (paper_lab with coal swings of 0-200 kg/m:
#: 31-32; field_300m: 94; paper_lab's runs with its own +-50 % coal swings: 0.2, where the
#: projection would only take a random direction of the jams' signal away).
JAM_NUISANCE_MIN_VAR = 3.0
#: The drive signals, in the order of the drive residual channels (after the C tension
#: channels in the channel stream and in the bank's signatures).
DRIVE_STREAMS = DRIVE_COLUMNS
#: Window (s) of the arming measurement's moving average of the innovation energy: longer than
#: the slowest periodic disturbance of nominal running (on field_300m the innovation energy
#: swells every ~1.75 s), so the average is steady in nominal running.
ARM_WINDOW_S = 2.0
#: Margin of the arming measurement: a window is above the nominal envelope when it exceeds
#: median + ARM_MARGIN x (max - median) of the reference windows.  With the bare maximum
#: (margin 1) a stationary run's first half exceeds its second half's maximum by chance about
#: half the time, which would arm near the middle of the runs.
ARM_MARGIN = 2.0
#: ... and when it exceeds ARM_RATIO x their maximum: the innovation energy's level depends on
#: the coal load (paper_lab: 0.40 at light, 0.55 at 150 kg/m), and a few runs' second halves
#: need not contain the heaviest start-up load; a start-up transient is several times the
#: nominal level (field_300m: 17 x).
ARM_RATIO = 1.5
#: Damping time constants of the slowest elastic mode after the start-up ramp in the
#: conveyor's own estimate of the settling time (:func:`settling_estimate_s`), used where the
#: arming cannot be measured on the nominal runs.
FALLBACK_TIME_CONSTANTS = 3.0
#: Largest threshold a calibration file may hold.  Every test statistic is standardised (a
#: CUSUM of unit-variance terms, a GLR in chi-square units): with an exponential tail of unit
#: scale at a thousand excursions a second, the level a false alarm takes a million years to
#: reach is about 40, and the heaviest tails fitted put thresholds in the hundreds.  A value
#: beyond 1e6 is not a fitted threshold but a corrupted or hand-edited one that would switch
#: its test off without a word.
MAX_THRESHOLD = 1e6
#: How far beyond the armed nominal running the calibration saw its false-alarm rate is taken
#: as supported: the tail fits may extrapolate the mean time between false alarms (MTBFA) to
#: this many times that running.  The running alone shows less: no false alarm in T s bounds
#: the rate below -ln(0.05) / T = 3 / T at 95 % (Poisson), an MTBFA above T / 3; the factor
#: 10 lets the fitted tail carry 30 x that, about where a generalised Pareto fit's return
#: levels stop being pinned by the excursions it saw.  Beyond it the claimed rate rests on the
#: tail's assumed shape alone (`chainwatch calibrate` warns).
SUPPORTED_EXTRAPOLATION = 10.0
#: -ln(0.05): the Poisson bound on the false alarms of running that showed none, at 95 %.
POISSON_NONE_95 = -math.log(0.05)


def conveyor_hash(conveyor: Conveyor) -> str:
    """Short hash of a conveyor description (detects a calibration made for another one): of
    the face's description, not of ``[estimator]`` (how ``estimate`` predicts; detection
    does not use it)."""
    text = json.dumps(conveyor.spec.model_dump(mode="json", exclude={"estimator"}),
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class Calibration:
    """Thresholds and standardisation of a detector (see the module docstring)."""

    conveyor: str
    conveyor_hash: str
    sensors: dict[str, list[int]]
    dt_s: float
    stiffness_factor: float
    mass_factor: float
    settings: dict[str, Any]
    target_mtbfa_s: float
    nominal_s: float
    n_recordings: int
    norm: dict[str, Any]
    energy: CusumCalibration
    channel: CusumCalibration
    baselines: dict[str, Any]
    arming: dict[str, Any]
    bank_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    jam: CusumCalibration | None = None
    breakage: CusumCalibration | None = None
    stuck: CusumCalibration | None = None
    jam_long: CusumCalibration | None = None
    bank_sha256: str | None = None

    def as_json(self) -> dict[str, Any]:
        """The calibration file's JSON object (numbers as they are; :meth:`save` writes it as
        strict JSON).  ``extra.supported_mtbfa_s`` is :meth:`supported_mtbfa_s`."""
        extra = {**self.extra, "supported_mtbfa_s": self.supported_mtbfa_s()}
        return {"format": FORMAT, "conveyor": self.conveyor, "conveyor_hash": self.conveyor_hash,
                "sensors": self.sensors, "dt_s": self.dt_s,
                "observer": {"stiffness_factor": self.stiffness_factor,
                             "mass_factor": self.mass_factor},
                "settings": self.settings, "target_mtbfa_s": self.target_mtbfa_s,
                "nominal_s": self.nominal_s, "n_recordings": self.n_recordings,
                "norm": self.norm, "energy": self.energy.__dict__,
                "channel": self.channel.__dict__, "baselines": self.baselines,
                "arming": self.arming, "bank_file": self.bank_file,
                "bank_sha256": self.bank_sha256, "extra": extra,
                "jam": None if self.jam is None else self.jam.__dict__,
                "breakage": None if self.breakage is None else self.breakage.__dict__,
                "stuck": None if self.stuck is None else self.stuck.__dict__,
                "jam_long": None if self.jam_long is None else self.jam_long.__dict__}

    def _text(self, bank_file: str | None, bank_sha256: str | None) -> str:
        d = self.as_json()
        d["bank_file"], d["bank_sha256"] = bank_file, bank_sha256

        return strict_json(d, indent=1) + "\n"

    def save(self, path: str | Path) -> Path:
        """Write the calibration JSON to ``path`` (strict JSON, atomically: an interrupted or
        failed write leaves the old file as it was).

        ``bank_file`` is written as it is; when that file exists (a relative name is read
        from the calibration's folder) its SHA-256 is recorded as ``bank_sha256``, tying the
        bank to the calibration.  Write the bank first, or use :meth:`save_with_bank`, which
        writes both as one unit.  Returns the path.
        """
        path = Path(path)
        digest = self.bank_sha256
        if self.bank_file:
            bank = Path(self.bank_file)
            bank = bank if bank.is_absolute() else path.parent / bank
            if bank.is_file():
                digest = sha256_file(bank)
        return write_text(path, self._text(self.bank_file, digest))

    def save_with_bank(self, path: str | Path, bank: Any) -> tuple[Path, Path]:
        """Write the calibration JSON to ``path`` and the hypothesis bank ``bank``
        (:class:`~chainwatch.detection.bank.Bank`) beside it (:func:`bank_path_for`) as one
        unit: both complete before either replaces an old file, the bank's SHA-256 recorded
        in the calibration.  Afterwards ``bank_file`` is the bank's path and ``bank_sha256``
        its hash.  Returns (calibration path, bank path)."""
        path = Path(path)
        bank_path = bank_path_for(path)
        with atomic_paths([bank_path, path]) as (tmp_bank, tmp_cal):
            bank.write_npz(tmp_bank)
            digest = sha256_file(tmp_bank)
            tmp_cal.write_text(self._text(bank_path.name, digest), encoding="utf-8")
        self.bank_file, self.bank_sha256 = str(bank_path), digest
        return path, bank_path

    def supported_mtbfa_s(self) -> float:
        """The mean time between false alarms (s) the calibration's nominal running supports:
        ``SUPPORTED_EXTRAPOLATION`` x its armed seconds (see :meth:`false_alarm_support`)."""
        return float(SUPPORTED_EXTRAPOLATION * self.nominal_s)

    def false_alarm_support(self) -> dict[str, float]:
        """What the nominal running the thresholds were fitted on supports of their
        false-alarm rate.

        Returns
        -------
        dict
            ``nominal_s``: armed nominal running seen (s); ``shown_mtbfa_s``: the mean time
            between false alarms (MTBFA) that running shows by itself, with no false alarm
            in it, at 95 % (Poisson: nominal_s / 3); ``supported_mtbfa_s``: the MTBFA the
            tail fits are taken to support (``SUPPORTED_EXTRAPOLATION`` x nominal_s);
            ``extrapolated_mtbfa_s``: the MTBFA the tail fits extrapolate to
            (:meth:`extrapolated_mtbfa_s`); ``extrapolation``: that over nominal_s;
            ``target_mtbfa_s``; ``needed_nominal_s``: the armed nominal running that would
            support the target.  All times in s.
        """
        extrapolated = self.extrapolated_mtbfa_s()
        nominal = float(self.nominal_s)
        return {"nominal_s": nominal,
                "shown_mtbfa_s": nominal / POISSON_NONE_95,
                "supported_mtbfa_s": self.supported_mtbfa_s(),
                "extrapolated_mtbfa_s": extrapolated,
                "extrapolation": extrapolated / nominal if nominal > 0 else math.inf,
                "target_mtbfa_s": float(self.target_mtbfa_s),
                "needed_nominal_s": float(self.target_mtbfa_s) / SUPPORTED_EXTRAPOLATION}

    def extrapolated_mtbfa_s(self) -> float:
        """Mean time between false alarms of the combined tests from their tail fits (s); a
        test without a fitted tail (``tail_fitted`` False) has no extrapolation and is left
        out."""
        rate = 0.0
        for c in (self.energy, self.channel, self.jam, self.jam_long, self.breakage,
                  self.stuck):
            if c is None or not c.tail_fitted:
                continue
            rate += c.expected_excursions(c.threshold, 1.0)
        return float(1.0 / rate) if rate > 0 else float("inf")

    def check(self, conveyor: Conveyor, sensors: dict[str, list[int]], dt: float) -> None:
        """Refuse a calibration made for another conveyor, sensor layout or rate."""
        if self.conveyor != conveyor.name or self.conveyor_hash != conveyor_hash(conveyor):
            raise ConfigError(f"calibration.conveyor: made for '{self.conveyor}' "
                              f"(hash {self.conveyor_hash}), not for '{conveyor.name}' "
                              f"(hash {conveyor_hash(conveyor)})")
        mine = {s: list(v) for s, v in self.sensors.items() if v}
        theirs = {s: list(v) for s, v in sensors.items() if v}
        if mine != theirs:
            raise ConfigError(f"calibration.sensors: made for {mine}, the detector uses {theirs}")
        if abs(self.dt_s - dt) > 1e-9:
            raise ConfigError(f"calibration.dt_s: made for {self.dt_s:g} s samples, the "
                              f"recording has {dt:g} s")


#: A test whose split check (``extra.split_check``) has a p-value below this is reported as
#: not pinned by the nominal runs (`chainwatch calibrate` warns).
SPLIT_CHECK_ALPHA = 0.01

#: Spacing of the nominal instants the jam classification's one-side GLR is measured at (s).
JAM_KAPPA_EVERY_S = 0.5


def _jam_side_kappa(detector: Any, full: list, drive_x: list, norm: dict[str, Any],
                    span_s: float | None = None) -> tuple[float, float]:
    """Variance factor kappa of the one-side jam GLR on nominal data (see
    :meth:`Detector._jam_fit`): lambda of one jam hypothesis, on one chain side's channels
    and the drive residuals, over the jam classification span after an instant tau, with the
    baseline before tau removed, is kappa x chi2(1) when fitted with either sign; on white
    innovations kappa is at most 1 + span / baseline (the baseline's own noise; = 1.5 for a
    constant template), paper_lab's nominal campaign runs give 1.7-2.0: what is left of the
    slow offsets.  Measured as the mean of
    lambda (fitted with either sign, E chi2(1) = 1) over every jam hypothesis, both sides and
    instants every ``JAM_KAPPA_EVERY_S`` of the armed calibration runs.  ``span_s``: the span
    (default ``jam_classify_s``; the long jam test's alarms are decided on its span, a
    deferred decision on ``jam_defer_s`` more).

    Returns (kappa, kappa of the travelling template): the second is that of the same fit
    with the template of a jam that was there before the baseline and travels with
    the chain (:func:`~chainwatch.detection.bank.glr_fit_travelling_jam`, anchored at tau),
    which the jam tests' alarms may be decided on; its level changes as the link passes
    the sensors, so less of the slow offsets projects on it over long spans (paper_lab,
    1.5 s: 4.1 against the static template's 6.3; 0.25 s: 2.2 against 2.1)."""
    bank = detector.glr_bank(norm)
    st = detector.settings
    jam = np.flatnonzero(bank.kind == "jam")
    span = max(1, round((st.jam_classify_s if span_s is None else span_s) / detector.dt))
    every = max(1, round(JAM_KAPPA_EVERY_S / detector.dt))
    vals, moved = [], []
    cache: dict = {}  # the travelling templates, the same at every instant
    for (w, k_arm, init), x in zip(full, drive_x, strict=True):
        wg = np.concatenate([np.nan_to_num(w), st.drive_glr_weight * x], axis=1)
        k_floor = init[0]
        t_len = wg.shape[0]
        for tau in range(max(k_arm, k_floor + detector.jam_baseline_need()), t_len - span, every):
            wb = detector.jam_baselined(wg, tau, k_floor)
            for side in detector.sides:
                cols = detector.jam_side_columns(side, wg.shape[1])
                f = glr_fit_long(bank, wb, jam, np.array([tau]), tau + span, channels=cols,
                                 signed=True)
                vals.append(float(f.lam[jam].mean()))
                f = detector.travelling_jam_fit(bank, wb, tau, k_floor, tau + span - 1,
                                                anchors=np.array([tau]), channels=cols,
                                                signed=True, cache=cache)
                moved.append(float(f.lam[jam].mean()))
    if not vals:
        raise ConfigError("calibration: the nominal runs are too short for the jam "
                          f"classification span ({span * detector.dt:g} s after a baseline); "
                          "record longer runs")
    return float(np.mean(vals)), float(np.mean(moved))


def bank_path_for(path: str | Path) -> Path:
    """The hypothesis bank file written with a calibration file: ``cal.json`` ->
    ``cal.bank.npz``."""
    return Path(path).with_suffix(".bank.npz")


def calibration_files(path: str | Path) -> list[Path]:
    """The files a calibration file brings into a command: itself, the bank it names (read
    leniently: nothing is validated here) and the bank :func:`bank_path_for` names; for the
    check that no output of a command is one of its inputs."""
    path = Path(path)
    files = [path, bank_path_for(path)]
    try:
        named = json.loads(path.read_text(encoding="utf-8")).get("bank_file")
    except (OSError, ValueError, AttributeError):
        named = None
    if isinstance(named, str) and named:
        bank = Path(named)
        files.append(bank if bank.is_absolute() else path.parent / bank)
    return files


def _show(value: Any) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class _Check:
    """The checks of a calibration file's values, each a one-line :class:`ConfigError`
    naming the file and the field."""

    def __init__(self, source: Path) -> None:
        self.where = f"calibration '{source}'"

    def fail(self, name: str, text: str) -> None:
        raise ConfigError(f"{self.where}: {name}: {text}")

    def get(self, d: dict[str, Any], key: str, name: str) -> Any:
        if key not in d:
            self.fail(name, "missing (the file is not a complete calibration: recalibrate)")
        return d[key]

    def obj(self, v: Any, name: str) -> dict[str, Any]:
        if not isinstance(v, dict):
            self.fail(name, f"{_show(v)} must be a JSON object")
        return v

    def number(self, v: Any, name: str, *, low: float | None = None, strict: bool = False,
               high: float | None = None, what: str = "") -> float:
        ok = _is_number(v) and math.isfinite(v)
        if ok and low is not None:
            ok = v > low if strict else v >= low
        if ok and high is not None:
            ok = v <= high
        if not ok:
            rule = "a finite number"
            if low is not None:
                rule += f" {'>' if strict else '>='} {low:g}"
            if high is not None:
                rule += f" {'and ' if low is not None else ''}<= {high:g}"
            self.fail(name, f"{_show(v)} must be {rule}{what}")
        return float(v)

    def integer(self, v: Any, name: str, low: int) -> int:
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
            self.fail(name, f"{_show(v)} must be an integer >= {low}")
        return int(v)

    def numbers(self, v: Any, name: str, *, positive: bool = False) -> None:
        """Every leaf of ``v`` (a number, or lists and objects of them) a finite number."""
        if isinstance(v, dict):
            for k, x in v.items():
                self.numbers(x, f"{name}.{k}", positive=positive)
        elif isinstance(v, list):
            for i, x in enumerate(v):
                self.numbers(x, f"{name}[{i}]", positive=positive)
        elif positive:
            self.number(v, name, low=0.0, strict=True)
        else:
            self.number(v, name)

    def cusum(self, v: Any, name: str) -> CusumCalibration:
        d = self.obj(v, name)
        known = {f.name for f in dataclasses.fields(CusumCalibration)}
        for key in d:
            if key not in known:
                self.fail(f"{name}.{key}", "not a field of a threshold fit")
        for key in ("threshold", "drift", "mode", "target_mtbfa_s", "nominal_s", "tail_scale",
                    "excursions_per_s", "base_level", "max_nominal"):
            self.get(d, key, f"{name}.{key}")
        self.number(d["threshold"], f"{name}.threshold", low=0.0, strict=True,
                    high=MAX_THRESHOLD, what=" (a calibrated threshold; recalibrate)")
        self.number(d["drift"], f"{name}.drift", low=0.0)
        if d["mode"] not in ("up", "down"):
            self.fail(f"{name}.mode", f"{_show(d['mode'])} must be \"up\" or \"down\"")
        self.number(d["target_mtbfa_s"], f"{name}.target_mtbfa_s", low=0.0, strict=True)
        self.number(d["nominal_s"], f"{name}.nominal_s", low=0.0)
        self.number(d["tail_scale"], f"{name}.tail_scale", low=0.0, strict=True)
        self.number(d["excursions_per_s"], f"{name}.excursions_per_s", low=0.0)
        self.number(d["base_level"], f"{name}.base_level")
        self.number(d["max_nominal"], f"{name}.max_nominal")
        self.number(d.get("tail_shape", 0.0), f"{name}.tail_shape")
        conf = d.get("confidence", 0.0)
        if not (_is_number(conf) and 0 <= conf < 1):
            self.fail(f"{name}.confidence", f"{_show(conf)} must be a number in [0, 1)")
        if d.get("point_threshold") is not None:
            self.number(d["point_threshold"], f"{name}.point_threshold")
        if not isinstance(d.get("tail_fitted", True), bool):
            self.fail(f"{name}.tail_fitted", f"{_show(d['tail_fitted'])} must be true or false")
        return CusumCalibration(**d)

    def sensors(self, v: Any) -> dict[str, list[int]]:
        d = self.obj(v, "sensors")
        out: dict[str, list[int]] = {}
        for side, pts in d.items():
            if side not in ("left", "right"):
                self.fail(f"sensors.{side}", "a side must be \"left\" or \"right\"")
            if not isinstance(pts, list):
                self.fail(f"sensors.{side}", f"{_show(pts)} must be a list of contact points")
            for i, pt in enumerate(pts):
                if not (isinstance(pt, int) and not isinstance(pt, bool) and pt >= 1):
                    self.fail(f"sensors.{side}[{i}]",
                              f"{_show(pt)} must be a contact point, an integer >= 1")
            if len(set(pts)) != len(pts):
                self.fail(f"sensors.{side}", "a point is listed twice")
            out[side] = [int(pt) for pt in pts]
        return out

    def settings(self, v: Any, dt: float) -> dict[str, Any]:
        """The stored settings (those an older calibration stored in samples converted with
        its interval ``dt``, s), each checked by its type, then by :class:`DetectorSettings`."""
        d = dict(self.obj(v, "settings"))
        # made before settings.jam_defer_s: it has no deferred kappa and decides at once
        d.setdefault("jam_defer_s", 0.0)
        kinds = {**DetectorSettings.settable(), **dict.fromkeys(LEGACY_SAMPLE_SETTINGS, "float"),
                 **dict.fromkeys(RETIRED_SETTINGS, "float")}
        for key, val in d.items():
            name = f"settings.{key}"
            kind = kinds.get(key)
            if kind is None:
                self.fail(name, "not a setting of this chainwatch's detector (made by another "
                                "version: recalibrate)")
            if key == "arm_time_s":
                self.number(val, name, low=0.0, what=" (s from the recording's start)")
            elif kind == "bool":
                if not isinstance(val, bool):
                    self.fail(name, f"{_show(val)} must be true or false")
            elif kind == "int":
                if not (isinstance(val, int) and not isinstance(val, bool)):
                    self.fail(name, f"{_show(val)} must be an integer")
            else:
                self.number(val, name)
        self.get(d, "arm_time_s", "settings.arm_time_s")
        try:
            return DetectorSettings.from_stored(d, dt).as_json()
        except ConfigError as exc:
            raise ConfigError(f"{self.where}: {exc}") from None

    def norm(self, v: Any, sensors: dict[str, list[int]]) -> dict[str, Any]:
        d = self.obj(v, "norm")
        self.numbers(d, "norm")
        for key in ("energy_mean", "energy_sd", "channel_mean", "channel_sd"):
            self.get(d, key, f"norm.{key}")
        self.number(d["energy_sd"], "norm.energy_sd", low=0.0, strict=True)
        for key in ("channel_sd", "drive_stream_sd", "drive_sd"):
            if key in d:
                self.numbers(d[key], f"norm.{key}", positive=True)
        cd = sum(len(p) for p in sensors.values()) + len(DRIVE_STREAMS)
        for key, size in (("channel_mean", cd), ("channel_sd", cd), ("channel_weight", cd),
                          ("drive_stream_sd", len(DRIVE_STREAMS)),
                          ("drive_sd", len(DRIVE_STREAMS))):
            if key in d and (not isinstance(d[key], list) or len(d[key]) != size):
                got = len(d[key]) if isinstance(d[key], list) else "not a list of"
                self.fail(f"norm.{key}", f"{got} values, the sensors and drive channels need "
                                         f"{size} (a calibration of another layout?)")
        return d

    def baselines(self, v: Any, name: str = "baselines") -> dict[str, Any]:
        d = self.obj(v, name)
        for key, x in d.items():
            if isinstance(x, dict):
                self.baselines(x, f"{name}.{key}")
            elif key == "mode":
                if x not in ("up", "down"):
                    self.fail(f"{name}.{key}", f"{_show(x)} must be \"up\" or \"down\"")
            elif key == "tail_fitted":
                if not isinstance(x, bool):
                    self.fail(f"{name}.{key}", f"{_show(x)} must be true or false")
            elif key == "not_calibrated":
                if not isinstance(x, str):
                    self.fail(f"{name}.{key}", f"{_show(x)} must be the reason, a string")
            elif not (key in ("point_threshold", "trend_down_threshold", "trend_up_threshold")
                      and x is None):
                self.numbers(x, f"{name}.{key}")
        return d

    def arming(self, v: Any, name: str = "arming") -> dict[str, Any]:
        d = self.obj(v, name)
        for key, x in d.items():
            if isinstance(x, dict):
                self.arming(x, f"{name}.{key}")
            elif key == "source":
                if x not in ("measured", "conveyor estimate"):
                    self.fail(f"{name}.{key}", f"{_show(x)} must be \"measured\" or "
                              "\"conveyor estimate\"")
            elif x is not None:  # a measurement that could not be made is null
                self.numbers(x, f"{name}.{key}")
        return d


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration JSON written by :meth:`Calibration.save`, checking every value.

    Thresholds must be finite, > 0 and at most ``MAX_THRESHOLD``; the arming instant
    (``settings.arm_time_s``) finite and >= 0 s; ``dt_s``, the observer factors and
    ``target_mtbfa_s`` finite and > 0; ``nominal_s`` >= 0; ``n_recordings`` >= 1;
    ``sensors`` 1-based contact points per side; ``settings`` this chainwatch's detector
    settings, each of its type; ``norm`` finite numbers (its sds > 0, one per channel);
    ``bank_sha256`` a SHA-256.

    Raises
    ------
    ConfigError
        One line naming the file and the JSON field and what is wrong with it; or that the
        file is missing, not JSON, truncated, or not a calibration.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"calibration file '{path}': no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"calibration file '{path}': cannot be read: {exc}") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"calibration file '{path}': cannot be read: not JSON (truncated or "
                          f"not a calibration: {exc})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ConfigError(f"calibration file '{path}': format must be '{FORMAT}'")
    c = _Check(path)
    for key in ("conveyor", "conveyor_hash"):
        if not (isinstance(c.get(d, key, key), str) and d[key]):
            c.fail(key, f"{_show(d[key])} must be a non-empty string")
    sensors = c.sensors(c.get(d, "sensors", "sensors"))
    dt_s = c.number(c.get(d, "dt_s", "dt_s"), "dt_s", low=0.0, strict=True, what=" (s)")
    obs = c.obj(c.get(d, "observer", "observer"), "observer")
    factors = [c.number(c.get(obs, k, f"observer.{k}"), f"observer.{k}", low=0.0, strict=True)
               for k in ("stiffness_factor", "mass_factor")]
    settings = c.settings(c.get(d, "settings", "settings"), dt_s)
    target = c.number(c.get(d, "target_mtbfa_s", "target_mtbfa_s"), "target_mtbfa_s", low=0.0,
                      strict=True, what=" (s)")
    nominal = c.number(c.get(d, "nominal_s", "nominal_s"), "nominal_s", low=0.0, what=" (s)")
    n_rec = c.integer(c.get(d, "n_recordings", "n_recordings"), "n_recordings", 1)
    norm = c.norm(c.get(d, "norm", "norm"), sensors)
    tests: dict[str, CusumCalibration | None] = {}
    for key in ("energy", "channel"):
        tests[key] = c.cusum(c.get(d, key, key), key)
    for key in ("jam", "breakage", "stuck", "jam_long"):
        tests[key] = None if d.get(key) is None else c.cusum(d[key], key)
    baselines = c.baselines(c.get(d, "baselines", "baselines"))
    arming = c.arming(c.get(d, "arming", "arming"))
    bank_file = d.get("bank_file")
    if bank_file is not None and not (isinstance(bank_file, str) and bank_file):
        c.fail("bank_file", f"{_show(bank_file)} must be a file name or null")
    digest = d.get("bank_sha256")
    if digest is not None and not (isinstance(digest, str)
                                   and re.fullmatch(r"[0-9a-f]{64}", digest)):
        c.fail("bank_sha256", f"{_show(digest)} must be a SHA-256 (64 hex digits) or null")
    extra = c.obj(d.get("extra", {}), "extra")
    try:
        cal = Calibration(
            conveyor=d["conveyor"], conveyor_hash=d["conveyor_hash"], sensors=sensors,
            dt_s=dt_s, stiffness_factor=factors[0], mass_factor=factors[1], settings=settings,
            target_mtbfa_s=target, nominal_s=nominal, n_recordings=n_rec, norm=norm,
            energy=tests["energy"], channel=tests["channel"], baselines=baselines,
            arming=arming, bank_file=bank_file, extra=dict(extra), jam=tests["jam"],
            breakage=tests["breakage"], stuck=tests["stuck"], jam_long=tests["jam_long"],
            bank_sha256=digest)
        if cal.jam is not None and "jam_side_kappa" not in cal.norm:
            raise KeyError("norm.jam_side_kappa (made by an older chainwatch: recalibrate)")
        if cal.jam_long is not None and "jam_long_side_kappa" not in cal.norm:
            raise KeyError("norm.jam_long_side_kappa")
        for test, key in ((cal.jam, "jam_side_kappa"), (cal.jam_long, "jam_long_side_kappa")):
            if test is not None and f"{key}_travelled" not in cal.norm:
                # made before the travelling template's own kappa: its fits are judged, as
                # the long test's were then, on the static template's (a jam named less often)
                for suffix in ("", "_deferred"):
                    if f"{key}{suffix}" in cal.norm:
                        cal.norm[f"{key}_travelled{suffix}"] = cal.norm[f"{key}{suffix}"]
                cal.extra[f"{key}_travelled"] = "the static template's (an older calibration)"
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"calibration file '{path}': missing or bad field {exc}") from None
    if cal.bank_file and not Path(cal.bank_file).is_absolute():
        cal.bank_file = str(path.parent / cal.bank_file)
    return cal


def load_calibrated_bank(cal: Calibration, source: str | Path,
                         note: Callable[[str], None] | None = None) -> Any:
    """The hypothesis bank of calibration ``cal`` (read from ``source``), once it is the bank
    the calibration was made with: its SHA-256 is the calibration's ``bank_sha256``.  A
    calibration made before the hash loads its bank unchecked, said on ``note``.

    Raises
    ------
    ConfigError
        If the calibration names no bank or the bank is missing, not a bank file, of another
        bank version, or not the calibration's (its hash differs).
    """
    if not cal.bank_file:
        raise ConfigError(f"calibration '{source}': bank_file: none named (recalibrate with "
                          "`chainwatch calibrate`, which writes the bank beside it)")
    bank = Path(cal.bank_file)
    if not bank.is_file():
        raise ConfigError(f"calibration.bank_file: '{cal.bank_file}' not found (the bank "
                          f"written with calibration '{source}': restore it, or recalibrate)")
    if cal.bank_sha256 is None:
        if note is not None:
            note(f"note: calibration '{source}' records no bank_sha256 (made by an older "
                 f"chainwatch), so bank '{bank}' is used unchecked: recalibrate to tie them")
    else:
        try:
            got = sha256_file(bank)
        except OSError as exc:
            raise ConfigError(f"bank '{bank}': cannot be read: {exc.strerror or exc}") from None
        if got != cal.bank_sha256:
            raise ConfigError(f"bank '{bank}' is not the one calibration '{source}' was made "
                              f"with (sha256 {got[:12]}..., the calibration's "
                              f"{cal.bank_sha256[:12]}...): recalibrate, or restore the bank")
    return load_bank(bank)




def low_tension_summary(runs: list[tuple[np.ndarray, np.ndarray]], detector: Detector
                        ) -> dict[str, Any]:
    """How much of the nominal running was armed with an estimated tension below the
    detector's low-tension level (``settings.low_tension_fraction`` x the pretension, N).

    ``runs``: per run its sample times (s) and (T,) lowest estimated tension over the ring
    (N).  Returns ``{"level_n", "runs", "of", "seconds", "lowest_n"}``: the level, the runs
    with such a stretch, of how many, their armed seconds below it and the lowest value (N).
    Such running may have gone slack, outside the linear model, and the thresholds are
    fitted on it as on the rest (``chainwatch calibrate`` warns).
    """
    level = detector.low_tension_level_n
    hit, seconds, lows = 0, 0.0, []
    for time, low in runs:
        armed = low[detector.arm_index(time):]
        lows.append(float(armed.min()))  # calibrate needs >= 100 armed samples a run
        below = int(np.count_nonzero(armed < level)) if level > 0 else 0
        hit += below > 0
        seconds += below * detector.dt
    return {"level_n": level, "runs": hit, "of": len(runs), "seconds": seconds,
            "lowest_n": min(lows) if lows else None}


def settling_estimate_s(conveyor: Conveyor, time_constants: float = 3.0) -> float:
    """The conveyor's estimate of when the start-up transient has settled (s from start-up).

    End of the start-up ramp + ``time_constants`` x the slowest elastic mode's decay time
    constant 1 / (zeta_1 omega_1) = 2 / (beta omega_1^2) (stiffness-proportional damping
    c = beta k: the first mode is the least damped; omega_1 with the description's coal).  It
    ignores the damping the speed-controlled drives add and the drive/load modes, hence the
    measurement of :func:`measure_arming` next to it.
    """
    w1 = conveyor.first_elastic_omega_rad_s
    tau1 = 2.0 / (conveyor.damping_time_constant_s * w1 * w1)
    return conveyor.startup_ramp_s + time_constants * tau1


def arming_margin_s(settled: list[float], window_s: float, block_s: float) -> float:
    """Margin (s) added to the latest measured settling instant of nominal runs.

    ``settled`` holds the settling instants of the runs that showed a start-up excess at all
    (a run that never left the envelope tells only that its transient, if any, was below it).
    The latest of N such instants is exceeded by another run's with probability 1 / (N + 1);
    for instants spread evenly the expected excess of the next one is about their mean
    spacing, (latest - earliest) / (N - 1).  The margin is that spacing, and at least one
    block (``block_s``, the measurement's resolution).  One run shows no spread: then the
    margin is the measurement's window ``window_s``; none, no margin (nothing to extend).
    """
    if not settled:
        return 0.0
    if len(settled) < 2:
        return float(max(window_s, block_s))
    return float(max((max(settled) - min(settled)) / (len(settled) - 1), block_s))


def measure_arming(detector: Detector, runs: list[tuple[np.ndarray, np.ndarray]], *,
                   window_s: float = ARM_WINDOW_S) -> dict[str, Any]:
    """Measure when the start-up transient has settled on nominal runs.

    The whitened innovation energy per channel (mean over channels of w_c^2) is averaged in
    blocks of ``settings.arm_block_s`` and then over a moving window of ``window_s``.  The
    second half of every run is the stationary reference; the nominal envelope is the larger
    of its median + ARM_MARGIN x (maximum - median) over all runs (the spread of nominal
    running, coal-load swings included) and ARM_RATIO x its maximum.  A run has settled at
    the end of its last window above the envelope (conservative by up to one window).  The
    arming instant is the latest settling time over the runs plus a margin for the runs not
    seen (:func:`arming_margin_s`, at least one block), and never before the floor (ramp +
    ``arm_delay_s``).  The conveyor's estimate :func:`settling_estimate_s` (ramp + 3 damping
    time constants of the slowest elastic mode) is reported beside it; it decides only where
    the measurement cannot be made (a stream with no finite, positive reference level:
    ``source`` says ``"conveyor estimate"``), or, as a floor, with
    ``settings.arm_time_constants`` > 0 (that many time constants).

    Parameters
    ----------
    detector : the detector (gives dt, the block length and the floor).
    runs : per nominal run, (time (T,), whitened innovations (T, C)) from start-up on.
    window_s : moving-average window (s).

    Returns
    -------
    dict
        ``arm_time_s``, ``settled_s`` (per run), ``measured_s`` (their latest),
        ``runs_with_excess`` (runs that left the envelope at all), ``margin_s``, ``source``
        (``"measured"`` or ``"conveyor estimate"``), ``floor_s``, ``conveyor_estimate_s``,
        ``envelope``, ``reference_median``, ``block_s``, ``window_s``.

    Raises
    ------
    ConfigError
        When the runs are too short for a stationary second half, or the transient has not
        settled by the middle of a run.
    """
    dt = detector.dt
    floor = detector.arm_floor_s
    nb = max(1, round(detector.settings.arm_block_s / dt))
    nw = max(1, round(window_s / (nb * dt)))
    if not runs:
        raise ConfigError("calibrate: at least one nominal recording is needed")
    per_run = []
    for time, w in runs:
        t_end = float(time[-1])
        ref_from = max(0.5 * t_end, floor)
        nblk = w.shape[0] // nb
        if t_end - ref_from < 2 * window_s or ref_from - floor < window_s or nblk < nw + 1:
            raise ConfigError(f"nominal recording: {t_end:.1f} s is too short to measure the "
                              f"arming time (need > {2 * (floor + 2 * window_s):.1f} s: a "
                              f"stationary second half of >= {2 * window_s:g} s after the arming "
                              f"floor at {floor:.2f} s)")
        e = np.nan_to_num(w[:nblk * nb], nan=0.0, posinf=0.0, neginf=0.0) ** 2
        b = e.reshape(nblk, nb, -1).mean(axis=(1, 2))
        c = np.concatenate([[0.0], np.cumsum(b)])
        m = (c[nw:] - c[:-nw]) / nw
        t0 = time[:nblk * nb:nb][:m.size]
        t1 = t0 + nw * nb * dt
        per_run.append((t0, t1, m, ref_from))
    ref = np.concatenate([m[t0 >= ref_from] for t0, _, m, ref_from in per_run])
    n_tau = float(detector.settings.arm_time_constants)
    fallback = settling_estimate_s(detector.conveyor, n_tau if n_tau > 0
                                   else FALLBACK_TIME_CONSTANTS)
    block = nb * dt
    out = {"floor_s": floor, "conveyor_estimate_s": fallback, "block_s": block,
           "window_s": nw * nb * dt}
    if ref.size == 0 or not np.all(np.isfinite(ref)) or float(ref.max()) <= 0.0:
        # nothing to measure against (no signal in the reference): the conveyor's estimate
        return {**out, "arm_time_s": max(floor, fallback), "settled_s": [], "measured_s": None,
                "margin_s": 0.0, "source": "conveyor estimate", "envelope": None,
                "reference_median": None, "reference_max": None}
    med = float(np.median(ref))
    envelope = max(med + ARM_MARGIN * (float(ref.max()) - med), ARM_RATIO * float(ref.max()))
    settled, seen = [], []
    for t0, t1, m, ref_from in per_run:
        over = np.flatnonzero(m > envelope)
        t_r = float(t1[over[-1]]) if over.size else float(t0[0])
        if t_r >= ref_from:
            raise ConfigError(f"nominal recording: the start-up transient has not settled by "
                              f"{ref_from:.1f} s, the middle of the run; record longer nominal "
                              "runs")
        settled.append(t_r)
        seen.append(over.size > 0)
    margin = arming_margin_s([t for t, v in zip(settled, seen, strict=True) if v],
                             nw * nb * dt, block)
    arm = max(floor, max(settled) + margin, fallback if n_tau > 0 else 0.0)
    return {**out, "arm_time_s": arm, "settled_s": settled, "measured_s": max(settled),
            "runs_with_excess": int(sum(seen)), "margin_s": margin, "source": "measured",
            "envelope": envelope,
            "reference_median": med, "reference_max": float(ref.max())}


def measure_drive_arming(detector: Detector, drives: list[tuple[np.ndarray, np.ndarray]]
                         ) -> dict[str, Any]:
    """When the drive residual streams have settled after start-up, on nominal runs.

    The drive residuals (:func:`drive_stream` of the torques and speeds, T x 4) of each run,
    each column over its rms over the runs' second halves, go through :func:`measure_arming`
    with the moving window one block long (``settings.arm_block_s``): the drives' start-up
    transient is thousands of times their nominal level for about a second (paper_lab:
    speed residuals ~2e4 x at 0.5 s, nominal from 1.25 s), and a 2 s window would hold
    it 2 s longer.  On a long conveyor it lasts: on field_300m the drive residuals settle
    1.75-12.25 s after start, varying from run to run, where the tension innovations have by
    ~4 s (and the drive channels' CUSUM alarmed in the half second after arming at 7.09 s).

    Parameters
    ----------
    detector : the detector (dt, block length, floor).
    drives : per nominal run, (time (T,), drive signals (T, 4), :func:`drive_columns`).

    Returns
    -------
    dict
        :func:`measure_arming`'s result on the drive residuals.

    Raises
    ------
    ConfigError
        As :func:`measure_arming`, naming the drive residuals.
    """
    streams = [(t, drive_stream(d)) for t, d in drives]
    half = [x[t >= 0.5 * t[-1]] for t, x in streams]
    rms = np.sqrt(sum((h * h).sum(axis=0) for h in half) / sum(h.shape[0] for h in half))
    rms = np.where(rms > 0, rms, 1.0)
    try:
        return measure_arming(detector, [(t, x / rms) for t, x in streams],
                              window_s=detector.settings.arm_block_s)
    except ConfigError as exc:
        raise ConfigError(f"drive residuals: {exc}") from None


def _side_window_sd(detector: Detector, whitened: list[np.ndarray],
                    norm: dict[str, Any]) -> dict[str, float]:
    """Nominal sd of each side's excess innovation energy summed over SIDE_WINDOW samples.

    The excess of side s over samples k0..k1 is sum_k sum_{c in s} (w_c(k)^2 - mean_c); the
    detector scales this sd by sqrt(L / SIDE_WINDOW) for a window of L samples (see
    :meth:`Detector.side_excess_z`).  Measured, not derived: the prototype's innovations are
    neither white nor Gaussian.
    """
    mu = np.asarray(norm["channel_mean"])
    out = {}
    for s in detector.sides:
        cols = [i for i, (sd, _) in enumerate(detector.channels) if sd == s]
        sums = []
        for w in whitened:
            x = (np.nan_to_num(w[:, cols]) ** 2 - mu[cols]).sum(axis=1)
            c = np.concatenate([[0.0], np.cumsum(x)])
            win = c[SIDE_WINDOW:] - c[:-SIDE_WINDOW]
            sums.append(win[::SIDE_WINDOW // 2])
        out[s] = float(np.std(np.concatenate(sums)) + 1e-9)
    return out




def unreferenced_speed_range(rec: Recording, omega0: float, k_arm: int,
                             tolerance: float = 0.03) -> tuple[float, float] | None:
    """For a recording without a speed set point (:func:`drive_columns`): the range (min, max)
    of its head sprocket speed after sample ``k_arm``, over the steady speed ``omega0``
    (100-sample means), when it leaves 1 +- ``tolerance``; else None (also with a set point).
    A speed change without the set point moves the speed residuals like a fault."""
    if getattr(rec, "speed_setpoint", None) is not None:
        return None
    w = np.asarray(rec.drive["speed_head"], dtype=float)[k_arm:]
    w = w[np.isfinite(w)]
    if w.size < 100 or not omega0 > 0:
        return None
    c = np.concatenate([[0.0], np.cumsum(w)])
    m = (c[100:] - c[:-100]) / 100 / omega0
    lo, hi = float(m.min()), float(m.max())
    return (lo, hi) if (lo < 1 - tolerance or hi > 1 + tolerance) else None


def uncalibrated_speed_range(rec: Recording, norm: dict[str, Any], omega0: float, k_arm: int,
                             tolerance: float = 0.03) -> tuple[float, float] | None:
    """For a recording with a speed set point: the range (min, max) of its set point over the
    steady speed ``omega0`` after sample ``k_arm`` when it leaves the range the calibration's
    nominal runs covered (``norm["speed_range"]``; steady speed, 1.0, for a calibration
    without set points) by more than ``tolerance``; else None.  The drive residuals' spread
    and tails change with the speed, so the thresholds hold only at the speeds calibrated."""
    r = setpoint_ratio(rec, omega0)
    if r is None or r.size <= k_arm:
        return None
    lo, hi = float(r[k_arm:].min()), float(r[k_arm:].max())
    c_lo, c_hi = norm.get("speed_range", (1.0, 1.0))
    return (lo, hi) if (lo < c_lo - tolerance or hi > c_hi + tolerance) else None






def setpoint_ratio(rec: Any, omega0: float) -> np.ndarray | None:
    """(T,) the recording's drive speed set point over the steady speed ``omega0`` (rad/s over
    rad/s), or None without a set point."""
    sp = getattr(rec, "speed_setpoint", None)
    return None if sp is None else np.asarray(sp, dtype=float) / omega0


def fit_channel_ar(streams: list[np.ndarray], order: int,
                   what: str = "settings.drive_ar_order") -> np.ndarray:
    """(D, order) autoregressive coefficients a of each channel of armed nominal streams
    (T_i, D) (the drive residuals, or the whitened innovations): Yule-Walker equations on the
    autocovariances pooled over the runs (each run's own mean removed),
    x_k = sum_i a_i x_(k-i) + e_k.  ``what`` names the setting in errors.

    The drive residuals (:func:`drive_stream`) are coloured: on paper_lab the speed residuals'
    autocorrelation is 0.59 at lag 1 and 0.33 at lag 20 (the torques' 0.2 and 0.04), so their
    squared stream stays above its mean for long stretches and the CUSUM on it climbs far
    higher than on a white channel (10 s maxima: median 68 against 11); :func:`ar_whiten`
    with these coefficients takes that colour out."""
    from scipy.linalg import solve_toeplitz

    if not (isinstance(order, int) and order >= 1):
        raise ConfigError(f"{what}: must be an integer >= 1 (got {order!r})")
    d = streams[0].shape[1]
    r = np.zeros((order + 1, d))
    n = 0
    for x in streams:
        x = x - x.mean(axis=0)
        if x.shape[0] <= order:
            continue
        for lag in range(order + 1):
            r[lag] += (x[: x.shape[0] - lag] * x[lag:]).sum(axis=0)
        n += x.shape[0]
    if n == 0 or not np.all(r[0] > 0):
        raise ConfigError(f"calibrate ({what}): the streams are constant or too short to fit "
                          f"their AR({order}) whitening filter")
    return np.stack([solve_toeplitz(r[:order, j], r[1:, j]) for j in range(d)])


def fit_innov_nuisance(streams: list[np.ndarray], channels: list[tuple[str, int]],
                       rank: int, window: int, setting: str = "innov_nuisance_rank"
                       ) -> tuple[dict[str, list], dict[str, list]]:
    """Slow nuisance directions of whitened innovations, per chain side.

    ``streams`` are armed nominal innovations (T_i, C), channels ``channels`` ((side, point)
    per column).  For each side, the means over consecutive ``window``-sample blocks of that
    side's channels (each run's own, NaN counted 0) give the covariance of the innovations'
    slow part, ``window`` x it being the identity for white noise; its ``rank`` principal axes
    are the directions the observer's misfit of slow nominal changes (coal load) shows in.
    Returns ({side: (q, rank) orthonormal basis as lists}, {side: the largest variances of
    the means in units of white noise's, ``rank`` + 3 of them, as a diagnostic}).
    ``setting`` names the setting ``rank`` comes from in the errors.

    Raises
    ------
    ConfigError
        If ``rank`` is not below a side's number of channels, or the runs are shorter than
        a few windows.
    """
    bases: dict[str, list] = {}
    var: dict[str, list] = {}
    for side in dict.fromkeys(s for s, _ in channels):
        cols = [i for i, (s, _) in enumerate(channels) if s == side]
        if not 0 < rank < len(cols):
            raise ConfigError(f"settings.{setting}: {rank} must be below the "
                              f"{len(cols)} channels of the {side} side")
        blocks = []
        for x in streams:
            x = np.nan_to_num(np.asarray(x, dtype=float)[:, cols])
            nb = x.shape[0] // window
            if nb:
                blocks.append(x[:nb * window].reshape(nb, window, len(cols)).mean(axis=1))
        m = np.concatenate(blocks) if blocks else np.zeros((0, len(cols)))
        if m.shape[0] < 4 * len(cols):
            raise ConfigError(f"calibrate (settings.{setting}): {m.shape[0]} blocks "
                              f"of {window} samples on the {side} side, need at least "
                              f"{4 * len(cols)}: record longer nominal runs or shorten "
                              "settings.innov_nuisance_window_s")
        ev, vec = np.linalg.eigh(m.T @ m / m.shape[0])
        order = np.argsort(ev)[::-1]
        basis = vec[:, order[:rank]]
        basis *= np.where(basis[np.argmax(np.abs(basis), axis=0), range(rank)] < 0, -1.0, 1.0)
        bases[side] = basis.tolist()
        var[side] = (ev[order[:rank + 3]] * window).tolist()
    return bases, var








def _drive_norm(drives: list[tuple[np.ndarray, int]]) -> dict[str, Any]:
    """Nominal sd of :func:`drive_shift` per drive signal, and the largest nominal shift in sd
    units (windows 10..80 samples after a pseudo-onset every 20 samples)."""
    shifts = []
    for d, k_arm in drives:
        k0 = np.arange(max(k_arm, DRIVE_REF + DRIVE_GAP), d.shape[0] - 81, 20)
        for lag in (10, 20, 40, 80):
            shifts.append(drive_shift(d, k0, k0 + lag))
    x = np.concatenate(shifts)
    sd = x.std(axis=0) + 1e-12
    return {"drive_sd": sd.tolist(), "drive_z_max": float(np.abs(x / sd).max())}


def _check_nominal_length(detector: Detector, rec: Any, number: int) -> None:
    """Refuse a nominal recording too short for the arming measurement
    (:func:`measure_arming`: a stationary second half of ``2 ARM_WINDOW_S`` at least, after
    the arming floor plus ``ARM_WINDOW_S``), its time measured from its first sample; the
    message says how long it is and how long it must be."""
    if not isinstance(rec, Recording):
        raise ConfigError("calibrate: nominal recordings must be Recording objects")
    t = rec.time
    t_end = float(t[-1] - t[0])
    floor = detector.arm_floor_s
    ref_from = max(0.5 * t_end, floor)
    if t_end - ref_from < 2 * ARM_WINDOW_S or ref_from - floor < ARM_WINDOW_S:
        need = 2 * max(2 * ARM_WINDOW_S, floor + ARM_WINDOW_S)
        raise ConfigError(f"nominal recording {number}: {t.size * detector.dt:.3g} s long "
                          f"({t.size} sample{'' if t.size == 1 else 's'}), too short to "
                          "calibrate on: "
                          f"measuring when the detector arms (at {floor:.2f} s after the start "
                          f"at the earliest) needs {need:.2f} s from its first sample, a "
                          f"stationary second half of >= {2 * ARM_WINDOW_S:g} s: record longer "
                          "runs")


def calibrate(detector: Detector, recordings, *, target_mtbfa_s: float = DEFAULT_MTBFA_S,
              progress: bool = False, bank: Any = None) -> Calibration:
    """Calibrate ``detector`` on nominal ``recordings`` (an iterable of :class:`Recording`).

    ``bank``, if given, is called with the detector once its arming instant is measured and
    returns the hypothesis bank (its signatures are measured in steady running, so after the
    arming measurement); the bank is set on the detector and the jam test
    (:meth:`Detector.jam_statistic`) is calibrated too, if the layout can see a jam at all
    (``JAM_TEST_FACTOR``, ``JAM_TEST_MIN_SHARE``; ``extra["jam_test"]`` says which).  Without
    a bank the calibration has no jam threshold and the jam test is off.  The tests share the
    target: each is calibrated for (number of tests) x the target mean time between false
    alarms.
    Sets ``detector.calibration`` and returns it.

    Every time is measured from each recording's first sample
    (:meth:`~chainwatch.recording.Recording.rebased`).  A recording too short for the arming
    measurement is refused before any work on it (a list or tuple of recordings: before any
    work at all).
    """
    if isinstance(recordings, list | tuple):
        for number, rec in enumerate(recordings, 1):
            _check_nominal_length(detector, rec, number)
    detector.calibration = None  # a previous calibration's arming instant must not apply
    whitened, recs_t, arms, monitored, full = [], [], [], [], []
    omega0 = detector.conveyor.spec.drives.head.speed_rad_s
    base_paths = []
    drives: list[tuple[np.ndarray, int]] = []
    ratios: list[np.ndarray | None] = []  # armed set point / steady speed, per run
    total = 0.0
    runs = []
    lowest: list[np.ndarray] = []  # per run, (T,) the lowest estimated tension over the ring
    for number, rec in enumerate(recordings, 1):
        _check_nominal_length(detector, rec, number)
        rec = rec.rebased()  # times from its first sample
        res = detector.residuals(rec)
        w = np.concatenate([res[s].whitened for s in detector.sides], axis=1)
        # copies, not views: a column view would keep the (T, n) estimate (and the drive
        # columns the whole recording) alive, ~0.5 GB per 2-minute run - calibration on hours
        # of nominal running must hold only what it uses
        mon = {s: res[s].tensions[:, to_index(detector.monitored_point, detector.conveyor.n)].copy()
               for s in detector.sides}
        lowest.append(np.min([res[s].tensions.min(axis=1) for s in detector.sides], axis=0))
        drive = {k: np.array(v, dtype=float) for k, v in rec.drive.items()}
        sp = None if rec.speed_setpoint is None else rec.speed_setpoint.copy()
        runs.append((rec.time.copy(), w, mon, SimpleNamespace(drive=drive, time=rec.time.copy(),
                                                              speed_setpoint=sp)))
        del res, rec
    if not runs:
        raise ConfigError("calibrate: at least one nominal recording is needed")
    arming = measure_arming(detector, [(t, w) for t, w, _, _ in runs])
    # the drive channels are tested too: armed once their start-up transient has settled also
    cols = [drive_columns(r) for *_, r in runs]
    drive_arming = measure_drive_arming(detector, [(r[0], c) for r, c in zip(runs, cols,
                                                                             strict=True)])
    arming["tension_arm_time_s"] = arming["arm_time_s"]
    arming["drive"] = drive_arming
    arming["arm_time_s"] = max(arming["arm_time_s"], drive_arming["arm_time_s"])
    arming["measured_arm_time_s"] = arming["arm_time_s"]
    given = detector.settings.arm_time_s
    if given is not None:
        if given < detector.arm_floor_s - 1e-9:
            raise ConfigError(f"settings.arm_time_s: {given:g} s is before the end of the "
                              f"start-up ramp + settings.arm_delay_s ({detector.arm_floor_s:.2f}"
                              " s); lower arm_delay_s too to arm that early")
        arming["given_s"] = float(given)  # the thresholds are fitted from it on
    arming["arm_time_s"] = float(given if given is not None else arming["arm_time_s"])
    detector.settings = detector.settings.replace(arm_time_s=arming["arm_time_s"])
    st: DetectorSettings = detector.settings
    for number, (t_run, *_) in enumerate(runs, 1):  # before the fits and the bank
        n_armed = t_run.size - detector.arm_index(t_run)
        if n_armed < 100:
            raise ConfigError(f"nominal recording {number}: {t_run.size * detector.dt:.3g} s "
                              f"long, only "
                              f"{max(n_armed, 0)} samples after the detector arms at "
                              f"{detector.arm_time_s:.2f} s after its start (100 needed): "
                              "record longer runs")

    def armed_innovations(rs: list[tuple]) -> list[np.ndarray]:  # each run's armed samples
        return [w[detector.arm_index(t):] for t, w, _, _ in rs]

    nuisance = None
    if st.innov_nuisance_rank > 0:
        # the innovations' slow nuisance directions (settings.innov_nuisance_rank), fitted on
        # the armed nominal innovations and projected out before everything else, the
        # time-whitening filters' fit included (Detector.innov_proj)
        nuisance = fit_innov_nuisance(armed_innovations(runs),
                                      detector.channels, st.innov_nuisance_rank,
                                      detector.windows.innov_nuisance_window)
        detector.innov_proj = nuisance_projection(nuisance[0], detector.channels)
        runs = [(t, detector.time_whiten(w), mon, rec) for t, w, mon, rec in runs]
    innov_ar = None
    if st.innov_ar_order > 0:
        # the innovations' time-whitening filters (settings.innov_ar_order), fitted on the armed
        # nominal innovations; from here on every test sees the filtered innovations and the
        # bank its filtered signatures (Detector.innov_ar)
        ks = [detector.arm_index(t) for t, *_ in runs]
        ar = fit_channel_ar([w[k:] for (_, w, _, _), k in zip(runs, ks, strict=True)],
                            st.innov_ar_order, "settings.innov_ar_order")
        white = [ar_whiten(w, ar) for _, w, _, _ in runs]
        sd = np.sqrt(sum((x[k:] ** 2).sum(axis=0) for x, k in zip(white, ks, strict=True))
                     / sum(x.shape[0] - k for x, k in zip(white, ks, strict=True))) + 1e-12
        runs = [(t, x / sd, mon, rec) for x, (t, _, mon, rec) in zip(white, runs, strict=True)]
        del white
        innov_ar = (ar, sd)
        detector.innov_ar = innov_ar
    if bank is not None:
        detector.bank = bank(detector)
    jam_on = (detector.bank is not None and detector.windows.jam_stride > 0
              and bool(np.any(detector.bank.kind == "jam")))

    def project_jam_nuisance(rank: int, armed: list[np.ndarray], min_var: float = 0.0
                             ) -> tuple[tuple[dict, dict] | None, dict]:
        # the jam test's own nuisance directions (settings.jam_nuisance_rank), fitted on the
        # armed innovations as the tests see them; only the jam test projects them out
        # (Detector.jam_bank), and its detectability below is judged with them gone.  Only
        # the sides whose first direction's variance reaches min_var are kept (None if no
        # side does); returned with every side's variances
        bases, var = fit_innov_nuisance(armed, detector.channels, rank,
                                        detector.windows.innov_nuisance_window, "jam_nuisance_rank")
        keep = [sd for sd in bases if var[sd][0] >= min_var]
        if not keep:
            return None, var
        detector.jam_proj = nuisance_projection({sd: bases[sd] for sd in keep},
                                                detector.channels)
        return ({sd: bases[sd] for sd in keep}, {sd: var[sd] for sd in keep}), var

    jam_nuisance = None  # (detector.jam_proj is None: the calibration was cleared above)
    if jam_on and st.jam_nuisance_rank > 0:
        jam_nuisance = project_jam_nuisance(st.jam_nuisance_rank, armed_innovations(runs))[0]
    jam_note = "off: no jam hypotheses in the bank, or jam_stride_s 0"

    def seen_over(n: int, factor: float = JAM_TEST_FACTOR) -> float:
        # share of the positions a x factor jam is detectable at over n samples, on the bank
        # as the jam tests see it (detector.jam_bank, with their nuisance projection if any)
        return jam_detectability(detector.jam_bank, (factor,), target_mtbfa_s=target_mtbfa_s,
                                 span_s=n * detector.dt)[f"x{factor}"]["share"]

    if jam_on:
        # a test that cannot detect anything only adds false alarms: the jam test runs where
        # the layout can see the paper's stiffest jam at all (bank.jam_detectability) over its
        # own 60 ms.  Tried and dropped: judging that over the 0.25 s a jam-test alarm is
        # decided on turns the test on at paper_lab q = 3 (x2.0 visible at 24 % of the
        # positions); it then found 2 of 30 jams (x1.5 / x2.0, 0.9-1.0 s late) and raised a
        # false alarm in 1.48 h of held-out nominal running (none without it)
        span = detector.jam_span()  # the test's span (settings.jam_span_s): judged over it
        seen = seen_over(span)
        jam_on = seen >= JAM_TEST_MIN_SHARE
        jam_note = (f"{'on' if jam_on else 'off'}: a x{JAM_TEST_FACTOR} jam is physically "
                    f"detectable at {seen * 100:.0f} % of the positions over the test's "
                    f"{span * detector.dt:g} s (the test runs from "
                    f"{JAM_TEST_MIN_SHARE * 100:.0f} %)")
        long_span = round(JAM_LONG_SPAN_S / detector.dt)
        auto = (st.jam_auto_span and st.jam_span_s == 0 and st.jam_nuisance_rank == 0
                and min(map(len, detector.sensors.values())) >= 2)
        if not jam_on and span < long_span and auto:
            # settings.jam_auto_span: the test over JAM_LONG_SPAN_S with each side's slowest
            # direction (the coal load's) out of it, where that sees the jam (paper_lab q = 3:
            # x2.0 at 20 % of the positions, held-out tail as fitted; docs/fault-detection.md)
            seen_long = seen_over(long_span)
            # only the sides whose slowest direction is a nuisance (JAM_NUISANCE_MIN_VAR)
            jam_nuisance, nvar = project_jam_nuisance(1, armed_innovations(runs),
                                                      JAM_NUISANCE_MIN_VAR)
            strong = list(jam_nuisance[0]) if jam_nuisance else []
            seen_auto = seen_over(long_span)
            if strong:
                how = (f"at {seen_auto * 100:.0f} % with the slowest direction projected out "
                       f"on the {' and '.join(strong)} side")
            else:
                how = ("with no slow direction to project out (the slowest's variance in "
                       f"{st.innov_nuisance_window_s:g} s means "
                       + ", ".join(f"{sd} {v[0]:.1f}" for sd, v in nvar.items())
                       + f" x white noise's, under {JAM_NUISANCE_MIN_VAR:g})")
            if seen_auto >= JAM_TEST_MIN_SHARE:
                st = st.replace(jam_span_s=JAM_LONG_SPAN_S,
                                jam_nuisance_rank=1 if strong else 0)
                detector.settings = st
                jam_on = True
                jam_note = (f"on (settings.jam_auto_span): a x{JAM_TEST_FACTOR} jam is "
                            f"physically detectable at {seen * 100:.0f} % of the positions "
                            f"over the bank's {span * detector.dt:g} s, at "
                            f"{seen_long * 100:.0f} % over {JAM_LONG_SPAN_S:g} s, {how}: the "
                            f"test runs so (settings.jam_span_s = {JAM_LONG_SPAN_S:g}, "
                            f"jam_nuisance_rank = {st.jam_nuisance_rank}; it runs from "
                            f"{JAM_TEST_MIN_SHARE * 100:.0f} %)")
            else:
                jam_nuisance = None  # (and detector.jam_proj with it, below)
                jam_note += (f"; over {JAM_LONG_SPAN_S:g} s at {seen_long * 100:.0f} %, "
                             f"{how} (settings.jam_auto_span: the test stays off)")
        elif not jam_on and span < long_span:
            seen_long = seen_over(long_span)
            if seen_long >= JAM_TEST_MIN_SHARE:
                jam_note += (f"; over {JAM_LONG_SPAN_S:g} s at {seen_long * 100:.0f} %: "
                             f"settings.jam_span_s = {JAM_LONG_SPAN_S:g} runs the test over "
                             "that span")
                if st.jam_nuisance_rank == 0 and min(map(len, detector.sensors.values())) >= 2:
                    # over 0.25 s the coal-load ramps make the test's nominal tail; with
                    # their direction projected out it is pinned (paper_lab q = 3,
                    # docs/fault-detection.md)
                    jam_note += (", with settings.jam_nuisance_rank = 1 to take the "
                                 "coal-load direction out of it")
        if jam_nuisance is not None:
            var = ", ".join(f"{sd} {v[0]:.1f}" for sd, v in jam_nuisance[1].items())
            jam_note += (f"; {st.jam_nuisance_rank} slow direction(s) a side projected out of "
                         f"it (settings.jam_nuisance_rank; the first's variance in "
                         f"{st.innov_nuisance_window_s:g} s means {var} x white noise's)")
    # the long jam test (settings.jam_long_span_s) beside the jam test, where the layout can
    # see the paper's faintest jam over its span
    long_on = False
    if jam_on and st.jam_long_span_s > 0:
        n_long = detector.jam_long_span()  # refuses a span not longer than the jam test's
        seen_faint = seen_over(n_long, JAM_LONG_FACTOR)
        long_on = seen_faint >= JAM_TEST_MIN_SHARE
        jam_note += (f"; the long jam test {'on' if long_on else 'off'}: a x{JAM_LONG_FACTOR} "
                     f"jam is physically detectable at {seen_faint * 100:.0f} % of the "
                     f"positions over its {n_long * detector.dt:g} s "
                     f"(settings.jam_long_span_s; it runs from "
                     f"{JAM_TEST_MIN_SHARE * 100:.0f} %)")
    if not long_on and st.jam_long_span_s > 0:  # stored as it runs: off
        st = st.replace(jam_long_span_s=0.0)
        detector.settings = st
    # the matched-filter fault tests (settings.break_window_s, stuck_window_s), opt-in
    fault_on = []
    for kind, name in FAULT_TEST_WINDOWS.items():
        win = getattr(detector.windows, name)
        if win > 0 and detector.bank is not None and win > detector.bank.window:
            raise ConfigError(f"settings.{name}_s: {win * detector.dt:g} s is longer than the "
                              f"bank's window ({detector.bank.window * detector.dt:g} s)")
        if win > 0 and detector.bank is not None and np.any(detector.bank.kind == kind):
            fault_on.append(kind)
    n_tests = 2 + int(jam_on) + int(long_on) + len(fault_on)
    for (time, w, mon, rec), dcols in zip(runs, cols, strict=True):
        k_arm = detector.arm_index(time)
        if rec.time.size - k_arm < 100:
            raise ConfigError(f"nominal recording: only {rec.time.size - k_arm} samples after "
                              f"arming at {rec.time[min(k_arm, rec.time.size - 1)]:.2f} s; "
                              "record longer runs")
        whitened.append(w[k_arm:])
        full.append((w, k_arm, detector.init_window(rec.time)))
        total += (rec.time.size - k_arm) * detector.dt
        base_paths.append(baseline_paths(rec, mon, k_arm, detector.dt, omega0))
        recs_t.append(rec.time)
        drives.append((dcols, k_arm))
        r = setpoint_ratio(rec, omega0)
        ratios.append(None if r is None else r[k_arm:])
        arms.append(k_arm)
        monitored.append(mon)
    del runs, cols
    # the drive residual channels (detector.drive_residuals): whitened in time by their AR
    # filters (settings.drive_ar_order > 0) and scaled by their nominal sd
    raw = [drive_stream(d) for d, _ in drives]  # whole runs (the tests start before arming)
    if st.drive_ar_order > 0:
        drive_ar = fit_channel_ar([r[k_arm:] for r, (_, k_arm) in zip(raw, drives,
                                                                       strict=True)],
                                  st.drive_ar_order)
        raw = [ar_whiten(r, drive_ar) for r in raw]
    armed = [r[k_arm:] for r, (_, k_arm) in zip(raw, drives, strict=True)]
    n_raw = sum(r.shape[0] for r in armed)
    m_raw = sum(r.sum(axis=0) for r in armed) / n_raw
    sd_raw = np.sqrt(sum(((r - m_raw) ** 2).sum(axis=0) for r in armed) / n_raw) + 1e-12
    drive_x = [r / sd_raw for r in raw]  # = detector.drive_residuals of each run
    del armed, raw
    # nominal means and sds, accumulated run by run (no copy of all the armed samples); the
    # channel stream has the C tension channels, then the 4 drive channels
    c = whitened[0].shape[1]
    cd = c + len(DRIVE_STREAMS)
    cnt, s_e, s_e2 = 0, 0.0, 0.0
    s_c, s_c2 = np.zeros(cd), np.zeros(cd)
    for wa, xa, (_, k_arm) in zip(whitened, drive_x, drives, strict=True):
        xa = xa[k_arm:]
        sq = np.nan_to_num(wa) ** 2
        e = (sq.sum(axis=1) - c) / np.sqrt(2 * c)
        cnt += e.size
        s_e, s_e2 = s_e + float(e.sum()), s_e2 + float((e * e).sum())
        sq = np.concatenate([sq, xa * xa], axis=1)
        s_c += sq.sum(axis=0)
        s_c2 += (sq * sq).sum(axis=0)
    mean_e, mean_c = s_e / cnt, s_c / cnt
    norm = {"energy_mean": mean_e,
            "energy_sd": float(np.sqrt(max(s_e2 / cnt - mean_e ** 2, 0.0)) + 1e-9),
            "channel_mean": mean_c.tolist(),
            "channel_sd": (np.sqrt(np.maximum(s_c2 / cnt - mean_c ** 2, 0.0)) + 1e-9).tolist()}
    norm["drive_stream_sd"] = sd_raw.tolist()
    if innov_ar is not None:
        norm["innov_ar"], norm["innov_ar_sd"] = innov_ar[0].tolist(), innov_ar[1].tolist()
    if nuisance is not None:
        norm["innov_nuisance"], norm["innov_nuisance_var"] = nuisance
    if jam_nuisance is not None and jam_on:
        norm["jam_nuisance"], norm["jam_nuisance_var"] = jam_nuisance
    else:
        detector.jam_proj = None
    if st.drive_ar_order > 0:
        norm["drive_ar"] = drive_ar.tolist()
    norm["side_window_sd"] = _side_window_sd(detector, whitened, norm)
    norm.update(_drive_norm(drives))

    pe, pcm, pj, pjl = [], [], [], []
    pf: dict[str, list[np.ndarray]] = {kind: [] for kind in fault_on}
    for (w, k_arm, init), x in zip(full, drive_x, strict=True):
        ee, ch, scale = detector.statistics(w, norm, init, x, with_scale=True)
        pe.append(cusum_path(ee[k_arm:], st.energy_drift, "up"))
        pcm.append(cusum_path(ch[k_arm:], st.channel_drift, "up"))
        if jam_on:  # the jam test's statistic (evaluated every jam_stride samples)
            pj.append(detector.jam_statistic(w, k_arm, scale, init[0])[1])
        if long_on:
            pjl.append(detector.jam_long_statistic(w, k_arm, scale, init[0])[1])
        for kind in fault_on:  # the fault tests' (every sample)
            pf[kind].append(detector.fault_statistic(kind, w, k_arm, scale)[1])
    # Per-channel thresholds (each for (C + 4) x n_tests x the target: the tension and drive
    # channels share the channel test's budget).  Channels differ: the sensors next to a
    # sprocket see the polygon effect the linear model lacks, and their statistic reaches 2-3x
    # that of the others; one shared threshold was set by them and still too low (nominal
    # runs alarmed).  A channel whose tail fit does not extrapolate (threshold at its nominal
    # maximum) gets CHANNEL_MARGIN x that.  These thresholds only weigh the channels against
    # each other, so they keep the exponential fit's own estimate: a generalised Pareto fit
    # gives the drive channels (whose excursions are the coal swings' responses) shapes up to
    # its limit and weights of 0.01, blinding the drive channels that see a q = 3 breakage
    # first.  The combined statistic's threshold below has the heavier tail and the bound.
    h_c = np.zeros(cd)
    for j in range(cd):
        cj = calibrate_threshold([p[:, j] for p in pcm], detector.dt, st.channel_drift, "up",
                                 n_tests * cd * target_mtbfa_s, min_excursions=10,
                                 base_quantile=TAIL_QUANTILE, tail="exponential",
                                 confidence=0.0, few="bound")
        h_c[j] = cj.threshold
        if cj.threshold <= cj.max_nominal * (1 + 1e-6) + 1e-12:
            h_c[j] = CHANNEL_MARGIN * cj.max_nominal
    h_ref = float(np.median(h_c))
    norm["channel_weight"] = (h_ref / h_c).tolist()
    have = [r for r in ratios if r is not None]
    if have:
        # The set-point speeds the calibration saw (armed, over the steady speed): the
        # thresholds hold there (`chainwatch detect` notes a recording outside them).  Tried and
        # dropped: drive-channel weights per 0.1 bin of the speed, each fitted on its bin's
        # path segments (at 50 % speed the speed channels' 10 s maxima reached 32.6 against
        # 17.5 at full speed, q = 3).  On paper_lab_speed_cal (0.59 h calibration, 120-670 s a
        # bin) the weights rose up to 2x where a bin looked quiet, and the held-out channel
        # tail got heavier: 26 / 15 / 8 excursions seen where 10 / 3 / 1 were expected
        # (13 / 4 / 4 with one weight per channel), held-out fit 7.1 h (12.4 h); the
        # per-speed differences were mostly the sampling noise of the drive channels' heavy
        # tails.  One weight per channel, set by its tail over all the speeds, is kept.
        norm["speed_range"] = [min(float(r.min()) for r in have),
                               max(float(r.max()) for r in have)]
    pc = [(p * np.asarray(norm["channel_weight"])).max(axis=1) for p in pcm]
    cal_e = calibrate_threshold(pe, detector.dt, st.energy_drift, "up", n_tests * target_mtbfa_s,
                                min_excursions=10, base_quantile=TAIL_QUANTILE, few="bound")
    cal_c = calibrate_threshold(pc, detector.dt, st.channel_drift, "up", n_tests * target_mtbfa_s,
                                min_excursions=10, base_quantile=TAIL_QUANTILE, few="bound")
    if cal_c.threshold < h_ref:  # keep the per-channel (Bonferroni) thresholds
        cal_c = dataclasses.replace(cal_c, threshold=h_ref)
    bases = calibrate_baselines(base_paths, detector.dt, target_mtbfa_s)
    # each test's armed paths as its tail is fitted, and their sample interval (s)
    tails = {"energy": (pe, detector.dt), "channel": (pc, detector.dt)}
    def glr_test(name: str, paths: list[np.ndarray]) -> CusumCalibration:
        # a GLR test (jam, long jam, breakage, stuck): its statistic (>= 0) minus its nominal
        # median, whose excursions above 0 give the tail, at the test's path interval
        base = float(np.median(np.concatenate(paths)))
        norm[f"{name}_base"] = base
        tails[name] = ([np.maximum(p - base, 0.0) for p in paths], detector.path_step_s(name))
        return calibrate_threshold(tails[name][0], tails[name][1], 0.0, "up",
                                   n_tests * target_mtbfa_s, min_excursions=10,
                                   base_quantile=TAIL_QUANTILE, few="bound")

    def side_kappas(key: str, span_s: float) -> None:
        # a jam test's one-side kappa over the span its alarms are decided on, and over
        # jam_defer_s more for a deferred decision (Detector._jam_fit), of the static
        # template and of the travelling one
        spans = {"": span_s} | ({"_deferred": span_s + st.jam_defer_s}
                                if st.jam_defer_s > 0 else {})
        for suffix, span in spans.items():
            norm[f"{key}{suffix}"], norm[f"{key}_travelled{suffix}"] = _jam_side_kappa(
                detector, full, drive_x, norm, span_s=span)

    cal_j = None
    if jam_on:
        cal_j = glr_test("jam", pj)
        side_kappas("jam_side_kappa", st.jam_classify_s)
    cal_jl = None
    if long_on:  # the long jam test likewise, with the one-side kappa over its span
        if not any(p.size for p in pjl):
            raise ConfigError(f"calibration: the nominal runs are too short for the long jam "
                              f"test's span ({st.jam_long_span_s:g} s after a baseline); "
                              "record longer runs or set settings.jam_long_span_s = 0")
        cal_jl = glr_test("jam_long", pjl)
        side_kappas("jam_long_side_kappa", st.jam_long_span_s)
    # the fault tests likewise, each on its own paths
    cal_f: dict[str, CusumCalibration] = {kind: glr_test(kind, pf[kind]) for kind in fault_on}
    # does half the runs' tail predict the other half's?  (sequential.split_check; a test
    # whose tail the runs do not pin is not false-alarm-calibrated, whatever its fit says)
    split = {name: split_check([excursion_maxima(p) for p in paths],
                               [p.size * step for p in paths], base_quantile=TAIL_QUANTILE)
             for name, (paths, step) in tails.items()}
    cal = Calibration(
        conveyor=detector.conveyor.name, conveyor_hash=conveyor_hash(detector.conveyor),
        sensors=detector.sensors, dt_s=detector.dt,
        stiffness_factor=detector.stiffness_factor, mass_factor=detector.mass_factor,
        settings=st.as_json(), target_mtbfa_s=target_mtbfa_s, nominal_s=total,
        n_recordings=len(whitened), norm=norm, energy=cal_e, channel=cal_c, baselines=bases,
        arming=arming, jam=cal_j, breakage=cal_f.get("breakage"), stuck=cal_f.get("stuck"),
        jam_long=cal_jl)
    cal.extra["extrapolated_mtbfa_s"] = cal.extrapolated_mtbfa_s()
    cal.extra["jam_test"] = jam_note
    cal.extra["split_check"] = split
    cal.extra["low_tension"] = low_tension_summary(
        list(zip(recs_t, lowest, strict=True)), detector)
    detector.calibration = cal
    return cal
