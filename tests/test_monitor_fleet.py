"""Several monitors sharing a fleet (chainwatch.monitor.fleet): every conveyor watched by exactly
one live member; a member leaving or joining moves only its own conveyors."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.monitor.fleet import Membership, owner

NAMES = st.lists(st.text("abcdefgh", min_size=1, max_size=4), min_size=1, max_size=6,
                 unique=True)
CONVEYORS = [f"cw-{i:02d}" for i in range(40)]


@settings(max_examples=60, deadline=None)
@given(NAMES, st.data())
def test_each_conveyor_has_one_owner_and_a_leaver_moves_only_its_own(members, data):
    views = [Membership(m, "g", 10.0) for m in members]
    for v in views:
        for m in members:
            v.heard({"monitor": m, "group": "g", "state": "online"}, 0.0)
    owned = [v.mine(CONVEYORS, 1.0) for v in views]
    assert set().union(*owned) == set(CONVEYORS)
    assert sum(len(o) for o in owned) == len(CONVEYORS)  # no conveyor twice
    if len(members) > 1:
        gone = data.draw(st.sampled_from(members))
        rest = [m for m in members if m != gone]
        before = {c: owner(c, members) for c in CONVEYORS}
        after = {c: owner(c, rest) for c in CONVEYORS}
        moved = {c for c in CONVEYORS if before[c] != after[c]}
        assert moved == {c for c in CONVEYORS if before[c] == gone}


def test_silent_offline_and_foreign_members_are_not_members():
    v = Membership("m1", "g", 5.0)
    v.heard({"monitor": "m2", "group": "g", "state": "online"}, 0.0)
    v.heard({"monitor": "m3", "group": "other", "state": "online"}, 0.0)
    v.heard({"monitor": "m4", "group": "g", "state": "online"}, 0.0)
    v.heard({"monitor": "m4", "group": "g", "state": "offline"}, 1.0)
    assert v.members(2.0) == ["m1", "m2"]
    assert v.members(6.0) == ["m1"]  # m2 not heard for 6 s
    assert v.mine(CONVEYORS, 6.0) == set(CONVEYORS)


def test_the_load_spreads():
    counts = {m: 0 for m in ("m1", "m2", "m3")}
    for c in (f"c{i}" for i in range(3000)):
        counts[owner(c, counts)] += 1
    assert all(900 < n < 1100 for n in counts.values()), counts
