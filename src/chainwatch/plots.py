"""Plots (matplotlib, Agg backend, imported lazily so the CLI starts fast)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.fileio import atomic_path, check_suffix
from chainwatch.points import to_index, to_indices

__all__ = ["plot_distribution", "plot_monitored", "plot_steady_tension", "save_figure"]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` as a PNG at ``path`` (folders created), close it, return the path.

    The PNG is written beside the target and renamed into place when complete
    (:mod:`chainwatch.fileio`): an interrupted or failed write leaves the old file as it was.

    Raises
    ------
    ConfigError
        If ``path`` does not end in ``.png``.
    chainwatch.fileio.OutputError
        If the file cannot be written.
    """
    import matplotlib.pyplot as plt

    path = Path(path)
    try:
        check_suffix(path, (".png",), label="plot", what="plot (PNG)")
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return path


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
        + (f"SF {report['safety_factor']:.1f})" if report.get("safety_factor") is not None
           else "the chain goes slack)")
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_distribution(
    estimated: dict[str, np.ndarray],
    truth: dict[str, np.ndarray],
    time_s: float,
    title: str,
    path: str | Path,
    sensors: dict[str, list[int]] | None = None,
    measured: dict[str, np.ndarray] | None = None,
) -> Path:
    """Estimated (and, where known, true) tension at contact points 1..n at one instant.

    ``estimated`` and ``truth`` map a side (``left``/``right``) to n tensions (N); sensor
    positions are marked, with their measured values when ``measured`` gives them.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    colours = {"left": "tab:blue", "right": "tab:green"}
    n = 0
    for side, est in estimated.items():
        est = np.asarray(est) / 1e3
        n = est.size
        pts = np.arange(1, n + 1)
        c = colours.get(side, "tab:purple")
        if side in truth:
            ax.plot(pts, np.asarray(truth[side]) / 1e3, "-", color="k", lw=2.2, alpha=0.6,
                    label=f"true ({side})")
        ax.plot(pts, est, "-", color=c, lw=1.3, label=f"estimated ({side})")
        if sensors and sensors.get(side):
            sp = np.asarray(sensors[side])
            yv = (np.asarray(measured[side]) / 1e3 if measured and side in measured
                  else est[to_indices(sp, len(est))])
            ax.plot(sp, yv, "o", color=c, ms=5, mfc="white", label=f"sensors ({side})")
    if n:
        ax.axvspan(0.5, n / 2 + 0.5, color="tab:orange", alpha=0.1, label="carrying strand")
        ax.set_xlim(0.5, n + 0.5)
    ax.set_xlabel("contact point")
    ax.set_ylabel("tension (kN)")
    ax.set_title(f"{title}: tension distribution at t = {time_s:.3f} s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return save_figure(fig, path)


def plot_monitored(
    recording: Any,
    estimates: Any,
    point: int,
    path: str | Path,
    *,
    fault_time_s: float | None = None,
    alarm_time_s: float | None = None,
) -> Path:
    """Tension at one contact point over time: the truth of each chain and the estimates.

    ``recording`` is a :class:`chainwatch.recording.Recording`, ``estimates`` a
    :class:`chainwatch.tdea.Estimates` (or None); ``point`` is 1-based.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    t = recording.time
    colours = {"left": "tab:blue", "right": "tab:green"}
    for side in recording.true_tension:
        i = to_index(point, recording.n)
        ax.plot(t, recording.true_tensions(side)[:, i] / 1e3, "-", lw=1.8, alpha=0.55,
                color=colours.get(side, "k"), label=f"true, {side} chain")
    if estimates is not None:
        for side, arr in estimates.tensions.items():
            i = to_index(point, arr.shape[1])
            ax.plot(estimates.time, arr[:, i] / 1e3, "-", lw=0.9, color="k",
                    label=f"estimated, {side} chain")
    if fault_time_s is not None:
        ax.axvline(fault_time_s, color="tab:red", ls="--", lw=1, label="fault")
    if alarm_time_s is not None:
        ax.axvline(alarm_time_s, color="tab:orange", ls="-", lw=1.5, label="alarm")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"tension at contact point {point} (kN)")
    ax.set_title(f"monitored tension at contact point {point}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return save_figure(fig, path)
