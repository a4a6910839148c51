"""``chainwatch replay REC --mqtt URL``: a recording published as a face would publish it.

The recording is cut into frames of ``frame_s`` (:func:`~chainwatch.monitor.service.replay_frames`)
and each frame is published on ``<prefix>/<conveyor>/frames`` (QoS 1) when its last sample is
due: at real time (``speed`` 1) or ``speed`` times faster, the samples' Unix times starting
now.  Without ``--sensors`` the channels are those of the monitor's retained layout
(``<prefix>/<conveyor>/layout``) when a monitor is up, else every recorded sensor.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from chainwatch.errors import ConfigError
from chainwatch.monitor.frames import Frame, encode_binary, encode_json
from chainwatch.monitor.service import replay_frames

__all__ = ["connect", "publish_frames", "replay_to_mqtt", "retained_layout"]


def publish_frames(frames, publish: Callable[[Frame], None], *, speed: float = 1.0,
                   clock: Callable[[], float] = time.time,
                   sleep: Callable[[float], None] = time.sleep) -> int:
    """Hand each frame to ``publish`` when its last sample is due (``speed`` x real time
    from the first frame); return the frames published."""
    start = clock()
    first = None
    n = 0
    for f in frames:
        first = f.t0 if first is None else first
        wait = start + (f.t_end - first) / speed - clock()
        if wait > 0:
            sleep(wait)
        publish(f)
        n += 1
    return n


def connect(url: str, protocol: str = "5", client_id: str = "chainwatch-replay") -> mqtt.Client:
    """A connected paho client (its network loop running) to ``url`` (``mqtt://host:port``).

    Raises
    ------
    ConfigError
        For a URL that is not ``mqtt://HOST[:PORT]`` or a broker that does not answer.
    """
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "tcp") or not parts.hostname:
        raise ConfigError(f"--mqtt: {url!r} is not mqtt://HOST[:PORT]")
    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                         protocol=mqtt.MQTTv5 if protocol == "5" else mqtt.MQTTv311)
    client.max_inflight_messages_set(1000)
    try:
        client.connect(parts.hostname, parts.port or 1883, keepalive=30)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--mqtt: cannot connect to {url} ({exc}); is the broker (or "
                          "`chainwatch monitor` with its embedded one) running?") from None
    client.loop_start()
    return client


def retained_layout(client: mqtt.Client, topic: str, timeout: float = 3.0) -> dict | None:
    """The layout the monitor keeps retained on ``topic`` (its ``sensors`` and ``channels``),
    or None when none arrives within ``timeout`` s."""
    got: list[dict] = []
    done = threading.Event()

    def on_message(c, u, msg) -> None:
        try:
            got.append(json.loads(msg.payload))
        except ValueError:
            return
        done.set()

    client.message_callback_add(topic, on_message)
    client.subscribe(topic, qos=1)
    done.wait(timeout)
    client.unsubscribe(topic)
    client.message_callback_remove(topic)
    return got[0] if got else None


def replay_to_mqtt(path, client: mqtt.Client, topic: str, sensors: dict[str, list[int]],
                   channels: tuple[str, ...], *, speed: float = 1.0, frame_s: float = 0.02,
                   fmt: str = "binary", progress: Callable[[int], None] | None = None) -> int:
    """Publish a recording (or its path) ``path`` on ``topic`` through ``client``
    (:func:`connect`) as frames of ``channels``; return the frames published.  ``fmt``
    ``binary`` (float64 values) or ``json``.  The client is disconnected at the end."""

    def publish(f: Frame) -> None:
        payload = encode_binary(f, value_size=8) if fmt == "binary" else encode_json(f)
        client.publish(topic, payload, qos=1)
        if progress is not None:
            progress(f.seq)

    try:
        n = publish_frames(replay_frames(path, sensors, channels, frame_s=frame_s,
                                         start_unix=time.time()), publish, speed=speed)
        deadline = time.time() + 10.0
        while client.want_write() and time.time() < deadline:
            time.sleep(0.05)
    finally:
        client.disconnect()
        client.loop_stop()
    return n
