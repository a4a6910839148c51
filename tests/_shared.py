"""Shared test inputs and stand-ins (not collected by pytest)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def _oracle_dir() -> Path:
    """The oracle plant's folder: $CHAINWATCH_ORACLE, else ``shared/plants/oracle`` beside the
    checkout (``../shared`` of the repository), else /work/shared/plants/oracle."""
    if "CHAINWATCH_ORACLE" in os.environ:
        return Path(os.environ["CHAINWATCH_ORACLE"])
    for base in (Path(__file__).resolve().parents[2], Path("/work")):
        d = base / "shared" / "plants" / "oracle"
        if (d / "record.py").is_file():
            return d
    return Path(__file__).resolve().parents[2] / "shared" / "plants" / "oracle"


#: The oracle plant (a conveyor maker's simulator, written independently of chainwatch).
ORACLE = _oracle_dir()

# A 12-element conveyor small enough for quick CLI runs: 30 m loop, two left sensors.
TINY_TOML = """
name = "tiny"
n_elements = 12
[chain]
wire_diameter_m = 0.048
pitch_m = 0.152
mass_per_m_kg = 48.5
axial_stiffness_n = 1.9e8
[geometry]
loop_length_m = 30.0
[damping]
ratio = 0.05
[sprocket]
teeth = 8
[drives.head]
speed_rad_s = 2.56
ramp_s = 0.1
torque_share = 2.0
[drives.tail]
speed_rad_s = 2.56
ramp_s = 0.1
[load]
coal_kg_per_m = 200.0
scraper_mass_kg = 73.0
scraper_spacing_m = 1.216
[tension]
pretension_n = 20000.0
[sensors]
left = [2, 6]
"""


def install_campaign_tasks(monkeypatch, cp, setup_task: Callable, fault_task: Callable) -> None:
    """Replace the campaign module ``cp``'s tasks by cheap stand-ins (nominal runs go through
    ``fault_task`` with kind "nominal"); the summary becomes empty."""

    def nominal_task(cfg, q, me, sdir, tid, index, out_path):
        return fault_task(cfg, q, me, sdir, tid, "nominal", index, out_path)

    monkeypatch.setattr(cp, "setup_task", setup_task)
    monkeypatch.setattr(cp, "fault_task", fault_task)
    monkeypatch.setattr(cp, "nominal_task", nominal_task)
    monkeypatch.setattr(cp, "summarise", lambda out, cfg: {"groups": {}})


# Simulations and banks that several tests of one process use alike, made once a process.
_RUNS: dict[tuple, list] = {}
_BANKS: dict[tuple, Any] = {}


def _frozen(rec):
    """``rec`` with every array read-only, so that no user of a shared recording changes it
    for the next (a write raises instead)."""
    arrays = [rec.time, *rec.drive.values(), *rec.measured_tension.values(),
              *rec.true_tension.values(), *(rec.true_drive or {}).values()]
    if rec.speed_setpoint is not None:
        arrays.append(rec.speed_setpoint)
    for a in arrays:
        a.flags.writeable = False
    return rec


def nominal_runs(conveyor, sensors: dict[str, list[int]], count: int, duration_s: float,
                 **kw: Any) -> Iterator:
    """:func:`chainwatch.detection.training.nominal_recordings` of these arguments as an
    iterator, the recordings simulated on the first call of the test process and the same
    (read-only) objects yielded on every later call with equal arguments (the description, the
    layout, ``count``, ``duration_s`` (s) and the keywords, which must have a faithful repr)."""
    from chainwatch.detection.calibration import conveyor_hash
    from chainwatch.detection.training import nominal_recordings

    key = (conveyor_hash(conveyor), json.dumps(sensors, sort_keys=True), int(count),
           float(duration_s), repr(sorted(kw.items())))
    if key not in _RUNS:
        _RUNS[key] = [_frozen(r)
                      for r in nominal_recordings(conveyor, sensors, count, duration_s, **kw)]
    return iter(_RUNS[key])


def shared_bank(detector, **kw: Any):
    """:func:`chainwatch.detection.training.build_bank` of ``detector`` with keywords ``kw`` (a
    faithful repr), built on the first call of the test process and the same object returned
    for every detector with the same inputs of the bank: description, layout, sample interval,
    observer model factors and arming instant (the training onset)."""
    from chainwatch.detection.calibration import conveyor_hash
    from chainwatch.detection.training import build_bank

    d = detector
    key = (conveyor_hash(d.conveyor), json.dumps(d.sensors, sort_keys=True), d.dt,
           d.stiffness_factor, d.mass_factor, d.arm_time_s, repr(sorted(kw.items())))
    if key not in _BANKS:
        _BANKS[key] = build_bank(d, **kw)
    return _BANKS[key]
