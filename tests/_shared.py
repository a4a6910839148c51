"""Shared test inputs and stand-ins (not collected by pytest)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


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
