"""Cost of the streaming detector per conveyor-sample against the whole-array run.

paper_lab, both chains with q = 15 sensors each, four drive channels, 1 kHz; the detector of
the golden set (``tests/_golden.py``: calibrated on 4 x 20 s nominal runs).  One nominal
recording of ``--seconds`` is run by :meth:`Detector.run_batch` (whole arrays), by
:meth:`Detector.run` (the stream pushed the whole recording) and by the stream in pushes of
each ``--chunks`` size (20 = the 20 ms frames of a live monitor); every time is the best of
``--repeats`` (the machine is shared), in us per conveyor-sample.  Goal: <= 20 us in 20-sample
pushes (one core then monitors 50 conveyors in real time).
Run: ``python benchmarks/bench_stream.py``.
"""

from __future__ import annotations

import argparse
import os
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _golden import paper_lab_detector
from chainwatch.detection.stream import recording_chunks
from chainwatch.prototype import simulate

GOAL_US = 20.0


def _best(fn, repeats: int) -> float:
    return min(timeit.repeat(fn, number=1, repeat=repeats))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--chunks", default="1000,250,20,1")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    det = paper_lab_detector(15)
    rec = simulate(det.conveyor, args.seconds, 1000.0, 7, sensors=det.sensors)
    t_len = rec.time.size

    def streamed(size: int):
        def go():
            stream = det.stream()
            for chunk in recording_chunks(rec, det.sensors, size):
                stream.push(*chunk)
            stream.close()
        return go

    us = {"run_batch": _best(lambda: det.run_batch(rec), args.repeats) / t_len * 1e6,
          "run (stream, whole)": _best(lambda: det.run(rec), args.repeats) / t_len * 1e6}
    for size in (int(c) for c in args.chunks.split(",")):
        us[f"stream, pushes of {size}"] = _best(streamed(size), args.repeats) / t_len * 1e6
    print(f"load average {os.getloadavg()[0]:.2f}; {t_len} samples, 2 x 15 sensors + 4 drive")
    for name, v in us.items():
        print(f"  {name:24s} {v:8.1f} us/sample  ({v / us['run_batch']:.2f} x run_batch)")
    frame = us.get("stream, pushes of 20")
    if frame is not None:
        print(f"goal <= {GOAL_US:g} us/sample in 20-sample pushes: "
              f"{'met' if frame <= GOAL_US else 'not met'} ({frame:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
