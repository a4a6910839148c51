"""The monitor's web pages: one for the fleet, one per conveyor, updated live.

``chainwatch monitor --http 127.0.0.1:8080`` (or ``[monitor] http``) serves, with Starlette on
uvicorn (the ``[live]`` extra), plain HTML with its script inline (no build step, no network):

``/``                        the fleet: each conveyor's state, lag, open alarms, frame counts
``/conveyor/<id>``           the tension along both chains (metres from the tail sprocket, the
                             sensors marked, the +-2 sigma band of the observer), a heat map of
                             the last minute, the alarms with an Acknowledge button, sensor
                             health, drive torques and speeds, the data source's state
``/api/fleet``               the fleet page's data (JSON)
``/api/conveyor/<id>``       a conveyor's layout, band and last values (JSON)
``/api/alarms?conveyor=<id>`` its stored alarms (JSON)
``POST /api/alarms/<id>/ack`` acknowledge (JSON ``{"by": ..., "note": ...}``) into the store
``/events/<id>``             server-sent events: ``tension``, ``state``, ``alarm``, ``health``

The monitor's thread hands each update to :meth:`Dashboard.publish`; the page's events are at
most one decimation period (0.1 s by default) behind the monitor.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import deque
from typing import Any

import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from chainwatch.errors import ChainwatchError
from chainwatch.fileio import sanitize_json
from chainwatch.monitor.dashboard_pages import CONVEYOR_PAGE, FLEET_PAGE
from chainwatch.report import tension_sigma

__all__ = ["Dashboard"]

#: Seconds of the heat map.
HEAT_S = 60.0


class _Conveyor:
    """What the pages of one conveyor show, kept as the updates come."""

    def __init__(self, runner: Any, decimate_hz: float) -> None:
        det = runner.det
        self.layout = {**runner.layout(), "sigma": {}}
        for s in det.sides:
            sig = tension_sigma(det.observers[s].setup.observer)
            if sig is not None:
                self.layout["sigma"][s] = [float(v) for v in sig]
        self.heat: deque = deque(maxlen=max(1, round(HEAT_S * decimate_hz)))
        self.last: dict[str, Any] = {}


class Dashboard:
    """The web pages of ``monitor`` on ``host:port`` (see the module docstring); :meth:`start`
    serves them from a thread of their own."""

    def __init__(self, monitor: Any, host: str, port: int) -> None:
        self.monitor = monitor
        self.host, self.port = host, int(port)
        hz = monitor.cfg.monitor.decimate_hz
        self.conveyors = {cid: _Conveyor(r, hz) for cid, r in monitor.runners.items()}
        self.clients: dict[str, list[asyncio.Queue]] = {cid: [] for cid in self.conveyors}
        self.loop: asyncio.AbstractEventLoop | None = None
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None
        self.app = Starlette(routes=[
            Route("/", self.fleet_page),
            Route("/conveyor/{cid}", self.conveyor_page),
            Route("/api/fleet", self.api_fleet),
            Route("/api/conveyor/{cid}", self.api_conveyor),
            Route("/api/alarms", self.api_alarms),
            Route("/api/alarms/{aid}/ack", self.api_ack, methods=["POST"]),
            Route("/events/{cid}", self.events),
            Route("/favicon.ico", lambda request: Response(status_code=204)),
        ])

    # ------------------------------------------------------------------ from the monitor
    def publish(self, conveyor_id: str, kind: str, record: dict[str, Any]) -> None:
        """An update of ``kind`` (``tension``, ``state``, ``alarm``) from the monitor's thread."""
        c = self.conveyors.get(conveyor_id)
        if c is None:
            return
        if kind == "tension":
            c.heat.append({s: record[s] for s in c.layout["sides"] if s in record})
            runner = self.monitor.runners[conveyor_id]
            record = {**record, "drive": runner.last_drive,
                      "measured": runner.last_measured}
        c.last[kind] = record
        if self.loop is None:
            return
        text = f"event: {kind}\ndata: {json.dumps(sanitize_json(record))}\n\n"
        for q in list(self.clients.get(conveyor_id, [])):
            self.loop.call_soon_threadsafe(_offer, q, text)

    # ------------------------------------------------------------------ pages
    def _cid(self, request: Request) -> str:
        cid = request.path_params["cid"]
        if cid not in self.conveyors:
            raise _NotFound(f"no conveyor {cid!r} here")
        return cid

    async def fleet_page(self, request: Request) -> HTMLResponse:
        return HTMLResponse(FLEET_PAGE.replace("%NAME%", self.monitor.cfg.monitor.name))

    async def conveyor_page(self, request: Request) -> HTMLResponse:
        try:
            cid = self._cid(request)
        except _NotFound as exc:
            return HTMLResponse(f"<p>{exc}</p>", status_code=404)
        return HTMLResponse(CONVEYOR_PAGE.replace("%ID%", cid))

    async def api_fleet(self, request: Request) -> JSONResponse:
        mon = self.monitor
        rows = []
        for cid, r in mon.runners.items():
            lag = None if r.last_sample_unix is None else time.time() - r.last_sample_unix
            rows.append({"id": cid, "state": r.state.get("state"), "lag_s": lag,
                         "sensor_faults": r.state.get("sensor_faults", []),
                         "last_alarm": r.state.get("last_alarm"), "counts": dict(r.counts),
                         "source": mon.cfg.feed(cid).source, "owned": cid in mon.owned
                         or mon.cfg.feed(cid).source != "mqtt"})
        return JSONResponse(sanitize_json({"monitor": mon.cfg.monitor.name, "conveyors": rows}))

    async def api_conveyor(self, request: Request) -> JSONResponse:
        try:
            cid = self._cid(request)
        except _NotFound as exc:
            return JSONResponse({"error": str(exc)}, status_code=404)
        c = self.conveyors[cid]
        r = self.monitor.runners[cid]
        return JSONResponse(sanitize_json({
            "layout": c.layout, "last": c.last, "heat": list(c.heat),
            "state": r.state, "counts": dict(r.counts),
            "source": self.monitor.cfg.feed(cid).source, "errors": r.errors[-5:]}))

    async def api_alarms(self, request: Request) -> JSONResponse:
        cid = request.query_params.get("conveyor")
        rows = await asyncio.to_thread(self.monitor.store.alarms, conveyor=cid)
        return JSONResponse(sanitize_json([a.as_json() for a in rows]))

    async def api_ack(self, request: Request) -> JSONResponse:
        aid = request.path_params["aid"]
        try:
            body = await request.json()
        except ValueError:
            body = {}
        by = str(body.get("by") or "").strip()
        if not by:
            return JSONResponse({"error": "'by': say who acknowledges"}, status_code=400)
        try:
            stored = await asyncio.to_thread(self.monitor.store.acknowledge, aid, by=by,
                                             note=body.get("note") or None)
        except ChainwatchError as exc:
            return JSONResponse({"error": " ".join(str(exc).split())}, status_code=409)
        return JSONResponse(sanitize_json(stored.as_json()))

    async def events(self, request: Request) -> StreamingResponse:
        try:
            cid = self._cid(request)
        except _NotFound as exc:
            return JSONResponse({"error": str(exc)}, status_code=404)
        q: asyncio.Queue = asyncio.Queue(maxsize=200)
        self.clients[cid].append(q)

        async def stream():
            try:
                yield "retry: 1000\n\n"
                while True:
                    try:
                        text = await asyncio.wait_for(q.get(), timeout=5.0)
                    except TimeoutError:
                        text = ": keep-alive\n\n"
                    if await request.is_disconnected():
                        break
                    yield text
            finally:
                self.clients[cid].remove(q)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache"})

    # ------------------------------------------------------------------ life
    def start(self) -> Dashboard:
        """Serve in a background thread; returns once listening."""
        config = uvicorn.Config(self.app, host=self.host, port=self.port, log_level="warning",
                                lifespan="off")
        self.server = uvicorn.Server(config)
        ready = threading.Event()

        def main() -> None:
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            self.loop = loop
            loop.call_soon(ready.set)
            loop.run_until_complete(self.server.serve())

        self.thread = threading.Thread(target=main, name="dashboard", daemon=True)
        self.thread.start()
        ready.wait(10)
        deadline = 100
        while not self.server.started and deadline:
            threading.Event().wait(0.05)
            deadline -= 1
        return self

    def close(self) -> None:
        if self.server is not None:
            self.server.should_exit = True
        if self.thread is not None:
            self.thread.join(10)


class _NotFound(Exception):
    pass


def _offer(q: asyncio.Queue, text: str) -> None:
    """Queue an event for one client, the oldest dropped when it is behind."""
    if q.full():
        q.get_nowait()
    q.put_nowait(text)
