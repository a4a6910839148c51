"""The live monitor: throughput per core, end-to-end alarm latency, memory over a long replay.

paper_lab, both chains with q = 15 sensors each, four drive channels, 1 kHz, 20 ms frames; the
detector of the golden set (``tests/_golden.py``).  Three parts (``--parts``):

``throughput``
    ``--conveyors`` conveyors' binary frames decoded, put in order and run through the
    streaming detector in one process (:class:`~chainwatch.monitor.runner.ConveyorRunner`, no
    broker), one frame of each conveyor in turn, and five at a time (a monitor 100 ms behind
    takes the frames that waited as one push); cost per conveyor-sample against
    :meth:`Detector.run_batch` on the same recording in the same process, and the conveyors
    one core keeps up with in real time (1 / (cost x 1 kHz)).  Goal >= 50.
``latency``
    ``chainwatch monitor`` in its own process on a private Mosquitto, ``--conveyors`` conveyors
    replayed at real time (breakages at staggered times on all but three, which run nominal);
    for every alarm the *added* latency: its arrival on the broker (a subscriber here) less
    the moment the frame that decided it was published (its ``extra.decided_at``: an alarm's
    classification reads samples after its ``time``); the detector's own delay in the data's
    time (fault to the alarm's time, and to the deciding frame); the alarms against
    :meth:`Detector.run` on the same recordings.  Goal: p99 <= 50 ms.
``memory``
    the monitor's resident memory over ``--hours`` of one conveyor's nominal running replayed
    at ``--speed`` x (a 60 s nominal recording played again and again, times and sequence
    numbers running on: the joins are steps in the data, alarms there are not the point);
    RSS after the warm-up (the first 10 % of the data) against at the end.  Goal: within 10 %.

Run: ``python benchmarks/bench_monitor.py [--parts throughput,latency,memory]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _golden import paper_lab_detector
from _live import MOSQUITTO, Listener, Mosquitto, Publisher
from _monitor_feed import compare, frames_of
from chainwatch.detection.alarms import Alarm
from chainwatch.monitor.frames import Frame, encode_binary
from chainwatch.monitor.runner import ConveyorRunner
from chainwatch.prototype import simulate

GOAL_CONVEYORS = 50
GOAL_P99_S = 0.050
ALARM_FIELDS = set(Alarm.__dataclass_fields__)


def _note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def throughput(det, conveyors: int, seconds: float) -> None:
    rec = simulate(det.conveyor, seconds, 1000.0, 7, sensors=det.sensors)
    payloads = [encode_binary(f) for f in frames_of(rec, det.sensors)]
    t = time.perf_counter()
    det.run_batch(rec)
    batch = (time.perf_counter() - t) / rec.time.size
    print(f"throughput ({conveyors} conveyors x {seconds:g} s, load average "
          f"{os.getloadavg()[0]:.2f}):")
    print(f"  run_batch            {batch * 1e6:8.1f} us/conveyor-sample")
    for waiting in (1, 5):
        runners = [ConveyorRunner(f"cw-{i:02d}", det, on_alarm=lambda *a: None)
                   for i in range(conveyors)]
        t = time.perf_counter()
        for a in range(0, len(payloads), waiting):
            for r in runners:
                r.take_many(payloads[a:a + waiting], 0.0)
        live = (time.perf_counter() - t) / (rec.time.size * conveyors)
        per_core = 1.0 / (live * 1000.0)
        what = ("each frame as it comes" if waiting == 1 else
                f"{waiting} frames waiting ({waiting * 20} ms behind)")
        print(f"  monitor, {what}: {live * 1e6:.1f} us/conveyor-sample "
              f"({live / batch:.2f} x run_batch): {per_core:.0f} conveyors per core in real "
              f"time (goal >= {GOAL_CONVEYORS}: "
              f"{'met' if per_core >= GOAL_CONVEYORS else 'not met'})")


def _write_config(folder: Path, det, url: str, ids: list[str]) -> Path:
    cal = folder / "cal.json"
    det.calibration.save_with_bank(cal, det.raw_bank)
    left = ",".join(map(str, det.sensors["left"]))
    right = "right:" + ",".join(map(str, det.sensors["right"]))
    text = (f'[monitor]\nname = "bench"\nstore = "alarms.sqlite"\nheartbeat_s = 1.0\n'
            f'[mqtt]\nurl = "{url}"\n')
    for cid in ids:
        text += (f'[[conveyor]]\nid = "{cid}"\nconveyor = "paper_lab"\ncalibration = '
                 f'"cal.json"\nsensors = ["{left}", "{right}"]\n')
    conf = folder / "monitor.toml"
    conf.write_text(text)
    return conf


def _start_monitor(folder: Path, conf: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-c", "from chainwatch.cli import main; main()", "monitor",
           str(conf), "--log-level", "warning"]
    return subprocess.Popen(cmd, cwd=folder, stdout=subprocess.DEVNULL,
                            stderr=open(folder / "monitor.log", "w"))


def latency(det, conveyors: int, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    ids = [f"cw-{i:02d}" for i in range(conveyors)]
    recs, faults = {}, {}
    for i, cid in enumerate(ids):
        nominal = i >= conveyors - 3
        side = "left" if i % 2 == 0 else "right"
        f = [] if nominal else [f"breakage:{side}:{5 + 13 * i}@{3.01 + 0.05 * i:.2f}"]
        recs[cid] = simulate(det.conveyor, 6.0, 1000.0, 100 + i, sensors=det.sensors,
                             faults=f)
        faults[cid] = f
    want = {cid: det.run(r).alarms for cid, r in recs.items()}
    broker = Mosquitto(folder / "broker").start()
    listener = Listener(broker.url)
    proc = _start_monitor(folder, _write_config(folder, det, broker.url, ids))
    if not listener.wait_for("/monitor/bench/heartbeat", 1, 300):
        raise SystemExit(f"monitor did not start: {(folder / 'monitor.log').read_text()}")
    epoch0 = float(np.floor(time.time())) + 1.0
    feeds = {cid: frames_of(r, det.sensors, epoch0=epoch0) for cid, r in recs.items()}
    order = sorted(((f.t_end, cid, f) for cid, fr in feeds.items() for f in fr),
                   key=lambda x: (x[0], x[1]))
    published: dict[tuple[str, int], float] = {}
    pub = Publisher(broker.url)
    for t_end, cid, f in order:
        wait = t_end - time.time()
        if wait > 0:
            time.sleep(wait)
        pub.send(f"chainwatch/{cid}/frames", encode_binary(f, value_size=8))
        published[(cid, f.seq)] = time.time()
    pub.close()
    n_want = sum(len(a) for a in want.values())
    listener.wait_for("/alarms", n_want, 30)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    proc.wait(30)
    added, lines, decide, raised = [], [], [], []
    for cid in ids:
        got = [p for _, p, _ in listener.json(f"/{cid}/alarms") if p["event"] == "raised"]
        arrivals = [a for _, p, a in listener.json(f"/{cid}/alarms") if p["event"] == "raised"]
        alarms = [Alarm(**{k: v for k, v in p["alarm"].items() if k in ALARM_FIELDS})
                  for p in got]
        diff = compare(alarms, want[cid], epoch0)
        lines.append(f"  {cid}: {faults[cid] or 'nominal'}: {len(alarms)} alarm(s)"
                     + (f", DIFFERENT from detect: {diff}" if diff else ", same as detect"))
        for a, p, arrived in zip(alarms, got, arrivals, strict=True):
            decided = p["alarm"]["extra"]["decided_at"]  # the end of the deciding frame
            seq = round((decided - epoch0) / 0.02) - 1
            added.append(arrived - published[(cid, seq)])
            if faults[cid]:
                onset = float(faults[cid][0].rsplit("@", 1)[1])
                decide.append(decided - epoch0 - onset)
                raised.append(a.time - epoch0 - onset)
    listener.close()
    broker.stop()
    print(f"latency ({conveyors} conveyors at real time, load average "
          f"{os.getloadavg()[0]:.2f}):")
    for line in lines:
        print(line)
    if added:
        a = np.array(added) * 1e3
        p99 = float(np.percentile(a, 99))
        print(f"  added latency over {a.size} alarms: median {np.median(a):.1f} ms, p99 "
              f"{p99:.1f} ms, max {a.max():.1f} ms (goal p99 <= {GOAL_P99_S * 1e3:.0f} ms: "
              f"{'met' if p99 <= GOAL_P99_S * 1e3 else 'not met'})")
    if decide:
        print(f"  the detector's delay, data time from the fault: raised (the alarm's time) "
              f"median {np.median(raised) * 1e3:.0f} ms, decided (its classification's data "
              f"in) median {np.median(decide) * 1e3:.0f} ms, max {max(decide) * 1e3:.0f} ms")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def memory(det, hours: float, speed: float, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rec = simulate(det.conveyor, 60.0, 1000.0, 5, sensors=det.sensors)
    base = frames_of(rec, det.sensors)[: 60 * 50]  # 60 s of 20 ms frames
    broker = Mosquitto(folder / "broker").start()
    proc = _start_monitor(folder, _write_config(folder, det, broker.url, ["cw-00"]))
    listener = Listener(broker.url)
    if not listener.wait_for("/monitor/bench/heartbeat", 1, 300):
        raise SystemExit(f"monitor did not start: {(folder / 'monitor.log').read_text()}")
    total = int(hours * 3600 * 50)
    warm = total // 10
    pub = Publisher(broker.url)
    epoch0 = time.time()
    start = time.time()
    rss: list[tuple[int, float]] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            rss.append((len(rss), _rss_mb(proc.pid)))
            stop.wait(2.0)

    threading.Thread(target=sample, daemon=True).start()
    rss_warm = None
    for k in range(total):
        f = base[k % len(base)]
        g = Frame(k, epoch0 + k * 0.02, f.dt, f.channels, f.values)
        wait = start + (k + 1) * 0.02 / speed - time.time()
        if wait > 0:
            time.sleep(wait)
        pub.send("chainwatch/cw-00/frames", encode_binary(g))
        if k == warm:
            rss_warm = _rss_mb(proc.pid)
        if k % (total // 20) == 0:
            _note(f"  memory: frame {k}/{total}, RSS {_rss_mb(proc.pid):.0f} MB")
    pub.close()
    # until the monitor has taken every frame (its heartbeat counts them)
    deadline = time.time() + 600
    while time.time() < deadline:
        beats = listener.json("/monitor/bench/heartbeat")
        done = beats and beats[-1][1]["conveyors"]["cw-00"]["counts"].get("frames", 0) >= total
        if done:
            break
        time.sleep(1.0)
    rss_end = _rss_mb(proc.pid)
    stop.set()
    counts = listener.json("/monitor/bench/heartbeat")[-1][1]["conveyors"]["cw-00"]["counts"]
    proc.send_signal(signal.SIGTERM)
    proc.wait(30)
    listener.close()
    broker.stop()
    growth = (rss_end - rss_warm) / rss_warm
    print(f"memory ({hours:g} h of data at {speed:g} x, {time.time() - start:.0f} s wall): RSS "
          f"{rss_warm:.0f} MB after warm-up, {rss_end:.0f} MB at the end ({growth:+.1%}; goal "
          f"within 10 %: {'met' if abs(growth) <= 0.10 else 'not met'}); frames {counts}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="throughput,latency,memory")
    ap.add_argument("--conveyors", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--speed", type=float, default=20.0)
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    if parts & {"latency", "memory"} and MOSQUITTO is None:
        print("latency and memory need the mosquitto binary; not installed: skipped")
        parts -= {"latency", "memory"}
    _note("calibrating the golden detector (about 1-2 min)")
    det = paper_lab_detector(15)
    folder = Path(tempfile.mkdtemp(prefix="bench_monitor_"))
    try:
        if "throughput" in parts:
            throughput(det, args.conveyors, args.seconds)
        if "latency" in parts:
            latency(det, args.conveyors, folder / "latency")
        if "memory" in parts:
            memory(det, args.hours, args.speed, folder / "memory")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
