"""Real MQTT brokers for the live-path tests: Mosquitto on a free port (the ``mosquitto``
binary where it is installed), else the embedded amqtt broker (MQTT 3.1.1 only)."""

from __future__ import annotations

import getpass
import shutil
import socket
import subprocess
import time
from pathlib import Path

from chainwatch.monitor.broker import EmbeddedBroker, free_port

MOSQUITTO = shutil.which("mosquitto") or next(
    (p for p in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto") if Path(p).exists()), None)


def wait_port(host: str, port: int, timeout: float = 10.0) -> None:
    """Until ``host:port`` accepts a connection."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"nothing listens on {host}:{port} after {timeout} s")


class Mosquitto:
    """A private Mosquitto on a free port, with its state on disk in ``folder`` (sessions and
    queued QoS 1 messages survive :meth:`restart`)."""

    protocol = "5"

    def __init__(self, folder: Path, port: int | None = None) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.conf = self.folder / "mosquitto.conf"
        self.conf.write_text(
            f"user {getpass.getuser()}\n"  # as root it would drop to 'mosquitto', unable to
            # write the folder
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\n"
            f"persistence true\npersistence_location {self.folder}/\n"
            "autosave_interval 1\nmax_queued_messages 0\nmax_inflight_messages 0\n"
            "set_tcp_nodelay true\n"
            f"log_dest file {self.folder}/mosquitto.log\nlog_type all\n")
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> Mosquitto:
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_port("127.0.0.1", self.port)
        return self

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10)
            self.proc = None

    def restart(self, down_s: float = 0.5) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()


class Embedded:
    """The embedded broker, as :class:`Mosquitto` is used."""

    protocol = "3.1.1"

    def __init__(self, folder: Path, port: int | None = None) -> None:
        self.port = port or free_port()
        self.broker: EmbeddedBroker | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> Embedded:
        self.broker = EmbeddedBroker("127.0.0.1", self.port).start()
        return self

    def stop(self) -> None:
        if self.broker is not None:
            self.broker.stop()
            self.broker = None

    def restart(self, down_s: float = 0.5) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()


def broker(folder: Path):
    """Mosquitto where installed, else the embedded broker (started)."""
    return (Mosquitto(folder) if MOSQUITTO else Embedded(folder)).start()


#: The monitor's per-conveyor output topics.
OUTPUTS = ("alarms", "state", "tension", "layout")


class Listener:
    """A client that keeps every message the monitor publishes under ``prefix`` (not the
    frames) with its arrival time."""

    def __init__(self, url: str, protocol: str = "5", prefix: str = "chainwatch") -> None:
        import json
        import threading
        from urllib.parse import urlsplit

        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        self._json = json
        self.messages: list[tuple[str, bytes, float]] = []
        self.lock = threading.Lock()
        parts = urlsplit(url)
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2,
                                  protocol=mqtt.MQTTv5 if protocol == "5" else mqtt.MQTTv311)
        ready = threading.Event()

        def on_connect(c, u, f, rc, p=None):
            c.subscribe([(f"{prefix}/+/{kind}", 1) for kind in OUTPUTS]
                        + [(f"{prefix}/monitor/#", 1)])

        def on_subscribe(c, u, mid, rcs, p=None):
            ready.set()

        def on_message(c, u, msg):
            with self.lock:
                self.messages.append((msg.topic, msg.payload, time.time()))

        self.client.on_connect, self.client.on_message = on_connect, on_message
        self.client.on_subscribe = on_subscribe
        self.client.reconnect_delay_set(0.1, 1)
        self.client.connect(parts.hostname, parts.port)
        self.client.loop_start()
        if not ready.wait(10):
            raise RuntimeError(f"listener: no subscription on {url}")

    def json(self, suffix: str) -> list[tuple[str, dict, float]]:
        """The messages on topics ending ``suffix``, payloads decoded."""
        with self.lock:
            return [(t, self._json.loads(p), a) for t, p, a in self.messages
                    if t.endswith(suffix)]

    def wait_for(self, suffix: str, count: int, timeout: float) -> list:
        deadline = time.time() + timeout
        while time.time() < deadline:
            got = self.json(suffix)
            if len(got) >= count:
                return got
            time.sleep(0.05)
        return self.json(suffix)

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


class Publisher:
    """A client publishing payloads (QoS 1) that keeps what it could not send while the broker
    was away and sends it once back (paho's own queue)."""

    def __init__(self, url: str, protocol: str = "5", client_id: str = "face") -> None:
        from urllib.parse import urlsplit

        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        parts = urlsplit(url)
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                                  protocol=mqtt.MQTTv5 if protocol == "5" else mqtt.MQTTv311)
        self.client.max_inflight_messages_set(1000)
        self.client.max_queued_messages_set(0)
        self.client.reconnect_delay_set(0.1, 1)
        self.client.connect(parts.hostname, parts.port)
        self.client.loop_start()

    def send(self, topic: str, payload: bytes) -> None:
        self.client.publish(topic, payload, qos=1)

    def drain(self, timeout: float = 20.0) -> None:
        deadline = time.time() + timeout
        while self.client.want_write() and time.time() < deadline:
            time.sleep(0.05)

    def close(self) -> None:
        self.drain()
        self.client.disconnect()
        self.client.loop_stop()
