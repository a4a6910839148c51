"""``chainwatch replay REC --opcua URL``: a recording served from an OPC UA server as a PLC
would serve it.

:class:`FrameServer` is an asyncua server on its own thread and event loop holding one object
a conveyor in the node layout of :mod:`chainwatch.monitor.opcua`; :meth:`FrameServer.publish`
writes a frame's ``T0``, ``Values`` and ``Seq`` in one burst.  :func:`replay_to_opcua` cuts a
recording into frames (:func:`~chainwatch.monitor.service.replay_frames`) and publishes each
when its last sample is due, at real time or ``speed`` times faster
(:func:`~chainwatch.monitor.replay.publish_frames`).  No security (an open endpoint, as for a
test bench): for a plant, the PLC's own server.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime

from asyncua import Server, ua

from chainwatch.errors import ConfigError
from chainwatch.monitor.config import opcua_host_port
from chainwatch.monitor.frames import Frame
from chainwatch.monitor.opcua import FRAME_VARIABLES, NAMESPACE, node_id, quiet_asyncua
from chainwatch.monitor.replay import publish_frames
from chainwatch.monitor.service import replay_frames
from chainwatch.recording import Recording, read_recording

__all__ = ["FrameServer", "replay_to_opcua"]

_WAITING = ua.StatusCode(ua.StatusCodes.BadWaitingForInitialData)
_TYPES = {"T0": ua.VariantType.Double, "Values": ua.VariantType.Double,
          "Seq": ua.VariantType.UInt64}


class FrameServer:
    """An OPC UA server serving conveyors' frames (see the module docstring).

    Parameters
    ----------
    url : the endpoint, ``opc.tcp://HOST:PORT[/path]``.
    conveyors : conveyor id -> (channels, dt): each conveyor's ``Channels`` and ``Dt`` (s).

    :meth:`start` returns once the server listens (the address space takes some seconds to
    build); :meth:`restart` stops listening (its clients lose their connection) and listens
    again, the nodes and their values kept.
    """

    def __init__(self, url: str, conveyors: dict[str, tuple[tuple[str, ...], float]]) -> None:
        self.host, self.port = opcua_host_port(url, "--opcua")
        self.url = url
        self.conveyors = {cid: (tuple(ch), float(dt)) for cid, (ch, dt) in conveyors.items()}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Server | None = None
        self._nodes: dict[tuple[str, str], ua.NodeId] = {}

    def start(self, timeout: float = 30.0) -> FrameServer:
        quiet_asyncua()
        ready = threading.Event()
        error: list[BaseException] = []

        def main() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self._open())
            except BaseException as exc:  # reported to start()'s caller
                error.append(exc)
                ready.set()
                loop.close()
                return
            self._loop = loop
            ready.set()
            loop.run_forever()
            loop.run_until_complete(self._server.stop())
            rest = asyncio.all_tasks(loop)
            for task in rest:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*rest, return_exceptions=True))
            loop.close()

        self._thread = threading.Thread(target=main, name="opcua-server", daemon=True)
        self._thread.start()
        if not ready.wait(timeout) or error:
            raise ConfigError(f"--opcua: cannot serve on {self.url} "
                              f"({error[0] if error else 'timeout'})")
        return self

    async def _open(self) -> None:
        server = Server()
        await server.init()
        server.set_endpoint(f"opc.tcp://{self.host}:{self.port}/")
        server.set_server_name("chainwatch replay")
        server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        ns = await server.register_namespace(NAMESPACE)
        top = await server.nodes.objects.add_object(ua.NodeId("Chainwatch", ns),
                                                    ua.QualifiedName("Chainwatch", ns))
        for cid, (channels, dt) in self.conveyors.items():
            obj = await top.add_object(node_id(ns, cid), ua.QualifiedName(cid, ns))
            names = await obj.add_variable(node_id(ns, cid, "Channels"),
                                           ua.QualifiedName("Channels", ns), list(channels),
                                           ua.VariantType.String)
            await names.write_value_rank(1)
            await obj.add_variable(node_id(ns, cid, "Dt"), ua.QualifiedName("Dt", ns), dt,
                                   ua.VariantType.Double)
            for name in FRAME_VARIABLES:
                nid = node_id(ns, cid, name)
                empty = [] if name == "Values" else 0
                var = await obj.add_variable(nid, ua.QualifiedName(name, ns), empty,
                                             _TYPES[name])
                if name == "Values":
                    await var.write_value_rank(1)
                await server.write_attribute_value(nid, ua.DataValue(StatusCode=_WAITING))
                self._nodes[(cid, name)] = nid
        await server.start()
        self._server = server

    def publish(self, conveyor_id: str, frame: Frame, timeout: float = 10.0) -> None:
        """Write ``frame`` as conveyor ``conveyor_id``'s current frame (blocks until written)."""
        if self._loop is None:
            raise RuntimeError("the OPC UA server is not running")
        asyncio.run_coroutine_threadsafe(self._write(conveyor_id, frame),
                                         self._loop).result(timeout)

    async def _write(self, cid: str, f: Frame) -> None:
        stamp = datetime.fromtimestamp(f.t0, UTC)
        now = datetime.now(UTC)
        values = {"T0": float(f.t0), "Values": f.values.ravel().tolist(), "Seq": int(f.seq)}
        for name in FRAME_VARIABLES:  # Seq last; no await between them suspends
            await self._server.write_attribute_value(  # type: ignore[union-attr]
                self._nodes[(cid, name)],
                ua.DataValue(ua.Variant(values[name], _TYPES[name]), SourceTimestamp=stamp,
                             ServerTimestamp=now))

    def restart(self, down_s: float = 1.0, timeout: float = 30.0) -> None:
        """Stop listening, wait ``down_s`` s, listen again (blocks until it listens)."""
        async def go() -> None:
            await self._server.stop()  # type: ignore[union-attr]
            await asyncio.sleep(down_s)
            await self._server.start()  # type: ignore[union-attr]

        if self._loop is None:
            raise RuntimeError("the OPC UA server is not running")
        asyncio.run_coroutine_threadsafe(go(), self._loop).result(timeout)

    def stop(self) -> None:
        if self._loop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(15)
        self._loop = None


def replay_to_opcua(path, url: str, conveyor_id: str, sensors: dict[str, list[int]],
                    channels: tuple[str, ...], *, speed: float = 1.0, frame_s: float = 0.02,
                    linger_s: float = 1.0, progress: Callable[[int], None] | None = None
                    ) -> int:
    """Serve a recording (or its path) ``path`` on ``url`` as conveyor ``conveyor_id``, frame
    by frame when due; keep serving the last frame ``linger_s`` s; return the frames
    published."""
    rec = path if isinstance(path, Recording) else read_recording(path)
    server = FrameServer(url, {conveyor_id: (channels, 1.0 / rec.rate_hz)}).start()

    def publish(f: Frame) -> None:
        server.publish(conveyor_id, f)
        if progress is not None:
            progress(f.seq)

    try:
        n = publish_frames(replay_frames(rec, sensors, channels, frame_s=frame_s,
                                         start_unix=time.time()), publish, speed=speed)
        time.sleep(linger_s)
    finally:
        server.stop()
    return n
