"""Time to result: `chainwatch estimate` of a 4 s recording cold and warm, and `--help`.

Measured in one process, every command in a fresh subprocess (wall seconds, best of a few
repeats; the machine is shared, the load average is printed):

* ``chainwatch estimate paper_lab REC`` (n = 146, 292 states, q = 15, 4 s at 1 kHz): the first
  call with an empty design cache, the second call of the same setup (design read from the
  cache), and a call with the cache off; the ratio first / second.  Baseline: a Python
  process that only imports the libraries every estimate needs (numpy, scipy.sparse,
  scipy.linalg, pyarrow.parquet, numba, pydantic), the floor of any such command.
* ``chainwatch --help`` against ``python -c pass``.
* In process: the observer design fresh vs read from the cache, and the dense modal (PBH) test
  on one BLAS thread vs the default threads.

Goals (issue 28): the second estimate within 1.5 s wall on the 2-core machine, --help within
0.5 s.  Run: ``python benchmarks/bench_time_to_result.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ESTIMATE_GOAL_S = 1.5
HELP_GOAL_S = 0.5
DURATION_S = 4.0
LIBRARIES = "import numpy, scipy.sparse, scipy.linalg, pyarrow.parquet, numba, pydantic"


def _env(cache: str) -> dict[str, str]:
    return {**os.environ, "CHAINWATCH_CACHE_DIR": cache,
            "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}


def _wall(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {res.stderr.strip()}")
    return wall


def _best(cmd: list[str], env: dict[str, str], repeats: int) -> float:
    return min(_wall(cmd, env) for _ in range(repeats))


def _goal(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _design_in_process() -> None:
    from threadpoolctl import threadpool_limits

    from chainwatch.cache import DesignCache
    from chainwatch.conveyor import load_conveyor
    from chainwatch.observer import model_observability
    from chainwatch.tdea import build_observer

    conv = load_conveyor("paper_lab")
    pts = conv.spec.sensors.left
    with tempfile.TemporaryDirectory() as tmp:
        cache = DesignCache(tmp)
        t0 = time.perf_counter()
        cold = build_observer(conv, pts, 1e-3, cache=cache)
        t_cold = time.perf_counter() - t0
        t_warm = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            warm = build_observer(conv, pts, 1e-3, cache=cache)
            t_warm = min(t_warm, time.perf_counter() - t0)
    same = warm.observer.gain.tobytes() == cold.observer.gain.tobytes()
    print(f"design in process (292 states): fresh {t_cold:.3f} s ({cold.info.detectability}; "
          f"Riccati {cold.info.riccati_seconds:.3f} s), from the cache {t_warm:.4f} s: "
          f"{t_cold / t_warm:.0f}x; gain bit-identical: {same}")
    model = cold.model
    times = {}
    for label, limit in (("default BLAS threads", None), ("one BLAS thread", 1)):
        with threadpool_limits(limits=limit):
            t = float("inf")
            for _ in range(2):
                t0 = time.perf_counter()
                model_observability(model, pts)
                t = min(t, time.perf_counter() - t0)
        times[label] = t
    print("dense PBH test (kept for refusals and the on-demand report): "
          + ", ".join(f"{k} {v:.3f} s" for k, v in times.items())
          + "; the design's own check (closed loop) adds no solve")


def main() -> None:
    # Nothing numerical runs in this process before the timings: the recording is simulated
    # in a subprocess too (worker threads left spinning here by a simulation in this process
    # doubled the measured wall times on the 2 cores).
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    py = sys.executable
    cli = [py, "-m", "chainwatch.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec = tmp / "rec.parquet"
        _wall([*cli, "simulate", "paper_lab", "--duration", str(DURATION_S), "--seed", "1",
               "--no-progress", "--out", str(rec)], _env("off"))
        est = [*cli, "estimate", "paper_lab", str(rec), "--out"]
        cache = str(tmp / "cache")
        first = _wall([*est, str(tmp / "e0.parquet")], _env(cache))
        second = _best([*est, str(tmp / "e1.parquet")], _env(cache), 3)
        off = _wall([*est, str(tmp / "e2.parquet")], _env("off"))
        floor = _best([py, "-c", LIBRARIES], _env("off"), 3)
        helps = _best([*cli, "--help"], _env(cache), 5)
        nothing = _best([py, "-c", "pass"], _env(cache), 5)
        import pyarrow.parquet as pq

        same = pq.read_table(tmp / "e0.parquet").equals(pq.read_table(tmp / "e1.parquet"))
        print(f"estimate paper_lab, {DURATION_S:g} s at 1 kHz (292 states, q = 15):")
        print(f"  first call (cold cache)  {first:6.2f} s")
        print(f"  second call (warm cache) {second:6.2f} s   first/second = "
              f"{first / second:.2f}x; goal <= {ESTIMATE_GOAL_S} s: "
              f"{_goal(second <= ESTIMATE_GOAL_S)}")
        print(f"  cache off                {off:6.2f} s")
        print(f"  baseline: import the libraries only {floor:5.2f} s (second call = "
              f"{second / floor:.2f}x that); estimates bit-identical cold/warm: {same}")
        print(f"chainwatch --help {helps:.3f} s, python -c pass {nothing:.3f} s "
              f"(ratio {helps / nothing:.1f}x); goal <= {HELP_GOAL_S} s: "
              f"{_goal(helps <= HELP_GOAL_S)}")
    _design_in_process()


if __name__ == "__main__":
    main()
