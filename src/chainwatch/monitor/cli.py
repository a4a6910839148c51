"""Command line of the live monitor: ``monitor`` and ``replay``, declared here (options and
help) and run by :mod:`chainwatch.monitor.commands` when invoked."""

from __future__ import annotations

from typing import Any

import click

from chainwatch.lazycli import LazyCommand

__all__ = ["monitor_cmd", "replay_cmd"]


@click.command("monitor", cls=LazyCommand, target="chainwatch.monitor.commands:cmd_monitor")
@click.argument("config", required=False, type=click.Path(dir_okay=False))
@click.option("--store", default=None, metavar="PATH_OR_URL",
              help="Alarm store over the configuration's [monitor] store (a SQLite file or a "
                   "postgresql:// URL).")
@click.option("--http", default=None, metavar="HOST:PORT",
              help="Serve the dashboard here (over the configuration's [monitor] http), e.g. "
                   "127.0.0.1:8080.")
@click.option("--run-s", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds (default: until interrupted).")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]),
              default="info", show_default=True, help="What the monitor logs on stderr.")
def monitor_cmd(**params: Any) -> None:
    """Watch the conveyors of CONFIG (TOML) live: frames in over MQTT or replayed, alarms
    into the store and out on MQTT.

    Without CONFIG: paper_lab with its description's 15 sensors, on an embedded broker at
    mqtt://127.0.0.1:18830 (try `chainwatch replay REC` in another terminal)."""


@click.command("replay", cls=LazyCommand, target="chainwatch.monitor.commands:cmd_replay")
@click.argument("recording", type=click.Path(dir_okay=False))
@click.option("--mqtt", "mqtt_url", default=None, metavar="URL",
              help="Broker to publish to [default: the embedded one, mqtt://127.0.0.1:18830].")
@click.option("--opcua", "opcua_url", default=None, metavar="URL",
              help="Serve the frames from an OPC UA server on this endpoint instead, "
                   "opc.tcp://HOST:PORT (the nodes Chainwatch/<id>/Seq, T0, Dt, Channels, "
                   "Values; see docs/opcua.md).")
@click.option("--conveyor", "conveyor_id", default="cw-01", show_default=True,
              help="Conveyor id (the topic <prefix>/<id>/frames, the OPC UA object "
                   "Chainwatch/<id>).")
@click.option("--sensors", multiple=True, metavar="SPEC",
              help="Sensors per side to publish, as the monitor's configuration names them; "
                   "default every recorded sensor.")
@click.option("--speed", type=click.FloatRange(min=0, min_open=True), default=1.0,
              show_default=True, help="Times real time.")
@click.option("--frame-ms", type=click.FloatRange(min=1, max=60000), default=20.0,
              show_default=True, help="Samples a frame (ms of data).")
@click.option("--format", "fmt", type=click.Choice(["binary", "json"]), default="binary",
              show_default=True, help="Frame payload.")
@click.option("--prefix", default="chainwatch", show_default=True, help="Topic prefix.")
@click.option("--protocol", type=click.Choice(["5", "3.1.1"]), default=None,
              help="MQTT version [default: 3.1.1 for the embedded broker, else 5].")
@click.option("--with-setpoint", is_flag=True,
              help="Also publish the recording's speed_setpoint channel.")
def replay_cmd(**params: Any) -> None:
    """Publish RECORDING frame by frame on MQTT as a face would, or serve it from an OPC UA
    server as a PLC would (real time, or --speed x)."""
