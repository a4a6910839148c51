"""Detection after ``chainwatch fit``: its must-show check for detection (not in make bench).

The small face of ``tests/test_fit.py`` (40 elements, one chain, 100 kg/m coal, 10 sensors) is
recorded on chainwatch's prototype: nominal runs to calibrate on and to hold out, and
breakages on both strands.  Three descriptions then go through the user's path
(``chainwatch calibrate`` on the nominal runs, ``chainwatch detect`` on the others): the right
one, one off by +-20 % in stiffness, chain and coal friction and pretension, and the one
``chainwatch fit`` makes from the wrong one on the calibration runs.  Printed per description
(JSON): false alarms on the held-out nominal runs, and per breakage the first alarm's type,
place error (points) and delay (ms).  Everything here is chainwatch's own prototype.

    python benchmarks/check_fit_detection.py [--sign 1] [--breakages 6] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from click.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from chainwatch.cli import cli  # noqa: E402
from chainwatch.conveyor import Conveyor  # noqa: E402
from chainwatch.fit import description_toml  # noqa: E402
from check_fit import _off  # noqa: E402
from test_fit import SMALL  # noqa: E402

NOMINAL_S = 25.0
BREAK_S = 6.0


def _cli(*args: str) -> str:
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    if res.exit_code != 0:
        raise SystemExit(f"chainwatch {' '.join(args)}: exit {res.exit_code}\n{res.output}")
    return res.output


def _ring(a: int, b: int, n: int) -> int:
    d = abs(a - b) % n
    return min(d, n - d)


def _alarms(path: Path) -> list[dict]:
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return [a for a in rows if a.get("detector", "chainwatch") == "chainwatch"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sign", type=float, default=1.0, help="+1 or -1: the description's error")
    ap.add_argument("--breakages", type=int, default=6, help="breakage runs (both strands)")
    ap.add_argument("--workdir", default=None)
    a = ap.parse_args()
    work = Path(a.workdir or tempfile.mkdtemp(prefix="fitdet"))
    work.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("CHAINWATCH_CACHE_DIR", str(work / "cache"))
    true = Conveyor.from_dict(SMALL)
    n = true.n
    right = work / "right.toml"
    right.write_text(description_toml(true))
    wrong = work / "wrong.toml"
    wrong.write_text(description_toml(_off(true, a.sign)))

    def sim(name: str, seed: int, duration: float, *extra: str) -> str:
        out = work / name
        if not out.is_file():
            _cli("simulate", str(right), "--duration", f"{duration:g}", "--seed", str(seed),
                 "--out", str(out), "--no-progress", *extra)
        return str(out)

    t0 = time.perf_counter()
    cal_runs = [sim(f"cal{i}.parquet", 100 + i, NOMINAL_S) for i in range(3)]
    held = [sim(f"held{i}.parquet", 200 + i, NOMINAL_S) for i in range(2)]
    rng = np.random.default_rng(7)
    faults = []
    for i in range(a.breakages):
        strand = (1, n // 2) if i % 2 == 0 else (n // 2 + 1, n)
        p = int(rng.integers(strand[0], strand[1] + 1))
        onset = round(float(rng.uniform(4.0, 5.0)), 3)
        faults.append((p, onset, sim(f"break{i}.parquet", 300 + i, BREAK_S,
                                     "--fault", f"breakage:left:{p}@{onset:g}")))
    print(f"recordings ready in {time.perf_counter() - t0:.0f} s ({work})", file=sys.stderr)

    fitted = work / "fitted.toml"
    if not fitted.is_file():
        _cli("fit", str(wrong), *cal_runs, "--out", str(fitted), "--allow-other-conveyor")
    out: dict = {"sign": a.sign, "workdir": str(work)}
    for name, desc in (("right", right), ("wrong", wrong), ("fitted", fitted)):
        t1 = time.perf_counter()
        cal = work / f"cal_{name}.json"
        _cli("calibrate", str(desc), *cal_runs, "--out", str(cal), "--allow-other-conveyor")
        row: dict = {"false_alarms": 0, "breakages": []}
        for h in held:
            o = work / f"held_{name}_{Path(h).stem}.jsonl"
            _cli("detect", str(desc), h, "--calibration", str(cal), "--out", str(o),
                 "--no-baselines", "--allow-other-conveyor")
            row["false_alarms"] += len(_alarms(o))
        for p, onset, rec in faults:
            o = work / f"det_{name}_{Path(rec).stem}.jsonl"
            _cli("detect", str(desc), rec, "--calibration", str(cal), "--out", str(o),
                 "--no-baselines", "--allow-other-conveyor")
            al = _alarms(o)
            first = al[0] if al else None
            row["breakages"].append(None if first is None else {
                "point": p, "type": first["type"], "placed": first["point"],
                "error_points": _ring(int(first["point"]), p, n),
                "delay_ms": round((first["time"] - onset) * 1e3, 1)})
        found = [b for b in row["breakages"] if b and b["type"] == "breakage"]
        row["summary"] = {
            "found_typed_breakage": f"{len(found)} of {len(faults)}",
            "median_delay_ms": float(np.median([b["delay_ms"] for b in found])) if found else None,
            "within_3_points": sum(b["error_points"] <= 3 for b in found)}
        row["wall_s"] = round(time.perf_counter() - t1, 1)
        out[name] = row
        print(f"{name}: {row['summary']}, false alarms {row['false_alarms']}", file=sys.stderr)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
