"""Real MQTT brokers for the live-path tests: Mosquitto on a free port (the ``mosquitto``
binary where it is installed), else the embedded amqtt broker (MQTT 3.1.1 only)."""

from __future__ import annotations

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
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\n"
            f"persistence true\npersistence_location {self.folder}/\n"
            "autosave_interval 1\nmax_queued_messages 0\nmax_inflight_messages 0\n"
            "set_tcp_nodelay true\n")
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
