"""Prometheus metrics of a monitor process, on ``http://host:port/metrics`` (prometheus-client,
of the ``[live]`` extra).

Per conveyor (label ``conveyor``): frames taken, samples, frames refused by reason
(``chainwatch_frames_dropped_total{reason=duplicate|late|malformed|gap}``), alarms raised by
type, the lag of the newest sample behind the clock (s) and the state; for the process: seconds
spent processing, its cost per sample (s) and the outbox rows published and acknowledged.
Values are read from the monitor when scraped (a custom collector), so nothing is counted twice.
"""

from __future__ import annotations

import time
from typing import Any

from prometheus_client import CollectorRegistry, start_http_server
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

__all__ = ["MonitorMetrics"]

_DROPS = ("duplicate", "late", "malformed", "gap_frames")
_STATES = ("waiting", "arming", "running", "alarm", "stale")


class _Collector:
    def __init__(self, monitor: Any) -> None:
        self.monitor = monitor

    def collect(self):
        mon = self.monitor
        frames = CounterMetricFamily("chainwatch_frames", "frames taken in order",
                                     labels=["conveyor"])
        samples = CounterMetricFamily("chainwatch_samples", "samples pushed to the detector",
                                      labels=["conveyor"])
        dropped = CounterMetricFamily("chainwatch_frames_dropped", "frames not used, by reason",
                                      labels=["conveyor", "reason"])
        lag = GaugeMetricFamily("chainwatch_lag_seconds", "newest sample behind the clock (s)",
                                labels=["conveyor"])
        state = GaugeMetricFamily("chainwatch_state", "1 for the conveyor's state",
                                  labels=["conveyor", "state"])
        alarms = CounterMetricFamily("chainwatch_alarms", "alarms raised, by type",
                                     labels=["conveyor", "type"])
        now = time.time()
        for cid, r in mon.runners.items():
            c = r.counts
            frames.add_metric([cid], c["frames"])
            samples.add_metric([cid], c["samples"])
            for reason in _DROPS:
                dropped.add_metric([cid, reason.removesuffix("_frames")], c[reason])
            if r.last_sample_unix is not None:
                lag.add_metric([cid], now - r.last_sample_unix)
            for s in _STATES:
                state.add_metric([cid, s], 1.0 if r.state["state"] == s else 0.0)
            kinds: dict[str, int] = {}
            for a in r.known:
                kinds[a.get("type", "?")] = kinds.get(a.get("type", "?"), 0) + 1
            for kind, n in kinds.items():
                alarms.add_metric([cid, kind], n)
        yield from (frames, samples, dropped, lag, state, alarms)
        st = mon.stats
        yield CounterMetricFamily("chainwatch_busy_seconds", "time spent processing frames (s)",
                                  value=st.busy_s)
        yield GaugeMetricFamily("chainwatch_cost_per_sample_seconds",
                                "processing time per conveyor-sample (s)",
                                value=st.busy_s / st.samples if st.samples else 0.0)
        yield CounterMetricFamily("chainwatch_outbox_published", "outbox rows published",
                                  value=st.published)
        yield CounterMetricFamily("chainwatch_outbox_acked", "outbox rows acknowledged",
                                  value=st.acked)
        yield GaugeMetricFamily("chainwatch_inbox", "messages waiting to be processed",
                                value=mon.inbox.qsize())


class MonitorMetrics:
    """The metrics endpoint of ``monitor`` on ``host:port`` (port 0: a free one, see
    :attr:`port`)."""

    def __init__(self, monitor: Any, host: str, port: int) -> None:
        self.registry = CollectorRegistry()
        self.registry.register(_Collector(monitor))
        self.server, self.thread = start_http_server(port, addr=host, registry=self.registry)
        self.port = int(self.server.server_port)

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
