"""The compiled linearly implicit integrator against scipy's Radau on a small double ring."""

from __future__ import annotations

import numpy as np
import pytest

from chainwatch.conveyor import Conveyor
from chainwatch.prototype import DriveOptions, PhysicsOptions, simulate
from chainwatch.prototype.reference import reference_solution, tiny_conveyor


@pytest.fixture(scope="module")
def reference():
    cv = tiny_conveyor()
    t_eval = np.arange(0, 0.301, 0.01)
    return cv, reference_solution(cv, t_eval, PhysicsOptions(refine=1))


def _errors(cv, ref, dt):
    rec = simulate(cv, 0.3, 100, 0, drives=DriveOptions(mode="prescribed"),
                   physics=PhysicsOptions(refine=1), max_step_s=dt)
    t = np.stack([rec.true_tensions("left"), rec.true_tensions("right")])
    e_t = np.abs(t - ref["tension"]).max() / np.abs(ref["tension"]).max()
    e_q = (np.abs(rec.true_drive["torque_head"] - ref["torque_head"]).max()
           / np.abs(ref["torque_head"]).max())
    return e_t, e_q


def test_matches_radau_and_converges_first_order(reference):
    cv, ref = reference
    e1 = _errors(cv, ref, 2e-4)
    e2 = _errors(cv, ref, 5e-5)
    assert e2[0] < 2e-3 and e2[1] < 1e-2        # close to the stiff reference
    assert e2[0] < 0.5 * e1[0] and e2[1] < 0.5 * e1[1]  # and closer with a 4x smaller step


def test_reference_is_not_trivial(reference):
    """The case exercises the physics: tension varies along the ring and the drive works."""
    _, ref = reference
    last = ref["tension"][0, -1]
    assert last.max() - last.min() > 500.0
    assert ref["torque_head"][-1] > 0


@pytest.fixture(scope="module")
def reference_uneven():
    """Sprocket-wrap elements, a return strand of its own friction, a resistance override on
    the carrying strand and an s-curve start-up."""
    base = tiny_conveyor()
    d = base.spec.model_dump()
    d["geometry"] = {"loop_length_m": 12.0, "sprocket_element_length_m": 2.5}
    d["friction"]["chain_trough_return"] = 0.2
    d["element"] = [{"index": 3, "resistance_n_s_per_m": 4000.0}]
    for side in ("head", "tail"):
        d["drives"][side]["ramp_shape"] = "s-curve"
    cv = Conveyor.from_dict(d)
    t_eval = np.arange(0, 0.301, 0.01)
    return cv, reference_solution(cv, t_eval, PhysicsOptions(refine=1))


def test_uneven_description_matches_radau(reference_uneven):
    cv, ref = reference_uneven
    assert not cv.uniform_lengths
    e1 = _errors(cv, ref, 2e-4)
    e2 = _errors(cv, ref, 5e-5)
    assert e2[0] < 2e-3 and e2[1] < 1e-2
    assert e2[0] < 0.5 * e1[0] and e2[1] < 0.5 * e1[1]
