"""Alarms of ``chainwatch detect`` on paper_lab recordings, compared between two code trees.

34 recordings of chainwatch's own prototype (paper_lab, q = 15 and q = 3 a chain on both
chains): per layout 5 breakages, 3 stuck scrapers, 2 jams, 4 sensor faults and 3 nominal runs;
each code tree calibrates on the same 2 nominal runs (20 s at q = 15, 40 s at q = 3) and
detects on the rest.  The alarms must agree field for field (type, side, points, time, onset,
severity to 1e-9 relative): a change that claims not to touch a path shows it.

    python benchmarks/compare_alarms.py --before OLD/src --after NEW/src --work DIR

(``git worktree add --detach OLD <commit>`` gives the old tree.)  Recordings are made once in
DIR (with the first tree; the prototype must be the same in both), calibrations per tree.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _golden import FAULTS  # the golden set's faults

PY = sys.executable
LAYOUTS = {"q15": ",".join(str(p) for p in range(5, 146, 10)), "q3": "10,58,107"}


def run(src: str, *args: str) -> None:
    env = {**os.environ, "PYTHONPATH": src, "OPENBLAS_NUM_THREADS": "1"}
    r = subprocess.run([PY, "-m", "chainwatch.cli", *args], env=env, capture_output=True,
                       text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {r.returncode}\n{r.stderr[-2000:]}")


def alarms_of(src: str, work: Path, tag: str) -> dict[str, list[dict]]:
    """The alarms of every recording (name -> JSON lines) with the code tree ``src``."""
    result: dict[str, list[dict]] = {}
    for lay, sens in LAYOUTS.items():
        extra = ["--sensors", f"left:{sens}", "--sensors", f"right:{sens}"]
        first = int(sens.split(",")[0])
        recs = {}
        for i in range(2):
            p = work / f"{lay}_nom{i}.parquet"
            if not p.exists():
                run(src, "simulate", "paper_lab", "--duration", "20" if lay == "q15" else "40",
                    "--seed", str(10 + i), "--out", str(p), "--no-progress", *extra)
        for i in range(3):
            p = work / f"{lay}_held{i}.parquet"
            if not p.exists():
                run(src, "simulate", "paper_lab", "--duration", "8", "--seed", str(20 + i),
                    "--out", str(p), "--no-progress", *extra)
            recs[p.stem] = p
        for i, f in enumerate(FAULTS):
            p = work / f"{lay}_f{i}.parquet"
            if not p.exists():
                run(src, "simulate", "paper_lab", "--duration", "4.5", "--seed", str(40 + i),
                    "--fault", f.format(s=first), "--out", str(p), "--no-progress", *extra)
            recs[p.stem] = p
        cal = work / f"{lay}_cal_{tag}.json"
        if not cal.exists():
            run(src, "calibrate", "paper_lab", str(work / f"{lay}_nom0.parquet"),
                str(work / f"{lay}_nom1.parquet"), "--out", str(cal))
        for name, p in recs.items():
            o = work / f"{name}_{tag}.jsonl"
            run(src, "detect", "paper_lab", str(p), "--calibration", str(cal), "--out", str(o),
                "--no-baselines")
            result[name] = [json.loads(x) for x in o.read_text().splitlines() if x.strip()]
        print(f"{tag}: {lay} done", file=sys.stderr, flush=True)
    return result


KEYS = ("type", "side", "point", "point_low", "point_high", "time", "onset", "severity",
        "detector")


def _same(u: list[dict], v: list[dict]) -> bool:
    if len(u) != len(v):
        return False
    for p, q in zip(u, v, strict=True):
        for k in KEYS:
            x, y = p.get(k), q.get(k)
            if isinstance(x, float) and isinstance(y, float):
                if not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12):
                    return False
            elif x != y:
                return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", required=True, help="src folder of the old code tree")
    ap.add_argument("--after", required=True, help="src folder of the new code tree")
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    old = alarms_of(a.before, work, "before")
    new = alarms_of(a.after, work, "after")
    diff = [k for k in sorted(old) if not _same(old[k], new[k])]
    for k in diff:
        print(f"{k}: {[(x['type'], x['side'], x['point'], x['time']) for x in old[k]]} -> "
              f"{[(x['type'], x['side'], x['point'], x['time']) for x in new[k]]}")
    print(f"{len(old)} recordings, {sum(len(v) for v in old.values())} alarms before: "
          f"{len(old) - len(diff)} identical, {len(diff)} different")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
