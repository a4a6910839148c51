"""Benchmark: wall time and real-time factor of the virtual prototype.

Scenario: ``field_300m`` double chain, 4.1 s (the paper's time base), 1 kHz output, PI drives,
a breakage at 3.01 s, one core.  The first (compiling) run is excluded; the best of three timed
runs is reported.  Goal: at least 10x faster than real time.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def main(repeats: int = 3) -> dict[str, float]:
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate

    cv = load_conveyor("field_300m")
    duration = 4.1
    simulate(cv, 0.01, 1000.0, 0)  # compile (or load the numba cache)
    walls = []
    for k in range(repeats):
        t0 = time.perf_counter()
        rec = simulate(cv, duration, 1000.0, k, faults=["breakage:left:37@3.01"])
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    meta = rec.metadata["scenario"]
    rtf = duration / wall
    print(f"prototype field_300m: {2 * meta['physics']['n_bodies_per_chain']} bodies, "
          f"step {meta['step_s'] * 1e3:.2f} ms, {rec.time.size} samples at 1 kHz")
    print(f"  wall time {wall:.3f} s for {duration} s simulated "
          f"(best of {repeats}: {', '.join(f'{w:.3f}' for w in walls)})")
    print(f"  real-time factor {rtf:.1f}x faster than real time (goal >= 10x)")
    return {"wall_s": wall, "real_time_factor": rtf}


if __name__ == "__main__":
    main()
