"""Why the estimate on the oracle plant misses its goal right after the start-up ramp (not in
``make bench``; the measurements behind docs/decisions.md, "estimation right after the ramp").

The oracle plant (``shared/plants/oracle/record.py``, written independently of chainwatch) is
described from its datasheet (``tests/plants/oracle_datasheet.toml``) and estimated by
chainwatch's full observer, as in ``benchmarks/oracle_estimation.py``; the runs here are 6 s
(the ramp ends at 1.0 s), 15 sensors (contacts 1, 11, ..., 141) and 3 (19, 68, 117).  Printed:

1. **Slack in the truth**: the contacts whose true tension is 0 (<= 1 N: a chain link carries
   no compression) and the spans of time they are slack.
2. **Where the error is**: zeta_F (eq 10, contacts 1..73) max per 0.1 s from 0 to 3 s, and the
   RMS error (kN) per group of contacts in the 0.2 s windows from 0.6 to 1.6 s.
3. **Open loop from rest on the datasheet plant** (``--scatter`` none, so its rest state,
   160 kN uniform at standstill, is known exactly): each time update driven by the recorded
   shaft torques alone, no sensor, zeta_F max per 0.1 s.  ``linear`` is the linear model
   (eq 5: the Coulomb friction linearised at the steady speed as a viscous f_j v_j);
   ``coulomb+slack`` the ``[estimator] time_update = "coulomb"`` update
   (:mod:`chainwatch.coulomb_update`: each element's own smoothed Coulomb force
   F_j tanh(v_j / v_eps), F_j = f_j v0, v_eps = 0.01 m/s, tension-only links, the ring's mean
   speed held to the measured chain speed); ``coulomb`` the same with links that push when
   compressed.
4. **Closed loop**: the default estimator (``today``) against the same steady gain with the
   ``coulomb+slack`` and ``coulomb`` updates, on the datasheet plant and the scatter seeds
   (401 tuning, 402 and 403 held out: reported, not tuned on), max zeta_F over
   [0.2, 1.0) s (the ramp), [1.0, 1.6) s, t >= 1.6 s, t >= 2 s and the mean over t >= 2 s.

    python benchmarks/oracle_ramp.py [--workdir /tmp/ramp_rec] [--seeds 401,402,403]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from chainwatch.conveyor import load_conveyor
from chainwatch.coulomb_update import CoulombUpdate, estimate_coulomb
from chainwatch.discretise import zoh
from chainwatch.fileio import strict_json, write_text
from chainwatch.metrics import zeta_f
from chainwatch.model import ChainModel
from chainwatch.recording import Recording, read_recording
from chainwatch.tdea import build_observer, drive_inputs, estimate_recording, measured_chain_speed

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle_estimation import DATASHEET, LAYOUTS, ORACLE, TUNING_SEED

DURATION_S = 6.0
#: A true tension at or below this (N) is a slack link.
SLACK_N = 1.0
WINDOW_S = 0.1
GROUPS = {"tail ret 121-146": (120, 146), "tail carr 1-13": (0, 13), "carr 14-44": (13, 44),
          "carr 45-73": (44, 73), "return 74-120": (73, 120)}


def _record(workdir: Path, scatter: int | None, layout: str) -> Path:
    """A 6 s nominal run with truth; plant seed as in oracle_estimation (scatter None: 401's)."""
    tag = "none" if scatter is None else str(scatter)
    out = workdir / f"s{tag}_q{layout}_{DURATION_S:g}s.parquet"
    if out.is_file():
        return out
    workdir.mkdir(parents=True, exist_ok=True)
    seed = 10 * (TUNING_SEED if scatter is None else scatter) + 5 * (layout == "3")
    cmd = [sys.executable, str(ORACLE / "record.py"), "--duration", f"{DURATION_S:g}",
           "--seed", str(seed), "--sensors", LAYOUTS[layout], "--out", str(out)]
    if scatter is not None:
        cmd += ["--scatter", str(scatter)]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out


class _LinksPush(CoulombUpdate):
    """The ``coulomb`` update with links that push when compressed (linear links): to tell
    the friction's share from the slack's."""

    def forces(self, z: np.ndarray, speed_m_s: float,
               tensions: np.ndarray | None = None) -> np.ndarray:
        t = self.tensions(z) if tensions is None else tensions
        slack = np.maximum(-t, 0.0)
        return super().forces(z, speed_m_s, t) - slack + np.roll(slack, 1)


def _open_loop(model: ChainModel, update: CoulombUpdate | None, u: np.ndarray, z0: np.ndarray,
               speed: np.ndarray, dt: float) -> np.ndarray:
    """(T, n) tensions of ``update`` (None: the linear model, ZOH) driven by ``u`` alone."""
    ad, bd = zoh(model.A, model.B, dt)
    z = z0.copy()
    out = np.empty((u.shape[0], model.n))
    for k in range(u.shape[0]):
        if update is None:
            out[k] = model.tensions(z)
            z = ad @ z + bd @ u[k]
        else:
            out[k] = np.maximum(update.tensions(z), 0.0)
            z = update.step(z, u[k], float(speed[k]))
    return out


def _windows(z: np.ndarray, t: np.ndarray, end: float = 3.0) -> list[float]:
    return [float(z[(t >= a) & (t < a + WINDOW_S)].max()) for a in np.arange(0, end, WINDOW_S)]


def _slack_spans(rec: Recording) -> dict[int, list[tuple[float, float]]]:
    """1-based contact -> [(start s, end s)] of its slack spans in the truth."""
    true = rec.true_tensions("left")
    t = rec.time - rec.time[0]
    spans = {}
    for j in np.flatnonzero((true <= SLACK_N).any(axis=0)):
        s = np.concatenate([[False], true[:, j] <= SLACK_N, [False]]).astype(int)
        a, b = np.flatnonzero(np.diff(s) == 1), np.flatnonzero(np.diff(s) == -1) - 1
        spans[int(j) + 1] = [(round(float(t[i]), 3), round(float(t[k]), 3))
                             for i, k in zip(a, b, strict=True)]
    return spans


def _score(z: np.ndarray, t: np.ndarray) -> dict[str, float]:
    return {"ramp_0.2_1.0": float(z[(t >= 0.2) & (t < 1.0)].max()),
            "after_ramp_0.6s": float(z[(t >= 1.0) & (t < 1.6)].max()),
            "from_1.6": float(z[t >= 1.6].max()), "from_2": float(z[t >= 2.0].max()),
            "mean_from_2": float(z[t >= 2.0].mean())}


def ramp_args(doc: str, argv: list[str] | None) -> argparse.Namespace | None:
    """The options of a script on the 6 s runs (``--workdir``, ``--seeds``, ``--json``);
    None (and a line printed) without the oracle plant."""
    if not (ORACLE / "record.py").is_file():
        print(f"oracle plant not found at {ORACLE} (set CHAINWATCH_ORACLE)")
        return None
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--workdir", type=Path,
                    default=Path(os.environ.get("TMPDIR", "/tmp")) / "ramp_rec")
    ap.add_argument("--seeds", default="401,402,403", help="scatter seeds (401: tuning)")
    ap.add_argument("--json", default=None, help="also write every figure to this JSON file")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = ramp_args(__doc__, argv)
    if args is None:
        return 1
    workdir = args.workdir
    conv = load_conveyor(DATASHEET)
    v0 = conv.chain_speed_m_s
    faces: list[int | None] = [None] + [int(s) for s in args.seeds.split(",")]
    results: dict = {"slack": {}, "windows": {}, "error_kN": {}, "open_loop": {}, "closed": {}}

    def label(s: int | None) -> str:
        return "datasheet plant" if s is None else (
            f"scatter {s} ({'tuning' if s == TUNING_SEED else 'held out'})")

    print(f"oracle plant {ORACLE}; {DURATION_S:g} s runs; zeta_F eq 10 on contacts 1..{conv.n // 2}"
          f"; ramp ends at {conv.startup_ramp_s:g} s", flush=True)
    for s in faces:
        for q in LAYOUTS:
            key = f"{label(s)}, {q} sensors"
            rec = read_recording(_record(workdir, s, q))
            t = rec.time - rec.time[0]
            true = rec.true_tensions("left")
            pts = rec.sensor_points["left"]
            setup = build_observer(conv, pts, 1.0 / rec.rate_hz, cache=None)
            u = drive_inputs(rec, conv.spec.num_chains)
            _, y = rec.measured("left")
            z0 = setup.model.rest_state(conv.spec.tension.pretension_n)
            today = estimate_recording(conv, rec, cache=None).tensions["left"]
            z_today = zeta_f(today, true)
            if q == "15":
                results["slack"][label(s)] = _slack_spans(rec)
                print(f"\n1. {label(s)}: slack (true tension <= {SLACK_N:g} N) contact: spans (s) "
                      f"{results['slack'][label(s)]}")
            results["windows"][key] = _windows(z_today, t)
            err = today - true
            results["error_kN"][key] = {
                f"{a:.1f}-{a + 0.2:.1f}": {g: float(np.sqrt(np.mean(
                    err[(t >= a) & (t < a + 0.2)][:, i:j] ** 2)) / 1e3)
                    for g, (i, j) in GROUPS.items()} for a in np.arange(0.6, 1.6, 0.2)}
            print(f"2. {key}: today's zeta_F max per 0.1 s from 0: "
                  + " ".join(f"{x:.3f}" for x in results["windows"][key]))
            for w, row in results["error_kN"][key].items():
                print(f"     RMS error {w} s (kN): "
                      + ", ".join(f"{g} {v:.1f}" for g, v in row.items()))
            dt = 1.0 / rec.rate_hz
            v_meas = measured_chain_speed(rec, conv)
            fs = conv.spec.estimator.friction_speed_m_s
            updates = {"linear": None,
                       "coulomb": _LinksPush.from_model(setup.model, v0, dt, fs),
                       "coulomb+slack": CoulombUpdate.from_model(setup.model, v0, dt, fs)}
            if s is None and q == "15":
                results["open_loop"] = {
                    name: _windows(zeta_f(_open_loop(setup.model, upd, u[:2000], z0, v_meas, dt),
                                          true[:2000]), t[:2000], 2.0)
                    for name, upd in updates.items()}
                print("3. open loop from rest (datasheet plant, recorded torques only), zeta_F max "
                      "per 0.1 s from 0 to 2 s:")
                for name, row in results["open_loop"].items():
                    print(f"     {name:14s} " + " ".join(f"{x:.3f}" for x in row))
            closed = {"today": _score(z_today, t)}
            coul = estimate_recording(conv.replace(estimator={"time_update": "coulomb"}), rec,
                                      cache=None)
            closed["coulomb+slack"] = _score(zeta_f(coul.tensions["left"], true), t)
            pushing = estimate_coulomb(setup.observer, updates["coulomb"], y, u, v_meas, z0=z0)
            closed["coulomb"] = _score(zeta_f(pushing.tensions, true), t)
            results["closed"][key] = closed
            print(f"4. {key}: max zeta_F [0.2,1.0) s (ramp) / [1.0,1.6) s / t >= 1.6 / t >= 2"
                  " / mean t >= 2")
            for name, sc in closed.items():
                print(f"     {name:14s} " + " / ".join(f"{v:.4f}" for v in sc.values()), flush=True)
    if args.json:
        write_text(args.json, strict_json(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
