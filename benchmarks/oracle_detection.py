"""Detection on the oracle plant, calibrated on its own measured running (not in ``make bench``).

The oracle plant (``shared/plants/oracle/record.py``, a conveyor maker's simulator written
independently of chainwatch; ``DATASHEET.md``) is described from its datasheet only
(``tests/plants/oracle_datasheet.toml``) and recorded as a face would be: ``--no-truth``,
3 sensors (19, 68, 117).  ``chainwatch calibrate`` runs on 3 x 60 s of nominal running of
the calibration scatter seeds; then ``chainwatch detect`` on held-out runs of other scatter
seeds, set by set (a set: three scatter seeds, the same faults):

* 12 breakages ``break:C@T`` (carrying 5, 25, 45, 60; return 85 ... 140), 12 s runs;
* 6 stuck flights ``resist:C@T:N`` of 20-50 kN, 12 s runs;
* nominal runs of 60 s (``--nominal-runs`` per scatter seed) for false alarms.

Printed per set (and as JSON with ``--json``): breakages typed ``breakage`` and placed within
+-3 points, per strand, with the median delay (alarm time - onset); stuck flights typed
``stuck`` on the left chain and their median delay; chainwatch alarms on the nominal runs and
the armed hours; and the calibration's wall time and arming instant after the ramp.  Set
``tuning`` (scatter 321-323) is where settings may be chosen; ``A`` (311-313) and ``B``
(331-333) are held out and are reported separately.  Recordings are kept in ``--workdir``.

    python benchmarks/oracle_detection.py [--sets A,B] [--nominal-runs 8] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from _shared import ORACLE  # noqa: E402
from chainwatch.fileio import strict_json, write_text  # noqa: E402

DATASHEET = ROOT / "tests" / "plants" / "oracle_datasheet.toml"
SENSORS = "19,68,117"
CALIBRATION = ((301, 1), (302, 2), (303, 3))  # (scatter, plant seed), 60 s each
SETS = {"tuning": (321, 322, 323), "A": (311, 312, 313), "B": (331, 332, 333)}
SEED_BASE = {"tuning": 21, "A": 51, "B": 71}
BREAKS = ((5, 8.01), (25, 8.31), (45, 8.61), (60, 8.91), (85, 8.01), (95, 8.31),
          (100, 8.61), (110, 8.91), (115, 8.01), (125, 8.31), (135, 8.61), (140, 8.91))
STUCK = ((30, 8.01, 30e3), (60, 8.31, 20e3), (100, 8.61, 40e3), (130, 8.91, 50e3),
         (15, 8.01, 50e3), (120, 8.31, 30e3))
N = 146


def _record(out: Path, scatter: int, seed: int, duration: float, fault: str | None) -> Path:
    if out.is_file():
        return out
    cmd = [sys.executable, str(ORACLE / "record.py"), "--duration", f"{duration:g}",
           "--seed", str(seed), "--scatter", str(scatter), "--sensors", SENSORS,
           "--no-truth", "--out", str(out)]
    if fault:
        cmd += ["--fault", fault]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out


def _chainwatch(*args: str) -> str:
    res = subprocess.run([sys.executable, "-m", "chainwatch.cli", *args], capture_output=True,
                         text=True)
    if res.returncode != 0:
        raise SystemExit(f"chainwatch {' '.join(args)}: exit {res.returncode}\n{res.stderr}")
    return res.stdout


def _alarms(path: Path) -> list[dict]:
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return [a for a in rows if a.get("detector", "chainwatch") == "chainwatch"]


def _ring(a: int, b: int) -> int:
    d = abs(a - b) % N
    return min(d, N - d)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", default="A,B", help="comma list of tuning, A, B")
    ap.add_argument("--nominal-runs", type=int, default=8, help="60 s runs per scatter seed")
    ap.add_argument("--jobs", type=int, default=2, help="plant runs and detections at once")
    ap.add_argument("--workdir", default=os.environ.get("TMPDIR", "/tmp") + "/oracle_detection")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if not (ORACLE / "record.py").is_file():
        print(f"oracle plant not found at {ORACLE} (set CHAINWATCH_ORACLE)")
        return 1
    work = Path(a.workdir)
    work.mkdir(parents=True, exist_ok=True)
    sets = [s.strip() for s in a.sets.split(",") if s.strip()]
    jobs = [(work / f"cal_{c}.parquet", c, s, 60.0, None) for c, s in CALIBRATION]
    runs: dict[str, list[tuple]] = {}
    for name in sets:
        sc, base = SETS[name], SEED_BASE[name]
        rows = []
        for i, (p, t) in enumerate(BREAKS):
            rows.append(("breakage", p, t, work / f"{name}_b{p}.parquet", sc[i % 3], base + i,
                         f"break:{p}@{t:g}"))
        for i, (p, t, f) in enumerate(STUCK):
            k = len(BREAKS) + i
            rows.append(("stuck", p, t, work / f"{name}_s{p}.parquet", sc[k % 3], base + k,
                         f"resist:{p}@{t:g}:{f:g}"))
        for c in sc:
            for j in range(a.nominal_runs):
                rows.append(("nominal", None, None, work / f"{name}_n{c}_{j}.parquet", c,
                             10 * c + 4 + j, None))
        runs[name] = rows
        jobs += [(r[3], r[4], r[5], 60.0 if r[0] == "nominal" else 12.0, r[6]) for r in rows]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=a.jobs) as pool:
        list(pool.map(lambda j: _record(*j), jobs))
    print(f"{len(jobs)} recordings ready in {time.perf_counter() - t0:.0f} s ({work})",
          file=sys.stderr, flush=True)

    cal = work / "cal.json"
    t1 = time.perf_counter()
    out_cal = _chainwatch("calibrate", str(DATASHEET), *[str(j[0]) for j in jobs[:3]],
                          "--out", str(cal))
    cal_wall = time.perf_counter() - t1
    arm = float(json.loads(cal.read_text())["arming"]["arm_time_s"])
    report: dict = {"calibration": {"wall_s": round(cal_wall, 1), "arm_time_s": arm,
                                    "after_ramp_s": round(arm - 1.0, 3),
                                    "stdout": out_cal.splitlines()}}
    print(f"calibrate: {cal_wall:.0f} s wall, armed {arm:.2f} s ({arm - 1.0:.2f} s after the "
          "ramp)", flush=True)

    def detect(row: tuple) -> dict:
        kind, p, t, rec = row[:4]
        o = rec.with_suffix(".jsonl")
        _chainwatch("detect", str(DATASHEET), str(rec), "--calibration", str(cal), "--out",
                    str(o), "--no-baselines")
        al = _alarms(o)
        if kind == "nominal":
            return {"kind": kind, "alarms": len(al), "rec": rec.name}
        first = next((x for x in al if x["time"] >= t - 1e-9), None)
        early = [x for x in al if x["time"] < t - 1e-9]
        if first is None:
            return {"kind": kind, "point": p, "found": False, "early": len(early)}
        return {"kind": kind, "point": p, "found": True, "early": len(early),
                "type": first["type"], "side": first["side"], "placed": first["point"],
                "error": _ring(int(first["point"]), p),
                "delay_ms": round((first["time"] - t) * 1e3, 1)}

    for name in sets:
        with ThreadPoolExecutor(max_workers=a.jobs) as pool:
            res = list(pool.map(detect, runs[name]))
        noms = [r for r in res if r["kind"] == "nominal"]
        armed_h = len(noms) * (60.0 - arm) / 3600.0
        summary: dict = {"nominal_runs": len(noms), "armed_h": round(armed_h, 3),
                         "false_alarms": sum(r["alarms"] for r in noms)}
        for strand, lo, hi in (("carrying", 1, N // 2), ("return", N // 2 + 1, N)):
            b = [r for r in res if r["kind"] == "breakage" and lo <= r["point"] <= hi]
            ok = [r for r in b if r["found"] and r["type"] == "breakage" and r["error"] <= 3]
            d = [r["delay_ms"] for r in b if r["found"]]
            summary[f"breakage_{strand}"] = {
                "placed_within_3": f"{len(ok)} of {len(b)}",
                "median_delay_ms": float(np.median(d)) if d else None,
                "errors": [r.get("error") if r.get("type") == "breakage" else r.get("type")
                           for r in b]}
        s = [r for r in res if r["kind"] == "stuck"]
        ok = [r for r in s if r["found"] and r["type"] == "stuck" and r["side"] == "left"]
        d = [r["delay_ms"] for r in s if r["found"]]
        summary["stuck"] = {"typed_and_sided": f"{len(ok)} of {len(s)}",
                            "median_delay_ms": float(np.median(d)) if d else None,
                            "got": [r.get("type") for r in s]}
        summary["alarms_before_onset"] = sum(r.get("early", 0) for r in res)
        role = "tuning" if name == "tuning" else "held out"
        report[name] = {"scatter": SETS[name], "role": role, "summary": summary, "runs": res}
        print(f"set {name} ({role}, scatter {SETS[name]}): {json.dumps(summary)}", flush=True)
    if a.json:
        write_text(a.json, strict_json(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
