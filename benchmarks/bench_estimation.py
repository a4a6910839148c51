"""Per-sample cost of the steady-state observer, n = 146, q = 15, all 146 tensions out.

Compares, in one process: the compiled batch loop (:func:`chainwatch.estimation.estimate`) on
one series, on B independent series (reported per sample *per series*, both ways of running
them), the streaming :class:`~chainwatch.estimation.Estimator`, a naive dense numpy loop and
filterpy's ``KalmanFilter`` (predict/update), and the paper's dimension-minimized observers
(I0 = 2, 3) for scale.  Goals: batch <= 2 us/sample (>= 10x naive, >= 1000x filterpy), checked
both for one series alone and per sample per series (conveyor) in a batch of
:data:`HEADLINE_B` series run in lockstep (simdkalman-style leading batch axis); streaming
<= 20 us/sample.  Every time is the best of several repeats (the machine is shared; the load
average is printed).
Run: ``python benchmarks/bench_estimation.py``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from chainwatch.conveyor import load_conveyor
from chainwatch.estimation import LOCKSTEP_MIN_SERIES, Estimator, compiled_observer, estimate
from chainwatch.model import ChainModel
from chainwatch.observer import design_observer
from chainwatch.tdea import build_observer

BATCHES = (4, 8, 16, 32, 64)
HEADLINE_B = 64  # the batch whose lockstep per-series figure is checked against the goal
LUMPED = (2, 3)


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_any_threads(fn, repeats: int) -> float:
    """Best time of ``fn`` with the default BLAS threads and with one (whichever favours it).

    On a shared 2-core machine a multi-threaded BLAS can run 30x slower than one thread, which
    would flatter the compiled loop; the comparison uses the competitor's better figure.
    """
    best = _best(fn, repeats)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - optional
        return best
    with threadpool_limits(limits=1):
        return min(best, _best(fn, repeats))


def _goal(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main(preset: str = "field_300m", steps: int = 20000, repeats: int = 7) -> dict[str, float]:
    load_before = os.getloadavg()[0]
    model = ChainModel.from_conveyor(load_conveyor(preset))
    n = model.n
    pts = list(range(5, n + 1, 10))[:15]
    q = len(pts)
    t0 = time.perf_counter()
    obs, info = design_observer(model, 1e-3, pts, check=False)
    t_design = time.perf_counter() - t0
    comp = compiled_observer(obs)
    n_states = obs.n_states
    rng = np.random.default_rng(0)
    u0 = model.steady_torques(1.3, (2 / 3, 1 / 3))
    y = rng.normal(250e3, 2e3, (steps, q))
    u = np.tile(u0, (steps, 1))
    estimate(comp, y[:10], u[:10])  # compile
    batch = _best(lambda: estimate(comp, y, u), repeats) / steps

    # B independent series (Monte Carlo): per sample per series, both execution orders
    t_b = 2000
    batched: dict[tuple[int, bool], float] = {}
    for nb in BATCHES:
        yb = rng.normal(250e3, 2e3, (nb, t_b, q))
        for lockstep in (False, True):
            estimate(comp, yb[:, :5], u[:5], lockstep=lockstep)  # compile
            tb = _best(lambda yb=yb, ls=lockstep: estimate(comp, yb, u[:t_b], lockstep=ls),
                       max(3, repeats // 2))
            batched[nb, lockstep] = tb / (t_b * nb)

    est = Estimator(comp)
    out = np.empty(n)
    est.step(y[0], u[0], out)

    def stream():
        for k in range(steps):
            est.step(y[k], u[k], out)

    streaming = _best(stream, repeats) / steps

    ad, bd, h, lg, c = obs.ad, obs.bd, obs.h, obs.gain, obs.output.toarray()
    n_naive = min(steps, 5000)

    def naive():  # the straightforward dense filter-form loop
        z = np.zeros(n_states)
        for k in range(n_naive):
            zp = z + lg @ (y[k] - h @ z)
            out[:] = c @ zp
            z = ad @ zp + bd @ u[k]

    dense = _best_any_threads(naive, 3) / n_naive

    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=n_states, dim_z=q, dim_u=2)
    kf.F, kf.B, kf.H, kf.Q, kf.R = ad, bd, h, obs.process_covariance, obs.r
    kf.P = obs.covariance.copy()
    kf.x = np.zeros(n_states)
    n_fp = 100

    def fp():
        for k in range(n_fp):
            kf.update(y[k])
            out[:] = c @ kf.x
            kf.predict(u=u[k])

    filt = _best_any_threads(fp, 3) / n_fp

    # the paper's dimension-minimized observers (I0 elements lumped), same sensors, all n
    # tensions reconstructed: what the reduced order buys (accuracy: bench_reduction.py)
    lumped: dict[int, tuple[int, int, int, float]] = {}
    conv = load_conveyor(preset)
    for i0 in LUMPED:
        red = compiled_observer(build_observer(conv, pts, 1e-3, i0=i0).observer)
        estimate(red, y[:10], u[:10])  # compile
        t_red = _best(lambda red=red: estimate(red, y, u), repeats) / steps
        lumped[i0] = (red.observer.n_states, red.band_width, red.flops_per_sample, t_red)
    load_after = os.getloadavg()[0]

    w = comp.band_width
    nnz_h, nnz_c = int(comp.h_val.size), int(comp.o_val.size)
    # the alternative z+ = Ad z + G r + Bd u, F = C z + (C L) r, G = Ad L: same band, but the
    # gain term is applied twice (G r over N states and (C L) r over n_out outputs)
    restructured = 2 * (4 * n * w + n_states * q + obs.n_outputs * q + nnz_h + nnz_c
                        + n_states * obs.n_inputs)
    res = {
        "design_s": t_design,
        "riccati_s": info.riccati_seconds,
        "riccati_residual": info.riccati_residual,
        "spectral_radius": info.spectral_radius,
        "band_width": w,
        "band_dropped": comp.band_dropped,
        "band_runs": comp.band_runs,
        "band_snapped": comp.band_snapped,
        "flops_per_sample": comp.flops_per_sample,
        "restructured_flops_per_sample": restructured,
        "dense_flops_per_sample": 2 * (n_states**2 + 2 * n_states * q + n * n_states),
        "batch_us": batch * 1e6,
        "streaming_us": streaming * 1e6,
        "naive_numpy_us": dense * 1e6,
        "filterpy_us": filt * 1e6,
        "load_before": load_before,
        "load_after": load_after,
    }
    for (nb, lockstep), tb in batched.items():
        res[f"batch_B{nb}_{'lockstep' if lockstep else 'serial'}_us_per_series"] = tb * 1e6
    for i0, (_, _, _, t_red) in lumped.items():
        res[f"batch_lumped_I0_{i0}_us"] = t_red * 1e6
    lock = batched[HEADLINE_B, True]
    res["lockstep_us_per_series"] = lock * 1e6
    res["naive_over_batch"] = dense / batch
    res["filterpy_over_batch"] = filt / batch
    res["naive_over_lockstep"] = dense / lock
    res["filterpy_over_lockstep"] = filt / lock
    res["naive_over_streaming"] = dense / streaming

    print(f"bench_estimation [{preset}] n={n} q={q} dt=1 ms, all {n} tensions out; "
          f"load average {load_before:.2f} -> {load_after:.2f} (2 cores, shared)")
    print(f"  design {t_design:.2f} s (DARE {info.riccati_seconds:.2f} s, residual "
          f"{info.riccati_residual:.1e}), rho(Ad - G H) = {info.spectral_radius:.6f}")
    print(f"  band width {w} of {n} (dropped {comp.band_dropped:.1e} rel.); "
          f"{comp.band_runs} distinct coefficient runs of {comp.npad // 8} blocks of 8 rows "
          f"(Ad snapped by {comp.band_snapped:.1e} rel.)")
    print(f"  {comp.flops_per_sample} flop/sample (dense {res['dense_flops_per_sample']}; "
          f"G = Ad L form {restructured})")
    print(f"  batch, 1 series alone {res['batch_us']:7.2f} us/sample   goal <= 2: "
          f"{_goal(res['batch_us'] <= 2)}")
    print("  batch of B series, us per sample PER SERIES (not the single-series figure; "
          f"default: lockstep in groups of 8, a remainder of < {LOCKSTEP_MIN_SERIES} one by one):")
    for nb in BATCHES:
        serial, lk = batched[nb, False] * 1e6, batched[nb, True] * 1e6
        print(f"    B = {nb:3d}   one after another {serial:6.2f}   lockstep {lk:6.2f}")
    print(f"  per sample per series (conveyor) in a batch of B = {HEADLINE_B}, lockstep: "
          f"{res['lockstep_us_per_series']:.2f} us   goal <= 2: "
          f"{_goal(res['lockstep_us_per_series'] <= 2)}")
    print(f"    {res['naive_over_lockstep']:.1f}x naive (goal >= 10x: "
          f"{_goal(res['naive_over_lockstep'] >= 10)}), {res['filterpy_over_lockstep']:.0f}x "
          f"filterpy (goal >= 1000x: {_goal(res['filterpy_over_lockstep'] >= 1000)}); "
          "naive and filterpy run one series")
    print(f"  streaming            {res['streaming_us']:8.2f} us/sample   goal <= 20: "
          f"{_goal(res['streaming_us'] <= 20)}")
    print("  (naive and filterpy: best of default and single-threaded BLAS)")
    print(f"  naive dense numpy    {res['naive_numpy_us']:8.2f} us/sample   "
          f"({res['naive_over_batch']:.1f}x batch of 1 series, goal >= 10x: "
          f"{_goal(res['naive_over_batch'] >= 10)}; {res['naive_over_streaming']:.1f}x streaming)")
    print(f"  filterpy             {res['filterpy_us']:8.1f} us/sample   "
          f"({res['filterpy_over_batch']:.0f}x batch of 1 series, goal >= 1000x: "
          f"{_goal(res['filterpy_over_batch'] >= 1000)})")
    print("  dimension-minimized observers (paper's lumping, all tensions reconstructed; "
          "not the full-order figure above):")
    for i0, (ns, wr, fl, t_red) in lumped.items():
        print(f"    I0 = {i0}: {ns} states, band {wr}, {fl} flop/sample, batch "
              f"{t_red * 1e6:6.2f} us/sample ({dense / t_red:.1f}x naive full-order)")
    return res


if __name__ == "__main__":
    main()
