"""Per-sample cost of the steady-state observer, n = 146, q = 15, all 146 tensions out.

Compares, in one process: the compiled batch loop (:func:`chainwatch.estimation.estimate`), the
streaming :class:`~chainwatch.estimation.Estimator`, a naive dense numpy loop and filterpy's
``KalmanFilter`` (predict/update).  Goals: batch <= 2 us/sample (>= 10x naive, >= 1000x
filterpy), streaming <= 20 us/sample.  Run: ``python benchmarks/bench_estimation.py``.
"""

from __future__ import annotations

import time

import numpy as np

from chainwatch.conveyor import load_conveyor
from chainwatch.estimation import Estimator, compiled_observer, estimate
from chainwatch.model import ChainModel
from chainwatch.observer import design_observer


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(preset: str = "field_300m", steps: int = 20000, repeats: int = 5) -> dict[str, float]:
    model = ChainModel.from_conveyor(load_conveyor(preset))
    n = model.n
    pts = list(range(5, n + 1, 10))[:15]
    t0 = time.perf_counter()
    obs, info = design_observer(model, 1e-3, pts, check=False)
    t_design = time.perf_counter() - t0
    comp = compiled_observer(obs)
    rng = np.random.default_rng(0)
    u0 = model.steady_torques(1.3, (2 / 3, 1 / 3))
    y = rng.normal(250e3, 2e3, (steps, len(pts)))
    u = np.tile(u0, (steps, 1))
    estimate(comp, y[:10], u[:10])  # compile
    batch = _best(lambda: estimate(comp, y, u), repeats) / steps

    est = Estimator(comp)
    out = np.empty(n)
    est.step(y[0], u[0], out)

    def stream():
        for k in range(steps):
            est.step(y[k], u[k], out)

    streaming = _best(stream, repeats) / steps

    ad, bd, h, lg, c = obs.ad, obs.bd, obs.h, obs.gain, obs.output.toarray()
    n_naive = min(steps, 5000)

    def naive():
        z = np.zeros(obs.n_states)
        for k in range(n_naive):
            zp = z + lg @ (y[k] - h @ z)
            out[:] = c @ zp
            z = ad @ zp + bd @ u[k]

    dense = _best(naive, 3) / n_naive

    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=obs.n_states, dim_z=len(pts), dim_u=2)
    kf.F, kf.B, kf.H, kf.Q, kf.R = ad, bd, h, obs.process_covariance, obs.r
    kf.P = obs.covariance.copy()
    kf.x = np.zeros(obs.n_states)
    n_fp = 100

    def fp():
        for k in range(n_fp):
            kf.update(y[k])
            out[:] = c @ kf.x
            kf.predict(u=u[k])

    filt = _best(fp, 2) / n_fp
    res = {
        "design_s": t_design,
        "riccati_s": info.riccati_seconds,
        "riccati_residual": info.riccati_residual,
        "spectral_radius": info.spectral_radius,
        "band_width": comp.band_width,
        "flops_per_sample": comp.flops_per_sample,
        "dense_flops_per_sample": 2 * (obs.n_states**2 + 2 * obs.n_states * len(pts)
                                       + n * obs.n_states),
        "batch_us": batch * 1e6,
        "streaming_us": streaming * 1e6,
        "naive_numpy_us": dense * 1e6,
        "filterpy_us": filt * 1e6,
    }
    res["naive_over_batch"] = dense / batch
    res["filterpy_over_batch"] = filt / batch
    res["naive_over_streaming"] = dense / streaming
    print(f"bench_estimation [{preset}] n={n} q={len(pts)} dt=1 ms, all {n} tensions out")
    print(f"  design {t_design:.2f} s (DARE {info.riccati_seconds:.2f} s, residual "
          f"{info.riccati_residual:.1e}), rho(Ad - G H) = {info.spectral_radius:.6f}")
    print(f"  band width {comp.band_width} of {n}; {comp.flops_per_sample} flop/sample "
          f"(dense {res['dense_flops_per_sample']})")
    print(f"  batch      {res['batch_us']:8.2f} us/sample   goal <= 2")
    print(f"  streaming  {res['streaming_us']:8.2f} us/sample   goal <= 20")
    print(f"  naive      {res['naive_numpy_us']:8.2f} us/sample   ({res['naive_over_batch']:.1f}x "
          "batch, goal >= 10x)")
    print(f"  filterpy   {res['filterpy_us']:8.1f} us/sample   "
          f"({res['filterpy_over_batch']:.0f}x batch, goal >= 1000x)")
    return res


if __name__ == "__main__":
    main()
