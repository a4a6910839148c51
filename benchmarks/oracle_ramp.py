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
   160 kN uniform at standstill, is known exactly): each candidate time update driven by the
   recorded shaft torques alone, no sensor, zeta_F max per 0.1 s.  ``linear`` is today's model
   (eq 5: the Coulomb friction linearised at the steady speed as a viscous f_j v_j);
   ``coulomb`` replaces it by each element's own smoothed Coulomb force
   F_j tanh(v_j / v_eps) (F_j = f_j v0, v_eps = 0.01 m/s, chainwatch's prototype's value);
   ``coulomb+slack`` also makes every link tension-only (force max(T_i, 0)).
4. **Closed loop**: today's estimator against the same steady gain with the nonlinear time
   update of 3 (``coulomb+slack``; the ring's mass-weighted mean speed pulled to the measured
   chain speed by f_j (vbar - v_meas) so that it cannot drift) and with Coulomb only, on the
   datasheet plant and the scatter seeds (401 tuning, 402 and 403 held out: reported, not
   tuned on), max zeta_F over [1.0, 1.6) s, over t >= 1.6 s, t >= 2 s and the mean over
   t >= 2 s.

The nonlinear time update runs as a plain numpy loop (about 2 s per 6 s run); it is an
experiment, not part of the package.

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
from chainwatch.discretise import zoh
from chainwatch.fileio import strict_json, write_text
from chainwatch.metrics import zeta_f
from chainwatch.model import ChainModel
from chainwatch.recording import Recording, read_recording
from chainwatch.tdea import ObserverSetup, build_observer, drive_inputs, estimate_recording

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle_estimation import DATASHEET, LAYOUTS, ORACLE, TUNING_SEED

DURATION_S = 6.0
#: Speed scale (m/s) of the smoothed Coulomb friction, chainwatch's own prototype's default
#: (chainwatch.prototype.physics.PhysicsOptions.v_eps_m_s), not a value of the oracle's.
V_EPS_M_S = 0.01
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


class TimeUpdate:
    """The ring's time update z[k+1] = f(z[k], u[k]) with a choice of friction and links.

    ``friction``: ``"linear"`` (eq 5's viscous f_j v_j, exact ZOH) or ``"coulomb"``
    (F_j tanh(v_j / v_eps) per element, F_j = f_j v0, held over the step with the elastic part's
    exact ZOH); ``slack``: links tension-only (the compression of a link is taken off as a pair
    of forces on its two elements, held over the step).  ``v_ref`` (m/s per step): with
    Coulomb friction, the mass-weighted mean speed is pulled towards it by f_j (vbar - v_ref).
    """

    def __init__(self, model: ChainModel, v0: float, dt: float, friction: str, slack: bool):
        n = model.n
        self.n, self.friction, self.slack = n, friction, slack
        self.f = model.resistance_n_s_per_m
        self.fc = self.f * v0
        self.w = model.mass_kg / model.mass_kg.sum()
        base = model if friction == "linear" else ChainModel(
            model.mass_kg, model.stiffness_n_per_m, model.damping_n_s_per_m, np.zeros(n),
            model.radius_head_m, model.radius_tail_m)
        forces = np.vstack([np.zeros((n, n)), np.diag(1.0 / model.mass_kg)])
        self.ad, bg = zoh(base.A, np.hstack([base.B.toarray(), forces]), dt)
        self.bd, self.gf = bg[:, :2], bg[:, 2:]
        self.out = model.tension_output().toarray()

    def tensions(self, z: np.ndarray) -> np.ndarray:
        """Link tensions (N), tension-only if ``slack``."""
        t = self.out @ z
        return np.maximum(t, 0.0) if self.slack else t

    def step(self, z: np.ndarray, u: np.ndarray, v_ref: float | None) -> np.ndarray:
        n = self.n
        force = np.zeros(n)
        if self.slack:
            comp = np.maximum(-(self.out @ z), 0.0)
            force += comp - np.roll(comp, 1)  # +c on element i, -c on element i + 1
        if self.friction == "coulomb":
            v = z[n:]
            force -= self.fc * np.tanh(v / V_EPS_M_S)
            if v_ref is not None:
                force -= self.f * (self.w @ v - v_ref)
        return self.ad @ z + self.bd @ u + self.gf @ force


def _run(update: TimeUpdate, u: np.ndarray, z0: np.ndarray, setup: ObserverSetup | None = None,
         y: np.ndarray | None = None, v_ref: np.ndarray | None = None) -> np.ndarray:
    """(T, n) tensions: open loop (no ``setup``) or filter form with ``setup``'s steady gain."""
    z = z0.copy()
    out = np.empty((u.shape[0], update.n))
    for k in range(u.shape[0]):
        if setup is not None:
            z = z + setup.observer.gain @ (y[k] - setup.observer.h @ z)
        out[k] = update.tensions(z)
        z = update.step(z, u[k], None if v_ref is None else v_ref[k])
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
    return {"after_ramp_0.6s": float(z[(t >= 1.0) & (t < 1.6)].max()),
            "from_1.6": float(z[t >= 1.6].max()), "from_2": float(z[t >= 2.0].max()),
            "mean_from_2": float(z[t >= 2.0].mean())}


def main(argv: list[str] | None = None) -> int:
    if not (ORACLE / "record.py").is_file():
        print(f"oracle plant not found at {ORACLE} (set CHAINWATCH_ORACLE)")
        return 1
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workdir", type=Path,
                    default=Path(os.environ.get("TMPDIR", "/tmp")) / "ramp_rec")
    ap.add_argument("--seeds", default="401,402,403", help="scatter seeds (401: tuning)")
    ap.add_argument("--json", default=None, help="also write every figure to this JSON file")
    args = ap.parse_args(argv)
    workdir = args.workdir
    conv = load_conveyor(DATASHEET)
    v0, r = conv.chain_speed_m_s, conv.pitch_radius_m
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
            updates = {name: TimeUpdate(setup.model, v0, 1.0 / rec.rate_hz, fr, sl)
                       for name, fr, sl in (("linear", "linear", False),
                                            ("coulomb", "coulomb", False),
                                            ("coulomb+slack", "coulomb", True))}
            if s is None and q == "15":
                results["open_loop"] = {
                    name: _windows(zeta_f(_run(upd, u[:2000], z0), true[:2000]), t[:2000], 2.0)
                    for name, upd in updates.items()}
                print("3. open loop from rest (datasheet plant, recorded torques only), zeta_F max "
                      "per 0.1 s from 0 to 2 s:")
                for name, row in results["open_loop"].items():
                    print(f"     {name:14s} " + " ".join(f"{x:.3f}" for x in row))
            v_meas = 0.5 * (rec.drive["speed_head"] + rec.drive["speed_tail"]) * r
            closed = {"today": _score(z_today, t)}
            for name in ("coulomb", "coulomb+slack"):
                est = _run(updates[name], u, z0, setup, y, v_meas)
                closed[name] = _score(zeta_f(est, true), t)
            results["closed"][key] = closed
            print(f"4. {key}: max zeta_F [1.0,1.6) s / t >= 1.6 / t >= 2 / mean t >= 2")
            for name, sc in closed.items():
                print(f"     {name:14s} " + " / ".join(f"{v:.4f}" for v in sc.values()), flush=True)
    if args.json:
        write_text(args.json, strict_json(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
