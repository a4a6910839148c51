"""Frames over OPC UA: the node layout a PLC serves a conveyor's frames in, and the monitor's
client of it.

Node layout (namespace URI :data:`NAMESPACE`, its index ``ns`` read from the server's
namespace array; string NodeIds, browse names in the same namespace)::

    Objects/
      Chainwatch/                   object       ns=<ns>;s=Chainwatch
        <conveyor id>/              object       ns=<ns>;s=Chainwatch/<id>
          Channels                  String[C]    ns=<ns>;s=Chainwatch/<id>/Channels
          Dt                        Double       ns=<ns>;s=Chainwatch/<id>/Dt
          T0                        Double       ns=<ns>;s=Chainwatch/<id>/T0
          Values                    Double[k*C]  ns=<ns>;s=Chainwatch/<id>/Values
          Seq                       UInt64       ns=<ns>;s=Chainwatch/<id>/Seq

``Channels`` (the frame's channel names, as :mod:`chainwatch.monitor.frames` names them) and
``Dt`` (the sample interval, s) are the layout: set when the server starts, constant while it
runs.  Each frame is written in one burst: ``T0`` (Unix time of its first sample, s),
``Values`` (its k x C values row by row: sample 0's C values, then sample 1's, ...; NaN where
missing), then ``Seq`` (its sequence number, consecutive frames differ by 1), last, the three
with one SourceTimestamp, the frame's first sample time.  The server runs nothing between the
writes of a burst, so a client reading ``T0``, ``Values`` and ``Seq`` together on a change of
``Seq`` sees one whole frame.  Before the first frame the three have the status
BadWaitingForInitialData.

The monitor's client (:class:`OpcuaSource`) does not read on a change: it subscribes to
``T0``, ``Values`` and ``Seq`` (trigger StatusValueTimestamp, so every write notifies; a queue
of :data:`QUEUE` notifications each; publishing interval the frame's duration) and pairs the
three notifications of a frame by their SourceTimestamp, so every frame reaches the monitor
even when several come in one publish.  A frame that never comes (the server restarted, a
queue overflowed) is a jump of ``Seq``: the conveyor's
:class:`~chainwatch.monitor.intake.FrameIntake` counts the gap.  The client runs asyncua's
event loop on its own thread; when the server goes away it connects again, waiting
:data:`BACKOFF_S` (doubling) between attempts.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from collections import Counter
from collections.abc import Callable

import numpy as np
from asyncua import Client, ua
from asyncua.common.subscription import DataChangeEvent, StatusChangeEvent

from chainwatch.errors import ConfigError
from chainwatch.monitor.config import opcua_host_port
from chainwatch.monitor.frames import Frame

__all__ = ["BACKOFF_S", "FRAME_VARIABLES", "NAMESPACE", "QUEUE", "FrameAssembler", "OpcuaSource",
           "node_id", "quiet_asyncua"]

log = logging.getLogger("chainwatch.monitor")

#: Namespace URI of the chainwatch nodes.
NAMESPACE = "urn:chainwatch:frames"
#: The variables written each frame, in the order they are written (``Seq`` last).
FRAME_VARIABLES = ("T0", "Values", "Seq")
#: Notifications the server queues per variable between two publishes.
QUEUE = 1000
#: Wait before connecting again (s): first, and the most after doubling.
BACKOFF_S = (0.2, 5.0)
#: Session timeout asked of the server (ms; asyncua's server grants at most 10 min).
SESSION_MS = 600_000
#: Frames half assembled kept while waiting for their other variables.
PENDING = 64


def quiet_asyncua() -> None:
    """asyncua's own log to errors only, its client's publish loop not at all (a lost
    connection is reported here, once, not with asyncua's traceback each second)."""
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    logging.getLogger("asyncua.client.ua_session").setLevel(logging.CRITICAL)


def node_id(ns: int, conveyor_id: str, name: str | None = None) -> ua.NodeId:
    """NodeId of conveyor ``conveyor_id``'s object (``name`` None) or of its variable
    ``name``, in namespace index ``ns``."""
    path = f"Chainwatch/{conveyor_id}" + (f"/{name}" if name else "")
    return ua.NodeId(path, ns)


class FrameAssembler:
    """The notifications of ``T0``, ``Values`` and ``Seq`` paired into frames by their
    SourceTimestamp.

    Parameters
    ----------
    served : the server's ``Channels``.
    wanted : the conveyor's channels (each in ``served``; the frames carry these, in this
        order).
    dt : the server's ``Dt`` (s).

    Attributes
    ----------
    counts : Counter of ``incomplete`` (parts given up: a newer frame came whole first) and
        ``malformed`` (no SourceTimestamp, values not k x C, a non-finite ``T0``).
    """

    def __init__(self, served: tuple[str, ...], wanted: tuple[str, ...], dt: float) -> None:
        lack = [c for c in wanted if c not in served]
        if lack:
            raise ConfigError(f"the server's Channels lack {lack[:3]} (of {len(lack)} the "
                              f"conveyor needs)")
        self.width = len(served)
        self.cols = np.array([served.index(c) for c in wanted])
        self.wanted = tuple(wanted)
        self.dt = float(dt)
        self.parts: dict[object, dict[str, object]] = {}
        self.counts: Counter[str] = Counter()

    def take(self, name: str, value: object, stamp: object) -> Frame | None:
        """Take one notification of variable ``name``; return the frame it completes."""
        if stamp is None:  # not a frame of this layout: its writes carry one SourceTimestamp
            self.counts["malformed"] += 1
            return None
        got = self.parts.setdefault(stamp, {})
        got[name] = value
        if len(got) < len(FRAME_VARIABLES):
            if len(self.parts) > PENDING:
                self.parts.pop(next(iter(self.parts)))
                self.counts["incomplete"] += 1
            return None
        del self.parts[stamp]
        for old in [s for s in self.parts if s < stamp]:  # type: ignore[operator]
            del self.parts[old]
            self.counts["incomplete"] += 1
        return self._frame(got)

    def _frame(self, got: dict[str, object]) -> Frame | None:
        vals = np.asarray(got["Values"] or [], dtype=np.float64)
        t0 = got["T0"]
        if (vals.size == 0 or vals.size % self.width or not isinstance(t0, float)
                or not math.isfinite(t0)):
            self.counts["malformed"] += 1
            return None
        rows = vals.reshape(-1, self.width)[:, self.cols]
        return Frame(int(got["Seq"]), t0, self.dt, self.wanted, rows)  # type: ignore[arg-type]


class _Lost(Exception):
    """The connection went away (the server stopped, the network)."""


class OpcuaSource:
    """Frames of one conveyor from an OPC UA server (see the module docstring), handed to
    ``put`` from the client's own thread.

    Parameters
    ----------
    url : the server, ``opc.tcp://HOST[:PORT][/path]``.
    conveyor_id : the conveyor's object under ``Chainwatch``.
    channels : the conveyor's frame channels (:func:`~chainwatch.monitor.runner.frame_channels`).
    put : called with each frame as it arrives.
    stop_event : set to stop the client (default: its own, see :meth:`stop`).
    timeout : seconds a request to the server may take.
    backoff_s : wait before connecting again (s): first, and the most after doubling.

    Attributes
    ----------
    counts : Counter of ``connects``, ``disconnects``, ``failed`` (attempts that did not
        connect), ``frames`` (handed to ``put``), and the :class:`FrameAssembler`'s
        ``incomplete`` and ``malformed`` of the connections ended.
    """

    def __init__(self, url: str, conveyor_id: str, channels: tuple[str, ...],
                 put: Callable[[Frame], None], *, stop_event: threading.Event | None = None,
                 timeout: float = 4.0, backoff_s: tuple[float, float] = BACKOFF_S) -> None:
        opcua_host_port(url, f"conveyor {conveyor_id!r}: opcua_url")
        self.url, self.id, self.channels = url, conveyor_id, tuple(channels)
        self.put = put
        self.stop_event = stop_event or threading.Event()
        self.timeout = float(timeout)
        self.backoff_s = backoff_s
        self.counts: Counter[str] = Counter()
        self.connected = threading.Event()
        self.assembler: FrameAssembler | None = None
        self.thread: threading.Thread | None = None

    def start(self) -> OpcuaSource:
        """Start the client's thread (it connects, and connects again, until stopped)."""
        quiet_asyncua()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._main()),
                                       name=f"opcua-{self.id}", daemon=True)
        self.thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(timeout)

    async def _main(self) -> None:
        wait = self.backoff_s[0]
        while not self.stop_event.is_set():
            try:
                await self._session()  # returns when stopped
            except (TimeoutError, _Lost, OSError, ua.UaError) as exc:
                self._lost(exc)
            except ConfigError as exc:  # a layout the conveyor cannot take
                log.error("%s: %s %s; trying again", self.id, self.url, exc)
            was = self.connected.is_set()
            self.connected.clear()
            if self.stop_event.is_set():
                break
            if was:
                self.counts["disconnects"] += 1
                wait = self.backoff_s[0]
            else:
                self.counts["failed"] += 1
            await asyncio.get_running_loop().run_in_executor(None, self.stop_event.wait, wait)
            wait = min(2 * wait, self.backoff_s[1])

    def _lost(self, exc: BaseException) -> None:
        if self.connected.is_set():
            log.warning("%s: OPC UA server %s lost (%s); connecting again", self.id, self.url,
                        " ".join(str(exc).split()) or type(exc).__name__)
        elif self.counts["failed"] == 0:
            log.warning("%s: no OPC UA server at %s (%s); trying again", self.id, self.url,
                        " ".join(str(exc).split()) or type(exc).__name__)

    async def _session(self) -> None:
        """One connection: read the layout, subscribe, hand frames on until it is lost."""
        client = Client(self.url, timeout=self.timeout, watchdog_intervall=1.0)
        client.session_timeout = SESSION_MS
        lost = asyncio.Event()

        async def on_lost(exc: Exception) -> None:
            lost.set()

        client.connection_lost_callback = on_lost
        try:
            await asyncio.wait_for(client.connect(), self.timeout)
            self.assembler, period_s, nodes = await self._layout(client)
            sub = await client.create_subscription(
                max(5.0, min(1000.0, 1000.0 * period_s)), None,
                queue_maxsize=len(FRAME_VARIABLES) * QUEUE * 4)
            handles = {}
            reqs = []
            for i, name in enumerate(FRAME_VARIABLES):
                handles[nodes[name].nodeid] = name
                reqs.append(_request(nodes[name].nodeid, 1 + i))
            for r in await sub.create_monitored_items(reqs):
                if isinstance(r, ua.StatusCode):
                    raise _Lost(f"subscription refused: {r}")
            self.connected.set()
            self.counts["connects"] += 1
            log.info("%s: OPC UA %s subscribed", self.id, self.url)
            while not self.stop_event.is_set():
                if lost.is_set():
                    raise _Lost("connection lost")
                ev = await sub.next_event(timeout=0.2)
                if isinstance(ev, StatusChangeEvent):
                    if not ev.notification.Status.is_good():
                        raise _Lost(f"subscription status {ev.notification.Status}")
                elif isinstance(ev, DataChangeEvent):
                    self._take(handles, ev)
        finally:
            if self.assembler is not None:
                self.counts.update(self.assembler.counts)
                self.assembler = None
            try:
                await asyncio.wait_for(client.disconnect(), 2.0)
            except Exception:  # the connection is being dropped anyway
                pass

    def _take(self, handles: dict, ev: DataChangeEvent) -> None:
        dv = ev.data.monitored_item.Value
        if dv is None or (dv.StatusCode is not None and not dv.StatusCode.is_good()):
            return  # no frame yet (BadWaitingForInitialData)
        name = handles.get(ev.node.nodeid)
        if name is None:
            return
        asm = self.assembler
        bad = asm.counts["malformed"]
        frame = asm.take(name, ev.value, dv.SourceTimestamp)
        if asm.counts["malformed"] > bad == 0:
            log.warning("%s: %s: a notification of %s that makes no frame (no SourceTimestamp, "
                        "Values not k x %d, T0 not finite); such are counted, not logged again",
                        self.id, self.url, name, asm.width)
        if frame is not None:
            self.counts["frames"] += 1
            self.put(frame)

    async def _layout(self, client: Client) -> tuple[FrameAssembler, float, dict]:
        """The conveyor's nodes, its frame assembler and the duration of a frame (s)."""
        try:
            ns = await client.get_namespace_index(NAMESPACE)
        except ValueError:
            raise ConfigError(f"has no namespace {NAMESPACE!r}") from None
        nodes = {n: client.get_node(node_id(ns, self.id, n))
                 for n in ("Channels", "Dt", *FRAME_VARIABLES)}
        try:
            served = tuple(await nodes["Channels"].read_value() or ())
            dt = await nodes["Dt"].read_value()
        except ua.uaerrors.BadNodeIdUnknown:
            raise ConfigError(f"serves no conveyor {self.id!r}") from None
        if not isinstance(dt, float) or not dt > 0:
            raise ConfigError(f"Dt is {dt!r}, not a sample interval > 0 s")
        try:
            k = len(await nodes["Values"].read_value() or ()) // max(1, len(served))
        except ua.UaStatusCodeError:  # no frame yet
            k = 1
        return FrameAssembler(served, self.channels, dt), max(1, k) * dt, nodes


def _request(nodeid: ua.NodeId, handle: int) -> ua.MonitoredItemCreateRequest:
    """A data-change monitored item on ``nodeid``'s value: every write notifies (trigger
    StatusValueTimestamp), :data:`QUEUE` notifications kept, the oldest dropped."""
    params = ua.MonitoringParameters()
    params.ClientHandle = handle
    params.SamplingInterval = 0.0
    params.QueueSize = QUEUE
    params.DiscardOldest = True
    params.Filter = ua.DataChangeFilter(Trigger=ua.DataChangeTrigger.StatusValueTimestamp)
    req = ua.MonitoredItemCreateRequest()
    req.ItemToMonitor = ua.ReadValueId(NodeId=nodeid, AttributeId=ua.AttributeIds.Value)
    req.MonitoringMode = ua.MonitoringMode.Reporting
    req.RequestedParameters = params
    return req
