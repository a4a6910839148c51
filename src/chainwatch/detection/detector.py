"""The chain-fault detector: residuals -> sequential tests -> hypothesis bank -> alarms.

Pipeline on a recording (both chain sides observed, q sensors each):

1. **Residuals** (:mod:`.residuals`): one Kalman observer per side; innovations whitened with
   their steady-state covariance, stacked [left; right] into C = q_left + q_right channels.
2. **Sensor health** (rule, per channel): a reading that repeats exactly for ``flat_s``
   seconds (a live sensor with noise never does) is ``sensor-stuck``; ``dropout_s`` seconds
   of missing samples in a row (NaN, inf, or beyond the observers' outlier gate
   :func:`~chainwatch.tdea.outlier_gate_n`: no usable reading) are ``sensor-dropout``, every
   sensor failing at one sample alarmed.  The channel is then dropped (treated as missing,
   the observers use the other sensors) and monitoring goes on.
3. **Sequential tests**, armed at the calibration's arming instant ``settings.arm_time_s``
   (measured on the nominal runs as the end of the start-up transient; start-up is excluded,
   not modelled): one-sided CUSUMs (:mod:`chainwatch.sequential`) on
   (a) the normalised chi-square energy of all channels, standardised with its nominal mean and
   standard deviation (any change, fast for breakage), and (b) per channel, the standardised
   squared whitened innovation (the max over channels; fast for a fault seen by few sensors),
   with the four **drive residual channels** among them (head/tail torque and speed minus their
   mean over the 200 samples ending 5 before, over their nominal sd,
   :meth:`Detector.drive_residuals`): a fault near a sprocket moves the drives within a few
   milliseconds where no tension sensor is near (q = 3); and (c) the **jam test**, the GLR of
   the bank's best jam hypothesis over its window, or over a longer span with the signatures'
   lasting tails (``settings.jam_span_s``, :meth:`Detector.jam_statistic`), optionally with
   slow nuisance directions of the innovations projected out of it alone
   (``settings.jam_nuisance_rank``, :attr:`Detector.jam_bank`), for the slow
   few-kN changes of a stiffer link that the CUSUMs miss; and (d), opt-in
   (``settings.break_window_s``, ``settings.stuck_window_s``), the **breakage and stuck-scraper
   tests**, the same over the breakage (stuck) hypotheses' first milliseconds
   (:meth:`Detector.fault_statistic`).  Each stream's nominal sd is
   scaled with its slow level (runs noisier than the calibration average would alarm
   otherwise; the jam test's innovations likewise), and each channel has its own threshold
   (the channel CUSUMs are weighted by median threshold / channel threshold: the sensors next
   to a sprocket see the polygon effect the linear model lacks).  Thresholds come from a
   :class:`~chainwatch.detection.calibration.Calibration` for a target mean time between false
   alarms.
4. **Classification and location**: when a test fires, the windowed GLR of every hypothesis of
   the bank (:mod:`.bank`) is evaluated on the whitened innovations from around the estimated
   onset (the scraper phase, over which the bank's signatures were measured, is a nuisance
   parameter: max over the phases); the most likely gives type, side, point and severity; the
   likelihood spread gives the point range (``range_rel``: honest about the bank's training
   model being unlike the plant); the GLR fits the tension channels and the drive residual
   channels together, the latter at weight ``drive_glr_weight``; the softmax of lambda / 2 the
   confidence.  **Chain or sensor** is decided by physical witnesses a sensor fault cannot move:
   the *other* chain side's innovations (the two observers are separate; the scrapers couple the
   chains) and the drive torques/speeds, and by the bank itself.  A chain hypothesis is accepted
   only when the other side's excess innovation energy reaches ``both_sides_z``, a drive signal
   shifts beyond its nominal range, or the best chain hypothesis beats by ``chain_lambda_ratio``
   and ``chain_lambda_margin`` both the best sensor template and the widest sensor hypothesis
   (one reading disturbed by an arbitrary signal, :meth:`Detector.any_sensor_lambda`: what it
   cannot explain, no sensor fault can); until then the alarm is held back (up to
   ``max_defer_s``), after which a change confined to one side is a ``sensor`` alarm on that
   side (so sensor alarms come ~60 ms later than they could).  A sensor alarm drops the channel
   and monitoring continues; a chain alarm latches (one alarm per fault; the conveyor is
   stopped).

:meth:`Detector.run` is the detector's stream (:meth:`Detector.stream`,
:mod:`.stream`) pushed the whole recording: the same steps on samples as they arrive, each
alarm out as soon as the data deciding it is there.

Time: arming, onsets and every window are measured from the recording's first sample
(:meth:`~chainwatch.recording.Recording.rebased`), whatever its time column holds (seconds
from the run's start, or real timestamps); alarms are reported in the recording's own time
axis and, where the recording has an absolute start
(:attr:`~chainwatch.recording.Recording.start_epoch_s`), in ISO-8601 too
(:func:`~chainwatch.detection.alarms.iso_time`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.detection.alarms import Alarm, iso_time
from chainwatch.detection.bank import (
    CHAIN_TYPES,
    Bank,
    GlrCorrelation,
    GlrFit,
    glr_fit,
    glr_fit_long,
    glr_fit_travelling_jam,
    matched_filter,
    signature_tail,
    window_glr,
)
from chainwatch.detection.classify import (
    JAM_TESTS,
    _place_share,
    _run_lengths,
    _side_share,
    first_trigger,
    low_tension_spans,
    slack_before,
)
from chainwatch.detection.residuals import (
    SideObserver,
    _whiten,
    build_side_observer,
    side_residuals,
)
from chainwatch.detection.settings import FAULT_TEST_WINDOWS, DetectorSettings, SampleWindows
from chainwatch.detection.stream import DetectorStream, Horizon, recording_chunks
from chainwatch.detection.streams import (
    SIDE_WINDOW,
    ar_whiten,
    drive_columns,
    drive_shift,
    drive_stream,
    nuisance_projection,
)
from chainwatch.errors import ConfigError
from chainwatch.estimation import estimate
from chainwatch.points import arc_centre, ring_arc, ring_mean, to_index
from chainwatch.recording import Recording
from chainwatch.sequential import cusum_path
from chainwatch.tdea import outlier_gate_n

__all__ = ["DetectionResult", "Detector"]

#: Length (s) of the fault-free stretch before arming that starts the slow levels.
INIT_WINDOW_S = 1.5
#: Samples between the end of a jam-test alarm's baseline and its earliest onset searched.
JAM_BASELINE_GAP = 10
#: Anchor spacing (samples) of a travelling jam's fit (a jam test's alarm, Detector._jam_fit):
#: the link moves 0.13 contact points meanwhile on paper_lab
TRAVEL_ANCHOR_STEP = 20
#: Chain faults a jam-test alarm may be (besides a sensor fault): the slow ones.  A stuck
#: scraper's force rises over ~0.1 s; in the middle of a sensor gap with +10 % model error a
#: 25 kN one stayed below the CUSUMs' thresholds and the jam test found it first (paper_lab
#: q = 15), so a jam-test alarm is a jam, a stuck scraper or a sensor fault.
SLOW_CHAIN_TYPES = ("jam", "stuck")


@dataclass
class DetectionResult:
    """What :meth:`Detector.run` found.

    Attributes
    ----------
    alarms : list of :class:`Alarm`, in time order (the recording's own time axis).
    time : (T,) s, the recording's own time axis.
    energy_stat, channel_stat : (T,) CUSUM statistics (0 before arming).
    monitored : per side, (T,) estimated tension at the monitored point (N).
    monitored_point : 1-based.
    arm_index : first armed sample.
    info : ``masked`` ("side:point" -> first sample treated missing, of each dropped
        sensor), ``low_tension`` (:func:`~.classify.low_tension_spans`, in the recording's own
        time).
    tensions : per side, (T, n) estimated tension at every contact point 1..n (N), of which
        ``monitored`` is column ``monitored_point``; a plot of the tension at an alarm's point
        reads it here.
    """

    alarms: list[Alarm]
    time: np.ndarray
    energy_stat: np.ndarray
    channel_stat: np.ndarray
    monitored: dict[str, np.ndarray]
    monitored_point: int
    arm_index: int
    info: dict[str, Any] = field(default_factory=dict)
    tensions: dict[str, np.ndarray] = field(default_factory=dict)


class Detector:
    """Observers, sensor layout and settings for one conveyor (see the module docstring).

    Parameters
    ----------
    conveyor : Conveyor
    sensors : dict side -> 1-based sensor points (both chains for side isolation).
    dt : sample interval (s).
    stiffness_factor, mass_factor : the observers' deliberate model error.
    settings : DetectorSettings
    monitored_point : contact point whose estimated tension is reported (default n/2).
    """

    def __init__(self, conveyor: Conveyor, sensors: dict[str, list[int]], dt: float, *,
                 stiffness_factor: float = 1.0, mass_factor: float = 1.0,
                 settings: DetectorSettings | None = None,
                 monitored_point: int | None = None) -> None:
        self.conveyor = conveyor
        self.sensors = {s: [int(p) for p in v] for s, v in sensors.items() if v}
        if not self.sensors:
            raise ConfigError("sensors: the detector needs at least one tension sensor")
        for s in self.sensors:
            if s not in ("left", "right"):
                raise ConfigError(f"sensors: unknown side {s!r}")
            if s == "right" and conveyor.spec.num_chains < 2:
                raise ConfigError("sensors.right: the conveyor has a single chain")
        self.dt = float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ConfigError(f"dt: the sample interval must be a finite number of seconds > 0 "
                              f"(got {dt!r}; a recording of a single sample has no rate)")
        self.stiffness_factor = float(stiffness_factor)
        self.mass_factor = float(mass_factor)
        self.settings = settings or DetectorSettings()
        n = conveyor.n
        self.monitored_point = int(monitored_point or n // 2)
        if not 1 <= self.monitored_point <= n:
            raise ConfigError(f"monitored_point: {self.monitored_point} must be in 1..{n}")
        self.sides = [s for s in ("left", "right") if s in self.sensors]
        self.observers: dict[str, SideObserver] = {
            s: build_side_observer(conveyor, self.sensors[s], self.dt,
                                   stiffness_factor=stiffness_factor, mass_factor=mass_factor)
            for s in self.sides
        }
        self.channels = [(s, p) for s in self.sides for p in self.sensors[s]]
        self.innov_ar: tuple[np.ndarray, np.ndarray] | None = None
        self.innov_proj: np.ndarray | None = None
        self.jam_proj: np.ndarray | None = None
        self._bank: Bank | None = None
        self._calibration: Any = None

    # ------------------------------------------------------------------ time whitening
    @property
    def calibration(self) -> Any:
        """The calibration; setting it also sets the innovations' time-whitening filters it
        holds (``norm["innov_ar"]``, ``norm["innov_ar_sd"]``; :attr:`innov_ar`)."""
        return self._calibration

    @calibration.setter
    def calibration(self, cal: Any) -> None:
        self._calibration = cal
        norm = getattr(cal, "norm", None) or {}
        self.innov_ar = ((np.asarray(norm["innov_ar"], dtype=float),
                          np.asarray(norm["innov_ar_sd"], dtype=float))
                         if norm.get("innov_ar") else None)
        self.innov_proj = (nuisance_projection(norm["innov_nuisance"], self.channels)
                           if norm.get("innov_nuisance") else None)
        self.jam_proj = (nuisance_projection(norm["jam_nuisance"], self.channels)
                         if norm.get("jam_nuisance") else None)

    def _transformed(self) -> bool:
        return self.innov_ar is not None or self.innov_proj is not None

    @property
    def raw_bank(self) -> Bank | None:
        """The hypothesis bank as measured (what is saved)."""
        return self._bank

    @property
    def bank(self) -> Bank | None:
        """The hypothesis bank as the tests see it: with :attr:`innov_proj` or
        :attr:`innov_ar` set, every signature's tension channels through the same transform
        as the innovations (:meth:`time_whiten`; exact: a signature is zero before its
        onset)."""
        if self._bank is None or not self._transformed():
            return self._bank
        cache = getattr(self, "_white_bank", None)
        if (cache is None or cache[0] is not self._bank or cache[1] is not self.innov_ar
                or cache[2] is not self.innov_proj):
            bank = self._bank
            if self.innov_proj is not None:
                bank = bank.projected(self.innov_proj)
            if self.innov_ar is not None:
                bank = bank.time_whitened(*self.innov_ar)
            cache = (self._bank, self.innov_ar, self.innov_proj, bank)
            self._white_bank = cache
        return cache[3]

    @bank.setter
    def bank(self, bank: Bank | None) -> None:
        self._bank = bank

    @property
    def jam_bank(self) -> Bank | None:
        """The bank as the jam test sees it: :attr:`bank` with its tension signatures through
        the jam test's own nuisance projection :attr:`jam_proj` (``settings.jam_nuisance_rank``)
        when there is one.  The projection P is symmetric and idempotent, so the test's
        (P s) . w equals (P s) . (P w): the innovations need not be projected."""
        bank = self.bank
        if bank is None or self.jam_proj is None:
            return bank
        cache = getattr(self, "_jam_bank", None)
        if cache is None or cache[0] is not bank or cache[1] is not self.jam_proj:
            cache = (bank, self.jam_proj, bank.projected(self.jam_proj))
            self._jam_bank = cache
        return cache[2]

    def time_whiten(self, x: np.ndarray, axis: int = 0, cols: list[int] | None = None
                    ) -> np.ndarray:
        """``x`` (time along ``axis``, channels last: all C, or the channels ``cols`` of whole
        chain sides) with the nuisance directions projected out (:attr:`innov_proj`, per
        side; a missing (NaN) value counts 0 and stays missing), then through the
        innovations' time-whitening filters over their sd (:attr:`innov_ar`); ``x`` itself
        without either."""
        if not self._transformed():
            return x

        if self.innov_proj is not None:
            p = self.innov_proj if cols is None else self.innov_proj[np.ix_(cols, cols)]
            x = np.asarray(x, dtype=float)
            gone = np.isnan(x)
            x = np.nan_to_num(x) @ p
            x[gone] = np.nan
        if self.innov_ar is None:
            return x
        ar, sd = self.innov_ar
        if cols is not None:
            ar, sd = ar[cols], sd[cols]
        return ar_whiten(x, ar, axis=axis) / sd

    # ------------------------------------------------------------------ residual streams
    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @property
    def arm_floor_s(self) -> float:
        """Earliest arming instant: end of the start-up ramp + ``arm_delay_s`` (s)."""
        return self.conveyor.startup_ramp_s + self.settings.arm_delay_s

    @property
    def arm_time_s(self) -> float:
        """Arming instant (s): ``settings.arm_time_s`` as measured by the calibration (the end
        of the start-up transient on the nominal runs, never before :attr:`arm_floor_s`), or the
        floor before calibration.  A detector whose settings and calibration disagree on it is
        refused.
        """
        t = self.settings.arm_time_s
        cal = self.calibration
        t_cal = cal.settings.get("arm_time_s") if cal is not None else None
        if t is None:
            t = t_cal
        elif t_cal is not None and abs(float(t) - float(t_cal)) > 1e-9:
            raise ConfigError(f"settings.arm_time_s: the detector arms at {t:g} s, its "
                              f"calibration was made arming at {t_cal:g} s")
        return self.arm_floor_s if t is None else max(float(t), self.arm_floor_s)

    @property
    def low_tension_level_n(self) -> float:
        """Estimated tension (N) below which the detector notes the chain may be slack:
        ``settings.low_tension_fraction`` x the conveyor's pretension."""
        return self.settings.low_tension_fraction * self.conveyor.spec.tension.pretension_n

    @property
    def windows(self) -> SampleWindows:
        """The settings' windows in samples of this detector's interval (converted once per
        settings object)."""
        cache = self.__dict__.get("_windows")
        if cache is None or cache[0] is not self.settings:
            cache = (self.settings, self.settings.in_samples(self.dt))
            self.__dict__["_windows"] = cache
        return cache[1]

    def arm_index(self, time: np.ndarray) -> int:
        """First armed sample of a recording with sample times ``time`` (s from start-up)."""
        return int(np.searchsorted(time, self.arm_time_s - 1e-12))

    def _check_recording(self, rec: Recording) -> None:
        if rec.n != self.conveyor.n:
            raise ConfigError(f"recording: has {rec.n} contact points, conveyor "
                              f"'{self.conveyor.name}' has {self.conveyor.n}")
        if abs(1.0 / rec.rate_hz - self.dt) > 1e-3 * self.dt:
            raise ConfigError(f"recording: sample rate {rec.rate_hz:g} Hz, the detector was "
                              f"built for {1 / self.dt:g} Hz")

    def check_armed(self, rec: Recording) -> int:
        """First armed sample of ``rec``, its time measured from its first sample; a
        recording that ends before the detector arms (:attr:`arm_time_s`) is refused.

        Raises
        ------
        ConfigError
            Saying how long the recording is and when the detector arms.
        """
        t = rec.time
        k_arm = self.arm_index(t - t[0])
        if k_arm >= t.size:
            raise ConfigError(f"recording: {t.size * self.dt:.3g} s long ({t.size} "
                              f"sample{'' if t.size == 1 else 's'}), ends before the detector "
                              f"arms at {self.arm_time_s:.2f} s after its start: record longer "
                              "runs")
        return k_arm

    def residuals(self, rec: Recording, masked: dict[tuple[str, int], int] | None = None):
        """Per-side residuals; ``masked`` maps (side, point) -> first sample treated missing."""
        self._check_recording(rec)
        out = {}
        for s in self.sides:
            obs = self.observers[s]
            if masked and any(k[0] == s for k in masked):
                rec = _masked_copy(rec, s, {p: k0 for (sd, p), k0 in masked.items() if sd == s})
            out[s] = side_residuals(obs, self.conveyor, rec, s)
            if self._transformed():
                cols = [i for i, (sd, _) in enumerate(self.channels) if sd == s]
                out[s] = dataclasses.replace(out[s], whitened=self.time_whiten(
                    out[s].whitened, cols=cols))
        return out

    def whitened_stack(self, rec: Recording) -> np.ndarray:
        """(T, C) whitened innovations of all channels, [left; right]."""
        res = self.residuals(rec)
        return np.concatenate([res[s].whitened for s in self.sides], axis=1)

    def sensor_signature(self, channel: int, window: int, *, ramp: bool = False) -> np.ndarray:
        """(W, C) whitened innovation response to a unit bias step (or 1 N/s ramp) in a channel."""
        side, _ = self.channels[channel]
        obs = self.observers[side]
        j = channel - self.channels.index((side, self.sensors[side][0]))
        q = len(self.sensors[side])
        y = np.zeros((window, q))
        y[:, j] = np.arange(window) * self.dt if ramp else 1.0
        res = estimate(obs.compiled, y, np.zeros((window, 2)),
                       z0=np.zeros(obs.setup.observer.n_states))
        out = np.zeros((window, self.n_channels))
        c0 = self.channels.index((side, self.sensors[side][0]))
        out[:, c0:c0 + q] = res.innovations @ obs.s_inv_sqrt.T
        return out

    def _impulse_responses(self, window: int) -> np.ndarray:
        """(C, W, C) whitened innovation response to a unit impulse in each channel's reading."""
        cache = getattr(self, "_impulse_cache", None)
        key = (self.innov_ar, self.innov_proj)
        if (cache is None or cache[0][0] is not key[0] or cache[0][1] is not key[1]
                or cache[1].shape[1] < window):
            steps = [self.sensor_signature(c, window) for c in range(self.n_channels)]
            imp = np.stack([np.diff(st, axis=0, prepend=0.0) for st in steps])
            cache = (key, self.time_whiten(imp, axis=1))
            self._impulse_cache = cache
        return cache[1][:, :window]

    def any_sensor_lambda(self, w: np.ndarray, k0: int, k1: int,
                          exclude: set[int] | None = None,
                          candidates: int = 4) -> tuple[float, int]:
        """GLR of the widest sensor hypothesis over samples k0..k1: one channel's reading
        disturbed by an *arbitrary* signal (any waveform, one free value a sample), fitted by
        least squares on the observers' impulse responses; returns (lambda, channel).

        Every sensor fault (bias, drift, noise burst, spikes, a wrong gain) is a special case, so
        a chain hypothesis that beats this one explains a pattern no single sensor can make.
        The channels tried are the ``candidates`` with the largest innovation energy over the
        window (a disturbed reading shows most in its own channel); the fit uses the channels of
        that channel's side (the other side's observer never sees it).
        """
        seg = np.nan_to_num(w[k0:k1 + 1])
        n_len = seg.shape[0]
        if n_len <= 0:
            return 0.0, -1
        imp = self._impulse_responses(n_len)
        energy = (seg * seg).sum(axis=0)
        order = [int(c) for c in np.argsort(-energy) if not exclude or int(c) not in exclude]
        best, arg = 0.0, -1
        for c in order[:candidates]:
            cols = [i for i, (sd, _) in enumerate(self.channels) if sd == self.channels[c][0]]
            basis = np.zeros((n_len, n_len, len(cols)))
            for i in range(n_len):
                basis[i, i:] = imp[c, :n_len - i][:, cols]
            b = basis.reshape(n_len, -1).T
            d = seg[:, cols].ravel()
            coef, *_ = np.linalg.lstsq(b, d, rcond=None)
            fit = b @ coef
            lam = float(fit @ fit)
            if lam > best:
                best, arg = lam, c
        return best, arg

    def channel_weight(self, norm: dict[str, Any]) -> np.ndarray:
        """(C,) weights of the per-channel CUSUMs (median threshold / channel threshold)."""
        wts = norm.get("channel_weight")
        return np.ones(self.n_channels) if wts is None else np.asarray(wts)

    def drive_z(self, drive: np.ndarray | None, k0: int, k1: int) -> float:
        """Largest shift of the drive torques/speeds since before k0, in nominal sd units."""
        norm = self.calibration.norm
        if drive is None or "drive_sd" not in norm:
            return 0.0

        return float(np.max(np.abs(drive_shift(drive, k0, k1)[0]
                                   / np.asarray(norm["drive_sd"]))))

    def side_excess_z(self, w: np.ndarray, k0: int, k1: int) -> dict[str, float]:
        """Per side, the excess innovation energy over samples k0..k1 in nominal sd units."""
        norm = self.calibration.norm
        sdw = norm.get("side_window_sd")
        if not sdw:
            return {}

        mu = np.asarray(norm["channel_mean"])[:self.n_channels]  # tension channels
        seg = np.nan_to_num(w[k0:k1 + 1])
        ex = (seg * seg).sum(axis=0) - seg.shape[0] * mu
        out = {}
        for s in self.sides:
            cols = [i for i, (sd, _) in enumerate(self.channels) if sd == s]
            scale = sdw[s] * np.sqrt(max(seg.shape[0], 1) / SIDE_WINDOW)
            out[s] = float(ex[cols].sum() / scale)
        return out

    # ------------------------------------------------------------------ statistics
    def init_window(self, time: np.ndarray) -> tuple[int, int]:
        """Samples (start, stop) before arming that start the slow levels of the test streams:
        the last ``INIT_WINDOW_S`` before the arming instant, but not before 0.2 s after the
        start-up ramp (a long conveyor arms seconds after the ramp; averaging from the ramp on
        would put the start-up transient into the levels)."""
        t0 = max(self.conveyor.startup_ramp_s + 0.2, self.arm_time_s - INIT_WINDOW_S)
        return int(np.searchsorted(time, t0 - 1e-12)), self.arm_index(time)

    def baseline_floor(self, time: np.ndarray, masked: dict[tuple[str, int], int]) -> int:
        """First sample a jam-test baseline may average: the start of the usable pre-arming
        data (:meth:`init_window`), or the onset of the latest dropped sensor (``masked``:
        (side, point) -> first sample treated missing), whichever is later.  Dropping a
        sensor changes the other channels' innovations from its onset on (the observers run
        without it, their slow means shift), so a baseline straddling that sample would hand
        the shift to the jam test: over a 0.5 s span it then alarmed 0.5 s after 20 of 75
        sensor faults (``paper_lab`` q = 3), mostly on a second, healthy sensor."""
        return max([self.init_window(time)[0], *masked.values()])

    def drive_residuals(self, drive: np.ndarray, norm: dict[str, Any] | None = None
                        ) -> np.ndarray | None:
        """(T, 4) drive residual channels: :func:`~chainwatch.detection.streams.drive_stream`
        of the recorded drive signals (T, 4), whitened in time when the calibration has the
        filters (``norm["drive_ar"]``, :func:`~chainwatch.detection.streams.ar_whiten`),
        over its nominal sd (``norm["drive_stream_sd"]``); ``None`` without a calibration that
        has them.

        A sensor fault cannot move them; a chain fault near a sprocket moves them within a few
        milliseconds (paper_lab breakage: 8-11 nominal sd over 5 samples, where three tension
        sensors per chain see nothing).
        """
        norm = norm if norm is not None else getattr(self.calibration, "norm", None)
        if not norm or "drive_stream_sd" not in norm or drive is None:
            return None
        x = drive_stream(drive)
        if norm.get("drive_ar"):
            x = ar_whiten(x, norm["drive_ar"])
        return x / np.asarray(norm["drive_stream_sd"])

    def glr_bank(self, norm: dict[str, Any] | None = None) -> Bank:
        """The bank with its drive signatures scaled like :meth:`drive_residuals` and appended
        to the tension channels (cached): the GLR then fits tension and drive residuals
        together.  ``norm``: the calibration's nominal statistics (default: the detector's
        calibration's)."""
        if norm is None and self.calibration is not None:
            norm = self.calibration.norm
        a = float(self.settings.drive_glr_weight)
        key = (id(self.bank), a,
               None if norm is None else tuple(norm.get("drive_stream_sd", ())),
               None if norm is None else str(norm.get("drive_ar")))
        cache = getattr(self, "_glr_bank_cache", None)
        if cache is None or cache[0] != key:
            if (norm is None or "drive_stream_sd" not in norm or a == 0
                    or self.bank.drive_signatures is None):
                bank = self.bank
            else:
                bank = self.bank.with_drive(np.asarray(norm["drive_stream_sd"]) / a,
                                            ar=norm.get("drive_ar"))
            cache = (key, bank)
            self._glr_bank_cache = cache
        return cache[1]

    def jam_span(self) -> int:
        """Samples the jam test integrates over (``settings.jam_span_s``; the bank's window W
        when that is 0).  A span shorter than W is refused."""
        if self.bank is None:
            raise ConfigError("detector: no hypothesis bank (the jam test needs one)")
        win = self.bank.window
        if self.settings.jam_span_s <= 0:
            return win
        span = round(self.settings.jam_span_s / self.dt)
        if span < win:
            raise ConfigError(f"settings.jam_span_s: {self.settings.jam_span_s} s is shorter "
                              f"than the bank's window ({win * self.dt:g} s)")
        return span

    def jam_long_span(self) -> int:
        """Samples the long jam test integrates over (``settings.jam_long_span_s``; 0 when it
        is off, or without a bank).  A span not longer than the jam test's is refused."""
        if self.bank is None or self.settings.jam_long_span_s <= 0 \
                or self.windows.jam_stride <= 0:
            return 0
        span = round(self.settings.jam_long_span_s / self.dt)
        if span <= self.jam_span():
            raise ConfigError(f"settings.jam_long_span_s: {self.settings.jam_long_span_s} s is "
                              f"not longer than the jam test's span "
                              f"({self.jam_span() * self.dt:g} s)")
        return span

    def jam_long_statistic(self, w: np.ndarray, k0: int = 0, scale: np.ndarray | None = None,
                           k_floor: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The long jam test's statistic: :meth:`jam_statistic`'s GLR over the span of
        :meth:`jam_long_span` (the signatures continued by their lasting levels, the
        innovations' mean over the ``jam_baseline_s`` before the span removed), every
        ``jam_stride`` samples.  Returns ``(t, J)``; empty when the test is off or the
        recording too short."""
        span = self.jam_long_span()
        if span <= 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return self._long_jam_statistic(w, k0, scale, k_floor, span)

    def jam_statistic(self, w: np.ndarray, k0: int = 0, scale: np.ndarray | None = None,
                      k_floor: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The jam test's statistic on whitened innovations ``w`` (T, C): the GLR of the best
        jam hypothesis of the bank (magnitude >= 0) over the span L (:meth:`jam_span`) ending
        at sample t.  Over the bank's window W (the default span),

            J(t) = max_h max(0, s_h . w[t-W+1 .. t])^2 / |s_h|^2,

        with the signatures in the low-rank form of
        :func:`~chainwatch.detection.bank.matched_filter`, at t = k0 + W - 1,
        k0 + W - 1 + stride, ... (``settings.jam_stride_s``), on w divided by the square root of
        ``scale`` (T, C; :meth:`statistics` with ``with_scale``) if given.  Over a longer span
        (``settings.jam_span_s``) the signature goes on as its lasting level l_h
        (:func:`~chainwatch.detection.bank.signature_tail`) and the innovations' mean b over
        the ``jam_baseline_s`` ending ``JAM_BASELINE_GAP`` samples before the span's start
        tau = t - L + 1 (not before ``k_floor``, the start of the usable data) is removed:

            J(t) = max_h max(0, sum_k s~_h(k) . (w(tau + k) - b))^2 / (|s_h|^2 + (L - W) |l_h|^2)

        with s~_h = s_h on the first W samples and l_h after, evaluated from t = k0 + L - 1
        (later if the baseline is not yet there).  Returns ``(t, J)``; empty when the test is
        off or the recording too short.
        """
        if self.bank is None or self.windows.jam_stride <= 0 or self.jam_span() == \
                self.bank.window:
            return self._filter_statistic("jam", None, self.windows.jam_stride, w, k0, scale,
                                          bank=self.jam_bank)
        return self._long_jam_statistic(w, k0, scale, k_floor, self.jam_span())

    def _long_jam_statistic(self, w: np.ndarray, k0: int, scale: np.ndarray | None,
                            k_floor: int, span: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`jam_statistic` over ``span`` samples, longer than the bank's window."""
        from numpy.lib.stride_tricks import sliding_window_view

        bank, stride = self.jam_bank, self.windows.jam_stride
        if not np.any(bank.kind == "jam"):
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        caches = self.__dict__.setdefault("_filter_cache", {})
        key = ("jam-long", span)
        if key not in caches or caches[key][0] is not bank:
            a, v, e_head = matched_filter(bank, kind="jam")
            level = signature_tail(bank, np.flatnonzero(bank.kind == "jam"))[0]  # (H, C)
            # the template's sum over its samples (head in the filter's low-rank form, the
            # lasting level after it): what a constant offset b of the innovations adds
            g = a @ v.sum(axis=1) + (span - v.shape[1]) * level
            den = e_head + (span - v.shape[1]) * np.einsum("hc,hc->h", level, level)
            den = np.where(den > 1e-12 * max(float(den.max()), 1e-300), den, np.inf)
            caches[key] = (bank, (a, v, level, g, den))
        a, v, level, g, den = caches[key][1]
        r, win, c = v.shape
        x = np.nan_to_num(w)
        if scale is not None:
            x = x / np.sqrt(scale)
        first = max(k0, self.jam_first_start(k_floor)) + span - 1
        ends = np.arange(first, x.shape[0], stride)
        out = np.zeros(ends.size)
        if ends.size == 0:
            return ends, out
        cum = np.vstack([np.zeros((1, c)), np.cumsum(x, axis=0)])
        vf = v.reshape(r, win * c).T
        view = sliding_window_view(x, (win, c))[:, 0]  # (T - W + 1, W, C)
        chunk = 2048
        for i in range(0, ends.size, chunk):
            e = ends[i:i + chunk]
            tau = e - span + 1
            head = (view[tau].reshape(e.size, win * c) @ vf) @ a.T  # (E, H)
            tail = cum[e + 1] - cum[tau + win]
            lo, hi = self.jam_baseline_window(tau, k_floor)
            base = (cum[hi] - cum[lo]) / (hi - lo)[:, None]
            num = head + tail @ level.T - base @ g.T
            out[i:i + chunk] = (np.maximum(num, 0.0) ** 2 / den).max(axis=1)
        return ends, out

    def fault_spans(self, kind: str) -> tuple[int, ...]:
        """The spans (samples) the ``kind`` test (``breakage`` or ``stuck``) fits a fault's
        first samples over: a quarter, half, three quarters and all of its window
        (``settings.break_window_s``, ``settings.stuck_window_s``; empty when it is 0)."""
        w = getattr(self.windows, FAULT_TEST_WINDOWS[kind])
        return tuple(sorted({max(1, round(w * i / 4)) for i in range(1, 5)})) if w > 0 else ()

    def fault_statistic(self, kind: str, w: np.ndarray, k0: int = 0,
                        scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The breakage (``kind="breakage"``, ``settings.break_window_s`` > 0) or stuck-scraper
        (``"stuck"``, ``settings.stuck_window_s``) test's statistic, every sample t: the GLR of
        the bank's best hypothesis of that kind whose onset is d - 1 samples before t, its
        signature's first d samples fitted to w[t-d+1 .. t], the best over the spans d of
        :meth:`fault_spans` (as :meth:`jam_statistic`, with one low-rank filter a span),

            B(t) = max_d max_h max(0, s_h[:d] . w[t-d+1 .. t])^2 / |s_h[:d]|^2.

        A fault is so seen d samples after its onset once its first d samples suffice, not
        only after the whole window.  Returns ``(t, B)`` for t = k0 + d_min - 1, ...; empty
        when the test is off or the recording too short."""
        spans = self.fault_spans(kind)
        if not spans:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        t, out = self._filter_statistic(kind, spans[0], 1, w, k0, scale)
        for d in spans[1:]:
            t_d, b_d = self._filter_statistic(kind, d, 1, w, k0, scale)
            if b_d.size:
                out[t_d[0] - t[0]:] = np.maximum(out[t_d[0] - t[0]:], b_d)
        return t, out

    def matched(self, kind: str, window: int | None = None, bank: Bank | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The ``kind`` hypotheses of ``bank`` (default :attr:`bank`) as the filter statistics
        take them (cached): ``(a, vf, energy)`` of the low-rank
        :func:`~chainwatch.detection.bank.matched_filter` over ``window`` samples, ``vf``
        (W C, r) its flattened bases, ``energy`` (H,) inf for a hypothesis without signature
        in the span (its response not yet at any sensor: no GLR there, 0, not 0 / 0).  None
        when there are no such hypotheses."""
        caches = self.__dict__.setdefault("_filter_cache", {})
        bank = self.bank if bank is None else bank
        key = (kind, window)
        hit = caches.get(key)
        if hit is not None and hit[0] is bank:
            return hit[1]
        mf = None
        if bank is not None and np.any(bank.kind == kind):
            a, v, energy = matched_filter(bank, kind=kind, window=window)
            energy = np.where(energy > 1e-12 * max(float(energy.max()), 1e-300), energy, np.inf)
            r, win, c = v.shape
            mf = (a, v.reshape(r, win * c).T, energy)
        caches[key] = (bank, mf)
        return mf

    def _filter_statistic(self, kind: str, window: int | None, stride: int, w: np.ndarray,
                          k0: int, scale: np.ndarray | None, bank: Bank | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
        """max over the ``kind`` hypotheses of ``bank`` (default :attr:`bank`) of
        max(0, s_h . w-window)^2 / |s_h|^2 every ``stride`` samples (see
        :meth:`jam_statistic`); empty if stride is 0."""
        from numpy.lib.stride_tricks import sliding_window_view

        mf = self.matched(kind, window, bank) if stride > 0 else None
        if mf is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        win = window if window is not None else (self.bank if bank is None else bank).window
        c = mf[1].shape[0] // win
        w0 = np.nan_to_num(w[k0:])
        if scale is not None:
            w0 = w0 / np.sqrt(scale[k0:])
        ends = np.arange(win - 1, w0.shape[0], stride)
        out = np.zeros(ends.size)
        if ends.size == 0:
            return ends + k0, out
        view = sliding_window_view(w0, (win, c))[::stride, 0]  # (len(ends), W, C)
        chunk = 2048
        for i in range(0, ends.size, chunk):
            out[i:i + chunk] = window_glr(view[i:i + chunk].reshape(-1, win * c), *mf)
        return ends + k0, out

    def statistics(self, w: np.ndarray, norm: dict[str, Any],
                   init: tuple[int, int] | None = None,
                   drive_x: np.ndarray | None = None, *, with_scale: bool = False):
        """Standardised streams: energy (T,) and per-channel (T, C [+ 4]), from whitened (T, C)
        and, if given, the drive residuals ``drive_x`` (T, 4) (channels C..C+3; the energy is
        of the tension channels only).

        Each raw stream minus its slow level (an exponential average with time constant
        ``adapt_s`` of the stream clipped at its nominal mean + 6 sd, started at the nominal
        mean, or at the mean over the samples ``init`` = (start, stop) when given: a run
        noisier than the calibration runs then does not alarm while the level catches up),
        over its nominal standard deviation.  The slow level follows coal-load swings and
        speed changes (seconds), not faults (milliseconds to a few 100 ms).

        With ``with_scale`` a third value: (T, C) the slow level of each tension channel over
        its nominal mean (clipped to 0.25..4, the factor its stream's sd is scaled by), or None
        without adaptation; the jam test divides the innovations by its square root
        (:meth:`jam_statistic`), so that a run noisier than the calibration runs does not raise
        its GLR.
        """
        c = w.shape[1]
        e, ch, lvl_e, lvl_c = self._levels(w, norm, init, drive_x)
        mu_e, sd_e = norm["energy_mean"], norm["energy_sd"]
        mu_c = np.asarray(norm["channel_mean"])[:ch.shape[1]]
        sd_c = np.asarray(norm["channel_sd"])[:ch.shape[1]]
        scale = None
        if self.settings.adapt_scale and self.settings.adapt_s > 0:
            # a squared innovation's sd is proportional to its mean: a run with more sensor
            # noise (or more model error) than the calibration average has both larger, so the
            # nominal sd is scaled with the slow level (else such runs alarm)
            base_e = np.sqrt(2 * c)
            r_e = np.clip((lvl_e * base_e + c) / (mu_e * base_e + c), 0.25, 4.0)
            r_c = np.clip(lvl_c / np.maximum(mu_c, 1e-12), 0.25, 4.0)
            out = (e - lvl_e) / (sd_e * r_e), (ch - lvl_c) / (sd_c * r_c)
            scale = r_c[:, :c]
        else:
            out = (e - lvl_e) / sd_e, (ch - lvl_c) / sd_c
        return (*out, scale) if with_scale else out

    def _masked(self, w: np.ndarray, masked: dict[tuple[str, int], int]) -> np.ndarray:
        """Copy of ``w`` (T, C) with the channels of the dropped sensors zeroed."""
        wm = w.copy()
        for key in masked:
            wm[:, self.channels.index(key)] = 0.0
        return wm

    def _levels(self, w: np.ndarray, norm: dict[str, Any], init: tuple[int, int] | None,
                drive_x: np.ndarray | None):
        """Raw streams (energy (T,), squared channels (T, C [+ 4])) and their slow levels."""
        from scipy.signal import lfilter

        c = w.shape[1]
        w0 = np.nan_to_num(w)
        e = ((w0 * w0).sum(axis=1) - c) / np.sqrt(2 * c)
        ch = w0 * w0
        if drive_x is not None:
            ch = np.concatenate([ch, drive_x * drive_x], axis=1)
        mu_e, sd_e = norm["energy_mean"], norm["energy_sd"]
        mu_c = np.asarray(norm["channel_mean"])[:ch.shape[1]]
        sd_c = np.asarray(norm["channel_sd"])[:ch.shape[1]]
        a = self.dt / max(self.settings.adapt_s, self.dt)
        if self.settings.adapt_s > 0 and e.size:
            ce = np.minimum(e, mu_e + 6 * sd_e)
            cc = np.minimum(ch, mu_c + 6 * sd_c)
            l0_e, l0_c = float(mu_e), mu_c
            if init is not None and init[1] - init[0] >= 50 and init[1] <= e.size:
                l0_e = float(ce[init[0]:init[1]].mean())
                l0_c = cc[init[0]:init[1]].mean(axis=0)
                # restart the level at the pre-arming mean from the window's end on
                ce, cc = ce.copy(), cc.copy()
                ce[:init[1]] = l0_e
                cc[:init[1]] = l0_c
            lvl_e = lfilter([a], [1, a - 1], ce - mu_e, zi=[(1 - a) * (l0_e - mu_e)])[0] + mu_e
            lvl_c = lfilter([a], [1, a - 1], cc - mu_c, axis=0,
                            zi=((1 - a) * (l0_c - mu_c))[None])[0] + mu_c
            lvl_e = np.concatenate([[l0_e], lvl_e[:-1]])
            lvl_c = np.vstack([np.asarray(l0_c)[None], lvl_c[:-1]])
        else:
            lvl_e, lvl_c = mu_e, mu_c
        return e, ch, lvl_e, lvl_c

    def path_step_s(self, name: str) -> float:
        """Sample interval (s) of test ``name``'s path (:meth:`nominal_paths`): the jam
        tests are evaluated every ``settings.jam_stride_s`` samples, the others every sample."""
        return self.dt * (self.windows.jam_stride if name in ("jam", "jam_long") else 1)

    def nominal_paths(self, rec: Recording, norm: dict[str, Any] | None = None
                      ) -> dict[str, np.ndarray]:
        """Armed paths of the tests' statistics on a recording, as the calibration fits their
        false-alarm tails: ``energy`` and ``channel`` (the CUSUMs, the latter the weighted
        max over channels) and, when the calibration has the jam test, ``jam`` (its GLR minus
        the nominal median, clipped at 0, every ``settings.jam_stride_s`` samples), likewise
        ``jam_long`` for the long jam test and the fault tests by their names.  ``norm``
        defaults to the calibration's.  On held-out nominal running they check the tail fits
        (:meth:`chainwatch.sequential.CusumCalibration.expected_excursions`)."""
        cal = self.calibration
        if norm is None and cal is None:
            raise ConfigError("detector: no calibration (run `chainwatch calibrate` first)")
        norm = norm if norm is not None else cal.norm
        rec = rec.rebased()
        self.check_armed(rec)
        w = self.whitened_stack(rec)
        k_arm = self.arm_index(rec.time)
        e, ch, scale = self.statistics(w, norm, self.init_window(rec.time),
                                       self.drive_residuals(drive_columns(rec), norm),
                                       with_scale=True)
        out = {"energy": cusum_path(e[k_arm:], self.settings.energy_drift, "up"),
               "channel": (cusum_path(ch[k_arm:], self.settings.channel_drift, "up")
                           * self.channel_weight(norm)).max(axis=1)}
        if cal is not None and cal.jam is not None and self.windows.jam_stride > 0:
            out["jam"] = np.maximum(self.jam_statistic(w, k_arm, scale,
                                                       self.init_window(rec.time)[0])[1]
                                    - norm["jam_base"], 0.0)
        if cal is not None and cal.jam_long is not None and self.jam_long_span() > 0:
            out["jam_long"] = np.maximum(self.jam_long_statistic(
                w, k_arm, scale, self.init_window(rec.time)[0])[1] - norm["jam_long_base"], 0.0)
        for kind in FAULT_TEST_WINDOWS:
            if cal is not None and getattr(cal, kind) is not None:
                out[kind] = np.maximum(self.fault_statistic(kind, w, k_arm, scale)[1]
                                       - norm[f"{kind}_base"], 0.0)
        return out

    # ------------------------------------------------------------------ running
    @classmethod
    def from_calibration(cls, conveyor: Conveyor, sensors: dict[str, list[int]], dt: float,
                         cal: Any, bank: Bank) -> Detector:
        """The detector of ``sensors`` (side -> 1-based points) at interval ``dt`` (s) with the
        observer factors and settings of calibration ``cal``, and ``cal`` and its hypothesis
        ``bank`` set.  ``cal`` is not checked against them here (:meth:`Calibration.check`)."""
        det = cls(conveyor, sensors, dt, stiffness_factor=cal.stiffness_factor,
                  mass_factor=cal.mass_factor, settings=DetectorSettings(**cal.settings))
        det.calibration = cal
        det.bank = bank
        return det

    def stream(self, *, start_epoch_s: float | None = None) -> DetectorStream:
        """The detector on samples as they arrive: a
        :class:`~chainwatch.detection.stream.DetectorStream`, whose ``push`` takes any number
        of samples and returns the alarms they decide (those :meth:`run` finds on the
        recording they make up).  ``start_epoch_s``: absolute time (Unix s) of the pushed
        time axis' 0, for ISO times."""
        return DetectorStream(self, start_epoch_s=start_epoch_s)

    def run(self, rec: Recording) -> DetectionResult:
        """Run the detector over a recording (needs a calibration and a bank): its stream
        (:meth:`stream`) pushed the whole recording, or, with the settings the stream does not
        take yet (the matched-filter fault tests, the time-whitening filters), the whole-array
        run :meth:`run_batch` (the same alarms).

        Arming, onsets and windows are measured from the recording's first sample; the
        alarms and the result are in the recording's own time axis, the alarms with
        ``time_iso`` / ``onset_iso`` where it has an absolute start (module docstring).

        Raises
        ------
        ConfigError
            Without a calibration or a bank; for a recording that ends before the detector
            arms (:meth:`check_armed`), before any work.
        """
        self._check_runnable()
        if not DetectorStream.takes(self):
            return self.run_batch(rec)
        own = rec
        start = own.start_epoch_s
        rec = rec.rebased()
        self.check_armed(rec)
        self._check_recording(rec)
        time = rec.time
        k_arm = self.arm_index(time)
        stream = DetectorStream(self, record=True)
        for chunk in recording_chunks(rec, self.sensors, time.size):
            stream.push(*chunk)
        stream.close()
        paths = stream.result_arrays(time.size)
        tensions = paths["tensions"]
        if stream.masked:  # the estimates reported are those of the observers with every sensor
            tensions = {s: r.tensions for s, r in self.residuals(rec).items()}
        low = low_tension_spans(tensions, time, k_arm, self.low_tension_level_n)
        alarms = list(stream.alarms)
        for a in alarms:
            before = slack_before(low, a.time if a.onset is None else a.onset)
            if before is not None:
                a.extra["low_tension"] = dict(before)
        alarms.sort(key=lambda a: a.time)
        res = DetectionResult(alarms, time, paths["energy_stat"], paths["channel_stat"],
                              {s: tensions[s][:, to_index(self.monitored_point, self.conveyor.n)]
                               for s in self.sides},
                              self.monitored_point, k_arm,
                              {"masked": {f"{s}:{p}": int(k) for (s, p), k in
                                          stream.masked.items()},
                               "low_tension": low},
                              {s: tensions[s] for s in self.sides})
        return _in_own_time(res, own, start)

    def _check_runnable(self) -> None:
        if self.calibration is None:
            raise ConfigError("detector: no calibration (run `chainwatch calibrate` first)")
        if self.bank is None:
            raise ConfigError("detector: no hypothesis bank")

    def run_batch(self, rec: Recording) -> DetectionResult:
        """:meth:`run` on whole arrays: every statistic over the recording at once, the tests
        run again from a dropped sensor on (the reference the stream is checked against; the
        only run of the matched-filter fault tests and the time-whitening filters)."""
        self._check_runnable()
        cal = self.calibration
        own = rec
        start = own.start_epoch_s
        rec = rec.rebased()
        self.check_armed(rec)
        st = self.settings
        time = rec.time
        t_len = time.size
        k_arm = self.arm_index(time)
        alarms: list[Alarm] = []
        masked: dict[tuple[str, int], int] = {}
        health = self._health_events(rec, k_arm)
        reported: set[int] = set()  # the health events already alarmed (positions in health)
        k_from = k_arm
        ge_all = np.zeros(t_len)
        gc_all = np.zeros(t_len)
        res = self.residuals(rec)
        n_class = max(1, round(st.classify_s / self.dt))
        n_search = max(1, round(st.search_s / self.dt))
        thr_e, thr_c = cal.energy.threshold, cal.channel.threshold
        monitored = {s: res[s].tensions[:, self.monitored_point - 1] for s in self.sides}
        low = low_tension_spans({s: res[s].tensions for s in self.sides}, time, k_arm,
                                self.low_tension_level_n)

        drive = drive_columns(rec)
        drive_x = self.drive_residuals(drive)
        while k_from < t_len:
            w = np.concatenate([res[s].whitened for s in self.sides], axis=1)
            e, ch, scale = self.statistics(w, cal.norm, self.init_window(time), drive_x,
                                           with_scale=True)
            e, ch = e[k_from:], ch[k_from:]
            ge = cusum_path(e, st.energy_drift, "up")
            gcm = cusum_path(ch, st.channel_drift, "up") * self.channel_weight(cal.norm)
            gc = gcm.max(axis=1)
            ge_all[k_from:] = ge
            gc_all[k_from:] = gc
            hit_e = np.flatnonzero(ge >= thr_e)
            hit_c = np.flatnonzero(gc >= thr_c)
            cands = []
            if cal.jam is not None and self.windows.jam_stride > 0:
                floor = self.baseline_floor(time, masked)
                t_j, jstat = self.jam_statistic(self._masked(w, masked), k_from, scale, floor)
                # after a dropped sensor the test restarts: its spans (and the baseline its
                # alarm is classified on) begin after the drop
                keep = t_j - self.jam_span() + 1 >= self.jam_first_start(floor)
                t_j, jstat = t_j[keep], jstat[keep]
                hit_j = np.flatnonzero(jstat - cal.norm["jam_base"] >= cal.jam.threshold)
                if hit_j.size:
                    k_j = int(t_j[hit_j[0]])
                    cands.append((k_j, "jam", float(jstat[hit_j[0]]),
                                  cal.jam.threshold + cal.norm["jam_base"]))
                if cal.jam_long is not None and self.jam_long_span() > 0:
                    t_l, lstat = self.jam_long_statistic(self._masked(w, masked), k_from,
                                                         scale, floor)
                    thr_l = cal.jam_long.threshold + cal.norm["jam_long_base"]
                    hit_l = np.flatnonzero(lstat >= thr_l)
                    if hit_l.size:
                        cands.append((int(t_l[hit_l[0]]), "jam-long", float(lstat[hit_l[0]]),
                                      thr_l))
            if hit_e.size:
                cands.append((int(hit_e[0]) + k_from, "energy", ge, thr_e))
            if hit_c.size:
                k_c = int(hit_c[0])
                name = "drive" if int(np.argmax(gcm[k_c])) >= self.n_channels else "channel"
                cands.append((k_c + k_from, name, gc, thr_c))
            for kind in FAULT_TEST_WINDOWS:  # after the CUSUMs: a tie goes to them
                if getattr(cal, kind) is None:
                    continue
                t_b, bstat = self.fault_statistic(kind, self._masked(w, masked), k_from, scale)
                thr_b = getattr(cal, kind).threshold + cal.norm[f"{kind}_base"]
                hit_b = np.flatnonzero(bstat >= thr_b)
                if hit_b.size:
                    cands.append((int(t_b[hit_b[0]]), kind, float(bstat[hit_b[0]]), thr_b))
            # every sensor health event not yet alarmed (one found while an alarm was being
            # classified too), of a sensor not yet dropped
            pending = [i for i, h in enumerate(health) if i not in reported
                       and (h["side"], h["point"]) not in masked]
            first_h = (min((health[i] for i in pending), key=lambda h: h["index"])
                       if pending else None)
            first_c = first_trigger(cands, self.windows.jam_stride)
            if first_h is not None and (first_c is None or first_h["index"] <= first_c[0]):
                # every sensor failing at that sample is alarmed and dropped (several
                # sensors can drop out at once)
                for i in pending:
                    h = health[i]
                    if h["index"] == first_h["index"] and (h["side"], h["point"]) not in masked:
                        alarms.append(self._health_alarm(h, time))
                        masked[(h["side"], h["point"])] = h["onset_index"]
                        reported.add(i)
                res = self.residuals(rec, masked)
                k_from = max(k_from, first_h["index"] + 1)
                continue
            if first_c is None:
                break
            k_det, name, g, thr = first_c
            if name in JAM_TESTS:  # the matched filter's span ends at k_det: search all of it
                win = self.jam_span() if name == "jam" else self.jam_long_span()
                onset = max(k_from, k_det - win + 1)
                k_issue = k_det
                stat = {"name": f"glr-{name}", "value": g, "threshold": float(thr)}
                search = win + n_search
            elif name in FAULT_TEST_WINDOWS:  # its longest span starts at the earliest onset
                win = max(self.fault_spans(name))
                onset = max(k_from, k_det - win + 1)
                k_issue = min(max(k_det, onset + n_class), t_len - 1)
                stat = {"name": f"glr-{name}", "value": g, "threshold": float(thr)}
                search = win + n_search
            else:
                gl = g[: k_det - k_from + 1]
                zeros = np.flatnonzero(gl <= 0)
                onset = k_from + (int(zeros[-1]) + 1 if zeros.size else 0)
                k_issue = min(max(k_det, onset + n_class), t_len - 1)
                stat = {"name": f"cusum-{name}", "value": float(g[k_det - k_from]),
                        "threshold": float(thr)}
                search = max(n_search, round(st.cusum_search_s / self.dt))
            alarm = self._classify(w, time, k_det, k_issue, onset, search, k_arm, stat, masked,
                                   drive, drive_x, jam_trigger=name in JAM_TESTS,
                                   jam_span=win if name == "jam-long" else 0,
                                   cusum=name not in JAM_TESTS and name not in FAULT_TEST_WINDOWS)
            alarms.append(alarm)
            if alarm.type == "sensor":
                c = alarm.extra["channel"]
                masked[self.channels[c]] = onset
                res = self.residuals(rec, masked)
                k_from = int(np.searchsorted(time, alarm.time)) + 1
                continue
            break
        for a in alarms:
            before = slack_before(low, a.time if a.onset is None else a.onset)
            if before is not None:
                a.extra["low_tension"] = dict(before)
        alarms.sort(key=lambda a: a.time)  # (stable: an alarm found late goes to its time)
        res = DetectionResult(alarms, time, ge_all, gc_all, monitored, self.monitored_point,
                              k_arm, {"masked": {f"{s}:{p}": int(k) for (s, p), k in
                                                 masked.items()},
                                      "low_tension": low},
                              {s: res[s].tensions for s in self.sides})
        return _in_own_time(res, own, start)

    def _health_events(self, rec: Recording, k_arm: int) -> list[dict[str, Any]]:
        gate = outlier_gate_n(self.conveyor)
        events = []
        for s in self.sides:
            have, meas = rec.measured(s)
            for p in self.sensors[s]:
                y = meas[:, have.index(p)]
                nan = ~(np.abs(y) <= gate)  # no usable reading: NaN, inf or implausible
                same = np.zeros(y.size, dtype=bool)
                same[1:] = (y[1:] == y[:-1]) & ~nan[1:]
                for mask, need, kind in ((nan, self.windows.dropout, "sensor-dropout"),
                                         (same, self.windows.flat - 1, "sensor-stuck")):
                    run = _run_lengths(mask)
                    hit = np.flatnonzero((run >= need) & (np.arange(y.size) >= k_arm))
                    if hit.size:
                        k = int(hit[0])
                        onset = k - int(run[k]) + (1 if kind == "sensor-dropout" else 0)
                        events.append({"index": k, "onset_index": max(onset, 0), "side": s,
                                       "point": p, "kind": kind, "run": int(run[k])})
        return events

    def _health_alarm(self, ev: dict[str, Any], time: np.ndarray) -> Alarm:
        return Alarm(time=float(time[ev["index"]]), type="sensor", side=ev["side"],
                     point=ev["point"], point_low=ev["point"], point_high=ev["point"],
                     severity=None, severity_unit=None, confidence=1.0,
                     statistic={"name": ev["kind"],
                                "value": float(ev["run"] + (ev["kind"] == "sensor-stuck")),
                                "threshold": float(self.windows.flat
                                                   if ev["kind"] == "sensor-stuck"
                                                   else self.windows.dropout)},
                     onset=float(time[ev["onset_index"]]), subtype=ev["kind"])

    def _classify(self, w: np.ndarray, time: np.ndarray, k_det: int, k_issue: int, onset: int,
                  n_search: int, k_arm: int, stat: dict[str, Any],
                  masked: dict[tuple[str, int], int],
                  drive: np.ndarray | None = None,
                  drive_x: np.ndarray | None = None, jam_trigger: bool = False,
                  jam_span: int = 0, cusum: bool = False, k_floor: int | None = None,
                  horizon: Horizon | None = None) -> Alarm:
        bank = self.glr_bank()
        st = self.settings
        if k_floor is None:
            k_floor = self.baseline_floor(time, masked)
        # a CUSUM alarm: from the earlier of its last zero and n_search before the detection
        # (settings.cusum_search_s: a slowly rising change leaves zero late), at most twice
        # that far back (a long excursion would make the correlations of every start); the
        # tests' alarms: from their span's start, at most n_search before the detection
        lo = max(k_arm - 5, max(min(onset - 5, k_det - n_search), k_det - 2 * n_search)
                 if cusum else max(onset - 5, k_det - n_search))
        starts = np.arange(lo, min(k_det, k_issue) + 1)
        wm = self._masked(w, masked)
        n_class = max(1, round(st.classify_s / self.dt))
        n_defer = max(0, round(st.max_defer_s / self.dt))
        n_place = max(0, round(st.place_defer_s / self.dt))
        hz = horizon or Horizon(w.shape[0])
        t_len = hz.t_len

        # the GLR fits the tension channels and, when the bank has them, the drive residuals
        wg = wm
        if bank.signatures.shape[2] > wm.shape[1]:
            if drive_x is None:
                raise ConfigError("detector: the bank fits drive residuals, the recording's "
                                  "are missing")
            wg = np.concatenate([wm, st.drive_glr_weight * drive_x], axis=1)
        corr = GlrCorrelation(bank, wg, int(starts.min()),
                              min(max(k_issue, int(starts.min())) + n_class
                                  + max(n_defer, n_place) + 1,
                                  t_len))

        def fit_at(k_end: int):
            f = glr_fit(bank, wg, starts, k_end + 1, min_energy=st.min_energy, corr=corr)
            lm = np.where(f.detectable, f.lam, -np.inf)
            for (s, p) in masked:  # a dropped channel cannot be faulty again
                lm = np.where(bank.channel == self.channels.index((s, p)), -np.inf, lm)
            if not np.isfinite(lm).any():
                lm = f.lam
            return f, lm

        fit, lam = fit_at(k_issue)
        tau = int(fit.start[int(np.argmax(lam))])
        if k_issue < tau + n_class and hz.within(tau + n_class):
            # classify on at least classify_s of data after the fitted onset
            k_issue = tau + n_class
            fit, lam = fit_at(k_issue)
        # Both-sides test: a sensor fault moves the innovations of its own side's observer only
        # (the observers are separate), a chain fault moves both chains (coupled by the
        # scrapers).  A chain hypothesis is accepted only once the other side shows it too; a
        # change confined to one side is held back up to max_defer_s, then is a sensor fault.
        # a jam-test alarm is a slow chain fault or a sensor fault: a breakage is sharp and the
        # CUSUMs catch it first; the jam test's weak slow changes are what a drifting sensor
        # also makes, so only the slow chain hypotheses (jam, a stuck scraper rising slowly,
        # SLOW_CHAIN_TYPES) stand against the sensor ones
        is_sens = ~np.isin(bank.kind, CHAIN_TYPES)
        is_chain = np.isin(bank.kind, SLOW_CHAIN_TYPES) if jam_trigger else ~is_sens
        masked_idx = {self.channels.index(k) for k in masked}
        l_any = float("nan")
        k_limit = k_issue + n_defer
        drive_thr = max(st.drive_z, st.drive_margin
                        * float(self.calibration.norm.get("drive_z_max", 0.0)))
        jam_info: dict[str, Any] = {}
        k_side = tau + round(st.side_defer_s / self.dt)
        k_place = k_issue + n_place
        step = self.windows.defer_step
        while True:
            if jam_trigger:
                # the jam test's own evidence: its matched filter found a jam signature; a
                # jam or a sensor fault, decided on the longer span (see _jam_fit), once more
                # on jam_defer_s more data if the jam fits better but the other chain does
                # not show it yet
                args = (bank, wg, fit, lam, k_issue, n_search, masked_idx, k_floor)
                fit, lam, k_issue, jam_info = self._jam_fit(*args, span=jam_span, k_det=k_det,
                                                            horizon=hz)
                n_jd = round(st.jam_defer_s / self.dt)
                if (not jam_info["chain"] and jam_info["jam_fits_better"] and n_jd > 0
                        and hz.within(k_issue + 1)):
                    first = jam_info
                    fit, lam, k_issue, jam_info = self._jam_fit(*args, span=jam_span,
                                                                k_det=k_det, defer=n_jd,
                                                                horizon=hz)
                    jam_info["jam_first_decision"] = {
                        k: first[k] for k in ("lambda_jam_other_side",
                                              "jam_other_side_threshold", "jam_span_s")}
                del jam_info["jam_fits_better"]
                glr_chain = both = jam_info.pop("chain")
            h_best = int(np.argmax(lam))
            k_on = int(fit.start[h_best])
            z = self.side_excess_z(wm, k_on, k_issue)
            dz = self.drive_z(drive, k_on, k_issue)
            lc = float(np.max(np.where(is_chain, lam, -np.inf)))
            ls = float(np.max(np.where(is_sens, lam, -np.inf)))
            if jam_trigger:
                break
            glr_chain = lc >= st.chain_lambda_ratio * ls and lc - ls >= st.chain_lambda_margin
            if glr_chain:  # and no single sensor, whatever its signal, explains it as well
                l_any, _ = self.any_sensor_lambda(wm, k_on, k_issue, masked_idx)
                glr_chain = (lc >= st.chain_lambda_ratio * l_any
                             and lc - l_any >= st.chain_lambda_margin)
            # one chain: no other side to witness a chain fault; the drives and the bank
            # (glr_chain) are the witnesses, waited for up to max_defer_s like the other side
            both = ((len(z) >= 2 and min(z.values()) >= st.both_sides_z)
                    or dz >= drive_thr or glr_chain)
            if (both and k_issue < k_side and _side_share(bank, lam, is_chain)
                    < st.side_confidence and hz.within(k_issue + 1)):
                k_issue = hz.cap(min(k_issue + step, k_side))  # the side to settle
                fit, lam = fit_at(k_issue)
                continue
            if (both and k_issue < k_place and _place_share(bank, lam, is_chain, self.conveyor.n,
                                                             st.place_radius, st.range_rel)
                    < st.place_confidence and hz.within(k_issue + 1)):
                k_issue = hz.cap(min(k_issue + step, k_place))  # the place to settle
                fit, lam = fit_at(k_issue)
                continue
            if both or k_issue >= k_limit or not hz.within(k_issue + 1):
                break
            k_issue = hz.cap(min(k_issue + step, k_limit))
            fit, lam = fit_at(k_issue)
        lam_chain, lam_sensor = lc, ls  # of the last fit (the loop leaves before refitting)
        if jam_trigger or len(z) >= 2 or dz >= drive_thr or glr_chain:
            lam = np.where(is_chain if both else is_sens, lam, -np.inf)
            if not both and len(z) >= 2 and not jam_trigger:  # one side: a sensor of it
                major = max(z, key=z.get)
                lam = np.where(bank.side == major, lam, -np.inf)
            if not np.isfinite(lam).any():
                lam = np.where(is_chain if both else is_sens, fit.lam, -np.inf)
        h = int(np.argmax(lam))
        seg = np.nan_to_num(wm[int(fit.start[h]):k_issue + 1])
        excess = np.maximum((seg * seg).sum(axis=0)
                            - seg.shape[0]
                            * np.asarray(self.calibration.norm["channel_mean"])[:wm.shape[1]],
                            0.0)
        j = int(np.argmax(excess))
        frac = float(excess[j] / excess.sum()) if excess.sum() > 0 else 0.0
        kind = str(bank.kind[h])
        if kind.startswith("sensor") and fit.lam[h] < 0.5 * float(excess.sum()):
            kind = "sensor-noise"  # energy the bias/drift templates do not explain
        side = str(bank.side[h])
        typ = "sensor" if kind.startswith("sensor") else kind
        finite = np.isfinite(lam)
        wts = np.zeros_like(lam)
        wts[finite] = np.exp(0.5 * (lam[finite] - lam[h]))
        group = (np.char.startswith(bank.kind.astype(str), "sensor") if typ == "sensor"
                 else bank.kind == kind) & (bank.side == side)
        conf = float(wts[group].sum() / wts.sum())
        drop = max(st.range_lambda, st.range_rel * float(lam[h]))
        same = group & finite & (lam >= lam[h] - drop)
        n_pts = self.conveyor.n
        channel, point = int(bank.channel[h]), int(bank.point[h])
        if kind == "sensor-noise":
            # neither template fits: the channel is the one whose reading, disturbed by an
            # arbitrary signal, explains the change best
            other = {i for i, (sd, _) in enumerate(self.channels) if sd != side}
            _, c_any = self.any_sensor_lambda(wm, int(fit.start[h]), k_issue,
                                              masked_idx | other)
            if c_any >= 0:
                channel, point = c_any, self.channels[c_any][1]
        if typ == "sensor":
            p_low = p_high = point
        else:
            half = int(bank.meta.get("step", 1)) // 2
            p_low, p_high = ring_arc(bank.point[same], n_pts, half + st.range_widen)
            if kind == "jam":
                # a stiffer link changes its scraper segment's compliance the same wherever it
                # sits in it (links in series), so the jam hypotheses of one segment fit alike
                # (noise-free paper_lab: within 2 %) and the best of them is picked by noise;
                # the point is the centre of the range of near-equal ones
                point = arc_centre(p_low, p_high, n_pts)
        m = float(fit.magnitude[h])
        scale = float(bank.scale[h])
        if kind == "breakage":
            sev, unit = m * scale, "N"
        elif kind == "stuck":
            sev, unit = m * scale, "N"
        elif kind == "jam":
            x = min(m * scale, 0.95)
            sev, unit = 1.0 / (1.0 - x), "factor"
        elif kind == "sensor-bias":
            sev, unit = m * scale, "N"
        elif kind == "sensor-drift":
            sev, unit = m * scale, "N/s"
        else:
            sev, unit = None, None
        ranked = np.argsort(-np.where(finite, lam, -1e300))[:5]
        if typ == "sensor":
            conf = max(conf, frac)
        extra = {"lambda": float(lam[h]), "magnitude": m, "single_channel_fraction": frac,
                 # the likelihood-weighted mean point of the hypotheses of the alarm's type and
                 # side (the posterior mean, flat prior), beside the best one (``point``)
                 "point_mean": (ring_mean(bank.point[group & finite], wts[group & finite],
                                          n_pts) if typ != "sensor" else point),
                 "lambda_chain": lam_chain, "lambda_sensor": lam_sensor,
                 "side_excess_z": {k: float(v) for k, v in z.items()},
                 "drive_z": dz, "drive_z_threshold": drive_thr,
                 "chain_by_glr": bool(glr_chain), "lambda_any_sensor": l_any, **jam_info,
                 "channel": channel,
                 "detected_at": float(time[k_det]),
                 "runner_up": [{"kind": str(bank.kind[i]), "side": str(bank.side[i]),
                                "point": int(bank.point[i]), "lambda": float(lam[i])}
                               for i in ranked[1:4]]}
        return Alarm(time=float(time[k_issue]), type=typ, side=side, point=point,
                     point_low=p_low, point_high=p_high, severity=sev,
                     severity_unit=unit, confidence=conf, statistic=stat,
                     onset=float(time[int(fit.start[h])]), subtype=kind, extra=extra)

    def jam_baseline_need(self) -> int:
        """Samples a jam-test alarm's baseline takes before its earliest onset."""
        return round(self.settings.jam_baseline_s / self.dt) + JAM_BASELINE_GAP

    def jam_first_start(self, k_floor: int) -> int:
        """Earliest start of a jam-test span when the usable data begin at ``k_floor``: the
        first whose baseline (:meth:`jam_baseline_window`) has at least half its length."""
        return k_floor + JAM_BASELINE_GAP + max(1, round(self.settings.jam_baseline_s
                                                         / self.dt) // 2)

    def jam_baseline_window(self, tau: Any, k_floor: int) -> tuple[Any, Any]:
        """Samples [lo, hi) of the jam baseline before a span starting at ``tau`` (an int or
        an array of them): the ``settings.jam_baseline_s`` ending ``JAM_BASELINE_GAP`` samples
        before ``tau``, not before ``k_floor`` (the start of the usable pre-arming data,
        :meth:`init_window`)."""
        hi = tau - JAM_BASELINE_GAP
        return np.maximum(k_floor, hi - round(self.settings.jam_baseline_s / self.dt)), hi

    def jam_baselined(self, wg: np.ndarray, tau: int, k_floor: int) -> np.ndarray:
        """``wg`` (T, C') minus each column's mean over the jam baseline before sample ``tau``
        (:meth:`jam_baseline_window`)."""
        lo, hi = self.jam_baseline_window(tau, k_floor)
        if hi - lo < JAM_BASELINE_GAP:
            raise ConfigError(f"detector: no baseline before the jam onset at sample {tau} "
                              f"(usable data from sample {k_floor})")
        return wg - np.nan_to_num(wg[lo:hi]).mean(axis=0)

    def jam_side_columns(self, side: str, n_cols: int) -> np.ndarray:
        """Columns of the combined residuals [tension channels | drive residuals] (``n_cols``
        in all) one chain side gives alone: its tension channels and the drive residuals."""
        own = [i for i, (sd, _) in enumerate(self.channels) if sd == side]
        return np.array(own + list(range(self.n_channels, n_cols)), dtype=np.int64)

    def _jam_fit(self, bank: Bank, wg: np.ndarray, fit: Any, lam: np.ndarray, k_issue: int,
                 n_search: int, masked_idx: set[int], k_floor: int, span: int = 0,
                 k_det: int = 0, defer: int = 0, travel: bool | None = None,
                 horizon: Horizon | None = None
                 ) -> tuple[Any, np.ndarray, int, dict[str, Any]]:
        """Jam (or slowly held scraper) or sensor fault, for an alarm of the jam test: the
        slow chain hypotheses (``SLOW_CHAIN_TYPES``: jam and stuck scraper) and the
        sensor-template hypotheses fitted over ``settings.jam_classify_s`` after the onset
        (:func:`~chainwatch.detection.bank.glr_fit_long`; a stuck scraper's signature, still
        rising at the window's end, is continued at its last level, which understates it).
        Below, "jam" stands for either slow chain fault (kappa is measured on the jam
        hypotheses).

        The innovations' level before the earliest onset searched is removed first
        (:meth:`jam_baselined`).  It is a jam if (a) the best jam hypothesis fits at least as
        well as the best sensor template, and (b) the chain side that does not hold that
        sensor shows the jam by itself (its tension channels and the drive residuals: a
        failed sensor moves neither): that side's GLR of the best jam hypothesis is above
        kappa chi2(1)'s upper ``2 jam_other_alpha`` point (one-sided fit: exceeded with
        probability ``jam_other_alpha`` on nominal data; kappa from the calibration).  A jam
        next to a sensor pair moves the tension up on its own chain and down on the other at
        that point, about equally, so (b) holds for a jam however small once the span is long
        enough, and for one failed sensor, whatever its signal, only by chance.  With one
        chain side observed only the drive residuals can show (b).

        For an alarm of the long jam test (``span`` > 0 samples ending at ``k_det``) the fit
        runs over the whole span and kappa is the one measured over it
        (``norm["jam_long_side_kappa"]``).  Such an alarm comes seconds after a faint jam's
        onset, when the link passes a sensor and its pattern changes, with the pattern
        already in the baseline: the jam hypotheses are also fitted as jams that were there
        and travel with the chain (:meth:`travelling_jam_fit`), and each keeps the better
        fit (``jam_travelled`` in the alarm); when the best jam's is the travelling fit, so is
        the other side's evidence, against the kappa of the travelling template
        (``norm["jam_long_side_kappa_travelled"]``, and ``..._travelled_deferred``).  The jam
        test finds some jams late too: an alarm of it that the static fits do not name a
        chain fault is decided once more with the travelling fits (kappa
        ``norm["jam_side_kappa_travelled"]``), and is a chain fault if they name one (so a
        failed sensor passes the other chain's check with probability up to twice
        ``jam_other_alpha``).  ``travel``: None (default) as above; True or False: with or
        without the travelling fits only.
        ``defer`` > 0: the decision once more, ``defer``
        samples later (``settings.jam_defer_s``; not past the recording's end), with kappa
        measured over the span that long (``norm["jam_side_kappa_deferred"]``,
        ``norm["jam_long_side_kappa_deferred"]``).

        Returns (fit, lambda with -inf outside the slow chain and sensor-template hypotheses, the
        sample the decision is made at, the alarm's extra fields).
        """
        from scipy.stats import chi2

        st = self.settings
        hz = horizon or Horizon(wg.shape[0])
        is_slow = np.isin(bank.kind, SLOW_CHAIN_TYPES)
        is_tpl = (np.char.startswith(bank.kind.astype(str), "sensor")
                  & ~np.isin(bank.channel, sorted(masked_idx)))
        hyps = np.flatnonzero(is_slow | is_tpl)
        if span > 0:
            # the long jam test's alarm (its span of ``span`` samples ends at k_det): the jam
            # began within the span (the statistic crosses the threshold before the span's
            # start has reached the onset), which the bank-window fit cannot date for a faint
            # jam, so every jam_stride-th start in the span is tried
            tau0 = k_det - span + 1
            k_end = hz.cap(max(k_det, k_issue) + defer)
            lo_start = max(k_floor + self.jam_baseline_need(), tau0 - n_search + span)
            starts = np.arange(lo_start, max(lo_start, k_det - bank.window) + 1,
                               max(1, self.windows.jam_stride))
        else:
            tau0 = int(fit.start[int(np.argmax(np.where(is_slow, lam, -np.inf)))])
            k_end = hz.cap(max(tau0 + round(st.jam_classify_s / self.dt), k_issue) + defer)
            lo_start = max(k_floor + self.jam_baseline_need(), tau0 - n_search)
            starts = np.arange(min(lo_start, tau0), min(tau0 + n_search, k_end) + 1)
        s0 = int(starts[0])
        wb = self.jam_baselined(wg, s0, k_floor)
        static = glr_fit_long(bank, wb, hyps, starts, k_end + 1)

        def travelling(lf: GlrFit) -> tuple[GlrFit, np.ndarray]:
            # a jam found long after its onset: its pattern is in the baseline already, and
            # the test saw it change as the link passed a sensor; the jam hypotheses as jams
            # that were there and travel with the chain as well, where they fit better (the
            # onset then: when the link was at the hypothesis' place)
            mv = self.travelling_jam_fit(bank, wb, s0, k_floor, k_end)
            moved = mv.lam > lf.lam
            return GlrFit(np.where(moved, mv.lam, lf.lam),
                          np.where(moved, mv.magnitude, lf.magnitude),
                          np.where(moved, mv.start, lf.start),
                          np.where(moved, mv.energy, lf.energy),
                          lf.detectable | moved, lf.length), moved

        def decide(lf: GlrFit, travelled: np.ndarray) -> dict[str, Any]:
            hj = int(np.argmax(np.where(is_slow, lf.lam, -np.inf)))
            hs = int(np.argmax(np.where(is_tpl, lf.lam, -np.inf)))
            other = [sd for sd in self.sides if sd != bank.side[hs]]
            cols = (self.jam_side_columns(other[0], wg.shape[1]) if other
                    else np.arange(self.n_channels, wg.shape[1]))
            key = ("jam_long_side_kappa" if span > 0 else "jam_side_kappa") \
                + ("_travelled" if travelled[hj] else "") + ("_deferred" if defer > 0 else "")
            if key not in self.calibration.norm:
                raise ConfigError(f"calibration: no norm.{key} (calibrated with "
                                  "settings.jam_defer_s = 0 or by an older chainwatch): "
                                  "recalibrate")
            kappa = float(self.calibration.norm[key])
            lam_o, thr_o = 0.0, kappa * float(chi2.isf(2.0 * st.jam_other_alpha, 1))
            if cols.size and travelled[hj]:
                lo = self.travelling_jam_fit(bank, wb, s0, k_floor, k_end,
                                             anchors=np.array([lf.start[hj]]), channels=cols,
                                             hyps=np.array([hj]))
                lam_o = float(lo.lam[hj])
            elif cols.size:
                lo = glr_fit_long(bank, wb, np.array([hj]), np.array([lf.start[hj]]),
                                  k_end + 1, channels=cols)
                lam_o = float(lo.lam[hj])
            better = bool(lf.lam[hj] >= lf.lam[hs])
            return {"jam_span_s": float((k_end + 1 - int(lf.start[hj])) * self.dt),
                    "lambda_jam_other_side": lam_o, "jam_other_side_threshold": thr_o,
                    "chain": better and lam_o >= thr_o, "jam_fits_better": better,
                    "jam_travelled": bool(travelled[hj])}

        if travel or (travel is None and span > 0):
            lf, travelled = travelling(static)
        else:
            lf, travelled = static, np.zeros(bank.kind.size, dtype=bool)
        info = decide(lf, travelled)
        if travel is None and span == 0 and not info["chain"]:
            # the jam test finds some jams late too (x1.5, 1-1.5 s after the onset): decided
            # once more with the travelling fits, and a chain fault if they name one
            lf_t, travelled_t = travelling(static)
            info_t = decide(lf_t, travelled_t)
            if info_t["chain"]:
                lf, info = lf_t, info_t
        return lf, lf.lam, k_end, info

    def jam_travel(self) -> tuple[float, float]:
        """(contact points the chain moves a sample at its steady speed, contact points per
        scraper spacing): how a jammed link and the scrapers travel
        (:func:`~chainwatch.detection.bank.jam_path_nodes`); the spacing is the distance the
        chain moves over the bank's scraper period (``meta["scraper_period_s"]``, the span its
        phases cover)."""
        conv = self.conveyor
        step = conv.chain_speed_m_s / conv.element_length_m * self.dt
        return step, float(self.bank.meta["scraper_period_s"]) / self.dt * step

    def travelling_jam_fit(self, bank: Bank, wb: np.ndarray, s0: int, k_floor: int,
                           k_end: int, *, anchors: np.ndarray | None = None,
                           channels: np.ndarray | None = None,
                           hyps: np.ndarray | None = None, signed: bool = False,
                           cache: dict | None = None) -> GlrFit:
        """:func:`~chainwatch.detection.bank.glr_fit_travelling_jam` on ``wb`` (baselined
        before ``s0``, :meth:`jam_baselined`), fitted over [s0, k_end]; by default anchored
        every ``TRAVEL_ANCHOR_STEP`` samples over the time the link takes to cross from one
        bank position to the next, from ``s0`` on.  ``signed`` and ``cache`` as there."""
        travel = self.jam_travel()
        if anchors is None:
            cross = round(int(bank.meta.get("step", 1)) / travel[0])
            anchors = np.arange(s0, min(s0 + cross, k_end) + 1, TRAVEL_ANCHOR_STEP)
        lo, hi = self.jam_baseline_window(s0, k_floor)
        return glr_fit_travelling_jam(bank, wb, (int(lo), int(hi)), s0, k_end + 1, anchors,
                                      travel, self.conveyor.n, channels=channels, hyps=hyps,
                                      signed=signed, cache=cache)








def _in_own_time(res: DetectionResult, own: Recording, start: float | None
                 ) -> DetectionResult:
    """``res``, found on ``own`` rebased (time from 0), in ``own``'s time axis: its times,
    the alarms' times and onsets (and ``detected_at``) and the low-tension stretches; with
    ``time_iso`` / ``onset_iso`` on the alarms when ``start`` (:attr:`Recording.start_epoch_s`)
    is not None.  A time that is a sample of the rebased axis becomes that sample's own time
    exactly."""
    base = res.time
    offset = float(own.time[0])
    if offset == 0.0 and start is None:
        return res

    def own_t(t: float | None) -> float | None:
        if t is None or offset == 0.0:
            return t
        k = int(np.searchsorted(base, t))
        return float(own.time[k]) if k < base.size and base[k] == t else float(t) + offset

    def shift_span(e: dict[str, Any]) -> dict[str, Any]:
        return {**e, "start_s": own_t(e["start_s"]), "end_s": own_t(e["end_s"])}

    absolute = None if start is None else start + own.time_offset_s
    for a in res.alarms:
        a.time = own_t(a.time)
        a.onset = own_t(a.onset)
        if "detected_at" in a.extra:
            a.extra["detected_at"] = own_t(a.extra["detected_at"])
        if "low_tension" in a.extra:
            a.extra["low_tension"] = shift_span(a.extra["low_tension"])
        if absolute is not None:
            a.time_iso = iso_time(absolute + a.time)
            a.onset_iso = None if a.onset is None else iso_time(absolute + a.onset)
    res.info["low_tension"] = [shift_span(e) for e in res.info.get("low_tension", [])]
    res.time = own.time
    return res


def _masked_copy(rec: Recording, side: str, first: dict[int, int]) -> Recording:
    have, meas = rec.measured(side)
    meas = meas.copy()
    for p, k0 in first.items():
        meas[k0:, have.index(p)] = np.nan
    mt = dict(rec.measured_tension)
    mt[side] = meas
    return Recording(rec.time, rec.drive, rec.sensor_points, mt, rec.true_tension, rec.metadata,
                     rec.true_drive, rec.speed_setpoint)


_ = (_whiten, CHAIN_TYPES)
