"""Adapters from :class:`~chainwatch.model.ChainModel` to scipy.signal and python-control objects.

python-control is an optional extra (``pip install chainwatch[test]`` or ``control``); it is
imported only when :func:`to_control` is called.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.signal as ss

from chainwatch.discretise import zoh
from chainwatch.model import INPUT_NAMES, ChainModel
from chainwatch.points import to_points

__all__ = ["to_control", "to_scipy"]


def _outputs(model: ChainModel, points: list[int] | None) -> tuple[np.ndarray, list[str]]:
    c = model.tension_output(points).toarray()
    pts = points if points is not None else to_points(range(model.n))
    return c, [f"tension_{p}" for p in pts]


def to_scipy(
    model: ChainModel, points: list[int] | None = None, dt: float | None = None
) -> ss.StateSpace:
    """``scipy.signal.StateSpace`` from torques [T_h, T_t] (N m) to tensions (N) at ``points``.

    With ``dt`` the model is discretised exactly (zero-order hold) at that step (s).
    """
    c, _ = _outputs(model, points)
    a, b = model.A.toarray(), model.B.toarray()
    d = np.zeros((c.shape[0], b.shape[1]))
    if dt is None:
        return ss.StateSpace(a, b, c, d)

    ad, bd = zoh(a, b, dt)
    return ss.StateSpace(ad, bd, c, d, dt=dt)


def to_control(model: ChainModel, points: list[int] | None = None, dt: float | None = None) -> Any:
    """``control.StateSpace`` with named signals: inputs torque_head/torque_tail, outputs
    tension_<i> (1-based contact points), states e_<i> and v_<i>.

    Raises
    ------
    ImportError
        If python-control is not installed (it is an optional extra).
    """
    try:
        import control
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("to_control needs python-control: pip install control") from exc
    sys = to_scipy(model, points, dt)
    _, outs = _outputs(model, points)
    states = [f"e_{i}" for i in range(1, model.n + 1)] + [f"v_{i}" for i in range(1, model.n + 1)]
    kwargs = {"dt": dt} if dt is not None else {}
    return control.ss(
        sys.A, sys.B, sys.C, sys.D, inputs=list(INPUT_NAMES), outputs=outs, states=states, **kwargs
    )
