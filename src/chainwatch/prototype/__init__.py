"""The virtual prototype: an independent nonlinear double-chain simulator.

Built from the conveyor description only (:mod:`chainwatch.conveyor`), never from the observer's
linear model, so accuracy figures are measured against physics the observer does not share.
See :mod:`.physics` (model), :mod:`.integrator` (numerics), :mod:`.drives`, :mod:`.faults`,
:mod:`.sensors` and :func:`simulate`.  The names below are imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chainwatch import lazy_exports

if TYPE_CHECKING:
    from chainwatch.prototype.drives import DriveOptions
    from chainwatch.prototype.faults import ChainFault, SensorFault, parse_fault
    from chainwatch.prototype.physics import (
        PhysicsOptions,
        build_params,
        contact_point_positions,
    )
    from chainwatch.prototype.scenario import CoalProfile, Scenario, run_scenario, simulate
    from chainwatch.prototype.sensors import SensorModel

__all__ = [
    "ChainFault",
    "CoalProfile",
    "DriveOptions",
    "PhysicsOptions",
    "Scenario",
    "SensorFault",
    "SensorModel",
    "build_params",
    "contact_point_positions",
    "parse_fault",
    "run_scenario",
    "simulate",
]

_EXPORTS = {
    "DriveOptions": "chainwatch.prototype.drives",
    "ChainFault": "chainwatch.prototype.faults",
    "SensorFault": "chainwatch.prototype.faults",
    "parse_fault": "chainwatch.prototype.faults",
    "PhysicsOptions": "chainwatch.prototype.physics",
    "build_params": "chainwatch.prototype.physics",
    "contact_point_positions": "chainwatch.prototype.physics",
    "CoalProfile": "chainwatch.prototype.scenario",
    "Scenario": "chainwatch.prototype.scenario",
    "run_scenario": "chainwatch.prototype.scenario",
    "simulate": "chainwatch.prototype.scenario",
    "SensorModel": "chainwatch.prototype.sensors",
}

__getattr__ = lazy_exports(__name__, _EXPORTS, globals())
