"""The monitor end to end over a real MQTT broker (a private Mosquitto on a free port, or the
embedded broker where Mosquitto is not installed): frames published as a face would, alarms on
the broker and in the store, and the faults of the system itself (broker restart, monitor
killed with SIGKILL, malformed-frame storm, duplicated and reordered frames)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest

from _golden import recording, specs
from _live import Listener, Publisher, broker
from _monitor_feed import compare, frames_of, shuffled
from chainwatch.detection.alarms import Alarm
from chainwatch.monitor.broker import free_port
from chainwatch.monitor.config import config_from_dict
from chainwatch.monitor.frames import encode_binary, encode_json
from chainwatch.monitor.service import Monitor
from chainwatch.monitor.store import AlarmStore
from chainwatch.prototype import simulate

SPECS = {s["name"]: s for s in specs()}
ALARM_FIELDS = set(Alarm.__dataclass_fields__)


def _sensor_specs(det) -> list[str]:
    return [",".join(map(str, det.sensors["left"])),
            "right:" + ",".join(map(str, det.sensors["right"]))]


def _config(url, protocol, det, ids, store, **monitor):
    return config_from_dict({
        "monitor": {"name": "m1", "store": str(store), "heartbeat_s": 0.2, "stale_s": 5.0,
                    **monitor},
        "mqtt": {"url": url, "protocol": protocol},
        "conveyor": [{"id": i, "conveyor": "paper_lab", "sensors": _sensor_specs(det)}
                     for i in ids]})


class _Running:
    """A monitor in a thread of the test process."""

    def __init__(self, cfg, store, det):
        self.mon = Monitor(cfg, store, detectors={f.id: det for f in cfg.conveyor})
        self.mon.start()
        self.thread = threading.Thread(target=self.mon.run, daemon=True)
        self.thread.start()
        assert self.mon.link.wait_connected(10)

    def wait_frames(self, frames: dict[str, int], timeout: float = 240.0) -> None:
        """Until each conveyor has taken its ``frames`` in order (the monitor may lag)."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            if all(self.mon.runners[c].counts["frames"] >= n for c, n in frames.items()):
                return
            time.sleep(0.05)

    def stop(self):
        self.mon.stop()
        self.thread.join(30)
        self.mon.close()


def _play(pub, feeds, speed, *, epoch0, during=None, payload=None):
    """Publish each conveyor's frames when due (``speed`` x real time, interleaved by data
    time); ``during(t_data)`` is called before each frame (to break things on the way)."""
    payload = payload or (lambda f: encode_binary(f, value_size=8))
    order = sorted(((f.t_end, cid, f) for cid, frames in feeds.items() for f in frames),
                   key=lambda x: (x[0], x[1]))
    start = time.time()
    for t_end, cid, f in order:
        wait = start + (t_end - epoch0) / speed - time.time()
        if wait > 0:
            time.sleep(wait)
        if during is not None:
            during(t_end - epoch0)
        pub.send(f"chainwatch/{cid}/frames", payload(f))


def _raised(listener, cid):
    return [p for _, p, _ in listener.json(f"/{cid}/alarms") if p["event"] == "raised"]


def _as_alarms(payloads):
    return [Alarm(**{k: v for k, v in p["alarm"].items() if k in ALARM_FIELDS})
            for p in payloads]


@pytest.fixture
def mqtt(tmp_path):
    b = broker(tmp_path / "broker")
    yield b
    b.stop()


def test_alarms_on_the_broker_and_in_the_store_are_those_of_detect(paper_lab_det15, mqtt,
                                                                    tmp_path):
    det = paper_lab_det15
    names = {"cw-01": "q15_f0", "cw-02": "q15_nominal0", "cw-03": "q15_f5", "cw-04": "q15_f13"}
    recs = {cid: recording(SPECS[n], det) for cid, n in names.items()}
    want = {cid: det.run(r).alarms for cid, r in recs.items()}
    epoch0 = float(np.floor(time.time()))
    listener = Listener(mqtt.url, mqtt.protocol)
    with AlarmStore(tmp_path / "alarms.sqlite") as store:
        port = free_port()
        run = _Running(_config(mqtt.url, mqtt.protocol, det, list(names), tmp_path / "x",
                               metrics_port=port), store, det)
        pub = Publisher(mqtt.url, mqtt.protocol)
        _play(pub, {cid: frames_of(r, det.sensors, epoch0=epoch0) for cid, r in recs.items()},
              speed=2.0, epoch0=epoch0)
        pub.close()
        run.wait_frames({cid: -(-r.time.size // 20) for cid, r in recs.items()})
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as resp:
            metrics = resp.read().decode()
        for cid, r in recs.items():
            assert f'chainwatch_frames_total{{conveyor="{cid}"}} {-(-r.time.size // 20)}.0' \
                in metrics
            assert f'chainwatch_samples_total{{conveyor="{cid}"}} {r.time.size}.0' in metrics
        assert 'chainwatch_alarms_total{conveyor="cw-01",type="breakage"} 1.0' in metrics
        n_want = sum(len(v) for v in want.values())
        listener.wait_for("/alarms", n_want, 20)
        time.sleep(0.5)
        run.stop()
        for cid in names:
            got = _raised(listener, cid)
            assert compare(_as_alarms(got), want[cid], epoch0) == [], cid
            stored = store.alarms(conveyor=cid)
            assert sorted(a.alarm_id for a in stored) == sorted(p["alarm"]["id"] for p in got)
        assert store.pending(limit=None) == []  # every outbox row acknowledged by the broker
    states = {t.split("/")[1]: p for t, p, _ in listener.json("/state")}
    assert states["cw-01"]["state"] == "alarm" and states["cw-02"]["state"] == "running"
    assert states["cw-04"]["sensor_faults"] and states["cw-04"]["state"] == "running"
    layout = [p for _, p, _ in listener.json("/cw-01/layout")][-1]
    assert len(layout["points_m"]) == det.conveyor.n and layout["points_m"][0] >= 0
    tension = [p for _, p, _ in listener.json("/cw-02/tension")]
    times = [p["time_unix"] - epoch0 for p in tension]
    assert len(tension) >= 0.8 * 10 * recs["cw-02"].time[-1], times  # 10 Hz of data time
    beats = [p for _, p, _ in listener.json("/monitor/m1/heartbeat")]
    assert beats[-1]["state"] == "offline"  # said on stopping
    n_frames = -(-recs["cw-02"].time.size // 20)
    assert [b for b in beats if b["state"] == "online"][-1]["conveyors"]["cw-02"]["counts"][
        "frames"] == n_frames
    listener.close()


def test_broker_restart_while_the_alarm_is_raised_loses_and_duplicates_nothing(
        paper_lab_det15, mqtt, tmp_path):
    det = paper_lab_det15
    rec = recording(SPECS["q15_f0"], det)  # a breakage at 3.01 s, alarm at 3.021 s
    want = det.run(rec).alarms
    epoch0 = float(np.floor(time.time()))
    listener = Listener(mqtt.url, mqtt.protocol)
    done = []

    def during(t):
        if t >= 2.9 and not done:  # down from 2.9 s to about 4 s of the data
            done.append(t)
            mqtt.restart(down_s=1.0)

    with AlarmStore(tmp_path / "alarms.sqlite") as store:
        run = _Running(_config(mqtt.url, mqtt.protocol, det, ["cw-01"], tmp_path / "x"),
                       store, det)
        pub = Publisher(mqtt.url, mqtt.protocol)
        _play(pub, {"cw-01": frames_of(rec, det.sensors, epoch0=epoch0)}, speed=1.0,
              epoch0=epoch0, during=during)
        pub.close()
        run.wait_frames({"cw-01": -(-rec.time.size // 20)})
        listener.wait_for("/cw-01/alarms", len(want), 20)
        time.sleep(1.0)
        run.stop()
        got = _raised(listener, "cw-01")
        counts = dict(run.mon.runners["cw-01"].counts)
        assert compare(_as_alarms(got), want, epoch0) == [], (counts, store.alarms())
        assert len({p["alarm"]["id"] for p in got}) == len(got)  # none twice
        assert len(store.alarms(conveyor="cw-01")) == len(want)
        assert store.pending(limit=None) == []
        link = run.mon.link
        assert link.disconnects >= 1 and link.connects >= 2
    listener.close()


def test_a_storm_of_malformed_duplicated_and_reordered_frames(paper_lab_det15, mqtt, tmp_path):
    det = paper_lab_det15
    rec = recording(SPECS["q15_f3"], det)
    want = det.run(rec).alarms
    epoch0 = float(np.floor(time.time()))
    frames = shuffled(frames_of(rec, det.sensors, epoch0=epoch0), window=3, dup=0.2, seed=3)
    listener = Listener(mqtt.url, mqtt.protocol)
    junk = [b"", b"{", b"[]", b"CWF1" + b"\x00" * 10, json.dumps({"seq": 1}).encode(),
            os.urandom(200), b'{"seq": 5, "t0": 0, "dt": 0.001, "values": [[1, 2]]}']
    with AlarmStore(tmp_path / "alarms.sqlite") as store:
        run = _Running(_config(mqtt.url, mqtt.protocol, det, ["cw-01"], tmp_path / "x"),
                       store, det)
        pub = Publisher(mqtt.url, mqtt.protocol)
        sent = {"junk": 0}
        start = time.time()
        for i, f in enumerate(frames):
            wait = start + (f.t_end - epoch0) / 2.0 - time.time()
            if wait > 0:
                time.sleep(wait)
            pub.send("chainwatch/cw-01/frames", encode_json(f) if i % 2 else encode_binary(f))
            for j in range(5):  # five bad payloads for every frame
                pub.send("chainwatch/cw-01/frames", junk[(i + j) % len(junk)])
                sent["junk"] += 1
        pub.close()
        run.wait_frames({"cw-01": -(-rec.time.size // 20)})
        listener.wait_for("/cw-01/alarms", len(want), 20)
        time.sleep(1.0)
        run.stop()
        counts = run.mon.runners["cw-01"].counts
    got = _raised(listener, "cw-01")
    # float32 frames round the readings: the same alarms, severities to float32's rounding
    assert [(a.type, a.side, a.point) for a in _as_alarms(got)] == [
        (a.type, a.side, a.point) for a in want]
    assert counts["malformed"] == sent["junk"]
    assert counts["frames"] == -(-rec.time.size // 20) and counts["gaps"] == 0
    assert counts["duplicate"] == len(frames) - counts["frames"]
    listener.close()


def test_monitor_killed_and_restarted_raises_nothing_twice(paper_lab_det15, mqtt, tmp_path):
    """`chainwatch monitor` in its own process, killed with SIGKILL after its alarm and started
    again: the frames the broker kept for it are processed, the alarm is not raised again."""
    det = paper_lab_det15
    cal = tmp_path / "cal.json"
    det.calibration.save_with_bank(cal, det.raw_bank)
    conf = tmp_path / "monitor.toml"
    left, right = _sensor_specs(det)
    conf.write_text(
        f'[monitor]\nname = "m1"\nstore = "alarms.sqlite"\nheartbeat_s = 0.2\n'
        f'[mqtt]\nurl = "{mqtt.url}"\nprotocol = "{mqtt.protocol}"\n'
        f'[[conveyor]]\nid = "cw-01"\nconveyor = "paper_lab"\ncalibration = "cal.json"\n'
        f'sensors = ["{left}", "{right}"]\n')
    rec = simulate(det.conveyor, 7.0, 1000.0, 44, sensors=det.sensors,
                   faults=["breakage:left:37@3.01"])
    want = det.run(rec).alarms
    assert [a.type for a in want] == ["breakage"]
    epoch0 = float(np.floor(time.time()))
    listener = Listener(mqtt.url, mqtt.protocol)
    cmd = [sys.executable, "-c", "from chainwatch.cli import main; main()", "monitor",
           str(conf), "--log-level", "info"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def start(log):
        return subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                stderr=open(tmp_path / log, "w"))

    proc = start("first.log")
    assert listener.wait_for("/monitor/m1/heartbeat", 1, 120), (tmp_path / "first.log").read_text()
    killed = []

    def during(t):
        if t >= 4.5 and not killed and _raised(listener, "cw-01"):
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            killed.append(start("second.log"))

    pub = Publisher(mqtt.url, mqtt.protocol)
    _play(pub, {"cw-01": frames_of(rec, det.sensors, epoch0=epoch0)}, speed=1.0,
          epoch0=epoch0, during=during)
    pub.close()
    assert killed, "the alarm never reached the broker before 7 s of data"
    second = killed[0]
    deadline = time.time() + 60
    log2 = tmp_path / "second.log"
    while time.time() < deadline and "latched by open alarm" not in log2.read_text():
        time.sleep(0.2)
    second.send_signal(signal.SIGTERM)
    second.wait(30)
    got = _raised(listener, "cw-01")
    assert compare(_as_alarms(got), want, epoch0) == [], (
        [(p["alarm"]["id"], p["at"], p["alarm"]["onset"] - epoch0) for p in got],
        log2.read_text()[-3000:])
    assert "latched by open alarm" in log2.read_text(), log2.read_text()[-2000:]
    with AlarmStore(tmp_path / "alarms.sqlite") as store:
        assert [a.alarm["type"] for a in store.alarms()] == ["breakage"]
        assert store.pending(limit=None) == []
    listener.close()


def test_two_monitors_share_a_fleet_each_conveyor_watched_once(paper_lab_det15, mqtt, tmp_path):
    """Two monitor processes of one group (threads here) on one store: each conveyor's frames
    taken by exactly one of them; when one stops, the other takes its conveyors."""
    if mqtt.protocol != "5":
        pytest.skip("shared subscriptions need an MQTT 5 broker (Mosquitto is not installed; "
                    "the embedded broker speaks 3.1.1)")
    det = paper_lab_det15
    names = {"cw-01": "q15_f0", "cw-02": "q15_nominal0", "cw-03": "q15_f1", "cw-04": "q15_f2"}
    recs = {cid: recording(SPECS[n], det) for cid, n in names.items()}
    want = {cid: det.run(r).alarms for cid, r in recs.items()}
    listener = Listener(mqtt.url, mqtt.protocol)
    store_path = tmp_path / "alarms.sqlite"
    runs = {}
    with AlarmStore(store_path) as s1, AlarmStore(store_path) as s2:
        for name, st in (("m1", s1), ("m2", s2)):
            cfg = _config(mqtt.url, mqtt.protocol, det, list(names), store_path)
            cfg = cfg.model_copy(update={
                "monitor": cfg.monitor.model_copy(update={"name": name}),
                "mqtt": cfg.mqtt.model_copy(update={"shared_group": "fleet"})})
            runs[name] = _Running(cfg, st, det)
        deadline = time.time() + 20
        while time.time() < deadline:
            owned = [r.mon.owned for r in runs.values()]
            if set().union(*owned) == set(names) and not owned[0] & owned[1] and all(owned):
                break
            time.sleep(0.1)
        owned = {n: set(r.mon.owned) for n, r in runs.items()}
        assert set().union(*owned.values()) == set(names) and not owned["m1"] & owned["m2"]
        assert all(owned.values()), owned  # four conveyors spread over both
        time.sleep(0.5)  # the shared subscriptions in place
        epoch0 = float(np.floor(time.time()))
        pub = Publisher(mqtt.url, mqtt.protocol)
        _play(pub, {cid: frames_of(r, det.sensors, epoch0=epoch0) for cid, r in recs.items()},
              speed=3.0, epoch0=epoch0)
        pub.close()
        for name, run in runs.items():
            run.wait_frames({cid: -(-recs[cid].time.size // 20) for cid in owned[name]})
        listener.wait_for("/alarms", sum(len(v) for v in want.values()), 20)
        for cid in names:
            takers = [n for n, r in runs.items() if r.mon.runners[cid].counts["frames"]]
            assert takers == [n for n in owned if cid in owned[n]], (cid, takers)
            assert compare(_as_alarms(_raised(listener, cid)), want[cid], epoch0) == [], cid
        # m1 stops: m2 takes its conveyors
        runs["m1"].stop()
        deadline = time.time() + 10
        while time.time() < deadline and runs["m2"].mon.owned != set(names):
            time.sleep(0.1)
        assert runs["m2"].mon.owned == set(names)
        runs["m2"].stop()
    listener.close()
