"""``chainwatch replay REC --mqtt URL``: a recording published as a face would publish it.

The recording is cut into frames of ``frame_s`` (:func:`~chainwatch.monitor.service.replay_frames`)
and each frame is published on ``<prefix>/<conveyor>/frames`` (QoS 1) when its last sample is due:
at real time (``speed`` 1) or ``speed`` times faster, the samples' Unix times starting now.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from chainwatch.errors import ConfigError
from chainwatch.monitor.frames import Frame, encode_binary, encode_json
from chainwatch.monitor.service import replay_frames

__all__ = ["publish_frames", "replay_to_mqtt"]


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


def replay_to_mqtt(path, url: str, conveyor_id: str, sensors: dict[str, list[int]],
                   channels: tuple[str, ...], *, prefix: str = "chainwatch",
                   speed: float = 1.0, frame_s: float = 0.02, fmt: str = "binary",
                   protocol: str = "5", progress: Callable[[int], None] | None = None) -> int:
    """Publish a recording (or its path) ``path`` to the broker at ``url``
    (``mqtt://host:port``); return the frames published.  ``fmt`` ``binary`` (float64 values)
    or ``json``."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "tcp") or not parts.hostname:
        raise ConfigError(f"--mqtt: {url!r} is not mqtt://HOST[:PORT]")
    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"chainwatch-replay-{conveyor_id}",
                         protocol=mqtt.MQTTv5 if protocol == "5" else mqtt.MQTTv311)
    client.max_inflight_messages_set(1000)
    try:
        client.connect(parts.hostname, parts.port or 1883, keepalive=30)
    except OSError as exc:
        raise ConfigError(f"--mqtt: cannot connect to {url} ({exc})") from None
    client.loop_start()
    topic = f"{prefix}/{conveyor_id}/frames"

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
