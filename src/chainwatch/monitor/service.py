"""``chainwatch monitor``: the long-running service over a fleet of conveyors.

:class:`Monitor` wires the pieces: one :class:`~chainwatch.monitor.runner.ConveyorRunner` a
conveyor, the sources (MQTT frames, a recording replayed, an OPC UA server), the alarm store
and its outbox, the MQTT outputs and the Prometheus metrics.  One thread does all the
detection (the network threads only queue what arrives), so the order of a conveyor's frames
is the order they are processed in.

Every alarm is written to the store first, with an outbox row in the same transaction; the
outbox is published (QoS 1) while connected and a row is marked sent only when the broker
acknowledged it, so an alarm survives a broker restart and a monitor killed at any moment.
A restarted monitor reads the alarms already raised from the store and does not raise them
again (:data:`~chainwatch.monitor.runner.SAME_ALARM_S`).

Topics (``<p>`` the prefix, ``<id>`` a conveyor):

==================================  ===============================================================
``<p>/<id>/frames``                 in: frames (:mod:`chainwatch.monitor.frames`)
``<p>/<id>/alarms``                 out, QoS 1: each alarm (and each change of its life cycle)
``<p>/<id>/state``                  out, retained: ``waiting`` / ``arming`` / ``running`` /
                                    ``alarm`` / ``stale``, sensor faults, counts
``<p>/<id>/tension``                out, QoS 0: estimated tension (N) at points 1..n per side
``<p>/<id>/layout``                 out, retained: metres of points 1..n, sensors, rate
``<p>/monitor/<name>/heartbeat``    out: alive, per conveyor lag and counts; ``offline`` (will)
==================================  ===============================================================
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chainwatch.conveyor import load_conveyor
from chainwatch.detection.service import prepare_detector
from chainwatch.detection.stream import recording_chunks
from chainwatch.errors import ChainwatchError, ConfigError
from chainwatch.fileio import strict_json
from chainwatch.monitor.config import EMBEDDED, ConveyorFeed, MonitorConfig
from chainwatch.monitor.fleet import Membership
from chainwatch.monitor.frames import Frame
from chainwatch.monitor.runner import ConveyorRunner
from chainwatch.points import parse_layout
from chainwatch.recording import Recording, read_recording

__all__ = ["Monitor", "build_detector", "replay_frames"]

log = logging.getLogger("chainwatch.monitor")

#: Messages queued for processing, at most (then the network thread waits).
INBOX_MAX = 2000
#: Messages taken from the inbox at once (a conveyor's among them are one push).
BATCH_MAX = 500


def build_detector(cfg: MonitorConfig, feed: ConveyorFeed, *, progress: bool = False):
    """The calibrated detector of one conveyor of the configuration (its calibration file, or
    the cached simulation-based start), for its ``sensors`` (default: the description's)."""
    conv = load_conveyor(cfg.path(feed.conveyor))
    own = {"left": list(conv.spec.sensors.left), "right": list(conv.spec.sensors.right)}
    sensors = parse_layout(feed.sensors, conv.n) if feed.sensors else {
        s: p for s, p in own.items() if p}
    if not sensors:
        raise ConfigError(f"monitor: conveyor {feed.id!r}: sensors: none given, and its "
                          "description has no [sensors]")
    cal = cfg.path(feed.calibration) if feed.calibration else None
    return prepare_detector(conv, sensors, 1.0 / feed.rate_hz, calibration=cal,
                            echo=lambda line: log.info("%s: %s", feed.id, line),
                            progress=progress)


def replay_frames(path: str | Recording, sensors: dict[str, list[int]],
                  channels: tuple[str, ...], *, frame_s: float = 0.02,
                  start_unix: float | None = None):
    """A recording (or its path) as frames of ``frame_s`` s: yields :class:`Frame` with Unix
    times from ``start_unix`` (default: the recording's own absolute start, else now)."""
    rec = path if isinstance(path, Recording) else read_recording(path)
    t0 = start_unix
    if t0 is None:
        t0 = rec.start_epoch_s if rec.metadata.get("start_time") else time.time()
    k = max(1, round(frame_s * rec.rate_hz))
    for seq, (t, tens, drive, sp) in enumerate(recording_chunks(rec, sensors, k)):
        cols = [tens[s][:, i] for s in ("left", "right") if s in tens
                for i in range(tens[s].shape[1])]
        cols += [drive[c] for c in channels if c in drive]
        if "speed_setpoint" in channels:
            cols.append(sp if sp is not None else np.full(t.size, np.nan))
        yield Frame(seq, float(t0 + t[0] - rec.time[0]), 1.0 / rec.rate_hz, channels,
                    np.column_stack(cols))


@dataclass
class _Stats:
    """Process-wide counts for the heartbeat and the metrics."""

    started: float = field(default_factory=time.time)
    busy_s: float = 0.0
    samples: int = 0
    alarms: int = 0
    published: int = 0
    acked: int = 0


class Monitor:
    """The monitor process (see the module docstring).

    Parameters
    ----------
    cfg : the configuration.
    store : an alarm store (:mod:`chainwatch.monitor.store`).
    detectors : conveyor id -> calibrated detector (default: :func:`build_detector`).
    replay_paused : the replay sources wait for :meth:`resume_replays` (a demonstration or a
        test starts them when its viewer is ready).
    """

    def __init__(self, cfg: MonitorConfig, store: Any, detectors: dict[str, Any] | None = None,
                 *, replay_paused: bool = False) -> None:
        self.cfg = cfg
        self.store = store
        self.prefix = cfg.mqtt.topic_prefix
        # bounded: a monitor behind its data holds the network thread back (and so the broker,
        # which keeps the rest), instead of growing without end
        self.inbox: queue.Queue = queue.Queue(maxsize=INBOX_MAX)
        self.stats = _Stats()
        self.stop_event = threading.Event()
        self.link = None
        self._inflight: dict[int, list[int]] = {}  # mqtt mid -> outbox row ids
        self._lock = threading.Lock()
        self._early: set[int] = set()  # acknowledged before their id was noted
        self.runners: dict[str, ConveyorRunner] = {}
        self.detectors = {f.id: (detectors or {}).get(f.id) or build_detector(cfg, f)
                          for f in cfg.conveyor}
        for feed in cfg.conveyor:
            self.runners[feed.id] = self._runner(feed)
        group = cfg.mqtt.shared_group
        self.fleet = None if group is None else Membership(cfg.monitor.name, group,
                                                           cfg.monitor.member_timeout_s)
        #: the MQTT conveyors this process watches (all of them outside a fleet)
        self.owned: set[str] = set() if self.fleet else {
            f.id for f in cfg.conveyor if f.source == "mqtt"}
        self.metrics = None
        self.broker = None
        self.dashboard = None
        self._replay_go = {f.id: threading.Event() for f in cfg.conveyor}
        if not replay_paused:
            for ev in self._replay_go.values():
                ev.set()
        #: Unix time each replay source started publishing
        self.replay_started: dict[str, float] = {}
        self.opcua: dict[str, Any] = {}  # conveyor id -> its OPC UA source

    def _runner(self, feed: ConveyorFeed) -> ConveyorRunner:
        """A fresh runner of ``feed``, knowing the alarms the store holds of it."""
        known = [a.as_json() for a in self.store.alarms(conveyor=feed.id)]
        return ConveyorRunner(
            feed.id, self.detectors[feed.id], decimate_hz=self.cfg.monitor.decimate_hz,
            reorder_frames=self.cfg.monitor.reorder_frames, known=known,
            with_setpoint=feed.with_setpoint,
            on_alarm=lambda a, k, m, cid=feed.id: self._alarm(cid, a, k, m),
            on_state=lambda rec, cid=feed.id: self._state(cid, rec),
            on_tension=lambda rec, cid=feed.id: self._out(cid, "tension", rec, qos=0))

    def _show(self, conveyor_id: str, kind: str, record: dict[str, Any]) -> None:
        if self.dashboard is not None:
            self.dashboard.publish(conveyor_id, kind, record)

    # ------------------------------------------------------------------ topics
    def topic(self, conveyor_id: str, kind: str) -> str:
        return f"{self.prefix}/{conveyor_id}/{kind}"

    def frame_topic(self, conveyor_id: str) -> str:
        """The subscription of a conveyor's frames (the group's shared one in a fleet)."""
        t = self.topic(conveyor_id, "frames")
        group = self.cfg.mqtt.shared_group
        return f"$share/{group}/{t}" if group else t

    def beat_topic(self, name: str | None = None) -> str:
        return f"{self.prefix}/monitor/{name or self.cfg.monitor.name}/heartbeat"

    def frame_topics(self) -> list[str]:
        """The subscriptions at start: every conveyor's frames, or in a fleet the members'
        heartbeats (the conveyors are claimed once the members are known)."""
        if self.fleet is not None:
            return [self.beat_topic("+")]
        return [self.frame_topic(cid) for cid in sorted(self.owned)]

    def _rebalance(self, now: float) -> None:
        """In a fleet: take the conveyors that are now this process', let go of the others."""
        if self.fleet is None or self.link is None:
            return
        if now - self.stats.started < 2.0 * self.cfg.monitor.heartbeat_s:
            return  # the others' heartbeats first
        mqtt_ids = [f.id for f in self.cfg.conveyor if f.source == "mqtt"]
        mine = self.fleet.mine(mqtt_ids, now)
        for cid in sorted(mine - self.owned):
            log.info("fleet: %s takes %s (members %s)", self.cfg.monitor.name, cid,
                     self.fleet.members(now))
            self.runners[cid] = self._runner(self.cfg.feed(cid))
            self.link.subscribe(self.frame_topic(cid))
            self._layout(cid)
        for cid in sorted(self.owned - mine):
            log.info("fleet: %s hands %s over", self.cfg.monitor.name, cid)
            self.link.unsubscribe(self.frame_topic(cid))
            self.runners[cid].segment = None
        self.owned = mine

    # ------------------------------------------------------------------ outputs
    def _out(self, conveyor_id: str, kind: str, record: dict[str, Any], *, qos: int = 0,
             retain: bool = False) -> None:
        if kind == "tension":
            self._show(conveyor_id, kind, record)
        if self.link is not None:
            self.link.publish(self.topic(conveyor_id, kind), strict_json(record).encode(),
                              qos=qos, retain=retain)

    def _alarm(self, conveyor_id: str, alarm: Any, onset_sample: int,
               metres: float | None) -> str:
        ins = self.store.add(conveyor_id, alarm, onset_sample=onset_sample,
                             tail_distance_m=metres, by=self.cfg.monitor.name)
        if ins.new:
            self.stats.alarms += 1
            self._show(conveyor_id, "alarm", {"id": ins.alarm_id, **alarm.as_json()})
            log.warning("%s: %s (%s)", conveyor_id, alarm.line(), ins.alarm_id)
        self._flush_outbox()
        return ins.alarm_id

    def _unlatch_cleared(self) -> None:
        """Conveyors latched by an alarm since cleared (`chainwatch alarms clear`) watch again."""
        for r in self.runners.values():
            if r.latched is None:
                continue
            try:
                state = self.store.get(r.latched).state
            except ChainwatchError:
                continue
            if state == "cleared":
                r.unlatch()

    def _state(self, conveyor_id: str, record: dict[str, Any]) -> None:
        self._show(conveyor_id, "state", record)
        self._out(conveyor_id, "state", {**record, "counts": dict(
            self.runners[conveyor_id].counts) if conveyor_id in self.runners else {}},
            qos=1, retain=True)

    def _layout(self, conveyor_id: str) -> None:
        self._out(conveyor_id, "layout", self.runners[conveyor_id].layout(), qos=1,
                  retain=True)

    def watches(self, conveyor_id: str) -> bool:
        """Whether this process watches the conveyor (a replay or OPC UA source always; an
        MQTT one when it is this member's in a fleet)."""
        feed = next((f for f in self.cfg.conveyor if f.id == conveyor_id), None)
        return feed is not None and (feed.source != "mqtt" or conveyor_id in self.owned)

    def _on_acked(self, mid: int) -> None:
        """The broker acknowledged message ``mid`` (paho's thread): its outbox row is sent.
        :meth:`_flush_outbox` publishes without holding the lock taken here (paho's thread
        holds its own while calling this), so an acknowledgement may come before the
        message's id is noted; it is kept for then."""
        with self._lock:
            ids = self._inflight.pop(mid, None)
            if ids is None:
                self._early.add(mid)
                return
        self._sent(ids)

    def _sent(self, ids: list[int]) -> None:
        self.store.mark_sent(ids)
        self.stats.acked += len(ids)

    def _flush_outbox(self) -> None:
        """Publish the outbox rows not yet in flight (QoS 1); each is marked sent when the
        broker acknowledges it (:meth:`_on_acked`)."""
        if self.link is None or not self.link.connected.is_set():
            return
        with self._lock:
            flying = {i for ids in self._inflight.values() for i in ids}
        for row in self.store.pending(limit=500):
            if row.outbox_id in flying or not self.watches(row.conveyor):
                continue  # in a fleet on one store, each member sends its own
            mid = self.link.publish(self.topic(row.conveyor, "alarms"),
                                    strict_json(row.payload).encode(), qos=1)
            if mid is None:
                break
            self.stats.published += 1
            with self._lock:
                acked = mid in self._early
                self._early.discard(mid)
                if not acked:
                    self._inflight[mid] = [row.outbox_id]
            if acked:
                self._sent([row.outbox_id])

    # ------------------------------------------------------------------ inputs
    def _on_message(self, topic: str, payload: bytes, arrival: float,
                    token: tuple[int, int]) -> None:
        self.inbox.put((topic, payload, arrival, token))

    def _conveyor_of(self, topic: str) -> str | None:
        parts = topic.split("/")
        if len(parts) >= 3 and parts[-1] == "frames":
            return parts[-2]
        return None

    def _replay_thread(self, feed: ConveyorFeed) -> threading.Thread:
        runner = self.runners[feed.id]

        def go() -> None:
            while not self._replay_go[feed.id].wait(0.1):
                if self.stop_event.is_set():
                    return
            t_start = time.time()
            self.replay_started[feed.id] = t_start
            first = None
            for f in replay_frames(self.cfg.path(feed.recording or ""), runner.det.sensors,
                                   runner.channels, start_unix=t_start):
                if self.stop_event.is_set():
                    return
                first = f.t0 if first is None else first
                wait = t_start + (f.t_end - first) / feed.speed - time.time()
                if wait > 0:
                    self.stop_event.wait(wait)
                self.inbox.put((feed.id, f, time.time(), None))

        th = threading.Thread(target=go, name=f"replay-{feed.id}", daemon=True)
        th.start()
        return th

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        """Connect, publish the layouts, start the replay sources."""
        cfg = self.cfg
        try:  # the [live] extra
            from chainwatch.monitor.broker import EmbeddedBroker
            from chainwatch.monitor.dashboard import Dashboard
            from chainwatch.monitor.metrics import MonitorMetrics
            from chainwatch.monitor.mqtt import MqttLink
        except ImportError as exc:
            raise ConfigError(f"the live monitor needs {exc.name}, not installed: pip install "
                              "'chainwatch[live]'") from None
        if cfg.monitor.http:
            host, _, port = cfg.monitor.http.rpartition(":")
            self.dashboard = Dashboard(self, host, int(port)).start()
            log.info("dashboard on http://%s/", cfg.monitor.http)
        if cfg.monitor.metrics_port:
            self.metrics = MonitorMetrics(self, cfg.monitor.metrics_host, cfg.monitor.metrics_port)
        mq = cfg.mqtt
        if mq.url == EMBEDDED:
            self.broker = EmbeddedBroker("127.0.0.1", mq.embedded_port).start()
            mq = mq.model_copy(update={"url": self.broker.url, "protocol": "3.1.1",
                                       "shared_group": None})
        will = (self.beat_topic(), self._offline())
        self.link = MqttLink(mq, f"chainwatch-{cfg.monitor.name}", self.frame_topics(),
                             self._on_message, on_acked=self._on_acked, will=will)
        self.link.start()
        for feed in cfg.conveyor:
            if feed.source == "replay":
                self._replay_thread(feed)
            elif feed.source == "opcua":
                self._opcua_source(feed)

    def _opcua_source(self, feed: ConveyorFeed) -> None:
        """Start the OPC UA client of ``feed`` (:mod:`chainwatch.monitor.opcua`): its frames
        queued as a replay's are."""
        try:  # the [live] extra
            from chainwatch.monitor.opcua import OpcuaSource
        except ImportError as exc:
            raise ConfigError(f"conveyor {feed.id!r}: source 'opcua' needs {exc.name}, not "
                              "installed: pip install 'chainwatch[live]'") from None
        self.opcua[feed.id] = OpcuaSource(
            feed.opcua_url or "", feed.id, self.runners[feed.id].channels,
            lambda f, cid=feed.id: self.inbox.put((cid, f, time.time(), None)),
            stop_event=self.stop_event).start()

    def run(self, *, until: float | None = None) -> None:
        """Process what arrives until :meth:`stop` (or Unix time ``until``)."""
        cfg = self.cfg.monitor
        next_beat = 0.0
        laid_out = False
        while not self.stop_event.is_set():
            now = time.time()
            if until is not None and now >= until:
                break
            try:
                item = self.inbox.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                self._process_batch(self._drain(item))
            now = time.time()
            if self.link is not None and self.link.connected.is_set() and not laid_out:
                for cid in self.runners:
                    self._layout(cid)
                    self._state(cid, self.runners[cid].state)
                laid_out = True
            if now >= next_beat:
                next_beat = now + cfg.heartbeat_s
                for r in self.runners.values():
                    r.tick(now, cfg.stale_s)
                self._unlatch_cleared()
                self._heartbeat(now)
                self._rebalance(now)
                self._flush_outbox()
            elif item is None:
                self._flush_outbox()

    def _drain(self, first: tuple) -> list[tuple]:
        """``first`` and what else waits in the inbox now (at most :data:`BATCH_MAX`)."""
        items = [first]
        while len(items) < BATCH_MAX:
            try:
                items.append(self.inbox.get_nowait())
            except queue.Empty:
                break
        return items

    def _process_batch(self, items: list[tuple]) -> None:
        """Process waiting items: each conveyor's MQTT frames that waited together are taken
        as one push (in their order), everything else one by one."""
        groups: dict[str, list[tuple]] = {}
        for item in items:
            key, payload = item[0], item[1]
            cid = self._conveyor_of(key) if isinstance(payload, bytes | bytearray) else None
            if cid is not None and cid in self.runners:
                groups.setdefault(cid, []).append(item)
            else:
                self._process(*item)
        for cid, group in groups.items():
            t = time.perf_counter()
            runner = self.runners[cid]
            before = runner.counts["samples"]
            try:
                runner.take_many([it[1] for it in group], group[-1][2])
            finally:
                if self.link is not None:
                    for it in group:
                        if it[3] is not None:
                            self.link.ack(it[3])
            self.stats.samples += runner.counts["samples"] - before
            self.stats.busy_s += time.perf_counter() - t

    def _process(self, key: str, payload: Any, arrival: float,
                 token: tuple[int, int] | None) -> None:
        t = time.perf_counter()
        try:
            self._take(key, payload, arrival)
        finally:
            if token is not None and self.link is not None:
                self.link.ack(token)
        self.stats.busy_s += time.perf_counter() - t

    def _take(self, key: str, payload: Any, arrival: float) -> None:
        if isinstance(payload, Frame):
            runner = self.runners[key]
            runner.take_frame(payload, arrival)
            n = payload.k
        elif key.endswith("/heartbeat"):
            if self.fleet is not None:
                try:
                    self.fleet.heard(json.loads(payload), arrival)
                except ValueError:
                    log.warning("heartbeat on %s is not JSON; ignored", key)
            return
        else:  # the frames of this process' conveyors go by _process_batch
            log.warning("message on %s: no such conveyor here; ignored", key)
            return
        self.stats.samples += n

    def _heartbeat(self, now: float) -> None:
        convs = {}
        for cid, r in self.runners.items():
            lag = None if r.last_sample_unix is None else now - r.last_sample_unix
            convs[cid] = {"state": r.state["state"], "lag_s": lag, "counts": dict(r.counts)}
            self._show(cid, "health", {"lag_s": lag, "counts": dict(r.counts),
                                       "errors": r.errors[-3:],
                                       "source": self.cfg.feed(cid).source})
        rec = {"monitor": self.cfg.monitor.name, "group": self.cfg.mqtt.shared_group,
               "state": "online", "time_unix": now, "owned": sorted(self.owned),
               "uptime_s": now - self.stats.started, "samples": self.stats.samples,
               "busy_s": self.stats.busy_s, "alarms": self.stats.alarms,
               "outbox_published": self.stats.published, "outbox_acked": self.stats.acked,
               "queue": self.inbox.qsize(), "conveyors": convs}
        if self.link is not None:
            self.link.publish(self.beat_topic(), json.dumps(rec).encode(), qos=0)

    def _offline(self) -> bytes:
        return strict_json({"monitor": self.cfg.monitor.name,
                            "group": self.cfg.mqtt.shared_group, "state": "offline"}).encode()

    def resume_replays(self, conveyor_ids: list[str] | None = None) -> None:
        """Start the replay sources held by ``replay_paused`` (those of ``conveyor_ids``, or
        all)."""
        for cid, ev in self._replay_go.items():
            if conveyor_ids is None or cid in conveyor_ids:
                ev.set()

    def stop(self) -> None:
        self.stop_event.set()

    def close(self) -> None:
        """Stop the sources and the connection (the conveyors' streams are not closed: live
        data has no end)."""
        self.stop_event.set()
        for src in self.opcua.values():
            src.stop()
        if self.link is not None:
            self._flush_outbox()
            # the others of a fleet take this one's conveyors at once
            self.link.publish(self.beat_topic(), self._offline(), qos=1)
            time.sleep(0.1)
            self.link.stop()
        if self.metrics is not None:
            self.metrics.close()
        if self.broker is not None:
            self.broker.stop()
        if self.dashboard is not None:
            self.dashboard.close()
