"""The monitor's MQTT connection (paho-mqtt, an optional extra: ``pip install chainwatch[live]``).

:class:`MqttLink` connects in the background and reconnects with back-off when the broker goes
away (0.1 s doubling to 5 s); subscriptions are made again on every connection.  With MQTT 5 the
session is kept by the broker (``clean_start`` false, ``session_expiry_s``), so frames published
while the monitor was away are delivered when it is back (QoS 1).  Messages are handed to
``on_message(topic, payload, arrival_unix, token)`` from paho's network thread and
acknowledged to the broker only when :meth:`MqttLink.ack` is called with the token, after
processing.  :meth:`MqttLink.publish`
returns the message id; ``on_acked(mid)`` is called when the broker has acknowledged a QoS 1
message (PUBACK): the alarm outbox marks a row sent only then.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from chainwatch.monitor.config import MqttSection

__all__ = ["MqttLink"]

log = logging.getLogger("chainwatch.monitor")


class MqttLink:
    """A kept-up MQTT connection (see the module docstring).

    Parameters
    ----------
    cfg : the ``[mqtt]`` section (a broker URL; not ``embedded``: start the embedded broker
        first and pass its URL).
    client_id : the client id (the broker keeps the session by it).
    topics : topic filters to subscribe to (QoS 1).
    on_message : called with (topic, payload, arrival Unix time, token) for each message;
        :meth:`ack` the token once the message is processed.
    on_acked : called with the message id of each acknowledged QoS 1 publish.
    will : (topic, payload) published by the broker if the connection is lost uncleanly.
    """

    def __init__(self, cfg: MqttSection, client_id: str, topics: list[str],
                 on_message: Callable[[str, bytes, float, tuple[int, int]], None],
                 on_acked: Callable[[int], None] | None = None,
                 will: tuple[str, bytes] | None = None) -> None:
        self.cfg = cfg
        self.topics = list(topics)
        self.on_message = on_message
        self.on_acked = on_acked or (lambda mid: None)
        self.connected = threading.Event()
        self.connects = 0
        self.disconnects = 0
        v5 = cfg.protocol == "5"
        self._v5 = v5
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                                  protocol=mqtt.MQTTv5 if v5 else mqtt.MQTTv311,
                                  clean_session=None if v5 else False, manual_ack=True)
        self.client.max_inflight_messages_set(1000)
        self.client.max_queued_messages_set(0)
        self.client.reconnect_delay_set(min_delay=1, max_delay=2)
        if cfg.username:
            self.client.username_pw_set(cfg.username, cfg.password)
        if will is not None:
            self.client.will_set(will[0], will[1], qos=1, retain=True)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message
        self.client.on_publish = self._on_publish

    # ------------------------------------------------------------------ life
    def start(self) -> None:
        """Connect in the background (and keep connecting)."""
        host, port = self.cfg.host_port
        props = None
        if self._v5:
            props = Properties(PacketTypes.CONNECT)
            props.SessionExpiryInterval = int(self.cfg.session_expiry_s)
            self.client.connect_async(host, port, keepalive=self.cfg.keepalive_s,
                                      clean_start=False, properties=props)
        else:
            self.client.connect_async(host, port, keepalive=self.cfg.keepalive_s)
        self.client.loop_start()

    def stop(self) -> None:
        """Disconnect cleanly and stop the network thread."""
        try:
            self.client.disconnect()
        finally:
            self.client.loop_stop()

    def subscribe(self, topic: str) -> None:
        """Subscribe to ``topic`` (QoS 1) now and on every later connection."""
        if topic not in self.topics:
            self.topics.append(topic)
            if self.connected.is_set():
                self.client.subscribe(topic, qos=1)

    def unsubscribe(self, topic: str) -> None:
        """No more messages of ``topic``."""
        if topic in self.topics:
            self.topics.remove(topic)
            if self.connected.is_set():
                self.client.unsubscribe(topic)

    def wait_connected(self, timeout: float) -> bool:
        return self.connected.wait(timeout)

    # ------------------------------------------------------------------ paho callbacks
    def _on_connect(self, client, userdata, flags, reason_code, properties=None) -> None:
        if reason_code.is_failure:
            log.warning("mqtt: connection refused (%s)", reason_code)
            return
        self.connects += 1
        log.info("mqtt: connected to %s:%d (%s)", *self.cfg.host_port,
                 "session resumed" if flags.session_present else "new session")
        for t in self.topics:
            client.subscribe(t, qos=1)
        self.connected.set()

    def _on_disconnect(self, client, userdata, flags, reason_code, properties=None) -> None:
        self.connected.clear()
        self.disconnects += 1
        log.warning("mqtt: disconnected (%s); reconnecting with back-off", reason_code)

    def _on_message(self, client, userdata, msg) -> None:
        self.on_message(msg.topic, msg.payload, time.time(), (msg.mid, msg.qos))

    def ack(self, token: tuple[int, int]) -> None:
        """Acknowledge a received message (``token`` as handed to ``on_message``) once it is
        processed: until then the broker keeps it, and gives it again to a monitor
        restarted after a crash."""
        mid, qos = token
        if qos > 0:
            self.client.ack(mid, qos)

    def _on_publish(self, client, userdata, mid, reason_code=None, properties=None) -> None:
        self.on_acked(mid)

    # ------------------------------------------------------------------ out
    def publish(self, topic: str, payload: bytes, *, qos: int = 0, retain: bool = False
                ) -> int | None:
        """Publish; the message id (None when not connected: nothing was sent)."""
        if not self.connected.is_set():
            return None
        info = self.client.publish(topic, payload, qos=qos, retain=retain)
        if info.rc != mqtt.MQTT_ERR_SUCCESS:
            return None
        return info.mid
