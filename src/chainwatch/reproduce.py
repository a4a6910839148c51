"""Reproductions of the paper's results on our virtual prototype: Table 1 and Fig 9.

Table 1 protocol (paper §"Tension estimation"): the conveyor runs a 0-1 s smooth start-up, then
steady speed to 4.1 s; the TDEA estimates the tension at every contact point from q sensors; the
accuracy is zeta_F (eq 10) over the carrying strand (points 1..n/2) at t = 3 s, for the
dimension-minimized observers I0 = 2, 3, 4, 6, 8, 9 with q = 15, 10, 7, 5, 4, 3.  The baseline is
the ARMA forecast of eq (9), fitted per contact point on the true tensions of 1-2 s at h = 0.01 s
and run forward to 3 s; its error is delta_F (eq 11).

Our protocol differs where the paper leaves things open or where honesty needs it:

* the "truth" is the nonlinear virtual prototype (:mod:`chainwatch.prototype`) with its own
  Lagrangian discretisation, slack links, Coulomb friction, polygon effect, take-up and PI drives;
  the sensors are noisy (the conveyor's ``sensors.noise_n``) and sampled at 1 kHz;
* the observer is built with a deliberate model error: chain stiffness and mass each off by
  ``model_error`` (default 10 %), in both directions (stiffer and lighter, softer and heavier);
  the table reports the worse of the two;
* the paper does not say where its q sensors are: we spread them evenly over the carrying strand
  (the strand the accuracy is measured on);
* a single instant is noisy, so the time-RMS of zeta_F over 3.2-4.1 s is reported too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.baseline import paper_baseline
from chainwatch.conveyor import Conveyor
from chainwatch.estimation import estimate
from chainwatch.metrics import delta_f, zeta_f
from chainwatch.plots import _pyplot, save_figure
from chainwatch.prototype.scenario import simulate
from chainwatch.tdea import build_observer, drive_inputs

__all__ = ["PAPER_DELTA_F", "PAPER_TABLE1", "Table1Result", "carrying_layout", "table1"]

#: The paper's Table 1: (I0, q, zeta_F).
PAPER_TABLE1 = ((2, 15, 0.0487), (3, 10, 0.0503), (4, 7, 0.0513), (6, 5, 0.0561), (8, 4, 0.0681),
                (9, 3, 0.0747))
#: The paper's ARMA baseline error delta_F.
PAPER_DELTA_F = 0.1119


def carrying_layout(n: int, q: int) -> list[int]:
    """q sensor points spread evenly over the carrying strand 1..n/2 (ends excluded)."""
    pts = np.round(np.linspace(1, n // 2, q + 2)[1:-1]).astype(int)
    return sorted({int(p) for p in pts})


@dataclass(frozen=True)
class Table1Result:
    """Our Table 1 (see module docstring) with the data behind Fig 9."""

    rows: list[dict[str, Any]]
    delta_f: float
    time_s: float
    truth: np.ndarray
    estimates: dict[int, np.ndarray]
    arma: np.ndarray
    conveyor_name: str

    def as_json(self) -> dict[str, Any]:
        """``rows`` (I0, q, zeta_F, paper_zeta_F, ...), ``delta_F``, ``paper_delta_F``."""
        return {
            "conveyor": self.conveyor_name,
            "time_s": self.time_s,
            "rows": self.rows,
            "delta_F": self.delta_f,
            "paper_delta_F": PAPER_DELTA_F,
        }

    def text(self) -> str:
        lines = [
            f"Table 1 on the virtual prototype ({self.conveyor_name}), zeta_F at t = "
            f"{self.time_s:g} s over the carrying strand, observer with stiffness and mass "
            "errors",
            " I0   q  order   zeta_F  paper   zeta_F(3.2-4.1 s)  RMS error",
        ]
        for r in self.rows:
            lines.append(
                f"{r['I0']:3d} {r['q']:3d} {r['order']:6d}  {r['zeta_F']:.4f}  "
                f"{r['paper_zeta_F']:.4f}  {r['zeta_F_window_rms']:.4f}             "
                f"{r['rms_error_n'] / 1e3:.2f} kN"
            )
        lines.append(f"ARMA baseline delta_F = {self.delta_f:.4f} (paper {PAPER_DELTA_F})")
        return "\n".join(lines)


def table1(
    conveyor: Conveyor,
    *,
    seed: int = 1,
    model_error: float = 0.10,
    rate_hz: float = 1000.0,
    time_s: float = 3.0,
    progress: bool = False,
) -> Table1Result:
    """Run the Table 1 protocol (module docstring) on ``conveyor`` and the virtual prototype."""
    n = conveyor.n
    layouts = {(i0, q): carrying_layout(n, q) for i0, q, _ in PAPER_TABLE1}
    every = sorted({p for pts in layouts.values() for p in pts})
    rec = simulate(conveyor, 4.1, rate_hz, seed, sensors={"left": every, "right": []},
                   progress=progress)
    have, measured = rec.measured("left")
    truth = rec.true_tensions("left")
    u = drive_inputs(rec, conveyor.spec.num_chains)
    k_t = int(np.argmin(np.abs(rec.time - time_s)))
    window = (rec.time >= 3.2) & (rec.time <= 4.1)
    carry = list(range(1, n // 2 + 1))
    pretension = conveyor.spec.tension.pretension_n
    errors = ((1 + model_error, 1 - model_error), (1 - model_error, 1 + model_error))
    rows = []
    estimates = {}
    for i0, q, paper in PAPER_TABLE1:
        pts = layouts[(i0, q)]
        y = measured[:, [have.index(p) for p in pts]]
        worst = None
        for kf, mf in errors:
            setup = build_observer(conveyor, pts, 1.0 / rate_hz, i0=i0, stiffness_factor=kf,
                                   mass_factor=mf)
            z0 = setup.initial_state(setup.model.rest_state(pretension))
            est = estimate(setup.observer, y, u, z0=z0).tensions
            z_t = zeta_f(est[k_t], truth[k_t], carry)
            z_w = float(np.sqrt(np.mean([zeta_f(est[k], truth[k], carry) ** 2
                                         for k in np.flatnonzero(window)[::10]])))
            rms = float(np.sqrt(np.mean((est[k_t, : n // 2] - truth[k_t, : n // 2]) ** 2)))
            row = {"I0": i0, "q": len(pts), "zeta_F": float(z_t), "paper_zeta_F": paper,
                   "zeta_F_window_rms": z_w, "rms_error_n": rms, "order": setup.order,
                   "sensors": pts, "stiffness_factor": kf, "mass_factor": mf,
                   "spectral_radius": setup.info.spectral_radius}
            if worst is None or row["zeta_F"] > worst["zeta_F"]:
                worst, estimates[i0] = row, est[k_t]
        rows.append(worst)
    # ARMA baseline (eqs 9, 11) on the true tensions at h = 0.01 s
    step = max(round(0.01 * rate_hz), 1)
    _, fc = paper_baseline(truth[::step], step / rate_hz, fit_window_s=(1.0, 2.0),
                               horizon_end_s=time_s, points=carry)
    arma_t = fc.forecast[-1]
    arma_full = truth[k_t].copy()
    arma_full[: n // 2] = arma_t
    d_f = delta_f(arma_full, truth[k_t], carry)
    return Table1Result(rows, float(d_f), time_s, truth[k_t], estimates, arma_t, conveyor.name)


def plot_fig9(result: Table1Result, path: str | Path) -> Path:
    """Fig 9: true, estimated (each I0) and ARMA-predicted tension along the carrying strand."""
    plt = _pyplot()
    n2 = result.arma.size
    pts = np.arange(1, n2 + 1)
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    ax.plot(pts, result.truth[:n2] / 1e3, "k-", lw=2.2, label="true f (virtual prototype)")
    cmap = plt.get_cmap("viridis")
    for j, (i0, est) in enumerate(sorted(result.estimates.items())):
        ax.plot(pts, est[:n2] / 1e3, "-", lw=1, color=cmap(j / max(len(result.estimates), 1)),
                label=f"TDEA, I0 = {i0}")
    ax.plot(pts, result.arma / 1e3, "r--", lw=1.4, label="ARMA forecast F")
    ax.set_xlabel("contact point of the carrying strand")
    ax.set_ylabel("tension (kN)")
    ax.set_title(f"{result.conveyor_name}: tension along the carrying strand at t = "
                 f"{result.time_s:g} s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return save_figure(fig, path)
