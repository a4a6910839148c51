"""Description report of a conveyor: elements, modes and the steady tension distribution.

This is what ``chainwatch info`` prints and ``chainwatch demo`` starts with.  All values SI;
lists are in 1-based contact-point / element order (index 0 of a list is point 1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chainwatch.checks import running_tension_problem
from chainwatch.conveyor import Conveyor
from chainwatch.model import ChainModel
from chainwatch.modes import damped_modes, undamped_modes

__all__ = ["describe"]


def describe(conveyor: Conveyor) -> dict[str, Any]:
    """Summary of one chain loop of ``conveyor`` as a JSON-ready dict.

    Keys include ``n``, ``element_mass_kg`` (n), ``element_stiffness_n_per_m`` (n),
    ``natural_frequencies_hz`` (n, undamped, ascending, the rigid-body 0 first),
    ``steady_tension_n`` (n, contact points 1..n), ``steady_torque_head_n_m``,
    ``steady_torque_tail_n_m``, ``max_tension_n``, ``breaking_force_n``, ``safety_factor``
    (``None`` when the steady tension is not positive everywhere: it means nothing then) and
    ``warnings`` (one-line messages, e.g. a pretension too low to keep every link in tension,
    :func:`chainwatch.checks.running_tension_problem`).
    """
    model = ChainModel.from_conveyor(conveyor)
    arrays = conveyor.element_arrays()
    und = undamped_modes(model)
    dam = damped_modes(model)
    u = model.steady_torques(conveyor.chain_speed_m_s, conveyor.torque_shares)
    z = model.steady_state(u, conveyor.spec.tension.pretension_n)
    tension = model.tensions(z)
    elastic = dam.frequencies_hz > 1e-9
    oscillatory = elastic & (np.abs(dam.eigenvalues.imag) > 0)
    mbf = conveyor.spec.chain.mbf_n
    t_max = float(tension.max())
    slack = running_tension_problem(conveyor, tension)
    out = conveyor.summary()
    out.update(
        {
            "element_mass_kg": arrays.mass_kg.tolist(),
            "element_stiffness_n_per_m": arrays.stiffness_n_per_m.tolist(),
            "element_damping_n_s_per_m": arrays.damping_n_s_per_m.tolist(),
            "element_resistance_n_s_per_m": arrays.resistance_n_s_per_m.tolist(),
            "natural_frequencies_hz": und.frequencies_hz.tolist(),
            "lowest_elastic_frequency_hz": float(und.frequencies_hz[1]),
            "highest_frequency_hz": float(und.frequencies_hz[-1]),
            "first_mode_damping_ratio": float(dam.damping_ratios[oscillatory][0])
            if oscillatory.any()
            else None,
            "max_eigenvalue_magnitude_1_per_s": float(np.abs(dam.eigenvalues).max()),
            "steady_tension_n": tension.tolist(),
            "steady_torque_head_n_m": float(u[0]),
            "steady_torque_tail_n_m": float(u[1]),
            "min_tension_n": float(tension.min()),
            "max_tension_n": t_max,
            "max_tension_point": int(np.argmax(tension)) + 1,
            "min_tension_point": int(np.argmin(tension)) + 1,
            "safety_factor": mbf / t_max if t_max > 0 and slack is None else None,
            "warnings": [slack] if slack else [],
        }
    )
    return out
