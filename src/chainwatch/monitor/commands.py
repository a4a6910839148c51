"""The work of ``chainwatch monitor`` and ``chainwatch replay``."""

from __future__ import annotations

import logging
import signal
import sys
import time
from pathlib import Path

import click

from chainwatch.detection.commands import sensors_from
from chainwatch.errors import ConfigError
from chainwatch.monitor.config import (
    EMBEDDED_PORT,
    config_from_dict,
    load_monitor_config,
    opcua_host_port,
)
from chainwatch.monitor.runner import frame_channels
from chainwatch.monitor.service import Monitor
from chainwatch.monitor.store import AlarmStore
from chainwatch.recording import read_recording

__all__ = ["DEFAULT_CONFIG", "cmd_monitor", "cmd_replay"]

#: The configuration without CONFIG: paper_lab (its own 15 sensors) on the embedded broker.
DEFAULT_CONFIG = {
    "monitor": {"name": "chainwatch", "store": "alarms.sqlite"},
    "mqtt": {"url": "embedded"},
    "conveyor": [{"id": "cw-01", "conveyor": "paper_lab"}],
}


def _logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s")


def cmd_monitor(config: str | None, store: str | None, http: str | None, run_s: float | None,
                log_level: str) -> None:
    """Watch the conveyors of CONFIG live."""
    _logging(log_level)
    cfg = load_monitor_config(config) if config else config_from_dict(
        DEFAULT_CONFIG, base_dir=Path.cwd(), where="default monitor config")
    if http:
        data = cfg.model_dump(exclude={"base_dir"})
        data["monitor"]["http"] = http
        cfg = config_from_dict(data, base_dir=cfg.base_dir, where="--http")
    target = store or cfg.path(cfg.monitor.store)
    click.echo(f"monitor {cfg.monitor.name}: {len(cfg.conveyor)} conveyor(s), store {target}, "
               f"broker {cfg.mqtt.url}"
               + (f", dashboard http://{cfg.monitor.http}/" if cfg.monitor.http else ""),
               err=True)
    with AlarmStore(target) as st:
        mon = Monitor(cfg, st)
        signal.signal(signal.SIGTERM, lambda *a: mon.stop())
        mon.start()
        try:
            mon.run(until=None if run_s is None else time.time() + run_s)
        except KeyboardInterrupt:
            pass
        finally:
            mon.close()
    counts = {cid: dict(r.counts) for cid, r in mon.runners.items()}
    click.echo(f"monitor stopped: {mon.stats.samples} samples, {mon.stats.alarms} alarm(s); "
               f"frames {counts}", err=True)


def cmd_replay(recording: str, mqtt_url: str | None, opcua_url: str | None, conveyor_id: str,
               sensors: tuple[str, ...], speed: float, frame_ms: float, fmt: str, prefix: str,
               protocol: str | None, with_setpoint: bool) -> None:
    """Publish RECORDING frame by frame on MQTT, or serve it on OPC UA."""
    if mqtt_url is not None and opcua_url is not None:
        raise ConfigError("--mqtt and --opcua: give one of them (a broker to publish to, or "
                          "an endpoint to serve the frames on)")
    if opcua_url is not None:
        opcua_host_port(opcua_url, "--opcua")
    try:  # the [live] extra
        if opcua_url is None:
            from chainwatch.monitor.replay import connect, replay_to_mqtt, retained_layout
        else:
            from chainwatch.monitor.opcua_server import replay_to_opcua
    except ImportError as exc:
        raise ConfigError(f"replay needs {exc.name}, not installed: pip install "
                          "'chainwatch[live]'") from None
    url = opcua_url or mqtt_url or f"mqtt://127.0.0.1:{EMBEDDED_PORT}"
    proto = protocol or ("3.1.1" if mqtt_url is None else "5")
    rec = read_recording(recording)
    client = None if opcua_url else connect(url, proto, f"chainwatch-replay-{conveyor_id}")
    layout = None if (sensors or client is None) else retained_layout(
        client, f"{prefix}/{conveyor_id}/layout")
    if layout is not None:
        sens = {s: [int(p) for p in v] for s, v in layout["sensors"].items()}
        with_setpoint = with_setpoint or "speed_setpoint" in layout.get("channels", [])
        click.echo(f"replay: the monitor's layout of {conveyor_id}: "
                   + ", ".join(f"{s} {len(v)} sensors" for s, v in sens.items()), err=True)
    else:
        sens = sensors_from(sensors, rec.n, rec.sensor_points)
    if with_setpoint and rec.speed_setpoint is None:
        if client is not None:
            client.disconnect()
        raise ConfigError(f"{recording}: no speed_setpoint column, but the frames need one "
                          "(--with-setpoint, or the monitor's layout)")
    channels = frame_channels(sens, with_setpoint)
    total = -(-rec.time.size // max(1, round(frame_ms / 1000.0 * rec.rate_hz)))  # the last partial
    where = (f"{prefix}/{conveyor_id}/frames" if opcua_url is None
             else f"object Chainwatch/{conveyor_id}")
    click.echo(f"replay {recording}: {rec.time[-1] - rec.time[0]:.1f} s as {total} frames to "
               f"{url} {where} at {speed:g} x", err=True)

    def progress(seq: int) -> None:
        if seq % max(1, total // 20) == 0:
            click.echo(f"  frame {seq + 1}/{total}", err=True)

    if client is not None:
        sent = replay_to_mqtt(rec, client, f"{prefix}/{conveyor_id}/frames", sens, channels,
                              speed=speed, frame_s=frame_ms / 1000.0, fmt=fmt,
                              progress=progress)
    else:
        sent = replay_to_opcua(rec, url, conveyor_id, sens, channels, speed=speed,
                               frame_s=frame_ms / 1000.0, progress=progress)
    click.echo(f"replay done: {sent} frames", err=True)
