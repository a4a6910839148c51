"""Estimation accuracy on the oracle plant described from its datasheet (not in ``make bench``).

The oracle plant (``shared/plants/oracle/record.py``, a conveyor maker's simulator written
independently of chainwatch; ``DATASHEET.md``) records nominal runs of one chain loop with its
per-element scatter (``--scatter SEED``), truth columns on (they are the score).  Two layouts:

* **15 sensors** at contacts 1, 11, ..., 141 (``--sensors 1:146:10``), spread round the ring,
  both strands;
* **3 sensors** at contacts 19, 68, 117 (the datasheet description's own layout), spread round
  the ring.

chainwatch's estimator (:func:`chainwatch.tdea.estimate_recording`, full observer) runs with the
datasheet description (``tests/plants/oracle_datasheet.toml``) and, for a deployment that fits
first, with the description :func:`chainwatch.fit.fit_description` fits on separate nominal
runs of the same face (same scatter seed, other plant-noise seeds, ``--no-truth``, the layout's
own sensors).  Printed per scatter seed and layout: zeta_F (eq 10, carrying strand 1..73) every
0.5 s after the ramp, its mean per 5 s block (does it grow in steady running?), its max over
t >= ramp end, over t >= ramp end + 1 s and over steady running (t >= ramp end +
:func:`chainwatch.fit.settle_time_s`) against the goals 0.02 (15 sensors) and 0.03 (3
sensors).  Scatter seed 401 is the "tuning" seed, 402 and 403 are held out and reported
separately.  Recordings are kept in ``--workdir``
and reused.

    python benchmarks/oracle_estimation.py [--duration 30] [--seeds 401,402,403] [--no-fit]
    python benchmarks/oracle_estimation.py --quick      # seed 401, 10 s, no fit
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from chainwatch.conveyor import Conveyor, load_conveyor
from chainwatch.fileio import strict_json, write_text
from chainwatch.fit import fit_description, settle_time_s
from chainwatch.metrics import zeta_f
from chainwatch.recording import read_recording
from chainwatch.tdea import estimate_recording

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from _shared import ORACLE  # noqa: E402

DATASHEET = ROOT / "tests" / "plants" / "oracle_datasheet.toml"
LAYOUTS = {"15": "1:146:10", "3": "19,68,117"}
GOAL = {"15": 0.02, "3": 0.03}
TUNING_SEED = 401
FIT_RUNS = 2
FIT_DURATION_S = 20.0
PRINT_STEP_S = 0.5
BLOCK_S = 5.0


def _plant_seed(scatter: int, layout: str, k: int) -> int:
    """Plant (noise) seed of run k of a face and layout: k = 0 scored, k >= 1 fit runs."""
    return 10 * scatter + 5 * (layout == "3") + k


def _record(workdir: Path, scatter: int, layout: str, k: int, duration: float) -> Path:
    truth = k == 0
    name = f"s{scatter}_q{layout}_{'score' if truth else f'fit{k}'}_{duration:g}s.parquet"
    out = workdir / name
    if out.is_file():
        return out
    cmd = [sys.executable, str(ORACLE / "record.py"), "--duration", f"{duration:g}",
           "--seed", str(_plant_seed(scatter, layout, k)), "--scatter", str(scatter),
           "--sensors", LAYOUTS[layout], "--out", str(out)]
    if not truth:
        cmd.append("--no-truth")
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out


def _ramp_end_s(conv: Conveyor) -> float:
    return max(conv.spec.drives.head.ramp_s, conv.spec.drives.tail.ramp_s)


def _score(conv: Conveyor, rec_path: Path, t_steady: float, t_after: float,
           t_ramp: float) -> dict:
    rec = read_recording(rec_path)
    t0 = time.perf_counter()
    est = estimate_recording(conv, rec)
    wall = time.perf_counter() - t0
    z = zeta_f(est.tensions["left"], rec.true_tensions("left"))
    t = rec.time - rec.time[0]
    grid = np.arange(t_after, t[-1] + 1e-9, PRINT_STEP_S)
    at = {f"{g:.1f}": float(z[int(np.abs(t - g).argmin())]) for g in grid}
    blocks = {}
    for a in np.arange(0.0, t[-1], BLOCK_S):
        m = (t >= a) & (t < a + BLOCK_S)
        blocks[f"{a:g}-{a + BLOCK_S:g}"] = float(z[m].mean())
    return {"at": at, "block_mean": blocks,
            "max_from_ramp_end": float(z[t >= t_ramp].max()),
            "max_after": float(z[t >= t_after].max()),
            "max_steady": float(z[t >= t_steady].max()),
            "mean_steady": float(z[t >= t_steady].mean()),
            "estimate_wall_s": wall}


def _line(label: str, r: dict, goal: float) -> str:
    ok = "met" if r["max_after"] <= goal else "NOT met"
    return (f"{label:28s} max(t>=ramp end) {r['max_from_ramp_end']:.4f}"
            f"  max(t>=after) {r['max_after']:.4f}  max(steady) {r['max_steady']:.4f}"
            f"  mean(steady) {r['mean_steady']:.4f}  goal {goal} {ok}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="scored run length (s)")
    ap.add_argument("--seeds", default="401,402,403", help="scatter seeds (first: tuning)")
    ap.add_argument("--no-fit", action="store_true", help="datasheet description only")
    ap.add_argument("--quick", action="store_true", help="seed 401, 10 s, no fit")
    ap.add_argument("--workdir", default=os.environ.get("TMPDIR", "/tmp") + "/oracle_estimation")
    ap.add_argument("--json", default=None, help="also write every figure to this JSON file")
    ap.add_argument("--jobs", type=int, default=2, help="plant runs at once")
    args = ap.parse_args(argv)
    if not (ORACLE / "record.py").is_file():
        print(f"oracle plant not found at {ORACLE} (set CHAINWATCH_ORACLE)")
        return 1
    seeds = [int(s) for s in args.seeds.split(",")]
    duration, fit = args.duration, not args.no_fit
    if args.quick:
        seeds, duration, fit = [TUNING_SEED], 10.0, False
    workdir = Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    conv = load_conveyor(DATASHEET)
    t_after = _ramp_end_s(conv) + 1.0
    t_steady = _ramp_end_s(conv) + settle_time_s(conv)
    print(f"oracle plant {ORACLE}; description {DATASHEET.name}; {duration:g} s runs; "
          f"layouts {LAYOUTS}; zeta_F eq 10 on contacts 1..{conv.n // 2}; after = t >= "
          f"{t_after:g} s, steady = t >= {t_steady:g} s", flush=True)

    jobs = [(s, q, 0, duration) for s in seeds for q in LAYOUTS]
    if fit:
        jobs += [(s, q, k, FIT_DURATION_S) for s in seeds for q in LAYOUTS
                 for k in range(1, FIT_RUNS + 1)]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        paths = dict(zip(jobs, pool.map(lambda j: _record(workdir, *j), jobs), strict=True))
    print(f"recordings ready in {time.perf_counter() - t0:.0f} s ({workdir})", flush=True)

    results: dict = {}
    for s in seeds:
        role = "tuning" if s == TUNING_SEED else "held-out"
        for q in LAYOUTS:
            key = f"scatter {s} ({role}), {q} sensors"
            descs = {"datasheet": conv}
            fit_info = None
            if fit:
                recs = [read_recording(paths[(s, q, k, FIT_DURATION_S)], n=conv.n)
                        for k in range(1, FIT_RUNS + 1)]
                res = fit_description(conv, recs)
                descs["fitted"] = res.conveyor
                rep = res.as_json()
                fit_info = {k: p["value"] for k, p in rep["parameters"].items()}
            results[key] = {"fit": fit_info}
            for dname, dconv in descs.items():
                r = _score(dconv, paths[(s, q, 0, duration)], t_steady, t_after,
                           _ramp_end_s(conv))
                results[key][dname] = r
                print(_line(f"{key}, {dname}:", r, GOAL[q]).replace(":  ", ": "), flush=True)
                print("   every 0.5 s: " + " ".join(f"{v:.3f}" for v in r["at"].values()))
                print("   5 s block means: " + ", ".join(
                    f"[{k}) {v:.4f}" for k, v in r["block_mean"].items()))
            if fit_info:
                print("   fitted: " + ", ".join(f"{k} {v:.4g}" for k, v in fit_info.items()))
    print("summary (max zeta_F over t >= after; goal 0.02 with 15 sensors, 0.03 with 3):")
    for key, r in results.items():
        cells = [f"{d} {r[d]['max_after']:.4f} (steady mean {r[d]['mean_steady']:.4f})"
                 for d in ("datasheet", "fitted") if d in r]
        print(f"  {key}: " + "; ".join(cells))
    if args.json:
        write_text(args.json, strict_json(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
