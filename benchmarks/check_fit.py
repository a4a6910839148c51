"""The fit's must-show check, longer than a test (not run by ``make bench``).

A small face (40 elements, one chain, coal, 10 sensors) or a preset is simulated on the
prototype (three seeds), then fitted from descriptions off by +-20 % in stiffness, chain and
coal friction and pretension; prints each parameter's relative error and zeta_F (eq 10,
carrying strand: at 3 s, max and mean over t >= 2 s) with the right, the wrong and the fitted
description, as JSON.

    python benchmarks/check_fit.py [--conveyor paper_lab] [--step 2e-4] [--duration 7]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from chainwatch.conveyor import Conveyor, load_conveyor
from chainwatch.fit import fit_description
from chainwatch.metrics import zeta_f
from chainwatch.prototype import simulate
from chainwatch.tdea import estimate_recording


def _off(conv: Conveyor, sign: float) -> Conveyor:
    d = conv.spec.model_dump()
    d["chain"]["axial_stiffness_n"] = conv.spec.chain.ea_n * (1 + 0.2 * sign)
    d["friction"]["chain_trough"] *= 1 - 0.2 * sign
    d["friction"]["coal_trough"] *= 1 + 0.2 * sign
    d["tension"]["pretension_n"] *= 1 - 0.2 * sign
    return Conveyor.from_dict(d)


def _zeta(conv: Conveyor, rec) -> list[float]:
    est = estimate_recording(conv, rec).tensions["left"]
    z = zeta_f(est, rec.true_tensions("left"))
    t = rec.time
    return [float(z[np.argmin(abs(t - 3.0))]), float(z[t >= 2].max()), float(z[t >= 2].mean())]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--conveyor", default=None, help="preset or TOML (default: the small face)")
    ap.add_argument("--step", type=float, default=2e-4, help="prototype integrator step (s)")
    ap.add_argument("--duration", type=float, default=7.0)
    ap.add_argument("--seeds", default="11,12,13")
    a = ap.parse_args()
    if a.conveyor is None:
        from test_fit import SMALL

        true = Conveyor.from_dict(SMALL)
    else:
        true = load_conveyor(a.conveyor)
    recs = [simulate(true, a.duration, true.spec.sensors.sample_rate_hz, seed=int(s),
                     max_step_s=a.step) for s in a.seeds.split(",")]
    spec = true.spec
    out: dict = {"right": [_zeta(true, r) for r in recs]}
    for sign in (1.0, -1.0):
        wrong = _off(true, sign)
        t0 = time.perf_counter()
        res = fit_description(wrong, recs)
        p = res.as_json()["parameters"]
        out[f"off{sign:+.0f}"] = {
            "relative_error": {
                "pretension_n": p["pretension_n"]["value"] / spec.tension.pretension_n - 1,
                "chain_trough": p["chain_trough"]["value"] / spec.friction.chain_trough - 1,
                "coal_trough": p["coal_trough"]["value"] / spec.friction.coal_trough - 1,
                "stiffness": p["stiffness_scale"]["value"] * wrong.spec.chain.ea_n
                / spec.chain.ea_n - 1},
            "parameters": p, "notes": res.as_json()["notes"],
            "fit_s": time.perf_counter() - t0,
            "zeta_wrong": [_zeta(wrong, r) for r in recs],
            "zeta_fitted": [_zeta(res.conveyor, r) for r in recs]}
    print(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
