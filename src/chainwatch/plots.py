"""Plots (matplotlib, Agg backend, imported lazily so the CLI starts fast)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_steady_tension"]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_steady_tension(report: dict[str, Any], path: str | Path) -> Path:
    """Plot the steady tension distribution of a :func:`chainwatch.describe.describe` report.

    Contact points 1..n on the x axis, the carrying strand (1..n/2) shaded, tension in kN.
    """
    plt = _pyplot()
    tension = np.asarray(report["steady_tension_n"]) / 1e3
    n = tension.size
    points = np.arange(1, n + 1)
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    ax.axvspan(0.5, n / 2 + 0.5, color="tab:orange", alpha=0.12, label="carrying strand")
    ax.plot(points, tension, "-", color="tab:blue", lw=1.8, label="steady tension")
    ax.axhline(report["pretension_n"] / 1e3, color="grey", ls=":", lw=1, label="pretension")
    ax.set_xlabel("contact point (1 = leaving tail sprocket, n/2 = arriving at head sprocket)")
    ax.set_ylabel("tension (kN)")
    ax.set_xlim(0.5, n + 0.5)
    ax.set_title(
        f"{report['name']}: steady tension at {report['chain_speed_m_s']:.2f} m/s "
        f"(max {report['max_tension_n'] / 1e3:.1f} kN at point {report['max_tension_point']}, "
        f"SF {report['safety_factor']:.1f})"
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
