"""Streaming = batch: the detector fed the golden recordings in chunks gives the golden alarms.

Every golden recording (``tests/_golden.py``) is pushed through :meth:`Detector.stream` in
chunks of 250 and 7 samples (and of 1 sample on two of them here, on all in the slow lane);
:meth:`Detector.run` (the whole recording as one chunk) is ``test_golden_alarms``.  Each
alarm must be the golden one field for field and come out of the push that holds its alarm
sample: as soon as the data deciding it has arrived, not later.
"""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest

from _golden import GOLDEN, alarm_fields, differences, recording
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.calibration import calibrate
from chainwatch.detection.campaign import layout
from chainwatch.detection.detector import Detector
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.stream import ROOM, DetectorStream, recording_chunks
from chainwatch.detection.streams import drive_columns
from chainwatch.detection.training import TrainingConfig, build_bank, nominal_recordings
from chainwatch.errors import ConfigError

GOLD = json.loads(GOLDEN.read_text())
#: Recordings pushed one sample at a time in the quick lane: a sensor that freezes (health
#: rule, the channel dropped and the observer run again without it) and a jam (the jam test's
#: stride grid, the long classification).
ONE_BY_ONE = ("q3_f12", "q15_f8")


def _detector(name, det15, det3):
    return det15 if GOLD[name]["spec"]["q"] == 15 else det3


def _streamed(det, rec, size):
    """Alarms of ``rec`` pushed ``size`` samples at a time, each with the samples [a, b) of
    the push that returned it."""
    stream = det.stream()
    out, a = [], 0
    for chunk in recording_chunks(rec, det.sensors, size):
        b = a + chunk[0].size
        out += [(alarm, a, b) for alarm in stream.push(*chunk)]
        a = b
    out += [(alarm, a, a) for alarm in stream.close()]
    return out


def _check(name, det, rec, sizes):
    for size in sizes:
        got = _streamed(det, rec, size)
        assert differences(alarm_fields([g[0] for g in got]), GOLD[name]["alarms"]) == [], size
        for alarm, a, b in got:  # out with the push holding its alarm sample
            k = int(np.searchsorted(rec.time, alarm.time))
            assert a <= k < b, (size, alarm.type, k, a, b)


@pytest.mark.parametrize("name", sorted(GOLD))
def test_the_stream_in_chunks_gives_the_golden_alarms_at_once(name, paper_lab_det15,
                                                               paper_lab_det3):
    det = _detector(name, paper_lab_det15, paper_lab_det3)
    rec = recording(GOLD[name]["spec"], det)
    _check(name, det, rec, (250, 7) + ((1,) if name in ONE_BY_ONE else ()))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(GOLD) - set(ONE_BY_ONE)))
def test_the_stream_one_sample_at_a_time_gives_the_golden_alarms(name, paper_lab_det15,
                                                                  paper_lab_det3):
    det = _detector(name, paper_lab_det15, paper_lab_det3)
    _check(name, det, recording(GOLD[name]["spec"], det), (1,))


@pytest.mark.parametrize("name", ["q3_f10", "q15_f12"])
def test_after_a_dropped_sensor_the_stream_runs_on_as_the_batch_run(name, paper_lab_det15,
                                                                     paper_lab_det3):
    """A bias on a q = 3 sensor (classified), a frozen q = 15 sensor (the health rule): the
    stream in chunks of 7 drops it and runs on; its CUSUM paths and estimates (record mode)
    are those of the whole-array run, before and after."""
    det = _detector(name, paper_lab_det15, paper_lab_det3)
    rec = recording(GOLD[name]["spec"], det)
    ref = det.run_batch(rec)
    assert ref.info["masked"]
    stream = DetectorStream(det, record=True)
    for chunk in recording_chunks(rec, det.sensors, 7):
        stream.push(*chunk)
    stream.close()
    paths = stream.result_arrays(rec.time.size)
    assert {f"{s}:{p}": k for (s, p), k in stream.masked.items()} == ref.info["masked"]
    np.testing.assert_allclose(paths["energy_stat"], ref.energy_stat, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(paths["channel_stat"], ref.channel_stat, rtol=1e-9, atol=1e-9)
    # the stream's own estimates run without the dropped sensor from its onset
    k0 = next(iter(stream.masked.values()))
    side = next(iter(stream.masked))[0]
    mp = det.monitored_point - 1
    np.testing.assert_allclose(paths["tensions"][side][:k0, mp], ref.monitored[side][:k0],
                               rtol=1e-12)


def test_the_stream_holds_a_bounded_history(paper_lab_det15):
    """8 s pushed 20 samples at a time: the buffers hold the history and a fixed room, the
    observer snapshots a few of them, however long the stream runs."""
    det = paper_lab_det15
    rec = recording(GOLD["q15_nominal0"]["spec"], det)
    stream = det.stream()
    sizes = set()
    for chunk in recording_chunks(rec, det.sensors, 20):
        assert stream.push(*chunk) == []
        sizes.add(max(a.shape[0] for a in stream.buf.arrays.values()))
        assert all(len(v) <= stream.history // 64 + ROOM // 64 + 3
                   for v in stream.snaps.values())
    assert stream.buf.off > rec.time.size - stream.history - ROOM
    assert max(sizes) <= stream.history + ROOM
    assert stream.history * det.dt < 3.0  # s: the longest look-back of paper_lab's tests


def test_the_stream_refuses_what_it_cannot_take_and_pushes_after_closing(paper_lab_det15):
    det = paper_lab_det15
    stream = det.stream(start_epoch_s=1.7e9)
    assert stream.push(np.zeros(0), {}, {}) == []
    stream.close()
    with pytest.raises(ConfigError, match="closed"):
        stream.push(np.zeros(1), {}, {})
    other = copy.copy(det)
    other.settings = det.settings.replace(break_window_s=0.020)
    assert not DetectorStream.takes(other)
    with pytest.raises(ConfigError, match="not streamed yet"):
        DetectorStream(other)


def test_stream_alarms_carry_iso_times_from_the_start_given(paper_lab_det15):
    det = paper_lab_det15
    rec = recording(GOLD["q15_f0"]["spec"], det)
    stream = det.stream(start_epoch_s=1.7e9)
    got = []
    for chunk in recording_chunks(rec, det.sensors, 250):
        got += stream.push(*chunk)
    assert [a.time for a in got] == [a["time"] for a in GOLD["q15_f0"]["alarms"]]
    assert got[0].time_iso == "2023-11-14T22:13:23.021+00:00"  # 1.7e9 s + 3.021 s


@pytest.mark.parametrize("change", [{"adapt_scale": False}, {"adapt_s": 0.0}])
def test_the_stream_is_the_batch_run_without_the_slow_levels_scaling(change, paper_lab_det3):
    """The levels' other forms (no scaling of the sd; no slow level at all) streamed in chunks
    of 7 give the whole-array run's alarms and CUSUM paths (a q = 3 sensor bias, dropped and
    run on)."""
    det = copy.copy(paper_lab_det3)
    det.settings = det.settings.replace(**change)
    rec = recording(GOLD["q3_f10"]["spec"], det)
    ref = det.run_batch(rec)
    stream = DetectorStream(det, record=True)
    got = []
    for chunk in recording_chunks(rec, det.sensors, 7):
        got += stream.push(*chunk)
    got += stream.close()
    assert got and differences(alarm_fields(got), alarm_fields(ref.alarms)) == []
    paths = stream.result_arrays(rec.time.size)
    np.testing.assert_allclose(paths["energy_stat"], ref.energy_stat, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(paths["channel_stat"], ref.channel_stat, rtol=1e-9, atol=1e-9)


def test_a_push_of_the_wrong_shape_is_refused(paper_lab_det15):
    det = paper_lab_det15
    drive = {c: np.zeros(2) for c in ("torque_head", "torque_tail", "speed_head", "speed_tail")}
    tensions = {s: np.zeros((2, len(p))) for s, p in det.sensors.items()}
    with pytest.raises(ConfigError, match="tensions"):
        det.stream().push(np.zeros(2), {"left": tensions["left"]}, drive)
    with pytest.raises(ConfigError, match="speed_tail"):
        det.stream().push(np.zeros(2), tensions, {**drive, "speed_tail": np.zeros(3)})


@pytest.mark.slow
def test_the_long_jam_test_streamed_is_the_batch_run():
    """The long jam test (1 s span; no golden detector runs it): its statistic streamed is
    batch's on batch's grid, and with its threshold lowered so that it fires (1 % of its
    values on a jam recording), the stream in chunks of 250 and 7 gives run_batch's alarms,
    those of the long test among them."""
    conv = load_conveyor("paper_lab")
    pts = layout(conv.n, 15)
    det = Detector(conv, {"left": pts, "right": pts}, 1e-3,
                   settings=DetectorSettings(jam_long_span_s=1.0))
    calibrate(det, nominal_recordings(conv, det.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0)),
              bank=lambda d: build_bank(d, step=4, window=40, training=TrainingConfig(phases=2)))
    cal = det.calibration
    assert cal.jam_long is not None and det.jam_long_span() == 1000
    rec = recording(GOLD["q15_f9"]["spec"], det).rebased()
    stream = DetectorStream(det)
    for chunk in recording_chunks(rec, det.sensors, 250):
        stream.push(*chunk)
    _, _, scale = det.statistics(det.whitened_stack(rec), cal.norm, det.init_window(rec.time),
                                 det.drive_residuals(drive_columns(rec)), with_scale=True)
    t_b, v_b = det.jam_long_statistic(det.whitened_stack(rec), stream.k_arm, scale,
                                      det.init_window(rec.time)[0])
    got = stream._jam_values("jam-long", stream.k_arm, stream.buf.end)
    assert sorted(got) == t_b.tolist()
    np.testing.assert_allclose([got[k] for k in sorted(got)], v_b, rtol=1e-12)
    low = copy.copy(det)
    low._calibration = dataclasses.replace(cal, jam_long=dataclasses.replace(
        cal.jam_long, threshold=float(np.quantile(v_b, 0.01)) - cal.norm["jam_long_base"]))
    names = set()
    for name in ("q15_f9", "q15_f8", "q15_nominal0"):
        rec = recording(GOLD[name]["spec"], low)
        want = alarm_fields(low.run_batch(rec).alarms)
        names |= {a.statistic["name"] for a in low.run_batch(rec).alarms}
        for size in (250, 7):
            got = [g[0] for g in _streamed(low, rec, size)]
            assert differences(alarm_fields(got), want) == [], (name, size)
    assert "glr-jam-long" in names
