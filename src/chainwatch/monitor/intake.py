"""Frames of one conveyor put in order: duplicates, late and reordered frames, gaps, clock
jumps, each counted with its reason.

:class:`FrameIntake` takes frames as they arrive (any order) and gives back, in sequence order,
the frames to process and the gaps between them.  A frame whose sequence number is ahead of
the next expected one is held until the missing ones arrive, or until more than
``reorder_frames`` frames are held (or :meth:`FrameIntake.flush` is called after a timeout):
then the missing frames are given up as a :class:`Gap` and, arriving later, dropped as late.
The first frames are held likewise, to start from the first in order.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from chainwatch.monitor.frames import Frame, FrameError

__all__ = ["FrameIntake", "Gap"]

#: Given-up sequence numbers remembered, to tell a late frame from a duplicate.
LOST_KEPT = 100_000


@dataclass(frozen=True)
class Gap:
    """Frames given up: sequence numbers ``seq_from`` .. ``seq_to`` - 1, from Unix time
    ``t_from`` (the last sample's end) to ``t_to`` (the next frame's first sample), in s."""

    seq_from: int
    seq_to: int
    t_from: float
    t_to: float

    @property
    def seconds(self) -> float:
        return self.t_to - self.t_from


class FrameIntake:
    """Sequencing of one conveyor's frames (see the module docstring).

    Parameters
    ----------
    dt : the conveyor's sample interval (s); a frame at another rate is refused.
    reorder_frames : frames held, at most, waiting for a missing one.

    Attributes
    ----------
    counts : Counter of ``frames`` (taken in order), ``samples``, ``duplicate``, ``late``,
        ``reordered``, ``gap_frames``, ``gaps``, ``clock_jump``, ``malformed``.
    """

    def __init__(self, dt: float, reorder_frames: int = 4) -> None:
        self.dt = float(dt)
        self.reorder_frames = int(reorder_frames)
        self.next_seq: int | None = None
        self.held: dict[int, Frame] = {}
        self.t_end: float | None = None  # end of the last frame given out (Unix s)
        self.counts: Counter[str] = Counter()
        #: sequence numbers given up in a gap and not arrived since (late if they do)
        self.lost: set[int] = set()

    def offer(self, frame: Frame) -> list[Frame | Gap]:
        """Take one arriving frame; return what is now ready, in order."""
        if abs(frame.dt - self.dt) > 1e-9 * max(1.0, self.dt) + 1e-6 * self.dt:
            self.counts["malformed"] += 1
            raise FrameError(f"frame {frame.seq}: dt {frame.dt:g} s is not the conveyor's "
                             f"{self.dt:g} s")
        if self.next_seq is None:  # the first frames: held to find the first in order
            if frame.seq in self.held:
                self.counts["duplicate"] += 1
                return []
            self.held[frame.seq] = frame
            if len(self.held) <= self.reorder_frames:
                return []
            return self._begin()
        if frame.seq < self.next_seq:
            late = frame.seq in self.lost
            self.lost.discard(frame.seq)
            self.counts["late" if late else "duplicate"] += 1
            return []
        if frame.seq in self.held:
            self.counts["duplicate"] += 1
            return []
        if frame.seq != self.next_seq:
            self.counts["reordered"] += 1
        self.held[frame.seq] = frame
        out = self._release()
        if len(self.held) > self.reorder_frames:
            out += self.flush()
        return out

    def _begin(self) -> list[Frame | Gap]:
        self.next_seq = min(self.held)
        self.counts["reordered"] += sum(a > b for a, b in zip(self.held, list(self.held)[1:],
                                                              strict=False))
        return self._release()

    def _release(self) -> list[Frame | Gap]:
        out: list[Frame | Gap] = []
        while self.next_seq in self.held:
            f = self.held.pop(self.next_seq)
            if self.t_end is not None and abs(f.t0 - self.t_end) > 0.5 * self.dt:
                self.counts["clock_jump"] += 1
            self.t_end = f.t_end
            self.next_seq += 1
            self.counts["frames"] += 1
            self.counts["samples"] += f.k
            out.append(f)
        return out

    def flush(self) -> list[Frame | Gap]:
        """Give up the frames missing before the first held one (a timeout, or too many held)
        and return the gap and what follows it."""
        if not self.held:
            return []
        if self.next_seq is None:
            return self._begin()
        first = min(self.held)
        f = self.held[first]
        t_from = self.t_end if self.t_end is not None else f.t0
        gap = Gap(self.next_seq, first, t_from, f.t0)
        self.lost.update(range(self.next_seq, first))
        if len(self.lost) > LOST_KEPT:  # the oldest forgotten: arriving, they count duplicate
            self.lost = set(sorted(self.lost)[-LOST_KEPT:])
        self.counts["gaps"] += 1
        self.counts["gap_frames"] += first - self.next_seq
        self.next_seq = first
        self.t_end = None  # the next frame starts a new segment: no clock check across a gap
        return [gap, *self._release()]

    @property
    def waiting(self) -> int:
        """Frames held for a missing one."""
        return len(self.held)
