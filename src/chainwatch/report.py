"""The report of a recording: one self-contained HTML file an engineer reads at a glance.

:func:`build_report` turns a conveyor, a recording, its tension estimates and its alarms into
a :class:`Report`: its figures (matplotlib, each as PNG bytes) and the HTML page that holds
them inline (``data:image/png;base64``), with its CSS in the page and no script, so that it
opens without a network.  :func:`write_report` writes the page and the same figures as PNG
files.  The sections:

1. **Tension map**: the estimated tension over position (metres along the loop from the tail
   sprocket, :attr:`~chainwatch.conveyor.Conveyor.contact_point_positions_m`: the carrying
   strand 0..L/2, the return strand L/2..L) and time, one panel per chain, each alarm marked at
   its point's position and its time (:func:`chainwatch.plots.tension_map_figure`).
2. **Distribution at chosen instants** (:func:`distribution_instants`): the estimate with its
   band of +- 2 standard deviations of the observer (:func:`tension_sigma`), the readings of
   the sensors at their measured values (the description's sensor offsets subtracted, as the
   observer sees them), the truth where the recording has it.
3. **Alarms**: one table row per alarm given.
4. **Validation** of the description against the recording
   (:func:`chainwatch.validate.validate_recording`) over the running before the first alarm's
   onset (a fault is not nominal running); its verdicts, or why it was not judged.
5. **Drive signals**: shaft torques and sprocket speeds, alarms marked.

All values SI in the computations; the figures show kN and kN m.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ChainwatchError
from chainwatch.fileio import write_bytes, write_text
from chainwatch.observer import Observer
from chainwatch.plots import (
    distribution_figure,
    drives_figure,
    tension_map_figure,
)
from chainwatch.recording import Recording
from chainwatch.tdea import Estimates
from chainwatch.validate import validate_recording, validation_figure

__all__ = [
    "Report",
    "build_report",
    "distribution_instants",
    "estimate_sigmas",
    "instant_figure",
    "measured_at",
    "png_paths",
    "recording_before",
    "tension_sigma",
    "write_report",
]

#: Distance (s) of the default instants from an alarm: the distribution this long before its
#: estimated onset and this long after its time.
AROUND_ALARM_S = 0.05
#: Alarms whose instants the report shows by default (the first ones, in time order).
MAX_ALARM_INSTANTS = 3
#: Evenly spaced instants shown by default for a recording without an alarm.
EVEN_INSTANTS = 4
#: Resolution of the figures (dots per inch).
DPI = 100


def tension_sigma(observer: Observer, *, updated: bool = True) -> np.ndarray | None:
    """Standard deviation (N) of each estimated tension of a steady Kalman observer, shape
    (n_out,): sqrt(diag(C P C^T)) with C the output map (:attr:`Observer.output`).

    ``updated`` False takes the steady prior covariance P (:attr:`Observer.covariance`, of
    z[k|k-1]); True (default) the covariance after the measurement update, of z[k|k], whose
    map the output is: P+ = (I - L H) P (I - L H)^T + L R L^T (Joseph form, with the filter
    gain L; equal to P - P H^T (H P H^T + R)^-1 H P for the Kalman gain).  It is the
    uncertainty the noise model predicts with every sensor delivering, not the model error.
    None for a design without a covariance (pole placement).
    """
    p = observer.covariance
    if p is None:
        return None
    if updated:
        ikh = np.eye(p.shape[0]) - observer.gain @ observer.h
        p = ikh @ p @ ikh.T + observer.gain @ observer.r @ observer.gain.T
    return np.sqrt(np.maximum(_diag_cpct(observer.output, p), 0.0))


def _diag_cpct(c: Any, p: np.ndarray) -> np.ndarray:
    """diag(C P C^T) for a sparse or dense C (n_out, N) and a dense P (N, N)."""
    cp = np.asarray(c @ p)  # (n_out, N)
    dense_c = c.toarray() if hasattr(c, "toarray") else np.asarray(c)
    return np.einsum("ij,ij->i", cp, dense_c)


def measured_at(conveyor: Conveyor, rec: Recording, side: str, points: Sequence[int],
                k: int) -> np.ndarray:
    """The readings (N) of the sensors at ``points`` (1-based) of ``side`` at sample ``k``,
    the description's sensor offsets subtracted (what the observer takes in), shape (q,);
    NaN where a reading is missing."""
    have, y = rec.measured(side)
    cols = [have.index(p) for p in points]
    return y[k, cols] - conveyor.sensor_offsets_n(side, list(points))


def distribution_instants(alarms: Sequence[dict[str, Any]], time: np.ndarray, *,
                          at: Sequence[float] = ()) -> list[tuple[float, str]]:
    """The instants (s, with a caption each) whose distribution the report shows.

    ``at`` given: those instants.  Otherwise, for each of the first
    :data:`MAX_ALARM_INSTANTS` alarms (in the order given): :data:`AROUND_ALARM_S` before
    its estimated onset (its time when it has none) and as long after its time; without an
    alarm, :data:`EVEN_INSTANTS` instants evenly spaced inside the recording.  Each is moved
    to the nearest sample of ``time`` (s) and an instant outside the recording is clipped to
    its ends; repeats are dropped.
    """
    t0, t1 = float(time[0]), float(time[-1])
    wanted: list[tuple[float, str]] = []
    if at:
        wanted = [(float(t), "chosen instant") for t in at]
    elif alarms:
        for k, a in enumerate(alarms[:MAX_ALARM_INSTANTS], start=1):
            t_a = float(a["time"])
            onset = a.get("onset")
            before = (float(onset) if onset is not None else t_a) - AROUND_ALARM_S
            of = "its onset" if onset is not None else "the alarm"
            wanted += [(before, f"A{k}: {AROUND_ALARM_S * 1e3:.0f} ms before {of}"),
                       (t_a + AROUND_ALARM_S, f"A{k}: {AROUND_ALARM_S * 1e3:.0f} ms after "
                                              "the alarm")]
    else:
        wanted = [(t0 + (t1 - t0) * (j + 1) / (EVEN_INSTANTS + 1), "evenly spaced")
                  for j in range(EVEN_INSTANTS)]
    out: list[tuple[float, str]] = []
    seen: set[int] = set()
    for t, caption in wanted:
        k = int(np.argmin(np.abs(time - min(max(t, t0), t1))))
        if k not in seen:
            seen.add(k)
            out.append((float(time[k]), caption))
    return out


def recording_before(rec: Recording, t_end: float) -> Recording:
    """The samples of ``rec`` before ``t_end`` (s, its own time axis) as a recording."""
    k = int(np.searchsorted(rec.time, t_end))

    def cut(d: dict[str, np.ndarray] | None) -> dict[str, np.ndarray] | None:
        return None if d is None else {key: v[:k] for key, v in d.items()}

    return Recording(rec.time[:k], cut(rec.drive), {s: list(p) for s, p in
                                                      rec.sensor_points.items()},
                     cut(rec.measured_tension), cut(rec.true_tension), dict(rec.metadata),
                     cut(rec.true_drive),
                     None if rec.speed_setpoint is None else rec.speed_setpoint[:k])


def estimate_sigmas(est: Estimates) -> dict[str, np.ndarray]:
    """Side -> (n,) standard deviation (N) of each estimated tension (:func:`tension_sigma`
    of the side's observer), for the sides whose design has a covariance."""
    return {s: v for s, setup in est.setups.items()
            if (v := tension_sigma(setup.observer)) is not None}


def instant_figure(conveyor: Conveyor, rec: Recording, est: Estimates, k: int, title: str,
                   sigma: dict[str, np.ndarray] | None = None) -> Any:
    """The distribution at sample ``k`` (:func:`chainwatch.plots.distribution_figure`): the
    estimate of each side with its +- 2 ``sigma`` band (side -> (n,) N,
    :func:`estimate_sigmas`), the readings of the sensors the estimate used at their measured
    values (:func:`measured_at`), the truth where ``rec`` has it, metres on top."""
    sensors = {s: m["sensors"] for s, m in est.metadata["sides"].items()}
    truth = ({s: rec.true_tensions(s)[k] for s in est.tensions if s in rec.true_tension}
             if rec.has_truth else {})
    return distribution_figure(
        {s: a[k] for s, a in est.tensions.items()}, truth, float(est.time[k]), title,
        sensors=sensors, measured={s: measured_at(conveyor, rec, s, p, k)
                                   for s, p in sensors.items()},
        sigma=sigma, positions_m=conveyor.contact_point_positions_m)


@dataclass
class Report:
    """A built report: the page and its figures.

    Attributes
    ----------
    html : the self-contained HTML page.
    figures : figure name -> PNG bytes, in page order (the page holds the same bytes).
    instants : the instants (s) of the distribution figures, with their captions.
    sigma : side -> (n,) standard deviation (N) of the estimate drawn as the band (absent for
        a design without a covariance).
    validation : the :func:`~chainwatch.validate.validate_recording` report (its ``arrays``
        left out), or ``{"error": message}`` when it could not be judged.
    """

    html: str
    figures: dict[str, bytes]
    instants: list[tuple[float, str]]
    sigma: dict[str, np.ndarray]
    validation: dict[str, Any] = field(default_factory=dict)


def _png(fig: Any) -> bytes:
    """``fig`` rendered as PNG bytes, then closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    finally:
        plt.close(fig)
    return buf.getvalue()


def _first_onset(alarms: Sequence[dict[str, Any]]) -> float | None:
    times = [float(a["onset"] if a.get("onset") is not None else a["time"]) for a in alarms]
    return min(times) if times else None


def _validation(conveyor: Conveyor, rec: Recording, alarms: Sequence[dict[str, Any]],
                name: str) -> tuple[dict[str, Any], Any]:
    """The validation report over the running before the first alarm's onset and its figure
    (None when not judged)."""
    onset = _first_onset(alarms)
    part = rec if onset is None else recording_before(rec, onset)
    if part.time.size < 2:
        return {"error": f"no running before the first alarm's onset ({onset:.3f} s)"}, None
    try:
        rep = validate_recording(conveyor, part, name=name)
    except ChainwatchError as exc:
        return {"error": str(exc)}, None
    rep["until_s"] = onset
    fig = validation_figure(rep)
    return {k: v for k, v in rep.items() if k != "arrays"}, fig


def build_report(conveyor: Conveyor, rec: Recording, est: Estimates,
                 alarms: Sequence[dict[str, Any]], *, name: str = "recording",
                 at: Sequence[float] = (), validate: bool = True,
                 alarm_source: str = "") -> Report:
    """The report of ``rec`` (module docstring).

    Parameters
    ----------
    conveyor : the description the estimates were made with.
    rec : the recording; ``est`` its estimates (:func:`chainwatch.tdea.estimate_recording`).
    alarms : alarm dicts (the JSON fields of :mod:`chainwatch.detection.alarms`), in time
        order; each is a table row and a mark on the map, numbered A1, A2, ...
    name : what the recording is called in the page (its path).
    at : instants (s) of the distribution figures; default :func:`distribution_instants`.
    validate : run the validation (section 4); False leaves it out.
    alarm_source : where the alarms came from, a sentence for the page.
    """
    alarms = sorted(alarms, key=lambda a: float(a["time"]))
    pos = conveyor.contact_point_positions_m
    big_l = conveyor.loop_length_m
    figures: dict[str, bytes] = {}
    figures["tension_map"] = _png(tension_map_figure(
        est.time, est.tensions, pos, big_l,
        f"{conveyor.name}: estimated tension over position and time ({Path(name).name})",
        alarms=alarms))
    sigma = estimate_sigmas(est)
    instants = distribution_instants(alarms, est.time, at=at)
    for j, (t, caption) in enumerate(instants, start=1):
        figures[f"distribution_{j}"] = _png(instant_figure(
            conveyor, rec, est, int(np.searchsorted(est.time, t)),
            f"{conveyor.name} ({caption})", sigma))
    validation: dict[str, Any] = {}
    if validate:
        validation, vfig = _validation(conveyor, rec, alarms, name)
        if vfig is not None:
            figures["validation"] = _png(vfig)
    figures["drives"] = _png(drives_figure(rec, f"{conveyor.name}: drive signals ({name})",
                                           alarm_times_s=[float(a["time"]) for a in alarms]))
    page = _page(conveyor, rec, est, alarms, figures, instants, sigma, validation, name,
                 alarm_source)
    return Report(page, figures, instants, sigma, validation)


def png_paths(out: str | Path, png_dir: str | Path | None, names: Sequence[str]) -> list[Path]:
    """The PNG files of a report written to ``out``: ``<stem>_<name>.png`` in ``png_dir``
    (default: the folder of ``out``)."""
    out = Path(out)
    folder = Path(png_dir) if png_dir is not None else out.parent
    return [folder / f"{out.stem}_{n}.png" for n in names]


def write_report(report: Report, out: str | Path, png_dir: str | Path | None = None
                 ) -> list[Path]:
    """Write the page to ``out`` and its figures as PNG files (:func:`png_paths`), each
    beside its target and renamed into place when complete; returns the paths, the page
    first."""
    paths = [write_text(out, report.html)]
    for path, data in zip(png_paths(out, png_dir, list(report.figures)),
                          report.figures.values(), strict=True):
        paths.append(write_bytes(path, data))
    return paths


# ------------------------------------------------------------------------------ the page

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #1d232a; background: #f5f6f8; }
header { background: #1f3b57; color: #fff; padding: 14px 24px; }
header h1 { margin: 0 0 4px 0; font-size: 1.4em; }
header p { margin: 2px 0; opacity: .9; }
main { padding: 8px 24px 32px 24px; max-width: 1300px; }
section { background: #fff; border-radius: 6px; padding: 10px 18px; margin: 14px 0;
          box-shadow: 0 1px 3px rgba(0,0,0,.12); }
h2 { font-size: 1.15em; border-bottom: 1px solid #dde; padding-bottom: 4px; }
figure { margin: 8px 0; display: inline-block; vertical-align: top; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: .85em; color: #555; }
table { border-collapse: collapse; font-size: .88em; margin: 6px 0; }
th, td { border: 1px solid #d5d8dd; padding: 3px 7px; text-align: left; vertical-align: top; }
th { background: #eef1f5; }
.status { font-weight: bold; padding: 6px 10px; border-radius: 4px; display: inline-block; }
.ok { background: #dff3e4; color: #17632a; }
.alarm { background: #fde2e1; color: #8a1c17; }
.warn { background: #fff3cd; color: #7a5b00; }
.note { font-size: .85em; color: #555; }
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _num(value: Any, fmt: str = ".3f") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "\u2013"
    return format(value, fmt)


def _img(name: str, data: bytes, alt: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return f'<img id="fig-{_e(name)}" alt="{_e(alt)}" src="data:image/png;base64,{b64}">'


def _severity(a: dict[str, Any]) -> str:
    sev, unit = a.get("severity"), a.get("severity_unit")
    if sev is None:
        return "\u2013"
    if unit == "N":
        return f"{sev / 1e3:.1f} kN"
    if unit == "N/s":
        return f"{sev / 1e3:.1f} kN/s"
    return f"x {sev:.2f}"


def alarm_row(k: int, a: dict[str, Any], conveyor: Conveyor) -> list[str]:
    """The cells (text) of alarm number ``k`` in the alarm table: number, time (s), ISO time,
    onset (s), type, side, point, range, position (m), severity, confidence, detector,
    statistic."""
    point = a.get("point")
    pos = "" if point is None else f"{conveyor.point_position_m(int(point)):.2f}"
    lo, hi = a.get("point_low"), a.get("point_high")
    kind = a.get("type", "")
    if a.get("subtype") and a["subtype"] != kind:
        kind += f" ({a['subtype']})"
    stat = a.get("statistic") or {}
    stat_text = (f"{stat.get('name', '')} {_num(stat.get('value'), '.1f')} / "
                 f"{_num(stat.get('threshold'), '.1f')}") if stat else ""
    return [f"A{k}", f"{float(a['time']):.3f}", a.get("time_iso") or "",
            "" if a.get("onset") is None else f"{float(a['onset']):.3f}", kind,
            a.get("side") or "", "" if point is None else str(point),
            "" if lo is None or hi is None else f"{lo}-{hi}", pos, _severity(a),
            _num(a.get("confidence"), ".2f"), a.get("detector", ""), stat_text]


ALARM_COLUMNS = ("#", "time (s)", "time (UTC)", "onset (s)", "type", "side", "point",
                 "range", "position (m)", "severity", "confidence", "detector", "statistic")


def _alarm_table(alarms: Sequence[dict[str, Any]], conveyor: Conveyor) -> str:
    if not alarms:
        return "<p>No alarm.</p>"
    head = "".join(f"<th>{_e(c)}</th>" for c in ALARM_COLUMNS)
    rows = []
    for k, a in enumerate(alarms, start=1):
        tds = "".join(f"<td>{_e(c)}</td>" for c in alarm_row(k, a, conveyor))
        rows.append(f'<tr class="alarm-row">{tds}</tr>')
    return (f'<table id="alarms"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}'
            "</tbody></table>")


def _validation_html(validation: dict[str, Any], figures: dict[str, bytes]) -> str:
    if not validation:
        return "<p>Not run.</p>"
    if "error" in validation:
        return f'<p class="status warn">Not judged: {_e(validation["error"])}</p>'
    until = validation.get("until_s")
    span = ("the whole recording" if until is None
            else f"the running before the first alarm's onset ({until:.3f} s)")
    rows = "".join(
        f'<tr><td>{_e(g)}</td><td class="{"ok" if v["verdict"] == "consistent" else "alarm"}">'
        f'{_e(v["verdict"])}</td><td>{_e(v["reason"])}</td></tr>'
        for g, v in validation["verdicts"].items())
    out = (f"<p>The description against {_e(span)}: steady running from "
           f"{validation['steady_from_s']:.2f} s, {validation['steady_samples']} steady samples "
           f"(<code>chainwatch validate</code>).</p>"
           f'<table id="validation"><thead><tr><th>group</th><th>verdict</th><th>numbers</th>'
           f"</tr></thead><tbody>{rows}</tbody></table>")
    if "validation" in figures:
        out += f"<figure>{_img('validation', figures['validation'], 'validation')}</figure>"
    return out


def _sigma_note(sigma: dict[str, np.ndarray], est: Estimates) -> str:
    if not sigma:
        return "The observer has no covariance (pole-placement design): no band drawn."
    parts = [f"{s} chain: 2 sigma {2 * v.min() / 1e3:.2f}-{2 * v.max() / 1e3:.2f} kN"
             for s, v in sigma.items()]
    return ("Band: estimate +- 2 sigma, sigma = sqrt(diag(C P+ C^T)) of the steady observer "
            "after its measurement update (every sensor delivering; model error not "
            "included); " + "; ".join(parts) + ". Circles: the sensors' readings at that "
            "sample (offsets subtracted).")


def _page(conveyor: Conveyor, rec: Recording, est: Estimates, alarms: Sequence[dict[str, Any]],
          figures: dict[str, bytes], instants: list[tuple[float, str]],
          sigma: dict[str, np.ndarray], validation: dict[str, Any], name: str,
          alarm_source: str) -> str:
    try:
        ver = version("chainwatch")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree
        ver = "unknown"
    made = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    sens = "; ".join(f"{s}: {', '.join(map(str, m['sensors']))}"
                     for s, m in est.metadata["sides"].items())
    if alarms:
        first = alarms[0]
        where = ("" if first.get("point") is None else
                 f" at point {first['point']} "
                 f"({conveyor.point_position_m(int(first['point'])):.1f} m)")
        status = (f'<p class="status alarm">{len(alarms)} alarm(s); first at '
                  f"{float(first['time']):.3f} s: {_e(first.get('type', '')).upper()} "
                  f"{_e(first.get('side') or '')}{_e(where)}</p>")
    else:
        status = '<p class="status ok">No alarm in this recording.</p>'
    dist = "".join(
        f"<figure>{_img(f'distribution_{j}', figures[f'distribution_{j}'], caption)}"
        f"<figcaption>t = {t:.3f} s: {_e(caption)}</figcaption></figure>"
        for j, (t, caption) in enumerate(instants, start=1))
    duration = float(rec.time[-1] - rec.time[0])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>chainwatch report: {_e(conveyor.name)} / {_e(name)}</title>
<style>{_CSS}</style></head>
<body><header><h1>chainwatch report: {_e(conveyor.name)}</h1>
<p>Recording {_e(name)}: {duration:.2f} s at {rec.rate_hz:.0f} Hz, {rec.n} contact points per
chain, {rec.num_chains} chain(s) ({_e(", ".join(est.tensions))} estimated), loop
{conveyor.loop_length_m:.1f} m; sensors {_e(sens)}.</p>
<p>Made {made} by chainwatch {_e(ver)}.</p></header>
<main>
<section id="summary"><h2>Summary</h2>{status}
<p class="note">{_e(alarm_source)}</p></section>
<section id="map"><h2>1. Estimated tension over position and time</h2>
<figure>{_img('tension_map', figures['tension_map'], 'tension map')}
<figcaption>Position in metres along the loop from the tail sprocket: carrying strand 0 to
{conveyor.loop_length_m / 2:.1f} m (tail to head sprocket), return strand to
{conveyor.loop_length_m:.1f} m. Crosses: alarms A1, A2, ... at their point and time (the bar:
the point range).</figcaption></figure></section>
<section id="distribution"><h2>2. Tension distribution at chosen instants</h2>
<p class="note">{_e(_sigma_note(sigma, est))}</p>{dist}</section>
<section id="alarm-table"><h2>3. Alarms</h2>{_alarm_table(alarms, conveyor)}</section>
<section id="validation-summary"><h2>4. Validation of the description</h2>
{_validation_html(validation, figures)}</section>
<section id="drives"><h2>5. Drive signals</h2>
<figure>{_img('drives', figures['drives'], 'drive signals')}</figure></section>
</main></body></html>
"""
