"""The monitor's OPC UA source against a real asyncua server on a free port (the node layout of
:mod:`chainwatch.monitor.opcua`, served by :mod:`chainwatch.monitor.opcua_server`): the alarms
in the store are those of ``detect`` on the same recordings, a server restart mid-stream is
survived with the frames it cost counted as one gap, and the ``replay`` command's refusals."""

from __future__ import annotations

import time

import numpy as np
import pytest
from click.testing import CliRunner

from _golden import recording, specs
from _live import broker
from _monitor_feed import compare, frames_of
from chainwatch.cli import cli
from chainwatch.detection.alarms import Alarm
from chainwatch.errors import ConfigError
from chainwatch.monitor.broker import free_port
from chainwatch.monitor.config import config_from_dict
from chainwatch.monitor.opcua import FrameAssembler, OpcuaSource
from chainwatch.monitor.opcua_server import FrameServer, replay_to_opcua
from chainwatch.monitor.runner import frame_channels
from chainwatch.monitor.store import AlarmStore
from test_monitor_live import _Running as _InThread

SPECS = {s["name"]: s for s in specs()}
ALARM_FIELDS = set(Alarm.__dataclass_fields__)
SPEED = 2.0


def _config(mq, det, urls: dict[str, str], store):
    sensors = [",".join(map(str, det.sensors["left"])),
               "right:" + ",".join(map(str, det.sensors["right"]))]
    return config_from_dict({
        "monitor": {"name": "m1", "store": str(store), "heartbeat_s": 0.2, "stale_s": 5.0},
        "mqtt": {"url": mq.url, "protocol": mq.protocol},
        "conveyor": [{"id": cid, "conveyor": "paper_lab", "sensors": sensors,
                      "source": "opcua", "opcua_url": url} for cid, url in urls.items()]})


class _Running(_InThread):
    """A monitor in a thread of the test process, its OPC UA sources subscribed."""

    def __init__(self, cfg, store, det):
        super().__init__(cfg, store, det)
        self.wait_connected(1)

    def wait_connected(self, connects: int, timeout: float = 30.0) -> None:
        """Until each OPC UA source is connected, for the ``connects``-th time at least."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            if all(s.connected.is_set() and s.counts["connects"] >= connects
                   for s in self.mon.opcua.values()):
                return
            time.sleep(0.02)
        raise AssertionError(f"OPC UA sources not connected: "
                             f"{ {c: dict(s.counts) for c, s in self.mon.opcua.items()} }")


def _serve(server, feeds, *, epoch0, during=None) -> dict[str, list[int]]:
    """Publish each conveyor's frames when due (:data:`SPEED` x real time, interleaved by
    data time); ``during(t_data)`` is called before each frame and returns the wall time
    until which the frames due are dropped (the PLC serving while no client listens), or
    None.  Returns the sequence numbers dropped, by conveyor."""
    order = sorted(((f.t_end, cid, f) for cid, frames in feeds.items() for f in frames),
                   key=lambda x: (x[0], x[1]))
    dropped: dict[str, list[int]] = {cid: [] for cid in feeds}
    start = time.time()
    until = 0.0
    for t_end, cid, f in order:
        due = start + (t_end - epoch0) / SPEED
        if due > time.time():
            time.sleep(due - time.time())
        if during is not None:
            until = during(t_end - epoch0) or until
        if due < until:
            dropped[cid].append(f.seq)
            continue
        server.publish(cid, f)
    return dropped


def _stored(store, cid):
    return [Alarm(**{k: v for k, v in a.alarm.items() if k in ALARM_FIELDS})
            for a in store.alarms(conveyor=cid)]


@pytest.fixture
def mqtt(tmp_path):
    b = broker(tmp_path / "broker")
    yield b
    b.stop()


def test_alarms_from_an_opcua_server_are_those_of_detect(paper_lab_det15, mqtt, tmp_path):
    det = paper_lab_det15
    names = {"cw-01": "q15_f0", "cw-02": "q15_nominal0"}
    recs = {cid: recording(SPECS[n], det) for cid, n in names.items()}
    want = {cid: det.run(r).alarms for cid, r in recs.items()}
    assert [a.type for a in want["cw-01"]] == ["breakage"] and want["cw-02"] == []
    url = f"opc.tcp://127.0.0.1:{free_port()}"
    channels = frame_channels(det.sensors)
    server = FrameServer(url, {cid: (channels, det.dt) for cid in names}).start()
    epoch0 = float(np.floor(time.time()))
    try:
        with AlarmStore(tmp_path / "alarms.sqlite") as store:
            run = _Running(_config(mqtt, det, dict.fromkeys(names, url), tmp_path / "x"),
                           store, det)
            dropped = _serve(server, {cid: frames_of(r, det.sensors, epoch0=epoch0)
                                      for cid, r in recs.items()}, epoch0=epoch0)
            n_frames = {cid: -(-r.time.size // 20) for cid, r in recs.items()}
            run.wait_frames(n_frames)
            time.sleep(0.5)
            run.stop()
            for cid in names:
                counts = run.mon.runners[cid].counts
                assert dropped[cid] == []
                assert counts["frames"] == n_frames[cid], dict(counts)
                assert counts["samples"] == recs[cid].time.size
                assert counts["gaps"] == counts["duplicate"] == counts["reordered"] == 0
                assert compare(_stored(store, cid), want[cid], epoch0) == [], cid
            assert store.pending(limit=None) == []
    finally:
        server.stop()
    assert run.mon.runners["cw-01"].latched is not None  # by its breakage
    assert run.mon.runners["cw-02"].latched is None
    src = run.mon.opcua["cw-01"]
    assert src.counts["connects"] == 1 and src.counts["disconnects"] == 0


def test_server_restart_mid_stream_is_survived_and_its_frames_counted_as_one_gap(
        paper_lab_det15, mqtt, tmp_path):
    det = paper_lab_det15
    rec = recording(SPECS["q15_nominal0"], det)  # 8 s
    assert det.run(rec).alarms == []
    url = f"opc.tcp://127.0.0.1:{free_port()}"
    server = FrameServer(url, {"cw-01": (frame_channels(det.sensors), det.dt)}).start()
    epoch0 = float(np.floor(time.time()))
    done = []

    def during(t):
        if t >= 1.5 and not done:  # the server away; the frames due until the client is
            done.append(t)         # back are lost
            server.restart(down_s=0.5)
            run.wait_connected(2)
            return time.time()
        return None

    try:
        with AlarmStore(tmp_path / "alarms.sqlite") as store:
            run = _Running(_config(mqtt, det, {"cw-01": url}, tmp_path / "x"), store, det)
            dropped = _serve(server, {"cw-01": frames_of(rec, det.sensors, epoch0=epoch0)},
                             epoch0=epoch0, during=during)["cw-01"]
            total = -(-rec.time.size // 20)
            run.wait_frames({"cw-01": total - len(dropped)})
            time.sleep(0.5)
            run.stop()
            assert store.alarms() == []
    finally:
        server.stop()
    counts = run.mon.runners["cw-01"].counts
    src = run.mon.opcua["cw-01"]
    assert done and 0 < len(dropped) < total / 2, (done, len(dropped))
    assert dropped == list(range(dropped[0], dropped[-1] + 1))
    assert src.counts["connects"] == 2 and src.counts["disconnects"] == 1, dict(src.counts)
    assert counts["frames"] == total - len(dropped), dict(counts)
    assert counts["gaps"] == 1 and counts["gap_frames"] == len(dropped), dict(counts)
    assert counts["gap_samples"] == 20 * len(dropped)
    # on subscribing again the server notifies the frame it still holds: a duplicate, or the
    # last frame before the restart if the old connection lost its notification (taken once
    # either way: the frame count above)
    assert counts["duplicate"] <= 1, dict(counts)
    assert run.mon.runners["cw-01"].state["state"] == "running"  # armed again after the gap


def test_replay_serves_a_recording_frame_by_frame(paper_lab_det15):
    """``replay --opcua``'s server (:func:`replay_to_opcua`) read by the monitor's client: the
    frames from its first connection on, each once and in order, with the recording's values
    at its sample times, to the last partial frame."""
    det = paper_lab_det15
    rec = recording(SPECS["q15_f0"], det)
    sensors = {"left": det.sensors["left"][:3], "right": det.sensors["right"][-2:]}
    channels = frame_channels(sensors)
    url = f"opc.tcp://127.0.0.1:{free_port()}"
    got = []
    src = OpcuaSource(url, "cw-07", channels, got.append, backoff_s=(0.05, 0.1)).start()
    try:
        sent = replay_to_opcua(rec, url, "cw-07", det.sensors, frame_channels(det.sensors),
                               speed=SPEED, linger_s=0.5)
    finally:
        src.stop()
    total = -(-rec.time.size // 20)
    assert sent == total
    seqs = [f.seq for f in got]
    assert seqs == list(range(seqs[0], total)) and len(seqs) > total / 2, seqs[:3]
    want = {f.seq: f for f in frames_of(rec, sensors, epoch0=0.0)}
    for f in got:
        assert f.channels == channels and f.dt == det.dt
        assert np.array_equal(f.values, want[f.seq].values, equal_nan=True), f.seq
    steps = np.diff([f.t0 for f in got])
    assert np.allclose(steps, 20 * det.dt, rtol=0, atol=1e-6)  # Unix times a frame apart


def test_the_assembler_pairs_a_frames_variables_by_their_timestamp():
    """Notifications grouped by variable (as one publish carries several frames), one frame's
    Values never arriving: the others whole and in order, that one given up."""
    served = ("b", "a", "c")
    asm = FrameAssembler(served, ("a", "c"), 0.001)
    rows = {s: np.arange(6.0).reshape(2, 3) + 10 * s for s in range(5)}
    out = []
    for name in ("T0", "Values", "Seq"):
        for s in range(5):
            if name == "Values" and s == 2:
                continue
            value = {"T0": 100.0 + 0.002 * s, "Values": rows[s].ravel().tolist(), "Seq": s}
            out.append(asm.take(name, value[name], 1000 + s))
    frames = [f for f in out if f is not None]
    assert [f.seq for f in frames] == [0, 1, 3, 4]
    assert frames[2].values.tolist() == rows[3][:, [1, 2]].tolist()
    assert frames[2].channels == ("a", "c") and frames[2].t0 == 100.0 + 0.002 * 3
    assert asm.counts["incomplete"] == 1 and asm.parts == {}
    with pytest.raises(ConfigError, match=r"lack \['d'\]"):
        FrameAssembler(served, ("a", "d"), 0.001)


@pytest.mark.parametrize("args, message", [
    (["--mqtt", "mqtt://127.0.0.1:1883", "--opcua", "opc.tcp://127.0.0.1:4840"],
     "error: --mqtt and --opcua: give one of them"),
    (["--opcua", "http://127.0.0.1:4840"],
     "error: --opcua: 'http://127.0.0.1:4840' is not opc.tcp://HOST[:PORT]"),
    (["--opcua", "opc.tcp://127.0.0.1:99999"], "error: --opcua: bad port in"),
    (["--opcua", "opc.tcp://:4840"], "error: --opcua: 'opc.tcp://:4840' is not opc.tcp://"),
])
def test_replay_refuses_two_targets_and_a_bad_opcua_url(tmp_path, args, message):
    res = CliRunner().invoke(cli, ["replay", str(tmp_path / "rec.csv"), *args])
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith(message) and res.stderr.count("\n") == 1, res.stderr


def test_an_opcua_conveyor_needs_an_opc_tcp_url():
    base = {"id": "cw-01", "conveyor": "paper_lab", "sensors": ["1"], "source": "opcua"}
    for extra, message in (({}, r"conveyor\[0\]\.opcua_url: an opcua source needs"),
                           ({"opcua_url": "mqtt://plc:4840"},
                            r"conveyor\[0\]\.opcua_url: 'mqtt://plc:4840' is not opc\.tcp")):
        with pytest.raises(ConfigError, match=message):
            config_from_dict({"conveyor": [{**base, **extra}]})
