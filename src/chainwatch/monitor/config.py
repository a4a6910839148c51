"""The monitor's configuration: a TOML file validated by pydantic.

::

    [monitor]
    name = "face-7"                    # this process' name (heartbeat topic, client id)
    store = "alarms.sqlite"            # alarm store: a file (SQLite) or postgresql://...
    decimate_hz = 10.0                 # estimated tension distribution published at this rate
    heartbeat_s = 1.0
    stale_s = 2.0                      # no frame this long: the conveyor is stale
    reorder_frames = 4                 # frames held to put late ones back in order
    member_timeout_s = 5.0             # a fleet member not heard from this long is gone
    metrics_port = 9108                # Prometheus metrics on http://host:port/metrics (0: off)
    http = "127.0.0.1:8080"            # the dashboard (chainwatch.monitor.dashboard); default off

    [mqtt]
    url = "mqtt://127.0.0.1:1883"     # or "embedded": a broker inside the monitor, MQTT
                                       # 3.1.1 on 127.0.0.1:embedded_port (18830)
    topic_prefix = "chainwatch"
    protocol = "5"                     # MQTT 5, or "3.1.1"
    shared_group = "fleet"             # several monitors share the conveyors ($share/...)
    session_expiry_s = 3600            # the broker keeps frames for us this long while down

    [[conveyor]]
    id = "cw-01"
    conveyor = "paper_lab"             # preset or TOML description
    calibration = "cal.json"           # optional; default the simulation-based start
    sensors = ["1,11,21", "right:1,11,21"]   # default: the description's [sensors]
    source = "mqtt"                    # or "replay" (recording = ..., speed = ...), or
                                       # "opcua" (opcua_url = "opc.tcp://plc:4840")

Relative paths are read from the configuration file's folder.  Topics: frames in on
``<prefix>/<id>/frames``; out ``<prefix>/<id>/alarms`` (QoS 1), ``<prefix>/<id>/state``
(retained), ``<prefix>/<id>/tension`` (decimated), ``<prefix>/<id>/layout`` (retained) and
``<prefix>/monitor/<name>/heartbeat``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from chainwatch.errors import ConfigError

__all__ = ["ConveyorFeed", "MonitorConfig", "MonitorSection", "MqttSection", "load_monitor_config",
           "opcua_host_port"]

_ID = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
EMBEDDED = "embedded"
#: Port of the embedded broker (``url = "embedded"``) on 127.0.0.1.
EMBEDDED_PORT = 18830
#: Port of an ``opc.tcp://`` URL without one (the OPC UA default).
OPCUA_PORT = 4840


def opcua_host_port(url: str, where: str = "opcua_url") -> tuple[str, int]:
    """(host, port) of an ``opc.tcp://HOST[:PORT][/path]`` URL.

    Raises
    ------
    ConfigError
        Naming ``where`` when ``url`` is not such a URL.
    """
    parts = urlsplit(url)
    if parts.scheme != "opc.tcp" or not parts.hostname:
        raise ConfigError(f"{where}: {url!r} is not opc.tcp://HOST[:PORT]")
    try:
        port = parts.port
    except ValueError:
        raise ConfigError(f"{where}: bad port in {url!r}") from None
    return parts.hostname, port or OPCUA_PORT


class MonitorSection(BaseModel):
    """``[monitor]``: the process."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Annotated[str, Field(pattern=_ID)] = "chainwatch"
    store: str = "alarms.sqlite"
    decimate_hz: Annotated[float, Field(gt=0, le=1000)] = 10.0
    heartbeat_s: Annotated[float, Field(gt=0, le=3600)] = 1.0
    stale_s: Annotated[float, Field(gt=0, le=3600)] = 2.0
    reorder_frames: Annotated[int, Field(ge=0, le=1000)] = 4
    member_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 5.0
    metrics_port: Annotated[int, Field(ge=0, le=65535)] = 0
    metrics_host: str = "127.0.0.1"
    http: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.:-]+:[0-9]{1,5}$")] | None = None


class MqttSection(BaseModel):
    """``[mqtt]``: the broker frames come from and alarms go to."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    url: str = "mqtt://127.0.0.1:1883"
    topic_prefix: Annotated[str, Field(pattern=r"^[A-Za-z0-9_./-]+$")] = "chainwatch"
    protocol: Literal["5", "3.1.1"] = "5"
    shared_group: Annotated[str, Field(pattern=_ID)] | None = None
    session_expiry_s: Annotated[int, Field(ge=0)] = 3600
    keepalive_s: Annotated[int, Field(ge=1, le=3600)] = 10
    username: str | None = None
    password: str | None = None
    embedded_port: Annotated[int, Field(ge=1, le=65535)] = EMBEDDED_PORT

    @field_validator("url")
    @classmethod
    def _url(cls, v: str) -> str:
        if v == EMBEDDED:
            return v
        parts = urlsplit(v)
        if parts.scheme not in ("mqtt", "tcp") or not parts.hostname:
            raise ValueError(f"must be mqtt://HOST[:PORT] or {EMBEDDED!r} (got {v!r})")
        try:
            parts.port  # noqa: B018 -- the port's own check
        except ValueError:
            raise ValueError(f"bad port in {v!r}") from None
        return v

    @property
    def host_port(self) -> tuple[str, int]:
        """(host, port) of ``url``."""
        parts = urlsplit(self.url)
        return parts.hostname or "127.0.0.1", parts.port or 1883


class ConveyorFeed(BaseModel):
    """``[[conveyor]]``: one conveyor the monitor watches."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: Annotated[str, Field(pattern=_ID)]
    conveyor: str
    calibration: str | None = None
    sensors: list[str] = []
    rate_hz: Annotated[float, Field(gt=0, le=100_000)] = 1000.0
    source: Literal["mqtt", "replay", "opcua"] = "mqtt"
    recording: str | None = None
    speed: Annotated[float, Field(gt=0, le=1000)] = 1.0
    opcua_url: str | None = None
    with_setpoint: bool = False


class MonitorConfig(BaseModel):
    """A whole monitor configuration (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    monitor: MonitorSection = MonitorSection()
    mqtt: MqttSection = MqttSection()
    conveyor: list[ConveyorFeed] = Field(min_length=1)
    base_dir: Path = Path(".")

    def path(self, value: str) -> str:
        """``value`` as a path read from the configuration's folder (URLs and presets kept)."""
        if "://" in value:
            return value
        p = Path(value)
        if p.is_absolute():
            return str(p)
        q = self.base_dir / p
        return str(q) if (q.exists() or p.suffix) else value

    def feed(self, conveyor_id: str) -> ConveyorFeed:
        for f in self.conveyor:
            if f.id == conveyor_id:
                return f
        raise ConfigError(f"monitor: no conveyor {conveyor_id!r} in the configuration")


def _where(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def load_monitor_config(path: str | Path) -> MonitorConfig:
    """Read and validate a monitor configuration file.

    Raises
    ------
    ConfigError
        Naming the file, the field (e.g. ``conveyor[1].rate_hz``) and what is wrong.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such monitor configuration") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return config_from_dict(data, base_dir=path.resolve().parent, where=str(path))


def config_from_dict(data: dict, *, base_dir: Path = Path("."),
                     where: str = "monitor config") -> MonitorConfig:
    """A :class:`MonitorConfig` from a parsed TOML table (errors name ``where`` and the field)."""
    if "base_dir" in data:
        raise ConfigError(f"{where}: unknown field 'base_dir'")
    try:
        cfg = MonitorConfig(**data, base_dir=base_dir)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = _where(tuple(err["loc"])) or "(top level)"
        raise ConfigError(f"{where}: {field}: {err['msg']}") from None
    ids = [f.id for f in cfg.conveyor]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ConfigError(f"{where}: conveyor id {dup[0]!r} appears more than once")
    for i, f in enumerate(cfg.conveyor):
        if f.source == "replay" and not f.recording:
            raise ConfigError(f"{where}: conveyor[{i}].recording: a replay source needs a "
                              "recording")
        if f.source == "opcua" and not f.opcua_url:
            raise ConfigError(f"{where}: conveyor[{i}].opcua_url: an opcua source needs the "
                              "server's opc.tcp:// URL")
        if f.source == "opcua":
            opcua_host_port(f.opcua_url, f"{where}: conveyor[{i}].opcua_url")
    return cfg
