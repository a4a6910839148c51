"""Detection kept: the alarms on the golden set (``tests/_golden.py``) are the recorded ones.

Each golden recording is simulated anew from its seed and run through the detector calibrated
as when the alarms were recorded; every alarm must agree field for field (type, side, points,
onset and alarm time to the sample, severity and confidence to 1e-9 relative).
"""

from __future__ import annotations

import json

import pytest

from _golden import FAULTS, GOLDEN, alarm_fields, differences, recording, specs

GOLD = json.loads(GOLDEN.read_text())


def test_the_golden_set_covers_every_fault_layout_and_a_model_error():
    names = {s["name"] for s in specs()}
    assert names == set(GOLD) and len(names) >= 30
    kinds = {f.split(":")[0] for f in FAULTS}
    assert {"breakage", "stuck", "jam", "sensor-bias", "sensor-drift", "sensor-stuck",
            "sensor-dropout"} <= kinds
    assert {s["q"] for s in specs()} == {3, 15}  # the two test functions below cover them all
    assert any(not s["faults"] for s in specs()) and any(s["plant"] == "off" for s in specs())
    # no alarm on a nominal run, one for every breakage and stuck scraper, and every alarm
    # type among the recorded alarms (a weak jam seen by three sensors may go unalarmed)
    for name, g in GOLD.items():
        kinds = {f.split(":")[0] for f in g["spec"]["faults"]}
        if not kinds or kinds & {"breakage", "stuck"}:
            assert bool(g["alarms"]) == bool(kinds), name
    types = {a["type"] for g in GOLD.values() for a in g["alarms"]}
    assert types == {"breakage", "stuck", "jam", "sensor"}


def _check(name: str, det) -> None:
    spec = GOLD[name]["spec"]
    assert spec == next(s for s in specs() if s["name"] == name)
    assert det.sensors["left"] == det.sensors["right"] and len(det.sensors["left"]) == spec["q"]
    got = alarm_fields(det.run(recording(spec, det)).alarms)
    assert differences(got, GOLD[name]["alarms"]) == []


# one test function a layout, so that each asks only for its own detector (the two session
# detectors are then built on different xdist workers)
@pytest.mark.parametrize("name", sorted(n for n in GOLD if GOLD[n]["spec"]["q"] == 15))
def test_alarms_are_the_golden_ones_q15(name, paper_lab_det15):
    _check(name, paper_lab_det15)


@pytest.mark.parametrize("name", sorted(n for n in GOLD if GOLD[n]["spec"]["q"] == 3))
def test_alarms_are_the_golden_ones_q3(name, paper_lab_det3):
    _check(name, paper_lab_det3)
