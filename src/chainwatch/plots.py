"""Plots (matplotlib, Agg backend, imported lazily so the CLI starts fast)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.fileio import atomic_path, check_suffix
from chainwatch.points import to_index

__all__ = ["distribution_figure", "metres_axis", "monitored_figure", "monitored_point",
           "plot_distribution", "plot_monitored", "plot_steady_tension", "save_figure"]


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


def plot_steady_tension(report: dict[str, Any], path: str | Path,
                        positions_m: np.ndarray | None = None) -> Path:
    """Plot the steady tension distribution of a :func:`chainwatch.describe.describe` report.

    Contact points 1..n on the x axis (and, given ``positions_m``, the (n,) positions of the
    points along the loop in metres on a second axis at the top, :func:`metres_axis`), the
    carrying strand (1..n/2) shaded, tension in kN.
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
    if positions_m is not None:
        metres_axis(ax, positions_m)
    ax.set_title(
        f"{report['name']}: steady tension at {report['chain_speed_m_s']:.2f} m/s "
        f"(max {report['max_tension_n'] / 1e3:.1f} kN at point {report['max_tension_point']}, "
        + (f"SF {report['safety_factor']:.1f})" if report.get("safety_factor") is not None
           else "the chain goes slack)")
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)




def metres_axis(ax: Any, positions_m: np.ndarray, loop_length_m: float | None = None) -> Any:
    """A second x axis at the top of ``ax`` (whose x axis is contact points 1..n) in metres
    along the loop from the tail sprocket.

    ``positions_m``: (n,) positions (m) of contact points 1..n
    (:attr:`chainwatch.conveyor.Conveyor.contact_point_positions_m`); ``loop_length_m`` (m)
    the loop length, by default ``positions_m[-1]`` plus half the last spacing.  Point 0.5 is
    0 m and point n + 0.5 the loop length; between, the map is piecewise linear.
    """
    pos = np.asarray(positions_m, dtype=float)
    n = pos.size
    if loop_length_m is None:
        loop_length_m = float(pos[-1] + 0.5 * (pos[-1] - pos[-2])) if n > 1 else 2 * pos[0]
    pts = np.concatenate([[0.5], np.arange(1, n + 1), [n + 0.5]])
    metres = np.concatenate([[0.0], pos, [loop_length_m]])

    def to_m(p: Any) -> Any:
        return _extrapolated(p, pts, metres)

    def to_p(m: Any) -> Any:
        return _extrapolated(m, metres, pts)

    sec = ax.secondary_xaxis("top", functions=(to_m, to_p))
    sec.set_xlabel("position along the loop from the tail sprocket (m)", fontsize=8)
    sec.tick_params(labelsize=8)
    return sec


def _extrapolated(x: Any, xp: np.ndarray, fp: np.ndarray) -> Any:
    """``np.interp`` with the end segments continued linearly beyond ``xp``'s range."""
    x = np.asarray(x, dtype=float)
    y = np.interp(x, xp, fp)
    lo, hi = x < xp[0], x > xp[-1]
    y = np.where(lo, fp[0] + (x - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0]), y)
    return np.where(hi, fp[-1] + (x - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2]), y)


#: Line colour of each chain in the plots.
SIDE_COLOURS = {"left": "tab:blue", "right": "tab:green"}


def distribution_figure(
    estimated: dict[str, np.ndarray],
    truth: dict[str, np.ndarray],
    time_s: float,
    title: str,
    *,
    sensors: dict[str, list[int]] | None = None,
    measured: dict[str, np.ndarray] | None = None,
    sigma: dict[str, np.ndarray] | None = None,
    positions_m: np.ndarray | None = None,
) -> Any:
    """The figure of the tension at contact points 1..n at one instant (matplotlib Figure).

    Parameters
    ----------
    estimated, truth : side (``left``/``right``) -> (n,) tensions (N); ``truth`` may be {}.
    time_s : the instant (s), for the title.
    sensors : side -> 1-based sensor points; each drawn at its measured value from
        ``measured`` (side -> (q,) N, in ``sensors`` order; a NaN reading is not drawn); a
        side without measured values gets its sensor positions only, as ticks at the bottom.
    sigma : side -> (n,) standard deviation (N) of the estimate: the band estimate +- 2 sigma
        is shaded.
    positions_m : (n,) positions (m) of the points along the loop: a metres axis on top.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    n = 0
    for side, est in estimated.items():
        est = np.asarray(est) / 1e3
        n = est.size
        pts = np.arange(1, n + 1)
        c = SIDE_COLOURS.get(side, "tab:purple")
        if side in truth:
            ax.plot(pts, np.asarray(truth[side]) / 1e3, "-", color="k", lw=2.2, alpha=0.6,
                    label=f"true ({side})")
        if sigma is not None and side in sigma:
            s2 = 2.0 * np.asarray(sigma[side]) / 1e3
            ax.fill_between(pts, est - s2, est + s2, color=c, alpha=0.2, lw=0,
                            label=f"estimate +- 2 sigma ({side})")
        ax.plot(pts, est, "-", color=c, lw=1.3, label=f"estimated ({side})")
        if sensors and sensors.get(side):
            sp = np.asarray(sensors[side])
            if measured is not None and side in measured:
                ax.plot(sp, np.asarray(measured[side], dtype=float) / 1e3, "o", color=c, ms=5,
                        mfc="white", mew=1.5, ls="none", label=f"measured ({side})")
            else:
                ax.plot(sp, np.zeros(sp.size), "|", color=c, ms=10, ls="none",
                        transform=ax.get_xaxis_transform(), label=f"sensor positions ({side})")
    if n:
        ax.axvspan(0.5, n / 2 + 0.5, color="tab:orange", alpha=0.1, label="carrying strand")
        ax.set_xlim(0.5, n + 0.5)
        if positions_m is not None:
            metres_axis(ax, positions_m)
    ax.set_xlabel("contact point (1..n/2 carrying strand, n/2+1..n return)")
    ax.set_ylabel("tension (kN)")
    ax.set_title(f"{title}: tension distribution at t = {time_s:.3f} s", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return fig


def plot_distribution(
    estimated: dict[str, np.ndarray],
    truth: dict[str, np.ndarray],
    time_s: float,
    title: str,
    path: str | Path,
    sensors: dict[str, list[int]] | None = None,
    measured: dict[str, np.ndarray] | None = None,
    *,
    sigma: dict[str, np.ndarray] | None = None,
    positions_m: np.ndarray | None = None,
) -> Path:
    """:func:`distribution_figure` saved as a PNG at ``path`` (:func:`save_figure`)."""
    return save_figure(distribution_figure(estimated, truth, time_s, title, sensors=sensors,
                                           measured=measured, sigma=sigma,
                                           positions_m=positions_m), path)


def _field(alarm: Any, name: str) -> Any:
    return alarm.get(name) if isinstance(alarm, dict) else getattr(alarm, name, None)


def monitored_point(alarm: Any, n: int) -> int:
    """The contact point (1-based) a monitored-tension plot shows: the alarm's point (an
    :class:`~chainwatch.detection.alarms.Alarm` or its JSON dict), or n/2 without an alarm
    or when the alarm has no point."""
    point = None if alarm is None else _field(alarm, "point")
    return int(point) if point is not None else n // 2


def monitored_figure(
    recording: Any,
    estimates: Any,
    point: int,
    *,
    fault_time_s: float | None = None,
    alarm_time_s: float | None = None,
    positions_m: np.ndarray | None = None,
) -> Any:
    """The figure of the tension at contact ``point`` (1-based) over time: the truth of each
    chain where the recording has it, the estimates, the fault's time (red dashed) and the
    alarm's (orange dash-dotted, drawn above the fault's so that both show when they are
    close).

    ``recording`` is a :class:`chainwatch.recording.Recording`, ``estimates`` anything with
    ``time`` (T,) s and ``tensions`` side -> (T, n) N (a :class:`chainwatch.tdea.Estimates`),
    or None; ``positions_m`` the (n,) positions (m) of the points, for the title.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    t = recording.time
    i = to_index(point, recording.n)
    for side in recording.true_tension:
        ax.plot(t, recording.true_tensions(side)[:, i] / 1e3, "-", lw=1.8, alpha=0.55,
                color=SIDE_COLOURS.get(side, "k"), label=f"true, {side} chain")
    if estimates is not None:
        for side, arr in estimates.tensions.items():
            ax.plot(estimates.time, arr[:, to_index(point, arr.shape[1])] / 1e3, "-", lw=0.9,
                    color="k" if side == "left" else "tab:purple",
                    label=f"estimated, {side} chain")
    if fault_time_s is not None:
        ax.axvline(fault_time_s, color="tab:red", ls="--", lw=1.6, zorder=3,
                   label=f"fault ({fault_time_s:.3f} s)")
    if alarm_time_s is not None:
        ax.axvline(alarm_time_s, color="tab:orange", ls="-.", lw=1.6, zorder=4,
                   label=f"alarm ({alarm_time_s:.3f} s)")
    where = f"contact point {point}"
    if positions_m is not None:
        where += f" ({float(np.asarray(positions_m)[i]):.2f} m from the tail sprocket)"
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"tension at point {point} (kN)")
    ax.set_title(f"monitored tension at {where}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig


def plot_monitored(
    recording: Any,
    estimates: Any,
    point: int,
    path: str | Path,
    *,
    fault_time_s: float | None = None,
    alarm_time_s: float | None = None,
    positions_m: np.ndarray | None = None,
) -> Path:
    """:func:`monitored_figure` saved as a PNG at ``path`` (:func:`save_figure`); choose
    ``point`` with :func:`monitored_point` (the alarm's point, n/2 without an alarm)."""
    return save_figure(monitored_figure(recording, estimates, point, fault_time_s=fault_time_s,
                                        alarm_time_s=alarm_time_s, positions_m=positions_m),
                       path)


#: Most time rows a tension map draws (longer recordings are averaged in blocks of samples).
MAP_MAX_ROWS = 800
#: Percentiles of the estimated tensions a tension map's colours span (a start-up transient
#: beyond them is drawn in the end colours rather than washing out the running).
MAP_PERCENTILES = (1.0, 99.0)


def _block_mean(time: np.ndarray, values: np.ndarray, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """``time`` (T,) and ``values`` (T, n) averaged over blocks of consecutive samples so that
    at most ``rows`` remain (the last block may be shorter); unchanged when T <= rows."""
    t_len = time.size
    if t_len <= rows:
        return time, values
    k = -(-t_len // rows)
    starts = np.arange(0, t_len, k)
    counts = np.diff(np.append(starts, t_len))
    return (np.add.reduceat(time, starts) / counts,
            np.add.reduceat(values, starts, axis=0) / counts[:, None])


def _edges(centres: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Cell edges around increasing ``centres``: midpoints between them, ``lo`` and ``hi``
    at the ends."""
    c = np.asarray(centres, dtype=float)
    return np.concatenate([[lo], 0.5 * (c[1:] + c[:-1]), [hi]])


def _arc_segments(low: int, high: int, positions_m: np.ndarray, loop_length_m: float
                  ) -> list[tuple[float, float]]:
    """The stretch (m) of the point range low..high (1-based, an arc of the ring read upwards
    from ``low``, wrapping past n to 1 when low > high) as one or two (start, end) segments."""
    a, b = float(positions_m[low - 1]), float(positions_m[high - 1])
    return [(a, b)] if low <= high else [(a, loop_length_m), (0.0, b)]


def tension_map_figure(
    time: np.ndarray,
    tensions: dict[str, np.ndarray],
    positions_m: np.ndarray,
    loop_length_m: float,
    title: str,
    *,
    alarms: list[dict[str, Any]] = (),
) -> Any:
    """The estimated tension over position (metres along the loop from the tail sprocket,
    x) and time (s, y) as a heat map, one panel per chain, alarms marked at their place and
    time.

    Parameters
    ----------
    time : (T,) s.
    tensions : side -> (T, n) N at contact points 1..n.
    positions_m : (n,) positions (m) of the points along the loop; the carrying strand is
        0..L/2 (tail to head sprocket), the return strand L/2..L (``loop_length_m``).
    The colours span :data:`MAP_PERCENTILES` of the tensions.
    alarms : alarm dicts (the fields of :mod:`chainwatch.detection.alarms`), numbered A1, A2,
        ... in the order given: an alarm with a point is a cross at that point's position and
        the alarm's time, its point range a bar; one without a point a dotted line across at
        its time.  An alarm of one side is drawn on that side's panel, one without a side on
        every panel.
    """
    plt = _pyplot()
    sides = list(tensions)
    fig, axes = plt.subplots(1, len(sides), figsize=(5.6 * len(sides) + 1.2, 4.6),
                             constrained_layout=True, sharey=True, squeeze=False)
    pos = np.asarray(positions_m, dtype=float)
    x_edges = _edges(pos, 0.0, loop_length_m)
    every = np.concatenate([np.ravel(a) for a in tensions.values()]) / 1e3
    vmin, vmax = (float(v) for v in np.nanpercentile(every, MAP_PERCENTILES))
    dt = float(time[1] - time[0]) if time.size > 1 else 1.0
    mesh = None
    for ax, side in zip(axes[0], sides, strict=True):
        t_rows, v_rows = _block_mean(np.asarray(time, dtype=float),
                                     np.asarray(tensions[side], dtype=float), MAP_MAX_ROWS)
        y_edges = _edges(t_rows, float(time[0]) - 0.5 * dt, float(time[-1]) + 0.5 * dt)
        mesh = ax.pcolormesh(x_edges, y_edges, v_rows / 1e3, cmap="viridis", vmin=vmin,
                             vmax=vmax, shading="flat", rasterized=True)
        ax.axvline(loop_length_m / 2, color="w", lw=0.8, ls=":")
        ax.text(loop_length_m / 4, 1.01, "carrying strand", transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=8)
        ax.text(3 * loop_length_m / 4, 1.01, "return strand",
                transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=8)
        for k, a in enumerate(alarms, start=1):
            if a.get("side") not in (None, side):
                continue
            t_a = float(a["time"])
            if a.get("point") is None:
                ax.axhline(t_a, color="tab:red", ls=":", lw=1.2)
                ax.text(0.01 * loop_length_m, t_a, f"A{k}", color="tab:red", fontsize=8,
                        va="bottom")
                continue
            x_a = float(pos[int(a["point"]) - 1])
            if a.get("point_low") is not None and a.get("point_high") is not None:
                for x0, x1 in _arc_segments(int(a["point_low"]), int(a["point_high"]), pos,
                                            loop_length_m):
                    ax.plot([x0, x1], [t_a, t_a], "-", color="tab:red", lw=2.5, alpha=0.8,
                            solid_capstyle="butt")
            ax.plot([x_a], [t_a], "X", color="tab:red", mec="w", ms=10, gid=f"alarm-A{k}")
            ax.annotate(f"A{k}", (x_a, t_a), xytext=(6, 6), textcoords="offset points",
                        color="w", fontsize=9, fontweight="bold")
        ax.set_xlim(0.0, loop_length_m)
        ax.set_xlabel("position along the loop from the tail sprocket (m)")
        ax.set_title(f"{side} chain", fontsize=10, pad=14)
    axes[0][0].set_ylabel("time (s)")
    fig.colorbar(mesh, ax=axes[0].tolist(), extend="both",
                 label="estimated tension (kN; colours span the 1-99 % range)")
    fig.suptitle(title, fontsize=11)
    return fig


def drives_figure(recording: Any, title: str, *, alarm_times_s: list[float] = ()) -> Any:
    """The drive signals of ``recording`` (:class:`chainwatch.recording.Recording`) over time:
    head and tail shaft torques (kN m) and speeds (rad/s, with the speed set point where the
    recording has one), each alarm time a vertical dash-dotted line."""
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True, constrained_layout=True)
    t = recording.time
    d = recording.drive
    a1.plot(t, d["torque_head"] / 1e3, lw=0.9, label="head")
    a1.plot(t, d["torque_tail"] / 1e3, lw=0.9, label="tail")
    a1.set_ylabel("shaft torque (kN m)")
    a2.plot(t, d["speed_head"], lw=0.9, label="head")
    a2.plot(t, d["speed_tail"], lw=0.9, label="tail")
    if recording.speed_setpoint is not None:
        a2.plot(t, recording.speed_setpoint, "k--", lw=0.8, label="set point")
    a2.set_ylabel("sprocket speed (rad/s)")
    a2.set_xlabel("time (s)")
    for ax in (a1, a2):
        for k, t_a in enumerate(alarm_times_s, start=1):
            ax.axvline(t_a, color="tab:red", ls="-.", lw=1.0,
                       label="alarm" if k == 1 else None)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    a1.set_title(title, fontsize=10)
    return fig
