"""One conveyor watched live (chainwatch.monitor.runner), without a broker: the alarms of frames
pushed as they arrive (out of order, duplicated, mixed JSON and binary, with malformed payloads
among them) are those of `chainwatch detect` on the recording."""

from __future__ import annotations

import pytest

from _golden import recording, specs
from _monitor_feed import EPOCH0, compare, frames_of, shuffled
from chainwatch.monitor.frames import encode_binary, encode_json
from chainwatch.monitor.runner import ConveyorRunner

SPECS = {s["name"]: s for s in specs()}


def _run(det, frames, *, payloads=True, garbage_every=0, together=1):
    """Frames to a runner; ``together`` payloads at a time (a monitor behind its data)."""
    alarms, states, tensions = [], [], []
    r = ConveyorRunner("cw-01", det, on_alarm=lambda a, k, m: alarms.append((a, k, m)),
                       on_state=states.append, on_tension=tensions.append, reorder_frames=4)
    waiting = []
    for i, f in enumerate(frames):
        if payloads:
            waiting.append(encode_json(f) if i % 3 == 0 else encode_binary(f, value_size=8))
        else:
            r.take_frame(f, 0.0)
        if garbage_every and i % garbage_every == 0:
            waiting.append(b"\x00garbage" * (i % 5))
        if len(waiting) >= together:
            r.take_many(waiting, 0.0)
            waiting = []
    r.take_many(waiting, 0.0)
    r.tick(1e12, 1.0)  # the held frames given out
    return r, alarms, states, tensions


@pytest.mark.parametrize("name, together", [("q15_f0", 1), ("q15_f3", 1), ("q15_f6", 7),
                                            ("q15_f8", 1), ("q15_nominal0", 7)])
def test_live_alarms_are_those_of_the_batch_run(paper_lab_det15, name, together):
    det = paper_lab_det15
    rec = recording(SPECS[name], det)
    want = det.run(rec).alarms
    frames = shuffled(frames_of(rec, det.sensors), window=3, dup=0.1, seed=7)
    r, got, states, tensions = _run(det, frames, garbage_every=9, together=together)
    assert compare([a for a, _, _ in got], want) == []
    n_frames = -(-rec.time.size // 20)
    assert r.counts["frames"] == n_frames and r.counts["samples"] == rec.time.size
    assert r.counts["duplicate"] == len(frames) - n_frames
    assert r.counts["malformed"] == sum(1 for i in range(len(frames)) if i % 9 == 0)
    assert r.counts["gaps"] == 0
    for a, k, metres in got:
        assert k == round(a.onset / det.dt)
        # known only once the data its classification reads is in: at the end of a frame
        decided = a.extra["decided_at"]
        assert a.time <= decided <= a.time + 1.0
        assert metres == pytest.approx(det.conveyor.point_position_m(a.point))
    seen = [s["state"] for s in states]
    assert seen[:2] == ["arming", "running"]
    assert ("alarm" in seen) == any(a.type != "sensor" for a in want)
    # the tension view: every point of both chains, at the decimated rate, near the truth
    assert abs(len(tensions) - rec.time[-1] * 10) <= 2 + 10 * rec.time[-1] * (together > 5)
    last = tensions[-1]
    truth = rec.true_tensions("left")[-1]
    assert len(last["left"]) == det.conveyor.n == len(last["right"])
    if not want:
        err = abs(sum(last["left"]) - truth.sum()) / truth.sum()
        assert err < 0.02, err


def test_a_silent_sensor_is_a_sensor_alarm_not_a_chain_alarm(paper_lab_det15):
    det = paper_lab_det15
    rec = recording(SPECS["q15_nominal0"], det)
    p = det.sensors["left"][4]
    frames = frames_of(rec, det.sensors, silent=(f"tension_left_{p}", 4.0))
    _, got, states, _ = _run(det, frames)
    assert [(a.type, a.subtype, a.side, a.point) for a, _, _ in got] == [
        ("sensor", "sensor-dropout", "left", p)]
    assert got[0][0].onset - EPOCH0 == pytest.approx(4.0, abs=2e-3)
    assert states[-2]["state"] == "running" and states[-2]["sensor_faults"]
    assert states[-1]["state"] == "stale"  # no frame since


def test_a_gap_restarts_the_detection_and_is_counted(paper_lab_det15):
    det = paper_lab_det15
    rec = recording(SPECS["q15_nominal0"], det)
    frames = frames_of(rec, det.sensors)
    lost = frames[150:155]  # 0.1 s at 3 s
    r, got, states, _ = _run(det, [f for f in frames if f not in lost])
    assert got == []
    assert r.counts["gaps"] == 1 and r.counts["gap_frames"] == 5
    assert r.counts["gap_samples"] == 100
    assert [s["state"] for s in states] == ["arming", "running", "arming", "running", "stale"]
