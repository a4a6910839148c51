"""Several monitor processes sharing a fleet: which process watches which conveyor.

Every process of a group (``[mqtt] shared_group``) reads the same configuration and hears the
others' heartbeats (``<prefix>/monitor/<name>/heartbeat``, with the group's name; the
connection's will says ``offline``).  Each conveyor belongs to the live member with the highest
rendezvous hash of (member, conveyor): all processes agree without talking further, a member
joining or leaving moves only the conveyors it takes or leaves, and the load spreads evenly.
A process subscribes to its own conveyors' frames through the group's MQTT shared
subscription (``$share/<group>/<prefix>/<id>/frames``), so that while two processes hand a
conveyor over, each frame still goes to one of them only.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

__all__ = ["Membership", "owner"]


def _score(member: str, conveyor: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{member}\x1f{conveyor}".encode()).digest()[:8], "big")


def owner(conveyor: str, members: Iterable[str]) -> str:
    """The member that watches ``conveyor`` (highest rendezvous hash; ties by name).

    >>> owner("cw-07", ["m1", "m2", "m3"]) in {"m1", "m2", "m3"}
    True
    """
    ms = sorted(set(members))
    if not ms:
        raise ValueError("owner: no member")
    return max(ms, key=lambda m: (_score(m, conveyor), m))


class Membership:
    """The live members of one group, from their heartbeats.

    Parameters
    ----------
    me : this process' name (always a member).
    group : the group's name; heartbeats of other groups are ignored.
    timeout_s : a member not heard from for this long is gone.
    """

    def __init__(self, me: str, group: str, timeout_s: float) -> None:
        self.me, self.group, self.timeout_s = me, group, float(timeout_s)
        self.seen: dict[str, float] = {}

    def heard(self, beat: dict, now: float) -> None:
        """Take one heartbeat (its ``monitor``, ``group`` and ``state``)."""
        name = beat.get("monitor")
        if not isinstance(name, str) or name == self.me or beat.get("group") != self.group:
            return
        if beat.get("state") == "online":
            self.seen[name] = now
        else:
            self.seen.pop(name, None)

    def members(self, now: float) -> list[str]:
        """The live members, this one included, sorted."""
        live = {m for m, t in self.seen.items() if now - t <= self.timeout_s}
        return sorted(live | {self.me})

    def mine(self, conveyors: Iterable[str], now: float) -> set[str]:
        """The conveyors this process watches now."""
        ms = self.members(now)
        return {c for c in conveyors if owner(c, ms) == self.me}
