"""Sample frames: how a face's samples travel to the monitor, as JSON or as compact binary.

A frame is a block of consecutive samples of one conveyor at a fixed rate: a sequence number,
the time of its first sample, the sample interval and a (k, C) array of values for the
conveyor's channels, named as a recording's columns (``tension_left_12``, ``torque_head``,
``speed_tail``, ``speed_setpoint``, ...; contact points 1..n).  A missing value is NaN (JSON
``null``).

JSON payload (UTF-8, one object)::

    {"seq": 17, "t0": 1766415600.02, "dt": 0.001,
     "channels": ["time-less channel names", ...],
     "values": [[v_1, ..., v_C], ...]}

``t0`` is Unix time (s) of the first sample, ``dt`` the interval (s); ``channels`` may be left
out when the receiver knows the layout.

Binary payload (little-endian): a 40-byte header then the values row by row::

    offset  size  field
    0       4     magic b"CWF1"
    4       1     version (1)
    5       1     value size: 4 (float32) or 8 (float64)
    6       2     k, samples (uint16)
    8       2     C, channels (uint16)
    10      2     reserved (0)
    12      4     layout: CRC-32 of the channel names joined by "," (uint32)
    16      8     seq (uint64)
    24      8     t0 (float64, Unix s)
    32      8     dt (float64, s)
    40      k*C*size  values (NaN = missing)

The layout checksum lets a receiver refuse a frame made for another channel list.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from chainwatch.errors import DataError

__all__ = ["BINARY_HEADER", "MAGIC", "Frame", "FrameError", "decode_frame", "encode_binary",
           "encode_json", "layout_crc"]

MAGIC = b"CWF1"
#: struct of the binary header (see the module docstring).
BINARY_HEADER = struct.Struct("<4sBBHHHIQdd")
#: Most samples in one frame (the binary header's uint16).
MAX_SAMPLES = 65535


class FrameError(DataError):
    """A payload that is not a valid frame (the message says which field and why)."""


def layout_crc(channels: tuple[str, ...] | list[str]) -> int:
    """CRC-32 of the channel names joined by ``,`` (the binary header's layout field)."""
    return zlib.crc32(",".join(channels).encode())


@dataclass(frozen=True)
class Frame:
    """Consecutive samples of one conveyor.

    Attributes
    ----------
    seq : sequence number of the frame (consecutive frames differ by 1).
    t0 : Unix time of the first sample (s).
    dt : sample interval (s).
    channels : channel names, as a recording's columns.
    values : (k, C) float64, NaN where missing.
    """

    seq: int
    t0: float
    dt: float
    channels: tuple[str, ...]
    values: np.ndarray

    @property
    def k(self) -> int:
        """Samples in the frame."""
        return int(self.values.shape[0])

    @property
    def times(self) -> np.ndarray:
        """(k,) Unix times of the samples (s)."""
        return self.t0 + self.dt * np.arange(self.k)

    @property
    def t_end(self) -> float:
        """Unix time just after the last sample, ``t0 + k dt`` (s)."""
        return self.t0 + self.k * self.dt


def _check(seq: object, t0: object, dt: object, k: int, c: int) -> tuple[int, float, float]:
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise FrameError(f"frame: 'seq' must be a whole number >= 0 (got {seq!r})")
    for name, v in (("t0", t0), ("dt", dt)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise FrameError(f"frame: {name!r} must be a finite number (got {v!r})")
    if not dt > 0:
        raise FrameError(f"frame: 'dt' must be > 0 s (got {dt!r})")
    if k < 1 or k > MAX_SAMPLES:
        raise FrameError(f"frame: {k} samples; a frame holds 1..{MAX_SAMPLES}")
    if c < 1:
        raise FrameError("frame: no channel")
    return int(seq), float(t0), float(dt)


def encode_json(frame: Frame, *, with_channels: bool = True) -> bytes:
    """The frame as its JSON payload (NaN as ``null``; values round-trip exactly)."""
    vals = [[None if not math.isfinite(v) else v for v in row] for row in frame.values.tolist()]
    obj: dict[str, object] = {"seq": frame.seq, "t0": frame.t0, "dt": frame.dt}
    if with_channels:
        obj["channels"] = list(frame.channels)
    obj["values"] = vals
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def encode_binary(frame: Frame, *, value_size: int = 4) -> bytes:
    """The frame as its binary payload, values as float32 (``value_size`` 4) or float64 (8)."""
    if value_size not in (4, 8):
        raise ValueError(f"value_size must be 4 or 8 (got {value_size})")
    k, c = frame.values.shape
    _check(frame.seq, frame.t0, frame.dt, k, c)
    head = BINARY_HEADER.pack(MAGIC, 1, value_size, k, c, 0, layout_crc(frame.channels),
                              frame.seq, frame.t0, frame.dt)
    dtype = "<f4" if value_size == 4 else "<f8"
    return head + np.ascontiguousarray(frame.values, dtype=dtype).tobytes()


def _decode_binary(payload: bytes, channels: tuple[str, ...]) -> Frame:
    if len(payload) < BINARY_HEADER.size:
        raise FrameError(f"frame: binary payload of {len(payload)} bytes is shorter than its "
                         f"{BINARY_HEADER.size}-byte header")
    magic, version, size, k, c, _, crc, seq, t0, dt = BINARY_HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise FrameError(f"frame: magic {magic!r} is not {MAGIC!r}")
    if version != 1:
        raise FrameError(f"frame: binary version {version} (this reader knows 1)")
    if size not in (4, 8):
        raise FrameError(f"frame: value size {size} (must be 4 or 8 bytes)")
    seq, t0, dt = _check(seq, t0, dt, k, c)
    if c != len(channels) or crc != layout_crc(channels):
        raise FrameError(f"frame: binary layout ({c} channels, crc {crc:08x}) is not the "
                         f"conveyor's ({len(channels)} channels, crc "
                         f"{layout_crc(channels):08x})")
    need = BINARY_HEADER.size + k * c * size
    if len(payload) != need:
        raise FrameError(f"frame: binary payload of {len(payload)} bytes, its header says "
                         f"{need}")
    vals = np.frombuffer(payload, dtype="<f4" if size == 4 else "<f8",
                         offset=BINARY_HEADER.size).reshape(k, c).astype(np.float64)
    return Frame(seq, t0, dt, channels, vals)


def _decode_json(payload: bytes, channels: tuple[str, ...]) -> Frame:
    try:
        obj = json.loads(payload)
    except (UnicodeDecodeError, ValueError) as exc:
        raise FrameError(f"frame: not JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(obj, dict):
        raise FrameError(f"frame: a JSON frame is an object (got {type(obj).__name__})")
    for key in ("seq", "t0", "dt", "values"):
        if key not in obj:
            raise FrameError(f"frame: field {key!r} is missing")
    rows = obj["values"]
    if not isinstance(rows, list) or not rows:
        raise FrameError("frame: 'values' must be a non-empty list of rows")
    names = obj.get("channels")
    order = None
    if names is not None:
        if (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
            raise FrameError("frame: 'channels' must be a list of names")
        if sorted(names) != sorted(channels) or len(set(names)) != len(names):
            extra = sorted(set(names) - set(channels))
            lack = sorted(set(channels) - set(names))
            raise FrameError(f"frame: channels are not the conveyor's (unknown: "
                             f"{extra[:3] or 'none'}, missing: {lack[:3] or 'none'})")
        order = [names.index(c) for c in channels]
    width = len(channels)
    try:
        vals = np.array([[np.nan if v is None else v for v in row] for row in rows],
                        dtype=np.float64)
    except (TypeError, ValueError):
        raise FrameError("frame: 'values' must be rows of numbers or null") from None
    if vals.ndim != 2 or vals.shape[1] != width:
        raise FrameError(f"frame: 'values' rows must have {width} values each (got shape "
                         f"{vals.shape})")
    seq, t0, dt = _check(obj["seq"], obj["t0"], obj["dt"], vals.shape[0], width)
    if order is not None:
        vals = vals[:, order]
    return Frame(seq, t0, dt, channels, vals)


def decode_frame(payload: bytes, channels: tuple[str, ...] | list[str]) -> Frame:
    """A frame from its payload (binary when it starts with :data:`MAGIC`, else JSON), values
    in the order of ``channels``.

    Raises
    ------
    FrameError
        When the payload is not a valid frame for ``channels`` (which field, and why).

    Examples
    --------
    >>> f = Frame(3, 1766415600.0, 0.001, ("torque_head", "tension_left_1"),
    ...           np.array([[1.5e4, 2.0e5], [1.6e4, np.nan]]))
    >>> g = decode_frame(encode_binary(f, value_size=8), f.channels)
    >>> g.seq, g.k, bool(np.isnan(g.values[1, 1]))
    (3, 2, True)
    >>> decode_frame(encode_json(f), f.channels).values[0].tolist()
    [15000.0, 200000.0]
    """
    channels = tuple(channels)
    if bytes(payload[:4]) == MAGIC:
        return _decode_binary(bytes(payload), channels)
    return _decode_json(bytes(payload), channels)
