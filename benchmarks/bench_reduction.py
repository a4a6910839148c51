"""Order, cost and accuracy of the reduced observers on a virtual-prototype recording.

For field_300m (q = 15 sensors spread over the carrying strand, dt = 1 ms, +10 % stiffness and
-10 % mass error in the observer) it compares the full 292-state Kalman observer with

* the paper's dimension-minimized observers (I0 consecutive elements lumped), and
* square-root balanced truncation and modal truncation of the full observer itself (a discrete
  LTI map from [u; y] to the 146 tensions), started from zero state,

and prints the order, the flops per sample of a dense implementation (the full observer's
banded cost is printed by bench_estimation) and zeta_F (eq 10) over the carrying strand: at
t = 3 s and the time-RMS over 3.2-4.1 s.
"""

from __future__ import annotations

import time

import numpy as np

from chainwatch.conveyor import load_conveyor
from chainwatch.estimation import estimate
from chainwatch.metrics import zeta_f
from chainwatch.prototype import simulate
from chainwatch.reduction import (
    balanced_truncation,
    modal_truncation,
    observer_system,
)
from chainwatch.reduction import simulate as run_reduced
from chainwatch.reproduce import carrying_layout
from chainwatch.tdea import build_observer, drive_inputs


def _zetas(est: np.ndarray, truth: np.ndarray, time_s: np.ndarray) -> tuple[float, float]:
    k3 = int(np.argmin(np.abs(time_s - 3.0)))
    window = np.flatnonzero((time_s >= 3.2) & (time_s <= 4.1))[::10]
    rms = float(np.sqrt(np.mean([zeta_f(est[k], truth[k]) ** 2 for k in window])))
    return float(zeta_f(est[k3], truth[k3])), rms


def main() -> None:
    conv = load_conveyor("field_300m")
    pts = carrying_layout(conv.n, 15)
    rec = simulate(conv, 4.1, 1000.0, seed=5, sensors={"left": pts, "right": []})
    have, meas = rec.measured("left")
    y = meas[:, [have.index(p) for p in pts]]
    u = drive_inputs(rec, conv.spec.num_chains)
    truth = rec.true_tensions("left")
    pre = conv.spec.tension.pretension_n
    print(f"field_300m, q = {len(pts)}, dt = 1 ms, observer stiffness x1.1, mass x0.9")
    print(f"{'observer':28s} {'order':>5s} {'kflop/sample':>12s} {'zeta(3 s)':>10s} "
          f"{'zeta rms':>9s} {'design s':>8s}")

    def row(name, order, flops, est, secs):
        z3, zr = _zetas(est, truth, rec.time)
        print(f"{name:28s} {order:5d} {flops / 1e3:12.1f} {z3:10.4f} {zr:9.4f} {secs:8.2f}")

    full = None
    for i0 in (1, 2, 3, 4, 6, 9):
        t0 = time.perf_counter()
        setup = build_observer(conv, pts, 1e-3, i0=i0, stiffness_factor=1.1, mass_factor=0.9)
        secs = time.perf_counter() - t0
        est = estimate(setup.observer, y, u,
                       z0=setup.initial_state(setup.model.rest_state(pre))).tensions
        nx = setup.order
        dense = 2 * (nx * nx + nx * (2 + len(pts)) + conv.n * nx)
        row("full Kalman" if i0 == 1 else f"lumped I0 = {i0}", nx, dense, est, secs)
        if i0 == 1:
            full = setup
    a, b, c, d = observer_system(full.observer)
    w = np.hstack([u, y])
    for order in (120, 80, 50):
        for name, fn in (("balanced truncation", balanced_truncation),
                         ("modal truncation", modal_truncation)):
            t0 = time.perf_counter()
            red = fn(a, b, c, d, order=order, dt=1e-3)
            secs = time.perf_counter() - t0
            est = run_reduced(red, w)
            row(f"{name} r = {order}", red.order, red.flops_per_sample, est, secs)


if __name__ == "__main__":
    main()
