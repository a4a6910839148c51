"""Recordings cut into frames for the monitor's tests, and the alarms compared field by field."""

from __future__ import annotations

import random

import numpy as np

from chainwatch.monitor.frames import Frame
from chainwatch.monitor.runner import frame_channels

#: Unix time of the recordings' time 0 in the live tests.
EPOCH0 = 1766415600.0
FIELDS = ("type", "subtype", "side", "point", "point_low", "point_high", "severity",
          "severity_unit", "confidence")


def frames_of(rec, sensors, k=20, epoch0=EPOCH0, silent=None):
    """``rec`` as frames of ``k`` samples (float64 values); ``silent`` = (channel, from_s): that
    channel NaN from then on."""
    channels = frame_channels(sensors)
    cols = rec.columns()
    vals = np.column_stack([np.asarray(cols[c], dtype=float) for c in channels])
    if silent is not None:
        vals[rec.time >= silent[1], channels.index(silent[0])] = np.nan
    return [Frame(i, epoch0 + float(rec.time[a]), 1.0 / rec.rate_hz, channels, vals[a:a + k])
            for i, a in enumerate(range(0, rec.time.size, k))]


def shuffled(frames, window, dup, seed):
    """``frames`` each moved at most ``window`` places, a share ``dup`` sent twice."""
    rnd = random.Random(seed)
    keys = [i + rnd.uniform(0, window) for i in range(len(frames))]
    out = []
    for _, f in sorted(zip(keys, frames, strict=True), key=lambda p: p[0]):
        out.append(f)
        if rnd.random() < dup:
            out.append(f)
    return out


def compare(live, batch, epoch0=EPOCH0):
    """Lines of what differs between live alarms (Unix time) and a batch run's (empty: the
    same, times to the sample and floats to 1e-9 relative)."""
    out = []
    if len(live) != len(batch):
        return [f"{len(live)} live alarms, {len(batch)} batch: {[a.type for a in live]} vs "
                f"{[a.type for a in batch]}"]
    for i, (a, b) in enumerate(zip(live, batch, strict=True)):
        for key in FIELDS:
            x, y = getattr(a, key), getattr(b, key)
            same = (x == y) if not isinstance(y, float) else abs(x - y) <= 1e-9 * abs(y)
            if not same:
                out.append(f"alarm {i} {key}: live {x!r}, batch {y!r}")
        for key in ("time", "onset"):
            x, y = getattr(a, key) - epoch0, getattr(b, key)
            if abs(x - y) > 1e-5:
                out.append(f"alarm {i} {key}: live {x:.6f} s, batch {y:.6f} s")
    return out
