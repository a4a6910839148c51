"""The detector as a stream: samples in as they arrive, alarms out as soon as they are decided.

:meth:`Detector.stream() <chainwatch.detection.detector.Detector.stream>` gives a
:class:`DetectorStream`; :meth:`DetectorStream.push` takes any number of samples (one to
minutes) and returns the alarms decided by them, :meth:`DetectorStream.close` those the end of
the data decides.  Over a recording, in chunks of any size, the alarms are those of
:meth:`Detector.run <chainwatch.detection.detector.Detector.run>` (the same samples, values to
rounding).

State, all of it bounded:

- per chain side the observer's prior state (an :class:`~chainwatch.estimation.Estimator`,
  each push's samples through :meth:`~chainwatch.estimation.Estimator.run`), with a snapshot
  every ``SNAPSHOT_EVERY`` samples to run it again from a dropped sensor's onset;
- the drive residuals' running sums (:func:`~chainwatch.detection.streams.drive_stream`
  exactly: the same sequential sums);
- the slow levels' filter outputs (the exponential average of :meth:`Detector.statistics`,
  started at arming from the mean over :meth:`Detector.init_window`, as the batch run starts it);
- the CUSUMs' values, the tests' grid and the earliest test hit not yet decided, the sensor
  health run lengths;
- the last :attr:`DetectorStream.history` samples of the inputs, the whitened innovations, the
  drive residuals and the standardised streams: long enough for the longest look-back of a
  classification (the jam baseline, span, deferral and drive reference), which reads them
  through the batch run's own functions.

An alarm is decided once its classification no longer needs data not yet arrived
(:class:`Horizon`); until then the stream keeps the trigger and
tries again on the next push.

The per-sample recursions of a push (sensor health, drive residuals, raw streams, slow levels,
standardisation, CUSUMs) run compiled (:mod:`.kernels`), the same operations in the same order
as the batch run's arrays; the tests stop there at each sample at which one of them could
decide, which is then looked at here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import as_strided
from scipy.signal import lfilter

from chainwatch.detection.alarms import Alarm, iso_time
from chainwatch.detection.bank import window_glr
from chainwatch.detection.classify import JAM_TESTS
from chainwatch.detection.kernels import (
    LEVEL,
    NOMINAL,
    SCALED,
    cusum_scan,
    drive_residuals,
    health_runs,
    level_filter,
    raw_streams,
    standardised,
)
from chainwatch.detection.residuals import _whiten
from chainwatch.detection.streams import DRIVE_GAP, DRIVE_REF
from chainwatch.errors import ConfigError
from chainwatch.estimation import Estimator
from chainwatch.recording import DRIVE_COLUMNS, Recording
from chainwatch.tdea import outlier_gate_n

__all__ = ["JAM_TESTS", "DetectorStream", "Horizon", "recording_chunks"]

#: Samples between the observer snapshots a dropped sensor's re-run starts from.
SNAPSHOT_EVERY = 64
#: Samples of room beyond the history before the buffers are shifted.
ROOM = 1024
_NO_DRIVE = np.zeros((0, 0))  # the drive residuals of a detector without them
_NEVER = 2 ** 62  # a sample index no stream reaches
#: The jam tests' names: over the jam span, and the long one.


class Horizon:
    """The samples a classification may read, 0..``t_len`` - 1, and whether it wanted more:
    ``short`` is set when one of its windows was cut at ``t_len`` (a recording's end, or in a
    stream the data not yet arrived), ``need`` is the first sample it wanted and did not
    have (before that one arrives, trying again gives the same)."""

    def __init__(self, t_len: int) -> None:
        self.t_len = int(t_len)
        self.short = False
        self.need: int | None = None

    def within(self, k: int) -> bool:
        """Whether sample ``k`` is there (noting when it is not)."""
        if k < self.t_len:
            return True
        self.short = True
        self.need = k if self.need is None else min(self.need, int(k))
        return False

    def cap(self, k: int) -> int:
        """``k``, at most the last sample (noting when that cuts it)."""
        return k if self.within(k) else self.t_len - 1


def recording_chunks(rec: Recording, sensors: dict[str, list[int]], size: int):
    """A recording as :meth:`DetectorStream.push` takes it, ``size`` samples at a time:
    yields ``(time, tensions, drive, speed_setpoint)`` slices (``tensions`` per side in the
    order of ``sensors``)."""
    have = {s: rec.measured(s) for s in sensors}
    for s, pts in sensors.items():
        missing = [p for p in pts if p not in have[s][0]]
        if missing:
            raise ConfigError(f"recording: no column 'tension_{s}_{missing[0]}' (sensors "
                              f"recorded on the {s} chain: {have[s][0] or 'none'})")
    cols = {s: have[s][1][:, [have[s][0].index(p) for p in sensors[s]]] for s in sensors}
    sp = rec.speed_setpoint
    size = max(1, int(size))
    for a in range(0, rec.time.size, size):
        b = a + size
        yield (rec.time[a:b], {s: c[a:b] for s, c in cols.items()},
               {c: np.asarray(rec.drive[c])[a:b] for c in DRIVE_COLUMNS},
               None if sp is None else np.asarray(sp)[a:b])


@dataclass
class _Trigger:
    """A test hit whose alarm is being classified (indices absolute)."""

    k_det: int
    name: str
    onset: int
    k_issue: int
    search: int
    stat: dict[str, Any]
    win: int
    need: int = 0  # the classification is tried again once this sample is there


class _Grow:
    """A growing (T, ...) array written at any sample (0 where never written)."""

    def __init__(self) -> None:
        self.a: np.ndarray | None = None
        self.n = 0

    def put(self, k: int, x: np.ndarray) -> None:
        """Write ``x`` (n, ...) at samples k..k + n - 1."""
        x = np.asarray(x, dtype=float)
        if self.a is None:
            self.a = np.zeros((max(4096, 2 * x.shape[0]), *x.shape[1:]))
        if k + x.shape[0] > self.a.shape[0]:
            b = np.zeros((2 * (k + x.shape[0]), *self.a.shape[1:]))
            b[:self.n] = self.a[:self.n]
            self.a = b
        if k > self.n:
            self.a[self.n:k] = 0.0
        self.a[k:k + x.shape[0]] = x
        self.n = max(self.n, k + x.shape[0])

    def array(self, t_len: int) -> np.ndarray:
        out = np.zeros((t_len, *(() if self.a is None else self.a.shape[1:])))
        if self.a is not None:
            out[:min(self.n, t_len)] = self.a[:min(self.n, t_len)]
        return out


class _Store:
    """Arrays over absolute samples [off, end), the oldest dropped beyond ``keep`` samples."""

    def __init__(self, keep: int) -> None:
        self.keep = int(keep)
        self.off = 0
        self.end = 0
        self.arrays: dict[str, np.ndarray] = {}

    def add(self, name: str, tail: tuple[int, ...], fill: float = np.nan) -> None:
        self.arrays[name] = np.full((self.keep + ROOM, *tail), fill)

    def extend(self, n: int) -> None:
        """Room for ``n`` more samples (shifting out the oldest beyond ``keep``)."""
        used = self.end - self.off
        cap = next(iter(self.arrays.values())).shape[0]
        if used + n > cap:
            drop = max(0, used - self.keep)
            new_cap = cap if used - drop + n <= cap else used - drop + n + ROOM
            for k, a in self.arrays.items():
                b = np.full((new_cap, *a.shape[1:]), np.nan) if new_cap != cap else a
                b[:used - drop] = a[drop:used]
                self.arrays[k] = b
            self.off += drop
        self.end += n

    def __call__(self, name: str, a: int, b: int) -> np.ndarray:
        if a < self.off:
            raise ConfigError(f"stream: sample {a} is no longer held (history from "
                              f"{self.off}); the stream's history is too short")
        return self.arrays[name][a - self.off:b - self.off]


class DetectorStream:
    """A :class:`~chainwatch.detection.detector.Detector` run on samples as they arrive (see
    the module docstring).  Made by :meth:`Detector.stream
    <chainwatch.detection.detector.Detector.stream>`.

    Parameters
    ----------
    detector : a calibrated detector with a bank.
    start_epoch_s : absolute time (Unix s) of the pushed time axis' 0, for the alarms' ISO
        times (None: none).
    record : also keep the whole CUSUM paths and estimated tensions (what
        :meth:`Detector.run <chainwatch.detection.detector.Detector.run>` reports; memory
        then grows with the data).

    Attributes
    ----------
    alarms : every alarm so far, times from the first sample pushed (s).
    masked : (side, point) -> first sample treated missing, of each dropped sensor.
    history : samples of the inputs and streams held.
    """

    def __init__(self, detector: Any, *, start_epoch_s: float | None = None,
                 record: bool = False) -> None:
        det = detector
        det._check_runnable()
        st = det.settings
        norm = det.calibration.norm
        if not self.takes(det):
            raise ConfigError("stream: the matched-filter fault tests (settings.break_window_s, "
                              "stuck_window_s) and the time-whitening filters "
                              "(settings.innov_ar_order, drive_ar_order) are not streamed "
                              "yet; run the detector on the recording (Detector.run)")
        self.det = det
        self.start_epoch_s = start_epoch_s
        self.record = record
        self.c = det.n_channels
        self.has_drive = "drive_stream_sd" in norm
        self.n_streams = self.c + (4 if self.has_drive else 0)
        cols = {s: [i for i, (sd, _) in enumerate(det.channels) if sd == s] for s in det.sides}
        # each side's channels (a slice where they are consecutive) and innovation projection
        self.cols = {s: slice(c[0], c[-1] + 1) if c == list(range(c[0], c[-1] + 1)) else c
                     for s, c in cols.items()}
        self.proj = {s: None if det.innov_proj is None else det.innov_proj[np.ix_(c, c)]
                     for s, c in cols.items()}
        self.gate = outlier_gate_n(det.conveyor)
        self.n_class = max(1, round(st.classify_s / det.dt))
        self.n_search = max(1, round(st.search_s / det.dt))
        self.jam_gap = det.jam_baseline_need() - round(st.jam_baseline_s / det.dt)
        self.history = self.lookback() + 2 * SNAPSHOT_EVERY
        self.buf = _Store(self.history)
        for name, tail in (("time", ()), ("own", ()), ("drive", (4,)), ("drive_x", (4,)),
                           ("dcum", (4,)), ("w", (self.c,)), ("e", ()),
                           ("ch", (self.n_streams,)), ("ye", ()), ("yc", (self.n_streams,)),
                           ("se", ()), ("sc", (self.n_streams,)), ("scale", (self.c,))):
            self.buf.add(name, tail)
        for s in det.sides:
            self.buf.add(f"y_{s}", (len(det.sensors[s]),))
            self.buf.add(f"u_{s}", (2,))
        self.t0: float | None = None
        self.i0: int | None = None  # start of the init window (Detector.init_window)
        self.k_arm: int | None = None
        self.armed = False
        self.l0: tuple[float, np.ndarray] = (0.0, np.zeros(self.n_streams))
        self.snaps: dict[str, dict[int, np.ndarray]] = {s: {} for s in det.sides}
        self.est: dict[str, tuple[Estimator, int]] = {}  # a stepper and the sample it is at
        self.offsets = {s: det.conveyor.sensor_offsets_n(s, det.observers[s].points)
                        for s in det.sides}
        self.dlast = np.full(4, np.nan)  # last finite drive value per signal
        self.dnone = np.zeros(4, dtype=bool)  # a signal missing with no finite value yet
        self.h_prev = np.full(self.c, np.nan)
        self.h_run = np.zeros((2, self.c), dtype=np.int64)  # missing, repeated
        self.h_found = np.zeros((2, self.c), dtype=bool)
        self.h_need = np.array([det.windows.dropout, det.windows.flat - 1], dtype=np.int64)
        self.h_hits = np.zeros((2 * self.c, 4), dtype=np.int64)
        # the statistics' constants (Detector.statistics)
        self.mu_e, self.sd_e = float(norm["energy_mean"]), float(norm["energy_sd"])
        self.mu_c = np.asarray(norm["channel_mean"], dtype=float)[:self.n_streams]
        self.sd_c = np.asarray(norm["channel_sd"], dtype=float)[:self.n_streams]
        self.lim_e, self.lim_c = self.mu_e + 6 * self.sd_e, self.mu_c + 6 * self.sd_c
        self.a_level = det.dt / max(st.adapt_s, det.dt)
        self.mode = NOMINAL if st.adapt_s <= 0 else SCALED if st.adapt_scale else LEVEL
        self.wts = np.ascontiguousarray(np.broadcast_to(det.channel_weight(norm),
                                                        (self.n_streams,)), dtype=float)
        self.drive_sd = (np.asarray(norm["drive_stream_sd"], dtype=float) if self.has_drive
                         else None)
        self.health: list[dict[str, Any]] = []
        self.reported: set[int] = set()
        self.masked: dict[tuple[str, int], int] = {}
        self.latched = False
        self.trigger: _Trigger | None = None
        self.closed = False
        self.alarms: list[Alarm] = []
        self._out: list[Alarm] = []
        self._reset_tests(0)
        self.ge_all, self.gc_all = _Grow(), _Grow()
        self.tensions = {s: _Grow() for s in det.sides}

    @staticmethod
    def takes(detector: Any) -> bool:
        """Whether the stream runs ``detector``'s settings (not yet: the matched-filter fault
        tests, the time-whitening filters)."""
        det = detector
        return not (det.fault_spans("breakage") or det.fault_spans("stuck")
                    or det.innov_ar is not None or det.calibration.norm.get("drive_ar"))

    # ------------------------------------------------------------------ sizes
    def lookback(self) -> int:
        """Samples the stream holds: a classification's look-back before its trigger's onset
        (search, jam span and baseline, drive reference) and its wait after the detection
        (classification, deferrals), or the arming's init window, whichever is longer."""
        det, st = self.det, self.det.settings
        span = max(det.jam_span() if det.windows.jam_stride > 0 else 0, det.jam_long_span(),
                   det.bank.window)
        n_search = max(self.n_search, round(st.cusum_search_s / det.dt))
        back = (2 * span + 4 * n_search + det.jam_baseline_need() + self.jam_gap + DRIVE_REF
                + DRIVE_GAP)
        ahead = round((st.jam_classify_s + st.jam_defer_s + st.max_defer_s + st.side_defer_s
                       + st.place_defer_s + st.classify_s) / det.dt)
        init = round((det.arm_time_s - det.conveyor.startup_ramp_s) / det.dt)
        return max(back + ahead, min(init, round(2.0 / det.dt))) + 100

    # ------------------------------------------------------------------ input
    def push(self, time: np.ndarray, tensions: dict[str, np.ndarray],
             drive: dict[str, np.ndarray], speed_setpoint: np.ndarray | None = None
             ) -> list[Alarm]:
        """Take the next samples; return the alarms they decide (in the pushed time axis).

        Parameters
        ----------
        time : (k,) s, the samples' times; the first sample pushed is the stream's start, as
            a recording's first sample is :meth:`Detector.run`'s.
        tensions : per side the detector observes, (k, q) readings (N) of its sensors in the
            detector's order (NaN = missing).
        drive : ``torque_head``, ``torque_tail`` (N m), ``speed_head``, ``speed_tail``
            (rad/s), each (k,).
        speed_setpoint : (k,) rad/s, or None (see
            :func:`~chainwatch.detection.streams.drive_columns`).
        """
        if self.closed:
            raise ConfigError("stream: closed, no more samples")
        time = np.atleast_1d(np.asarray(time, dtype=float))
        n = time.size
        if n == 0:
            return []
        det, buf = self.det, self.buf
        for s in det.sides:
            shape, q = np.shape(tensions.get(s)), len(det.sensors[s])
            if shape != (n, q) and not (n == 1 and shape == (q,)):
                raise ConfigError(f"stream: tensions[{s!r}] must be ({n}, {q}) readings (got "
                                  f"shape {shape})")
        for c in DRIVE_COLUMNS:
            if np.shape(drive.get(c)) != (n,):
                raise ConfigError(f"stream: drive[{c!r}] must be ({n},) values (got shape "
                                  f"{np.shape(drive.get(c))})")
        a = buf.end
        if self.t0 is None:
            self.t0 = float(time[0])
            self._start(drive)
        buf.extend(n)
        b = buf.end
        buf("own", a, b)[:] = time
        buf("time", a, b)[:] = time - self.t0
        cols = np.column_stack([np.asarray(drive[c], dtype=float) for c in DRIVE_COLUMNS])
        if speed_setpoint is not None:
            cols[:, 2] -= speed_setpoint
            cols[:, 3] -= speed_setpoint
        buf("drive", a, b)[:] = cols
        u = np.column_stack([drive["torque_head"], drive["torque_tail"]]) \
            / det.conveyor.spec.num_chains
        for s in det.sides:
            buf(f"y_{s}", a, b)[:] = np.asarray(tensions[s], dtype=float).reshape(n, -1)
            buf(f"u_{s}", a, b)[:] = u
        self._arming_indices(a, b)
        self._health(a, b)
        self._drive(a, b)
        for s in det.sides:
            self._observe(s, a)
        self._levels(a)
        return self._decide()

    def close(self) -> list[Alarm]:
        """End of the data: decide what waited for more; return those alarms."""
        if self.closed:
            return []
        self.closed = True
        if not self.armed:
            return []
        return self._decide()

    def own_time(self, alarm: Alarm) -> Alarm:
        """A copy of ``alarm`` (times from the first sample pushed) in the pushed time axis
        (a sample's own time exactly), with ISO times when the stream has an absolute
        start."""
        buf = self.buf
        held = buf("time", buf.off, buf.end)
        own = buf("own", buf.off, buf.end)

        def own_t(t: float | None) -> float | None:
            if t is None:
                return None
            k = int(np.searchsorted(held, t))
            return float(own[k]) if k < held.size and held[k] == t else t + (self.t0 or 0.0)

        out = dataclasses.replace(alarm, extra=dict(alarm.extra))
        out.time, out.onset = own_t(alarm.time), own_t(alarm.onset)
        if "detected_at" in out.extra:
            out.extra["detected_at"] = own_t(out.extra["detected_at"])
        if self.start_epoch_s is not None:
            out.time_iso = iso_time(self.start_epoch_s + out.time)
            out.onset_iso = None if out.onset is None else iso_time(self.start_epoch_s
                                                                   + out.onset)
        return out

    def tensions_now(self) -> dict[str, np.ndarray] | None:
        """The estimated tension (N) at every contact point 1..n of each side, predicted for
        the next sample from all samples pushed so far (None before the first push): for a
        live view, not for scoring."""
        if not self.est:
            return None
        out = {}
        for s, (stepper, _) in self.est.items():
            obs = self.det.observers[s].setup.observer
            out[s] = np.asarray(obs.output @ stepper.state, dtype=float)
        return out

    # ------------------------------------------------------------------ residual streams
    def _start(self, drive: dict[str, np.ndarray]) -> None:
        """The observers' prior states at the first sample (as
        :func:`~chainwatch.detection.residuals.side_residuals` starts them)."""
        det = self.det
        conv = det.conveyor
        speed0 = float(np.asarray(drive["speed_head"], dtype=float)[0]) * conv.pitch_radius_m
        pretension = conv.spec.tension.pretension_n
        for s in det.sides:
            setup = det.observers[s].setup
            model = setup.model
            if abs(speed0) < 0.01 * conv.chain_speed_m_s:
                z0 = model.rest_state(pretension)
            else:
                z0 = model.steady_state(model.steady_torques(speed0, conv.torque_shares),
                                        pretension)
            self.snaps[s][0] = np.asarray(setup.initial_state(z0), dtype=float)

    def _arming_indices(self, a: int, b: int) -> None:
        if self.k_arm is not None and self.i0 is not None:
            return
        t = self.buf("time", a, b)
        i0, k_arm = self.det.init_window(t)
        if self.i0 is None and i0 < t.size:
            self.i0 = a + i0
        if self.k_arm is None and k_arm < t.size:
            self.k_arm = a + k_arm

    def _observe(self, side: str, k0: int) -> None:
        """Run ``side``'s observer from sample ``k0`` to the end, the dropped sensors missing
        from their onsets, and whiten its innovations: the new samples continued from where
        the observer is (:meth:`~chainwatch.estimation.Estimator.run`), or, to run them again
        (a dropped sensor's onset), from the last snapshot at or before ``k0``."""
        det, buf = self.det, self.buf
        obs = det.observers[side]
        snaps = self.snaps[side]
        est = self.est.get(side)
        if est is not None and est[1] == k0:
            start, stepper = k0, est[0]
        else:
            before = [k for k in snaps if k <= k0]
            if not before:
                raise ConfigError(f"stream: sample {k0} is no longer held; the stream's "
                                  "history is too short")
            start = max(before)
            if est is None:
                stepper = Estimator(obs.compiled, z0=snaps[start], gate_n=self.gate)
            else:
                stepper = est[0]
                stepper.reset(snaps[start])
        end = buf.end
        y_all = buf(f"y_{side}", start, end) - self.offsets[side]
        for (sd, p), onset in self.masked.items():
            if sd == side:
                y_all[max(onset - start, 0):, det.sensors[side].index(p)] = np.nan
        u_all = buf(f"u_{side}", start, end)
        innov = np.empty((end - start, y_all.shape[1]))
        tens = np.empty((end - start, obs.setup.observer.n_outputs)) if self.record else None
        k = start
        while k < end:  # a snapshot at every multiple of SNAPSHOT_EVERY
            nxt = min(end, (k // SNAPSHOT_EVERY + 1) * SNAPSHOT_EVERY)
            i, j = k - start, nxt - start
            stepper.run(y_all[i:j], u_all[i:j], innov[i:j], None if tens is None else tens[i:j])
            if nxt % SNAPSHOT_EVERY == 0:
                snaps[nxt] = stepper.state
            k = nxt
        self._whitened(side, start, innov, tens)
        self.est[side] = (stepper, end)
        if buf.off > 0 and min(snaps) < buf.off - SNAPSHOT_EVERY:
            last = max(k for k in snaps if k <= buf.off)
            for key in [key for key in snaps if key < last]:
                del snaps[key]

    def _whitened(self, side: str, k: int, innovations: np.ndarray,
                  tensions: np.ndarray | None) -> None:
        obs = self.det.observers[side]
        if np.isnan(innovations).any():
            w, _ = _whiten(innovations, obs.s, obs.s_inv_sqrt)
        else:  # (what _whiten gives with no innovation missing)
            w = innovations @ obs.s_inv_sqrt.T
        proj = self.proj[side]
        if proj is not None:
            w = w @ proj
        self.buf("w", k, k + w.shape[0])[:, self.cols[side]] = w
        if self.record and k >= self.tensions[side].n:
            self.tensions[side].put(k, tensions)

    def _drive(self, a: int, b: int) -> None:
        """Drive residuals of samples [a, b) (as
        :func:`~chainwatch.detection.streams.drive_stream`, with the same sequential
        sums): each signal minus its mean over the DRIVE_REF samples ending DRIVE_GAP
        before; a missing sample is 0 and held at the last finite value in the later
        references (before the first finite value, at that value)."""
        if not self.has_drive:
            return
        buf = self.buf
        d = buf("drive", a, b).copy()
        bad = ~np.isfinite(d)
        if bad.any():
            self._hold(d, bad)
        else:
            self.dlast[:] = d[-1]
        drive_residuals(d, bad, buf.arrays["dcum"], a - buf.off, a, DRIVE_GAP, DRIVE_REF,
                        self.drive_sd, buf.off, buf("drive_x", a, b))

    def _hold(self, d: np.ndarray, bad: np.ndarray) -> None:
        """The missing drive samples ``bad`` of ``d`` (n, 4) held at the last finite value
        (before the first finite value, at that value), in place."""
        for j in np.flatnonzero(bad.any(axis=0)):
            fin = ~bad[:, j]
            last = np.maximum.accumulate(np.where(fin, np.arange(d.shape[0]), -1))
            held = np.where(last >= 0, d[np.maximum(last, 0), j], self.dlast[j])
            if not np.isfinite(self.dlast[j]):
                if fin.any() and self.dnone[j]:
                    raise ConfigError("stream: a drive signal missing from the first sample "
                                      "on for longer than a push is not streamed yet")
                if fin.any():
                    held[last < 0] = d[np.flatnonzero(fin)[0], j]
                else:
                    self.dnone[j] = True
                    held[:] = 0.0
            d[:, j] = held
        for j in range(4):
            fin = np.flatnonzero(~bad[:, j])
            if fin.size:
                self.dlast[j] = d[fin[-1], j]

    def _levels(self, k0: int) -> None:
        """Squared streams, slow levels and standardised streams from sample ``k0`` to the end
        (:meth:`Detector.statistics`); the levels start at arming from the init window's mean
        (over the data from the first sample where there is no init window)."""
        buf = self.buf
        end = buf.end
        mu_e, mu_c, a = self.mu_e, self.mu_c, self.a_level
        dx = buf("drive_x", k0, end) if self.has_drive else _NO_DRIVE
        raw_streams(buf("w", k0, end), dx, buf("e", k0, end), buf("ch", k0, end))
        adapt = self.mode != NOMINAL
        if self.k_arm is None or end <= self.k_arm:
            if adapt:  # the levels over the data (what counts where there is no init window)
                self._filter(k0, end)
            return
        k_arm = self.k_arm
        i0 = self.i0 if self.i0 is not None else k_arm
        init_ok = adapt and k_arm - i0 >= 50
        k_std = k0
        if not self.armed or k0 <= k_arm:
            if not self.armed:
                self.armed = True
                self._reset_tests(k_arm)
            k_std = buf.off + (1 if buf.off > 0 else 0)
            self.l0 = (float(mu_e), mu_c)
            if init_ok:
                ce = np.minimum(buf("e", i0, k_arm), self.lim_e)
                cc = np.minimum(buf("ch", i0, k_arm), self.lim_c)
                l0_e, l0_c = float(ce.mean()), cc.mean(axis=0)
                self.l0 = (l0_e, l0_c)
                ye = lfilter([a], [1, a - 1], np.full(k_arm, l0_e - mu_e),
                             zi=[(1 - a) * (l0_e - mu_e)])[0]
                yc = lfilter([a], [1, a - 1],
                             np.broadcast_to(l0_c - mu_c, (k_arm, self.n_streams)), axis=0,
                             zi=((1 - a) * (l0_c - mu_c))[None])[0]
                lo = max(buf.off, 0)
                buf("ye", lo, k_arm)[:] = ye[lo:]
                buf("yc", lo, k_arm)[:] = yc[lo:]
                self._filter(k_arm, end)
            elif adapt:
                self._filter(min(k0, k_arm), end)
        elif adapt:
            self._filter(k0, end)
        if k_std >= end:
            return
        if k_std == 0:
            lvl_e0, lvl_c0 = self.l0[0], np.asarray(self.l0[1], dtype=float)
        else:
            lvl_e0 = buf("ye", k_std - 1, k_std)[0] + mu_e
            lvl_c0 = buf("yc", k_std - 1, k_std)[0] + mu_c
        standardised(buf("e", k_std, end), buf("ch", k_std, end), lvl_e0, lvl_c0,
                     buf("ye", k_std, end), buf("yc", k_std, end), mu_e, self.sd_e, mu_c,
                     self.sd_c, self.c, self.mode, buf("se", k_std, end),
                     buf("sc", k_std, end), buf("scale", k_std, end))

    def _filter(self, k0: int, end: int) -> None:
        """The levels' exponential average over the clipped streams of [k0, end), continued
        from its output at k0 - 1 (at sample 0 from the nominal mean)."""
        buf = self.buf
        if k0 >= end:
            return
        if k0 == 0:
            ye0, yc0 = 0.0, np.zeros(self.n_streams)
        else:
            ye0, yc0 = buf("ye", k0 - 1, k0)[0], buf("yc", k0 - 1, k0)[0]
        level_filter(buf("e", k0, end), buf("ch", k0, end), self.lim_e, self.lim_c, self.mu_e,
                     self.mu_c, self.a_level, ye0, yc0, buf("ye", k0, end), buf("yc", k0, end))

    # ------------------------------------------------------------------ sensor health
    def _health(self, a: int, b: int) -> None:
        """Sensor health events of samples [a, b) (as the batch run finds them: the first
        armed sample of each channel's run of missing or repeated readings long enough)."""
        det, buf = self.det, self.buf
        y = np.concatenate([buf(f"y_{s}", a, b) for s in det.sides], axis=1)
        k_first = max(a, self.k_arm) if self.k_arm is not None else b
        m = health_runs(y, self.gate, self.h_prev, self.h_run, self.h_found, self.h_need,
                        k_first - a, self.h_hits)
        if not m:
            return
        kinds = ("sensor-dropout", "sensor-stuck")
        for i, ch, j, r in self.h_hits[:m].tolist():
            s, p = det.channels[ch]
            self.health.append({"index": a + i, "onset_index": max(a + i - r + (j == 0), 0),
                                "side": s, "point": p, "kind": kinds[j], "run": r})
        # the batch run's order: by sample, then channel, then missing before repeated
        self.health.sort(key=lambda h: (h["index"], det.channels.index((h["side"], h["point"])),
                                        kinds.index(h["kind"])))

    # ------------------------------------------------------------------ tests
    def _reset_tests(self, k_from: int) -> None:
        """The tests (re)started at sample ``k_from``."""
        self.k_from = k_from
        self.p = k_from  # next sample the tests look at
        self.g_e = 0.0
        self.g_c = np.zeros(self.n_streams)
        self.zero_e = k_from - 1  # last sample whose CUSUM is 0 (none yet: k_from - 1)
        self.zero_c = k_from - 1
        self.best: tuple | None = None  # the earliest test hit: (key, order, sample, ...)
        self.hit: dict[str, tuple] = {}

    def _floor(self) -> int:
        """Absolute :meth:`Detector.baseline_floor`."""
        return max([self.i0 if self.i0 is not None else 0, *self.masked.values()])

    def _jam_values(self, name: str, lo: int, hi: int) -> dict[int, float]:
        """The jam test ``name``'s statistic at its grid samples in [lo, hi) (the grid of the
        batch run's from the tests' start)."""
        det, buf = self.det, self.buf
        stride = det.windows.jam_stride
        floor = self._floor()
        first_start = det.jam_first_start(floor)
        span = det.jam_span() if name == "jam" else det.jam_long_span()
        short = name == "jam" and span == det.bank.window
        g0 = (self.k_from if short else max(self.k_from, first_start)) + span - 1
        t1 = g0 + max(0, -(-(lo - g0) // stride)) * stride
        ends = np.arange(t1, hi, stride)
        if name == "jam":
            ends = ends[ends - span + 1 >= first_start]
        if ends.size == 0:
            return {}
        t1 = int(ends[0])
        if short:  # the windows ending at the grid samples, as Detector._filter_statistic
            mf = det.matched("jam", None, det.jam_bank)
            if mf is None:
                return {}
            s = t1 - span + 1
            x = np.nan_to_num(det._masked(buf("w", s, hi), self.masked), copy=False)
            x = x / np.sqrt(buf("scale", s, hi))
            lag = np.ascontiguousarray(as_strided(
                x, (ends.size, span * x.shape[1]), (stride * x.strides[0], x.strides[1])))
            return dict(zip(ends.tolist(), window_glr(lag, *mf).tolist(), strict=True))
        s = max(t1 - span + 1 - det.jam_baseline_need(), floor)
        t, v = det._long_jam_statistic(det._masked(buf("w", s, hi), self.masked),
                                       t1 - span + 1 - s, buf("scale", s, hi), floor - s, span)
        t = t + s
        keep = t >= t1
        return dict(zip(t[keep].tolist(), v[keep].tolist(), strict=True))

    def _decide(self) -> list[Alarm]:
        """Run the tests over what has arrived; classify and emit what is decided."""
        self._out = []
        while True:
            if self.trigger is not None:
                if not self._classify():
                    break
                continue
            if not self.armed or self.k_from >= self.buf.end:
                break
            if not self._scan():
                break
        return [self.own_time(a) for a in self._out]

    def _health_wins(self, k: int) -> bool:
        """After the tests looked at samples up to ``k``: whether a sensor health event is the
        next alarm (the batch run's order: before a test hit at or after its sample), and if
        so alarm it (every sensor failing at that sample) and drop the sensors."""
        if self.latched:
            return False
        pend = [i for i, h in enumerate(self.health) if i not in self.reported
                and (h["side"], h["point"]) not in self.masked]
        if not pend:
            return False
        first = min(self.health[i]["index"] for i in pend)
        bound = np.inf if self.closed else k + 1
        if self.best is not None:
            bound = min(bound, self.best[2])
        if first > bound:
            return False
        det, buf = self.det, self.buf
        if self.record:
            self._record_until(max(self.k_from, first + 1))
        onsets = []
        for i in pend:
            ev = self.health[i]
            if ev["index"] != first or (ev["side"], ev["point"]) in self.masked:
                continue
            lo = max(buf.off, min(ev["onset_index"], ev["index"]))
            rel = {**ev, "index": ev["index"] - lo, "onset_index": ev["onset_index"] - lo}
            self._emit(det._health_alarm(rel, buf("time", lo, ev["index"] + 1)))
            self.masked[(ev["side"], ev["point"])] = ev["onset_index"]
            self.reported.add(i)
            onsets.append(ev["onset_index"])
        self._mask_from(min(onsets))
        self._reset_tests(max(self.k_from, first + 1))
        return True

    def _emit(self, alarm: Alarm) -> None:
        self.alarms.append(alarm)
        self._out.append(alarm)

    def _mask_from(self, k0: int) -> None:
        """Sensors dropped from sample ``k0`` on: the residual streams again from there."""
        for s in self.det.sides:
            if any(sd == s for (sd, _) in self.masked):
                self._observe(s, k0)
        self._levels(k0)

    def _scan(self) -> bool:
        """The tests from sample ``p`` to the end: True when something was decided (an alarm
        made or a trigger set), False when that needs more data."""
        det, buf = self.det, self.buf
        cal = det.calibration
        end = buf.end
        if self._health_wins(self.p - 1):
            return True
        jam = []
        if not self.latched and cal.jam is not None and det.windows.jam_stride > 0:
            jam.append(("jam", 0, self._jam_values("jam", self.p, end),
                        cal.jam.threshold + cal.norm["jam_base"]))
            if cal.jam_long is not None and det.jam_long_span() > 0:
                jam.append(("jam-long", 1, self._jam_values("jam-long", self.p, end),
                            cal.jam_long.threshold + cal.norm["jam_long_base"]))
        p0 = self.p
        rec_g = np.zeros((end - p0, 2))
        decided, n = self._scan_samples(p0, end, buf("se", p0, end), buf("sc", p0, end), jam,
                                        rec_g)
        if self.record and n:
            self.ge_all.put(p0, rec_g[:n, 0])
            self.gc_all.put(p0, rec_g[:n, 1])
        return decided

    def _scan_samples(self, p0: int, end: int, se: np.ndarray, sc: np.ndarray, jam: list,
                      rec_g: np.ndarray) -> tuple[bool, int]:
        """:meth:`_scan`'s loop over samples [p0, end): whether something was decided, and
        how many samples it looked at (``rec_g``: their CUSUMs).  The CUSUMs run compiled
        (:func:`~chainwatch.detection.kernels.cusum_scan`) up to a sample at which a test
        could decide; that one is looked at here."""
        det = self.det
        cal = det.calibration
        thr_e, thr_c = cal.energy.threshold, cal.channel.threshold
        stride = max(1, det.windows.jam_stride)
        n = end - p0
        fire = np.zeros(n, dtype=bool)
        for name, _, vals, thr in jam:
            if name in self.hit:
                continue
            for k, v in vals.items():
                if (v - cal.norm["jam_base"] >= cal.jam.threshold if name == "jam"
                        else v >= thr):
                    fire[k - p0] = True
        g = np.array([self.g_e])
        zeros = np.array([self.zero_e, self.zero_c], dtype=np.int64)
        i = 0
        while i < n:
            # one sample at a time while a hit waits for its trigger
            waiting = self.best is not None and not self.latched
            i, stopped = cusum_scan(se, sc, i, i + 1 if waiting else n, det.settings.energy_drift,
                                    det.settings.channel_drift, self.wts, g, self.g_c, zeros,
                                    p0, self.record, rec_g, thr_e, thr_c,
                                    "energy" not in self.hit, "channel" not in self.hit,
                                    not self.latched, fire, self._health_due())
            self.g_e, self.zero_e, self.zero_c = float(g[0]), int(zeros[0]), int(zeros[1])
            self.p = p0 + i
            if not (stopped or waiting):
                continue
            k = p0 + i - 1
            cands = []
            for name, order, vals, thr in jam:
                v = vals.get(k)
                if v is not None and name not in self.hit:
                    if (v - cal.norm["jam_base"] >= cal.jam.threshold if name == "jam"
                            else v >= thr):
                        cands.append((k + stride, order, k, name, v, thr))
            gcm = self.g_c * self.wts
            gc = float(gcm.max())
            if self.g_e >= thr_e and "energy" not in self.hit:
                cands.append((k, 2, k, "energy", self.g_e, thr_e))
            if gc >= thr_c and "channel" not in self.hit:
                name = "drive" if int(np.argmax(gcm)) >= self.c else "channel"
                cands.append((k, 3, k, name, gc, thr_c))
            for cand in cands:
                self.hit["channel" if cand[3] == "drive" else cand[3]] = cand
                if self.best is None or cand[:2] < self.best[:2]:
                    self.best = cand
            if self._health_wins(k):
                return True, i
            b = self.best
            if b is not None and b[0] <= k + (1 if b[3] in JAM_TESTS else 0):
                self._set_trigger()
                return True, i
        if self.closed and not self.latched:
            if self._health_wins(end - 1):
                return True, n
            if self.best is not None:
                self._set_trigger()
                return True, n
        return False, n

    def _health_due(self) -> int:
        """The first sample at which :meth:`_health_wins` may alarm a pending sensor health
        event, as far as the event's sample goes (a large number if none is pending)."""
        if self.latched:
            return _NEVER
        pend = [h["index"] for i, h in enumerate(self.health) if i not in self.reported
                and (h["side"], h["point"]) not in self.masked]
        if not pend:
            return _NEVER
        return -_NEVER if self.closed else min(pend) - 1

    def _set_trigger(self) -> None:
        """The earliest test hit becomes the trigger to classify (as the batch run sets its
        onset, classification time and onset search)."""
        det, st = self.det, self.det.settings
        _, _, k_det, name, value, thr = self.best
        if name in JAM_TESTS:
            win = det.jam_span() if name == "jam" else det.jam_long_span()
            onset = max(self.k_from, k_det - win + 1)
            self.trigger = _Trigger(k_det, name, onset, k_det, win + self.n_search,
                                    {"name": f"glr-{name}", "value": float(value),
                                     "threshold": float(thr)}, win)
        else:
            zero = self.zero_e if name == "energy" else self.zero_c
            onset = zero + 1 if zero >= self.k_from else self.k_from
            self.trigger = _Trigger(k_det, name, onset, max(k_det, onset + self.n_class),
                                    max(self.n_search, round(st.cusum_search_s / det.dt)),
                                    {"name": f"cusum-{name}", "value": float(value),
                                     "threshold": float(thr)}, 0)

    def _classify(self) -> bool:
        """Classify the trigger (:meth:`Detector._classify` on the data held); False while it
        needs data not yet arrived."""
        det, buf = self.det, self.buf
        tr = self.trigger
        end = buf.end
        k_issue = tr.k_issue
        if not self.closed and max(k_issue, tr.need) > end - 1:
            return False
        k_issue = min(k_issue, end - 1)
        jam = tr.name in JAM_TESTS
        # what it reads before the detection: the onsets searched (a jam test's: its span and
        # the search before it; a CUSUM's: twice its search), then the jam baseline or the
        # drive reference before them
        back = ((tr.search + tr.win) if jam else 2 * tr.search) + 2 * self.n_search + 10 \
            + max(det.jam_baseline_need() + self.jam_gap, DRIVE_REF + DRIVE_GAP)
        s = max(0, tr.k_det - back)
        if s < buf.off:
            raise ConfigError(f"stream: the classification of sample {tr.k_det} reads from "
                              f"sample {s}, held from {buf.off}; the history is too short")
        hz = Horizon(end - s)
        alarm = det._classify(
            buf("w", s, end), buf("time", s, end), tr.k_det - s, k_issue - s, tr.onset - s,
            tr.search, self.k_arm - s, dict(tr.stat), self.masked, buf("drive", s, end),
            buf("drive_x", s, end) if self.has_drive else None, jam_trigger=jam,
            jam_span=tr.win if tr.name == "jam-long" else 0, cusum=not jam,
            k_floor=self._floor() - s, horizon=hz)
        if hz.short and not self.closed:
            tr.need = s + hz.need
            return False
        self.trigger = None
        self._emit(alarm)
        k_alarm = s + int(np.searchsorted(buf("time", s, end), alarm.time))
        if alarm.type == "sensor":
            if self.record:  # the batch run's CUSUM paths go on until the tests restart
                self._record_until(k_alarm + 1)
            self.masked[det.channels[alarm.extra["channel"]]] = tr.onset
            self._mask_from(tr.onset)
            self._reset_tests(k_alarm + 1)
        else:
            self.latched = True
        return True

    def _record_until(self, k_end: int) -> None:
        """The CUSUMs recorded on, no test, up to sample ``k_end`` (exclusive)."""
        if k_end <= self.p:
            return
        latched, closed, self.latched, self.closed = self.latched, self.closed, True, False
        end = self.buf.end
        self.buf.end = min(end, k_end)
        self._scan()
        self.buf.end = end
        self.latched, self.closed = latched, closed

    # ------------------------------------------------------------------ a whole recording
    def result_arrays(self, t_len: int) -> dict[str, Any]:
        """What was recorded (``record``): the CUSUM paths (t_len,) and per side the estimated
        tensions (t_len, n)."""
        return {"energy_stat": self.ge_all.array(t_len),
                "channel_stat": self.gc_all.array(t_len),
                "tensions": {s: g.array(t_len) for s, g in self.tensions.items()}}

