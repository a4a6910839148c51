"""Frames (chainwatch.monitor.frames) and their sequencing (chainwatch.monitor.intake)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.monitor.frames import (
    BINARY_HEADER,
    Frame,
    FrameError,
    decode_frame,
    encode_binary,
    encode_json,
)
from chainwatch.monitor.intake import FrameIntake, Gap

CHANNELS = ("tension_left_1", "tension_left_9", "torque_head", "torque_tail", "speed_head",
            "speed_tail")

values = st.integers(1, 40).flatmap(lambda k: st.lists(
    st.lists(st.one_of(st.floats(-1e7, 1e7, allow_nan=False), st.just(float("nan"))),
             min_size=len(CHANNELS), max_size=len(CHANNELS)), min_size=k, max_size=k))


@settings(max_examples=60, deadline=None)
@given(values, st.integers(0, 2**40), st.floats(0, 2e9), st.sampled_from([0.001, 0.0005]))
def test_round_trip_is_exact_in_json_and_float64_binary(rows, seq, t0, dt):
    f = Frame(seq, t0, dt, CHANNELS, np.array(rows, dtype=float))
    for payload in (encode_json(f), encode_binary(f, value_size=8)):
        g = decode_frame(payload, CHANNELS)
        assert (g.seq, g.t0, g.dt, g.channels) == (f.seq, f.t0, f.dt, f.channels)
        np.testing.assert_array_equal(g.values, f.values)  # NaN where NaN, else bit-equal
    g = decode_frame(encode_binary(f, value_size=4), CHANNELS)
    np.testing.assert_array_equal(g.values, f.values.astype(np.float32).astype(float))


def test_json_channels_in_any_order_are_put_in_the_conveyor_order():
    vals = np.arange(12.0).reshape(2, 6)
    obj = {"seq": 1, "t0": 5.0, "dt": 0.001, "channels": list(CHANNELS[::-1]),
           "values": vals[:, ::-1].tolist()}
    g = decode_frame(json.dumps(obj).encode(), CHANNELS)
    np.testing.assert_array_equal(g.values, vals)


def _frame(seq=0, k=3):
    return Frame(seq, 100.0 + seq * k * 0.001, 0.001, CHANNELS, np.ones((k, len(CHANNELS))))


@pytest.mark.parametrize("payload, says", [
    (b"", "not JSON"),
    (b"\xff\xfe garbage", "not JSON"),
    (b"[1, 2]", "is an object"),
    (b'{"seq": 1, "t0": 0, "dt": 0.001}', "'values' is missing"),
    (b'{"seq": -1, "t0": 0, "dt": 0.001, "values": [[1,1,1,1,1,1]]}', "'seq' must be"),
    (b'{"seq": 1, "t0": 0, "dt": 0, "values": [[1,1,1,1,1,1]]}', "'dt' must be > 0"),
    (b'{"seq": 1, "t0": "x", "dt": 0.001, "values": [[1,1,1,1,1,1]]}', "'t0' must be"),
    (b'{"seq": 1, "t0": 0, "dt": 0.001, "values": [[1,1,1]]}', "6 values each"),
    (b'{"seq": 1, "t0": 0, "dt": 0.001, "values": [["a",1,1,1,1,1]]}', "rows of numbers"),
    (b'{"seq": 1, "t0": 0, "dt": 0.001, "channels": ["x"], "values": [[1]]}', "unknown: ['x']"),
    (encode_binary(_frame())[:30], "shorter than its 40-byte header"),
    (encode_binary(_frame())[:-3], "its header says"),
    (b"CWF1" + encode_binary(_frame())[4:5].replace(b"\x01", b"\x07")
     + encode_binary(_frame())[5:], "binary version 7"),
])
def test_malformed_payloads_are_refused_naming_the_field(payload, says):
    with pytest.raises(FrameError) as exc:
        decode_frame(payload, CHANNELS)
    assert says in str(exc.value)


def test_binary_frame_of_another_layout_is_refused():
    other = Frame(1, 0.0, 0.001, CHANNELS[::-1], np.ones((2, 6)))
    with pytest.raises(FrameError, match="layout"):
        decode_frame(encode_binary(other), CHANNELS)
    head = BINARY_HEADER.unpack_from(encode_binary(_frame()))
    assert head[0] == b"CWF1" and head[3:5] == (3, 6)
    assert BINARY_HEADER.size == 40 == struct.calcsize("<4sBBHHHIQdd")


# ----------------------------------------------------------------------------- intake
def _stream(n, k=5):
    return [Frame(s, 1000.0 + s * k * 0.001, 0.001, CHANNELS, np.full((k, 6), float(s)))
            for s in range(n)]


@settings(max_examples=80, deadline=None)
@given(st.integers(3, 60), st.integers(0, 6), st.randoms(use_true_random=False),
       st.floats(0, 0.5))
def test_reordered_and_duplicated_frames_come_out_once_in_order(n, window, rnd, dup):
    frames = _stream(n)
    # each frame moved at most `window` places, some sent twice
    keys = [i + rnd.uniform(0, window) for i in range(n)]
    order = [f for _, f in sorted(zip(keys, frames, strict=True), key=lambda p: p[0])]
    sent = []
    for f in order:
        sent.append(f)
        if rnd.random() < dup:
            sent.append(f)
    intake = FrameIntake(0.001, reorder_frames=window + 1)
    out = [x for f in sent for x in intake.offer(f)] + intake.flush()
    got = [x.seq for x in out if isinstance(x, Frame)]
    assert not [x for x in out if isinstance(x, Gap)]
    assert got == list(range(n))
    assert intake.counts["duplicate"] == len(sent) - n
    assert intake.counts["frames"] == n and intake.counts["clock_jump"] == 0


def test_a_lost_frame_is_one_gap_and_arriving_later_it_is_late():
    frames = _stream(12)
    intake = FrameIntake(0.001, reorder_frames=3)
    out = []
    for f in frames[:4] + frames[5:]:
        out += intake.offer(f)
    gaps = [x for x in out if isinstance(x, Gap)]
    assert len(gaps) == 1 and (gaps[0].seq_from, gaps[0].seq_to) == (4, 5)
    assert gaps[0].seconds == pytest.approx(0.005)
    assert [x.seq for x in out if isinstance(x, Frame)] == [0, 1, 2, 3, *range(5, 12)]
    assert intake.offer(frames[4]) == [] and intake.counts["late"] == 1
    assert intake.offer(frames[4]) == [] and intake.counts["duplicate"] == 1
    assert intake.counts["gaps"] == 1 and intake.counts["gap_frames"] == 1


def test_a_clock_jump_is_counted_and_the_samples_kept():
    frames = _stream(6)
    jumped = Frame(3, frames[3].t0 + 3600.0, 0.001, CHANNELS, frames[3].values)
    intake = FrameIntake(0.001)
    out = [x for f in [*frames[:3], jumped, *frames[4:]] for x in intake.offer(f)]
    assert [x.seq for x in out] == list(range(6))
    assert intake.counts["clock_jump"] == 2  # into the jump and back out of it


def test_a_frame_at_another_rate_is_refused():
    intake = FrameIntake(0.001)
    with pytest.raises(FrameError, match=r"dt 0\.002 s is not the conveyor's 0\.001 s"):
        intake.offer(Frame(0, 0.0, 0.002, CHANNELS, np.ones((2, 6))))
