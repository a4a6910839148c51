"""One conveyor watched live: frames in, the streaming detector on them, alarms and state out.

:class:`ConveyorRunner` decodes each arriving payload (:mod:`chainwatch.monitor.frames`), puts
the frames in order (:class:`~chainwatch.monitor.intake.FrameIntake`), pushes their samples
into a :class:`~chainwatch.detection.stream.DetectorStream` and hands every alarm it decides
to ``on_alarm`` in Unix time (:func:`unix_alarm`).  A gap in the frames ends the stream's
segment: the next frame starts a new one, which arms again (the estimator skips the gap, and
the gap is reported).  The conveyor's state (``arming``, ``running``, ``alarm``, ``stale``)
and the decimated estimate of the tension distribution go to ``on_state`` and
``on_tension``.  Nothing here talks to a broker or a database.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from chainwatch.detection.alarms import Alarm, iso_time
from chainwatch.detection.stream import DetectorStream
from chainwatch.errors import ChainwatchError
from chainwatch.monitor.frames import Frame, FrameError, decode_frame
from chainwatch.monitor.intake import FrameIntake, Gap
from chainwatch.recording import DRIVE_COLUMNS

__all__ = ["ConveyorRunner", "frame_channels", "unix_alarm"]

log = logging.getLogger("chainwatch.monitor")

#: An alarm of the same conveyor, type and side whose onset is within this of one already
#: raised is the same alarm (a restarted monitor re-deciding it), s.
SAME_ALARM_S = 1.0
#: A refused frame's reason is logged at most once this often (s of data), with a count.
LOG_EVERY_S = 10.0


def frame_channels(sensors: dict[str, list[int]], with_setpoint: bool = False
                   ) -> tuple[str, ...]:
    """The channel layout of a conveyor's frames: its sensors ``tension_<side>_<point>``
    (points 1..n, in the detector's order), then the four drive channels and, optionally,
    ``speed_setpoint``."""
    names = [f"tension_{s}_{p}" for s in ("left", "right") for p in sensors.get(s, [])]
    names += list(DRIVE_COLUMNS)
    if with_setpoint:
        names.append("speed_setpoint")
    return tuple(names)


def unix_alarm(alarm: Alarm, epoch0: float, conv: Any, decided_unix: float | None = None
               ) -> tuple[Alarm, float | None]:
    """An alarm of a stream whose time 0 is Unix time ``epoch0`` (s) in Unix time (``time``,
    ``onset`` and their ISO-8601 forms), with the metres from the tail sprocket of its point
    range in ``extra`` (``metres_low``, ``metres_high``) and, given, the Unix time of the end
    of the data that decided it (``decided_at``: its classification reads samples after its
    ``time``, so it is known only then); and the metres of its point (None without one)."""
    onset = alarm.onset if alarm.onset is not None else alarm.time
    extra = dict(alarm.extra)
    if decided_unix is not None:
        extra["decided_at"] = float(decided_unix)
    for key, p in (("metres_low", alarm.point_low), ("metres_high", alarm.point_high)):
        if p is not None:
            extra[key] = float(conv.point_position_m(int(p)))
    out = dataclasses.replace(alarm, time=epoch0 + alarm.time, onset=epoch0 + onset,
                              time_iso=iso_time(epoch0 + alarm.time),
                              onset_iso=iso_time(epoch0 + onset), extra=extra)
    metres = None if alarm.point is None else float(conv.point_position_m(int(alarm.point)))
    return out, metres


@dataclass
class _Segment:
    """Frames without a gap, one detector stream."""

    stream: DetectorStream
    epoch0: float
    samples: int = 0
    next_tension: float = 0.0


class ConveyorRunner:
    """The live detection of one conveyor (see the module docstring).

    Parameters
    ----------
    conveyor_id : the conveyor's id in topics and the store.
    detector : a calibrated :class:`~chainwatch.detection.detector.Detector`.
    on_alarm : called with each new alarm (:func:`unix_alarm`), the index of its onset sample
        in Unix time (``round(onset / dt)``) and the metres of its point; returns the alarm's
        id (or None).
    on_state : called with the state record when it changes.
    on_tension : called with a decimated estimate record.
    decimate_hz : rate of ``on_tension`` (Hz of the data's own time).
    reorder_frames : see :class:`~chainwatch.monitor.intake.FrameIntake`.
    known : alarms already raised, as dicts with ``id``, ``type``, ``subtype``, ``side``,
        ``onset`` (Unix s) and ``state`` (from the store): one of the same kind within
        :data:`SAME_ALARM_S` of its onset is not raised again (a restarted monitor), and an
        open chain alarm (not cleared) latches the conveyor: no other chain alarm is raised
        until :meth:`unlatch`, as the detector itself latches on its first chain alarm.
    with_setpoint : frames carry ``speed_setpoint``.
    """

    def __init__(self, conveyor_id: str, detector: Any, *,
                 on_alarm: Callable[[Alarm, int, float | None], str | None],
                 on_state: Callable[[dict[str, Any]], None] | None = None,
                 on_tension: Callable[[dict[str, Any]], None] | None = None,
                 decimate_hz: float = 10.0, reorder_frames: int = 4,
                 known: list[dict[str, Any]] | None = None, with_setpoint: bool = False
                 ) -> None:
        self.id = conveyor_id
        self.det = detector
        self.conv = detector.conveyor
        self.on_alarm = on_alarm
        self.on_state = on_state or (lambda rec: None)
        self.on_tension = on_tension or (lambda rec: None)
        self.decimate_s = 1.0 / float(decimate_hz)
        self.channels = frame_channels(detector.sensors, with_setpoint)
        self.with_setpoint = with_setpoint
        self.intake = FrameIntake(detector.dt, reorder_frames)
        self.segment: _Segment | None = None
        self.known = [dict(r) for r in (known or [])]
        #: id of the open chain alarm that latched this conveyor (None: not latched)
        self.latched: str | None = next(
            (r.get("id") or "?" for r in self.known
             if r.get("type") != "sensor" and r.get("state", "raised") != "cleared"), None)
        self.state: dict[str, Any] = {"conveyor": conveyor_id, "state": "waiting"}
        self.last_arrival: float | None = None
        self.last_sample_unix: float | None = None
        #: the last sample's drive values (N m, rad/s) and sensor readings (N) per side
        self.last_drive: dict[str, float | None] = {}
        self.last_measured: dict[str, list[float | None]] = {}
        self.errors: list[str] = []
        self._logged: dict[str, tuple[float | None, int]] = {}
        cols = {c: i for i, c in enumerate(self.channels)}
        self._cols = {s: [cols[f"tension_{s}_{p}"] for p in detector.sensors[s]]
                      for s in detector.sides}
        self._drive = {c: cols[c] for c in DRIVE_COLUMNS}

    def layout(self) -> dict[str, Any]:
        """What a viewer needs to place this conveyor's values: the metres from the tail
        sprocket of points 1..n and of the head sprocket, the sides, the sensors (1-based
        points), the rate (Hz) and the frames' channels."""
        det, conv = self.det, self.conv
        return {"conveyor": self.id, "n": conv.n, "sides": det.sides,
                "points_m": [float(conv.point_position_m(p)) for p in range(1, conv.n + 1)],
                "head_m": float(conv.head_position_m), "sensors": det.sensors,
                "rate_hz": 1.0 / det.dt, "channels": list(self.channels)}

    # ------------------------------------------------------------------ input
    @property
    def counts(self):
        """Frame counts (:attr:`FrameIntake.counts`)."""
        return self.intake.counts

    def take(self, payload: bytes, now: float) -> int:
        """Take one payload as it arrived at Unix time ``now``; return the alarms raised.

        A malformed payload is counted and logged with its reason, never raised."""
        return self.take_many([payload], now)

    def take_many(self, payloads: list[bytes], now: float) -> int:
        """Take payloads that arrived together (a monitor behind its data): the frames ready
        in order go to the detector as one push, which costs less a sample than one push a
        frame (the same alarms: the stream takes any number of samples)."""
        ready: list[Frame | Gap] = []
        for payload in payloads:
            try:
                ready += self.intake.offer(decode_frame(payload, self.channels))
            except FrameError as exc:
                self.intake.counts["malformed"] += 1
                self._error(str(exc))
                continue
            self.last_arrival = now
        return self._run(ready)

    def take_frame(self, frame: Frame, now: float) -> int:
        """Take an already decoded frame (a replay or OPC UA source)."""
        try:
            ready = self.intake.offer(frame)
        except FrameError as exc:
            self._error(str(exc))
            return 0
        self.last_arrival = now
        return self._run(ready)

    def tick(self, now: float, stale_s: float) -> None:
        """Time passing without frames: give up held frames after ``stale_s`` / 4 and call the
        conveyor stale after ``stale_s``."""
        if self.last_arrival is None:
            return
        quiet = now - self.last_arrival
        if self.intake.waiting and quiet > 0.25 * stale_s:
            self._run(self.intake.flush())
        if quiet > stale_s and self.state["state"] != "stale":
            self._set_state("stale", since_unix=self.last_sample_unix)

    def _error(self, text: str) -> None:
        """Log a refused frame's reason: the first of a kind at once, then at most one line
        each :data:`LOG_EVERY_S` s of data with the count since (a storm is not a flood)."""
        kind = text.split("(")[0][:60]
        now = self.last_sample_unix or 0.0
        last, quiet = self._logged.get(kind, (None, 0))
        if last is None or now - last >= LOG_EVERY_S:
            more = f" (and {quiet} more like it)" if quiet else ""
            log.warning("%s: %s%s", self.id, text, more)
            self._logged[kind] = (now, 0)
        else:
            self._logged[kind] = (last, quiet + 1)
        self.errors.append(text)
        del self.errors[:-20]

    # ------------------------------------------------------------------ detection
    def _run(self, ready: list[Frame | Gap]) -> int:
        """Consecutive frames as one push each run of them, the gaps between."""
        raised = 0
        run: list[Frame] = []
        for item in [*ready, None]:
            if isinstance(item, Frame):
                run.append(item)
                continue
            if run:
                raised += self._frame(_joined(run))
                run = []
            if isinstance(item, Gap):
                self._gap(item)
        return raised

    def _gap(self, gap: Gap) -> None:
        log.warning("%s: frames %d..%d lost (%.3f s of samples); detection restarts and arms "
                    "again", self.id, gap.seq_from, gap.seq_to - 1, gap.seconds)
        self._end_segment()
        self.intake.counts["gap_samples"] += max(0, round(gap.seconds / self.det.dt))

    def _end_segment(self) -> None:
        seg = self.segment
        if seg is None:
            return
        try:
            for a in seg.stream.close():
                self._alarm(a, seg.epoch0, self.last_sample_unix)
        except ChainwatchError as exc:
            self._error(f"closing the detection: {exc}")
        self.segment = None

    def _frame(self, f: Frame) -> int:
        if self.segment is None:
            self.segment = _Segment(self.det.stream(start_epoch_s=f.t0), f.t0,
                                    next_tension=f.t0)
            self._set_state("arming", since_unix=f.t0)
        seg = self.segment
        v = f.values
        t = seg.samples * self.det.dt + self.det.dt * np.arange(f.k)
        tensions = {s: v[:, c] for s, c in self._cols.items()}
        drive = {c: v[:, i] for c, i in self._drive.items()}
        sp = v[:, -1] if self.with_setpoint else None
        bad = ~np.isfinite(np.column_stack(list(drive.values())))
        if bad.any():
            self.intake.counts["drive_held"] += int(bad.sum())
            for c in (c for j, c in enumerate(DRIVE_COLUMNS) if bad[:, j].any()):
                drive[c] = _held(drive[c])
        try:
            alarms = seg.stream.push(t, tensions, drive, sp)
        except ChainwatchError as exc:
            self._error(f"frame {f.seq}: {exc}; detection restarts")
            self.segment = None
            return 0
        seg.samples += f.k
        self.last_sample_unix = f.t_end
        self.last_drive = {c: _num(drive[c][-1]) for c in DRIVE_COLUMNS}
        self.last_measured = {s: [_num(x) for x in y[-1]] for s, y in tensions.items()}
        for a in alarms:
            self._alarm(a, seg.epoch0, f.t_end)
        if self.state["state"] == "arming" and seg.stream.armed:
            self._set_state("running", since_unix=f.t0)
        if f.t_end >= seg.next_tension:
            seg.next_tension = f.t_end + self.decimate_s
            self._tension(seg, f.t_end)
        return len(alarms)

    def _alarm(self, alarm: Alarm, epoch0: float, decided_unix: float | None = None) -> None:
        a, metres = unix_alarm(alarm, epoch0, self.conv, decided_unix)
        for old in self.known:
            if (old.get("type") == a.type and old.get("subtype") == a.subtype
                    and old.get("side") == a.side and old.get("onset") is not None
                    and abs(float(old["onset"]) - float(a.onset)) <= SAME_ALARM_S):
                log.info("%s: %s alarm at %s raised before (%s); not again", self.id, a.type,
                         a.onset_iso, old.get("id"))
                return
        chain = a.type != "sensor"
        if chain and self.latched is not None:
            log.warning("%s: %s alarm at %s not raised: the conveyor is latched by open alarm "
                        "%s (clear it once the chain is repaired)", self.id, a.type, a.onset_iso,
                        self.latched)
            return
        self.known.append(a.as_json())
        key = self.on_alarm(a, round(float(a.onset) / self.det.dt), metres)
        if chain:
            self.latched = key if isinstance(key, str) else a.type
        faults = self.state.get("sensor_faults", [])
        if not chain:
            faults = sorted({*faults, f"{a.side}:{a.point}:{a.subtype}"})
        self._set_state("alarm" if chain else self.state["state"], sensor_faults=faults,
                        last_alarm={"type": a.type, "side": a.side, "point": a.point,
                                    "metres": metres, "time_iso": a.time_iso})

    def _set_state(self, state: str, **extra: Any) -> None:
        new = {**self.state, **extra, "state": state}
        if new != self.state:
            self.state = new
            self.on_state(dict(new))

    def _tension(self, seg: _Segment, t_unix: float) -> None:
        est = seg.stream.tensions_now()
        if est is None:
            return
        self.on_tension({"conveyor": self.id, "time_unix": t_unix, "time_iso": iso_time(t_unix),
                         "unit": "N", **{s: v.tolist() for s, v in est.items()}})

    def unlatch(self) -> None:
        """The latching alarm was cleared (the chain repaired): detection starts again, armed
        anew on the next frames."""
        if self.latched is not None:
            log.info("%s: alarm %s cleared; detection restarts", self.id, self.latched)
            self.latched = None
            self.segment = None
            self._set_state("arming", last_alarm=None)

    def close(self) -> None:
        """End the current segment (the alarms the end of the data decides are raised)."""
        self._end_segment()


def _joined(frames: list[Frame]) -> Frame:
    """Consecutive frames as one (the first's sequence number and time)."""
    if len(frames) == 1:
        return frames[0]
    f = frames[0]
    return Frame(f.seq, f.t0, f.dt, f.channels, np.vstack([g.values for g in frames]))


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _held(x: np.ndarray) -> np.ndarray:
    """``x`` with each non-finite value replaced by the last finite one before it (NaN before
    the first): the detector's own rule for a missing drive sample."""
    x = np.array(x, dtype=float)
    ok = np.isfinite(x)
    if not ok.any():
        return x
    idx = np.where(ok, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    out[: int(np.argmax(ok))] = np.nan
    return out
