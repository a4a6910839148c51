"""Fit a conveyor description to the plant's own nominal running.

``chainwatch fit`` identifies, from recordings of nominal running (no truth columns needed),

* the **pretension** P (N), the **chain-on-trough** and **coal-on-trough friction** coefficients
  and a **zero offset** per tension sensor (N), from the static balance: in the linear model the
  steady running tension at every contact point is linear in (P, mu_chain, mu_coal) and the steady
  drive torques are linear in the two frictions (:func:`static_sensitivities`); at standstill
  every link carries P.  Each recording gives, per sensor, the median of its standstill samples at
  the start (reading = P + offset) and of its steady running (reading = T_i(P, mu) + offset), and
  the median of the summed drive torques.  The offsets come first, from the standstill medians
  alone (each sensor's reading minus the mean over the sensors); then a weighted linear
  least-squares fit over the offset-corrected steady and standstill medians and the torque sums
  gives P and the frictions (:func:`fit_static`).  Fitting the offsets jointly with the profile
  would let them absorb the model's misfit of the profile's shape.
* a **stiffness scale** and a **damping scale** (factors on every link stiffness k_j and on the
  damping time constant beta of c_j = beta k_j) from the sprockets' polygon action: in steady
  running the chain is forced at the tooth-passing frequency z omega / 2 pi and its harmonics,
  and how that forcing spreads from the sprockets to the sensors (amplitude and phase from
  sensor to sensor) depends on the wave speeds sqrt(k / m) and the damping, not on the forcing's
  unknown size.  Each harmonic that stands out of the noise is measured at every sensor (a
  lock-in over the steady window, :func:`polygon_harmonics`), the model's transfer from the two
  drive inputs and the tail take-up is fitted to it with three free complex excitations, and
  the relative residual is minimised over both scales (:func:`harmonic_misfit`,
  :func:`fit_dynamics`).  The masses are taken from the description: the dynamics fix k / m,
  not k and m apart.  The observer's one-step innovations were tried first and do not fix the
  stiffness (see ``docs/decisions.md``); their mean square is reported before and after.

Identifiability and what the fit assumes
----------------------------------------
* A common offset of every sensor and the pretension move every reading alike, standstill and
  running: tensions alone cannot tell them apart.  The fit assumes the offsets **average zero**
  over all sensors (one constraint row); a bias common to every sensor goes into P.
* Without standstill samples at a recording's start the offsets cannot be told from the tension
  profile; they are then fixed at zero and the fit says so.
* Without coal in the description the coal friction is not identifiable and is kept.
* The torque split between head and tail (``torque_share``) is kept; the torque sum is fitted.

Uncertainties
-------------
* Static parameters: the standard errors of the weighted least squares, (A^T W A)^-1, with each
  median's standard error measured from the spread of the medians of ten consecutive blocks of
  its window (so slow fluctuations count), and the covariance scaled up by the reduced
  chi-square of the fit when above one (model misfit counts as noise).  With several recordings
  the standard deviation of the per-recording fits over sqrt(R) is computed as well and the
  larger of the two is reported.
* Scales: from the curvature of (N/2) log(harmonic misfit) at the minimum (the Gaussian
  likelihood of the residuals), N the number of real residual components (2 (q - 3) a
  harmonic); with several recordings the spread of the per-recording fits over sqrt(R) as
  well, the larger reported.

All values SI; contact points are 1-based in results (:mod:`chainwatch.points`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.estimation import estimate
from chainwatch.model import ChainModel
from chainwatch.observer import design_observer
from chainwatch.points import to_index
from chainwatch.recording import Recording
from chainwatch.tdea import default_noise, drive_inputs, outlier_gate_n

__all__ = [
    "DynamicFit",
    "FitResult",
    "Harmonic",
    "Segments",
    "StaticFit",
    "block_median",
    "bounded_log_search",
    "curvature_sigma",
    "description_toml",
    "fit_description",
    "fit_dynamics",
    "fit_static",
    "fitted_conveyor",
    "harmonic_misfit",
    "polygon_harmonics",
    "prediction_error",
    "segments",
    "settle_time_s",
    "static_sensitivities",
]

#: A drive slower than this fraction of the described speed is at standstill.
STANDSTILL_SPEED_FRACTION = 0.002
#: Fewest standstill samples at a recording's start that measure the offsets.
MIN_STANDSTILL_SAMPLES = 6
#: Shortest settling time (s) after the start-up ramp before running counts as steady.
SETTLE_MIN_S = 1.0
#: Longest settling time (s) waited for.
SETTLE_MAX_S = 3.0
#: Steady running: both drive speeds within this fraction of the described speed.
STEADY_SPEED_TOLERANCE = 0.05
#: Blocks of a window whose medians' spread gives a median's standard error.
N_BLOCKS = 10
#: Shortest steady running (s) a recording needs for the static fit.
MIN_STEADY_S = 1.0
#: Longest stretch of each recording (s) used by the prediction-error fit, from its start.
PEM_SPAN_S = 6.0
#: Search bounds of the stiffness and damping scales.
STIFFNESS_BOUNDS = (0.5, 2.0)
DAMPING_BOUNDS = (0.1, 10.0)
#: A scale within this factor of a search bound counts as at the bound (not identified).
BOUND_MARGIN = 1.02
#: Free complex excitations of each polygon harmonic (head, tail, take-up).
N_EXCITATIONS = 3
#: A scale whose standard uncertainty exceeds this fraction of it is not identified.
MAX_REL_SIGMA = 0.1
#: Polygon harmonics used by the dynamic fit: power over the between-harmonic power at least
#: HARMONIC_SNR, below HARMONIC_MAX_HZ, at most HARMONIC_COUNT a side (the strongest).
HARMONIC_SNR = 10.0
HARMONIC_MAX_HZ = 200.0
HARMONIC_COUNT = 8
#: Iterations of the profile-misfit variance of the static fit.
MISFIT_ITERATIONS = 6
#: Names of the static parameters, in the order of :func:`static_sensitivities`.
STATIC_NAMES = ("pretension_n", "chain_trough", "coal_trough")


# --------------------------------------------------------------------- windows
def settle_time_s(conveyor: Conveyor) -> float:
    """Time (s) after the start-up ramp before running is steady.

    Three decay time constants of the first elastic mode, 1 / (zeta_1 omega_1) = 2 / (beta
    omega_1^2) for stiffness-proportional damping c = beta k, within :data:`SETTLE_MIN_S` ..
    :data:`SETTLE_MAX_S`: a lightly damped first mode still ringing after that averages out
    of the medians and block errors.
    """
    beta = conveyor.damping_time_constant_s
    w1 = conveyor.first_elastic_omega_rad_s
    tau = 2.0 / (beta * w1 * w1) if beta > 0 else math.inf
    return float(max(SETTLE_MIN_S, min(3.0 * tau, SETTLE_MAX_S)))


@dataclass(frozen=True)
class Segments:
    """Sample masks of one recording (each (T,) bool).

    Attributes
    ----------
    standstill : the samples at the start before either drive reaches
        :data:`STANDSTILL_SPEED_FRACTION` of the described speed.
    steady : steady running: later than the ramp plus :func:`settle_time_s` and both drive
        speeds (and the set point, when recorded) within :data:`STEADY_SPEED_TOLERANCE` of the
        described speed.
    steady_start_s : time (s, from the recording's start) of the first steady sample.
    """

    standstill: np.ndarray
    steady: np.ndarray
    steady_start_s: float


def segments(conveyor: Conveyor, rec: Recording) -> Segments:
    """Standstill and steady-running masks of ``rec`` (see :class:`Segments`)."""
    t = rec.time - rec.time[0]
    w0 = conveyor.spec.drives.head.speed_rad_s
    sh = np.abs(rec.drive["speed_head"])
    stl = np.abs(rec.drive["speed_tail"])
    moving = (sh >= STANDSTILL_SPEED_FRACTION * w0) | (stl >= STANDSTILL_SPEED_FRACTION * w0)
    first_move = int(np.argmax(moving)) if moving.any() else t.size
    standstill = np.zeros(t.size, dtype=bool)
    standstill[:first_move] = True
    t_move = float(t[first_move]) if first_move < t.size else float(t[-1])
    near = (np.abs(sh / w0 - 1) < STEADY_SPEED_TOLERANCE) & (
        np.abs(stl / w0 - 1) < STEADY_SPEED_TOLERANCE)
    if rec.speed_setpoint is not None:
        near &= np.abs(rec.speed_setpoint / w0 - 1) < 1e-3
    steady = near & (t >= t_move + conveyor.startup_ramp_s + settle_time_s(conveyor))
    start = float(t[steady][0]) if steady.any() else math.inf
    return Segments(standstill, steady, start)


def block_median(x: np.ndarray, n_blocks: int = N_BLOCKS) -> tuple[np.ndarray, np.ndarray]:
    """Median of each column of ``x`` (T, k) over its finite samples, and its standard error.

    The standard error is the standard deviation of the medians of ``n_blocks`` consecutive
    blocks over sqrt(n_blocks) (fewer blocks for a short window, at least 3 samples each), so
    that slow fluctuations within the window count; NaN where a column has fewer than 6
    finite samples.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float).T).T
    med = np.full(x.shape[1], np.nan)
    se = np.full(x.shape[1], np.nan)
    for j in range(x.shape[1]):
        v = x[np.isfinite(x[:, j]), j]
        if v.size < 6:
            continue
        b = int(min(n_blocks, v.size // 3))
        meds = np.array([np.median(c) for c in np.array_split(v, b)])
        med[j] = float(np.median(v))
        se[j] = float(np.std(meds, ddof=1) / math.sqrt(b))
    return med, se


# --------------------------------------------------------------------- static fit
STRAND_FRICTIONS = ("chain_trough_carrying", "chain_trough_return")


def _scaled_frictions(friction: dict[str, Any], chain: float, coal: float) -> dict[str, Any]:
    """``friction`` (a ``[friction]`` table) with ``chain_trough`` set to ``chain`` and a
    strand's own coefficient scaled alike (their ratio to ``chain_trough`` kept), and
    ``coal_trough`` set to ``coal``."""
    out = dict(friction)
    base = float(friction["chain_trough"])
    for key in STRAND_FRICTIONS:
        if out.get(key) is not None:
            out[key] = float(out[key]) * (chain / base) if base > 0 else chain
    out.update(chain_trough=chain, coal_trough=coal)
    return out


def _with_static(conveyor: Conveyor, theta: Sequence[float]) -> Conveyor:
    """``conveyor`` with pretension and frictions set to ``theta`` (see :data:`STATIC_NAMES`;
    the chain friction scales a strand's own coefficient too)."""
    p, mc, mk = (float(v) for v in theta)
    fr = _scaled_frictions(conveyor.spec.friction.model_dump(), mc, mk)
    return conveyor.replace(tension={"pretension_n": p}, friction=fr)


def _steady(conveyor: Conveyor) -> tuple[np.ndarray, float]:
    """The model's steady tension (n,) (N) and summed shaft torque (N m) of ``conveyor``."""
    model = ChainModel.from_conveyor(conveyor)
    u = model.steady_torques(conveyor.chain_speed_m_s, conveyor.torque_shares)
    t = model.tensions(model.steady_state(u, conveyor.spec.tension.pretension_n))
    return t, float(u.sum() * conveyor.spec.num_chains)


def static_sensitivities(conveyor: Conveyor) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The steady tension and torque of the model and their exact derivatives.

    Returns
    -------
    t0 : (n,) steady running tension (N) at contact points 1..n (0-based rows).
    dt : (n, 3) its derivatives by (pretension (1), chain friction (N), coal friction (N)).
    m0 : summed steady shaft torque of head and tail (N m), whole conveyor.
    dm : (3,) its derivatives (N m per unit).

    The model is linear in these parameters, so differences over a finite step are exact.
    """
    spec = conveyor.spec
    theta0 = np.array([spec.tension.pretension_n, spec.friction.chain_trough,
                       spec.friction.coal_trough])
    t0, m0 = _steady(conveyor)
    steps = np.array([max(1e3, 0.05 * theta0[0]), 0.05, 0.05])
    dt = np.zeros((t0.size, 3))
    dm = np.zeros(3)
    for k in range(3):
        h = steps[k] if (k == 0 or theta0[k] + steps[k] <= 2.0) else -steps[k]
        th = theta0.copy()
        th[k] += h
        t1, m1 = _steady(_with_static(conveyor, th))
        dt[:, k] = (t1 - t0) / h
        dm[k] = (m1 - m0) / h
    return t0, dt, m0, dm


@dataclass(frozen=True)
class _Observed:
    """The medians of one recording that the static fit uses."""

    sensors: tuple[tuple[str, int], ...]
    standstill: np.ndarray  # (q,) N, NaN when not measured
    standstill_se: np.ndarray
    steady: np.ndarray  # (q,) N
    steady_se: np.ndarray
    torque: float  # N m, head + tail
    torque_se: float
    standstill_samples: int
    steady_samples: int


def _observe(conveyor: Conveyor, rec: Recording, name: str) -> _Observed:
    seg = segments(conveyor, rec)
    n_steady = int(seg.steady.sum())
    if n_steady * (1.0 / rec.rate_hz) < MIN_STEADY_S:
        raise ConfigError(
            f"{name}: only {n_steady / rec.rate_hz:.2f} s of steady running (both drive speeds "
            f"within {STEADY_SPEED_TOLERANCE:.0%} of {conveyor.spec.drives.head.speed_rad_s:g} "
            f"rad/s, from {conveyor.startup_ramp_s + settle_time_s(conveyor):.2f} s after "
            f"start-up); the fit needs at least {MIN_STEADY_S:g} s: record longer nominal runs")
    sensors: list[tuple[str, int]] = []
    cols = []
    for side in rec.sides:
        pts, y = rec.measured(side)
        for j, p in enumerate(pts):
            sensors.append((side, p))
            cols.append(y[:, j])
    if not sensors:
        raise ConfigError(f"{name}: no tension sensor column to fit to")
    y = np.column_stack(cols)
    n_still = int(seg.standstill.sum())
    if n_still >= MIN_STANDSTILL_SAMPLES:
        s_med, s_se = block_median(y[seg.standstill])
    else:
        s_med = s_se = np.full(len(sensors), np.nan)
    r_med, r_se = block_median(y[seg.steady])
    torque = rec.drive["torque_head"] + rec.drive["torque_tail"]
    m_med, m_se = block_median(torque[seg.steady][:, None])
    return _Observed(tuple(sensors), s_med, s_se, r_med, r_se, float(m_med[0]),
                     float(m_se[0]), n_still, n_steady)


@dataclass(frozen=True)
class StaticFit:
    """Result of :func:`fit_static`.

    Attributes
    ----------
    values : fitted ``pretension_n``, ``chain_trough``, ``coal_trough`` (those not identifiable
        keep the description's value).
    sigma : their standard uncertainties (0 for a kept value).
    fitted : which of them were fitted.
    offsets_n : per sensor column ``tension_<side>_<i>``, the fitted zero offset (N).
    offsets_sigma_n : their standard uncertainties (N).
    offsets_fitted : whether standstill samples allowed the offsets to be fitted.
    residuals : per sensor column, steady and standstill residuals (N) and torque residual (N m)
        of the fit (recording-averaged).
    chi2_per_dof : reduced chi-square of the weighted fit.
    notes : one line each, what the fit assumed or could not do.
    per_recording : per recording, the values fitted to it alone (with several recordings).
    """

    values: dict[str, float]
    sigma: dict[str, float]
    fitted: dict[str, bool]
    offsets_n: dict[str, float]
    offsets_sigma_n: dict[str, float]
    offsets_fitted: bool
    residuals: dict[str, Any]
    chi2_per_dof: float
    notes: list[str] = field(default_factory=list)
    per_recording: list[dict[str, float]] = field(default_factory=list)


def _solve_static(conveyor: Conveyor, obs: list[_Observed], free: list[int]
                  ) -> tuple[np.ndarray, np.ndarray, float, dict[str, Any]]:
    """Weighted least squares of the free static parameters over the (offset-corrected)
    medians of ``obs``: steady rows T_i(theta), standstill rows P, torque rows; the steady
    rows carry a profile-misfit variance tau^2 found by iteration (the reduced chi-square of
    the steady rows brought to one).  Returns the values, covariance, reduced chi-square and
    the residuals."""
    t0, dt, m0, dm = static_sensitivities(conveyor)
    spec = conveyor.spec
    theta0 = np.array([spec.tension.pretension_n, spec.friction.chain_trough,
                       spec.friction.coal_trough])
    nf = len(free)
    rows, rhs, sig, kinds = [], [], [], []
    for o in obs:
        for j, (side, p) in enumerate(o.sensors):
            i = to_index(p, conveyor.n)
            key = f"tension_{side}_{p}"
            if np.isfinite(o.steady[j]):
                rows.append(dt[i, free])
                rhs.append(o.steady[j] - t0[i] + dt[i, free] @ theta0[free])
                sig.append(o.steady_se[j])
                kinds.append(("steady", key))
            if np.isfinite(o.standstill[j]):
                rows.append(np.array([1.0 if k == 0 else 0.0 for k in free]))
                rhs.append(o.standstill[j] - (0.0 if 0 in free else theta0[0]))
                sig.append(o.standstill_se[j])
                kinds.append(("standstill", key))
        if np.isfinite(o.torque):
            rows.append(dm[free])
            rhs.append(o.torque - m0 + dm[free] @ theta0[free])
            sig.append(o.torque_se)
            kinds.append(("torque", ""))
    a = np.array(rows)
    b = np.array(rhs)
    se = np.array(sig)
    floor = np.nanmedian(se[se > 0]) if np.any(se > 0) else 1.0
    se = np.where(np.isfinite(se) & (se > 0), se, floor)
    steady = np.array([k == "steady" for k, _ in kinds])
    tau = 0.0
    for _ in range(MISFIT_ITERATIONS):
        sig = np.sqrt(se**2 + np.where(steady, tau * tau, 0.0))
        x, cov, chi2, res = _wls(a, b, sig)
        dof = max(int(steady.sum()) - nf, 1)
        tau = math.sqrt(max(0.0, float(np.sum(res[steady] ** 2 - se[steady] ** 2)) / dof))
    resid: dict[str, Any] = {"steady_n": {}, "standstill_n": {}, "torque_n_m": [],
                             "profile_misfit_n": tau}
    for (kind, key), r in zip(kinds, res, strict=True):
        if kind == "torque":
            resid["torque_n_m"].append(float(r))
        else:
            resid[f"{kind}_n"].setdefault(key, []).append(float(r))
    for kind in ("steady_n", "standstill_n"):
        resid[kind] = {k: float(np.mean(v)) for k, v in resid[kind].items()}
    return x, cov, chi2, resid


def _wls(a: np.ndarray, b: np.ndarray,
         sig: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Weighted least squares: values, covariance (scaled by the reduced chi-square when
    above one), reduced chi-square, residuals."""
    w = 1.0 / sig
    aw, bw = a * w[:, None], b * w
    scale = np.linalg.norm(aw, axis=0)
    scale[scale == 0] = 1.0
    sol, *_ = np.linalg.lstsq(aw / scale, bw, rcond=None)
    x = sol / scale
    res = b - a @ x
    dof = max(a.shape[0] - a.shape[1], 1)
    chi2 = float(np.sum((res / sig) ** 2) / dof)
    cov = np.linalg.pinv((aw / scale).T @ (aw / scale)) / np.outer(scale, scale)
    cov *= max(1.0, chi2)
    return x, cov, chi2, res


def _offsets(obs: list[_Observed]) -> tuple[dict[tuple[str, int], float],
                                             dict[tuple[str, int], float]]:
    """Each sensor's zero offset (N) and its standard error from the standstill medians:
    the reading minus the recording's mean standstill reading over its sensors (the offsets
    average zero), averaged over the recordings."""
    vals: dict[tuple[str, int], list[float]] = {}
    ses: dict[tuple[str, int], list[float]] = {}
    for o in obs:
        ok = np.isfinite(o.standstill)
        if not ok.any():  # no sensor measured at standstill: this recording says nothing
            continue
        base = float(np.mean(o.standstill[ok]))
        for j, s in enumerate(o.sensors):
            if ok[j]:
                vals.setdefault(s, []).append(float(o.standstill[j]) - base)
                ses.setdefault(s, []).append(float(o.standstill_se[j]))
    off = {s: float(np.mean(v)) for s, v in vals.items()}
    sd = {s: float(math.sqrt(np.sum(np.square(ses[s]))) / len(ses[s])) for s in vals}
    return off, sd


def _corrected(o: _Observed, off: dict[tuple[str, int], float],
               sd: dict[tuple[str, int], float]) -> _Observed:
    """``o`` with the offsets subtracted and their errors added to the medians' errors."""
    d = np.array([off.get(s, 0.0) for s in o.sensors])
    e = np.array([sd.get(s, 0.0) for s in o.sensors])
    return dataclasses.replace(
        o, standstill=o.standstill - d, steady=o.steady - d,
        standstill_se=np.sqrt(o.standstill_se**2 + e**2), steady_se=np.sqrt(o.steady_se**2 + e**2))


def fit_static(conveyor: Conveyor, recordings: Sequence[Recording],
               names: Sequence[str] | None = None) -> StaticFit:
    """Fit pretension, chain and coal friction and sensor offsets (see the module docstring).

    Raises
    ------
    ConfigError
        If a recording has less than :data:`MIN_STEADY_S` of steady running or no tension
        sensor.
    """
    names = list(names) if names is not None else [f"recording {k + 1}"
                                                   for k in range(len(recordings))]
    obs = [_observe(conveyor, r, nm) for r, nm in zip(recordings, names, strict=True)]
    sens = sorted({s for o in obs for s in o.sensors})
    spec = conveyor.spec
    theta0 = {"pretension_n": spec.tension.pretension_n,
              "chain_trough": spec.friction.chain_trough,
              "coal_trough": spec.friction.coal_trough}
    notes: list[str] = []
    free = [0, 1, 2]
    if conveyor.coal_per_chain_kg_per_m <= 0:
        free.remove(2)
        notes.append("coal_trough kept: the description carries no coal "
                     "(load.coal_kg_per_m = 0), so the coal friction does not act")
    own = [k for k in STRAND_FRICTIONS if getattr(spec.friction, k) is not None]
    if own:
        notes.append(f"{', '.join(own)} fitted with chain_trough as one scale on the "
                     "description's values (their ratio to chain_trough kept)")

    def measured_still(o: _Observed) -> bool:
        return (o.standstill_samples >= MIN_STANDSTILL_SAMPLES
                and bool(np.isfinite(o.standstill).any()))

    with_offsets = all(measured_still(o) for o in obs)
    if with_offsets:
        notes.append("sensor offsets assumed to average zero over all sensors: a bias common "
                     "to every sensor cannot be told from the pretension and is in "
                     "pretension_n")
    else:
        short = [nm for o, nm in zip(obs, names, strict=True) if not measured_still(o)]
        notes.append(f"sensor offsets not fitted (kept at 0): {', '.join(short)} start(s) "
                     f"with fewer than {MIN_STANDSTILL_SAMPLES} finite standstill samples, and "
                     "without them an offset cannot be told from the tension profile")
    if with_offsets:
        off, off_se = _offsets(obs)
    else:
        off, off_se = {}, {}
    cobs = [_corrected(o, off, off_se) for o in obs]
    x, cov, chi2, resid = _solve_static(conveyor, cobs, free)
    nf = len(free)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    per: list[dict[str, float]] = []
    if len(obs) > 1:
        for o in cobs:
            xo, *_ = _solve_static(conveyor, [o], free)
            per.append({STATIC_NAMES[k]: float(xo[i]) for i, k in enumerate(free)})
        spread = np.array([[p[STATIC_NAMES[k]] for k in free] for p in per])
        sd[:nf] = np.maximum(sd[:nf], spread.std(axis=0, ddof=1) / math.sqrt(len(obs)))
    values = dict(theta0)
    sigma = dict.fromkeys(theta0, 0.0)
    fitted = dict.fromkeys(theta0, False)
    for i, k in enumerate(free):
        values[STATIC_NAMES[k]] = float(x[i])
        sigma[STATIC_NAMES[k]] = float(sd[i])
        fitted[STATIC_NAMES[k]] = True
    offsets, off_sd = {}, {}
    for side, p in sens:
        key = f"tension_{side}_{p}"
        offsets[key] = off.get((side, p), 0.0)
        off_sd[key] = off_se.get((side, p), 0.0)
    for k in free:
        nm = STATIC_NAMES[k]
        if nm != "pretension_n" and values[nm] < 0:
            notes.append(f"{nm} fitted negative ({values[nm]:.3g}): the data do not fit the "
                         "model's friction; check the torque units and the coal load")
    return StaticFit(values, sigma, fitted, offsets, off_sd, with_offsets, resid, chi2, notes,
                     per)


# --------------------------------------------------------------------- dynamic fit
def _scaled_model(conveyor: Conveyor, stiffness_scale: float,
                  damping_scale: float) -> ChainModel:
    a = conveyor.element_arrays()
    r = conveyor.pitch_radius_m
    return ChainModel(a.mass_kg, a.stiffness_n_per_m * stiffness_scale,
                      a.damping_n_s_per_m * stiffness_scale * damping_scale,
                      a.resistance_n_s_per_m, r, r)


def prediction_error(conveyor: Conveyor, recordings: Sequence[Recording],
                     stiffness_scale: float = 1.0, damping_scale: float = 1.0,
                     span_s: float = PEM_SPAN_S,
                     horizon: int | None = 1) -> tuple[float, int]:
    """Mean square ``horizon``-step-ahead prediction error (N^2) of the observer of
    ``conveyor`` with scaled stiffness and damping, over the first ``span_s`` of each
    recording, and the number of samples in it; ``horizon = 1`` (the default) is the mean
    square innovation.

    From each filtered state z[k|k] the model predicts the sensor tensions ``horizon``
    samples ahead (the drive torques held): H Ad^h z[k|k] + H (sum_j Ad^j) Bd u[k];
    ``horizon = None`` takes a quarter period of the model's first elastic mode
    (:func:`_horizon`).

    The observer is the default Kalman design (:func:`chainwatch.tdea.default_noise`) with the
    link stiffnesses times ``stiffness_scale`` and the damping time constant times
    ``damping_scale``; the readings have the description's sensor offsets subtracted; it
    starts from the rest state at the description's pretension.
    """
    model = _scaled_model(conveyor, stiffness_scale, damping_scale)
    noise = default_noise(conveyor)
    total, count = 0.0, 0
    designs: dict[tuple[float, tuple[int, ...]], Any] = {}
    for rec in recordings:
        keep = (rec.time - rec.time[0]) <= span_s
        u = drive_inputs(rec, conveyor.spec.num_chains)[keep]
        for side in rec.sides:
            pts, y = rec.measured(side)
            if not pts:
                continue
            key = (round(1.0 / rec.rate_hz, 12), tuple(pts))
            if key not in designs:
                designs[key] = design_observer(model, 1.0 / rec.rate_hz, pts, noise=noise,
                                               check=False)[0]
            obs = designs[key]
            y = y[keep] - conveyor.sensor_offsets_n(side, pts)
            z0 = model.rest_state(conveyor.spec.tension.pretension_n)
            res = estimate(obs, y, u, z0=z0, gate_n=outlier_gate_n(conveyor),
                           return_states=True)
            h = _horizon(model, obs.dt) if horizon is None else int(horizon)
            hp, gp = _ahead(obs, h)
            pred = res.states[:-h] @ hp.T + u[:-h] @ gp.T
            r = y[h:] - pred
            r = r[np.isfinite(r)]
            total += float(np.sum(r * r))
            count += int(r.size)
    if count == 0:
        raise ConfigError("recordings: no tension sample to fit the dynamics to")
    return total / count, count


def _horizon(model: ChainModel, dt: float) -> int:
    """A quarter period of the first elastic mode of the uniform ring, in samples (>= 1)."""
    m = float(np.mean(model.mass_kg))
    k = float(np.mean(model.stiffness_n_per_m))
    w1 = 2.0 * math.sqrt(k / m) * math.sin(math.pi / model.n)
    return max(1, round(0.25 * 2 * math.pi / w1 / dt))


def _ahead(obs: Any, h: int) -> tuple[np.ndarray, np.ndarray]:
    """(H Ad^h, H sum_{j<h} Ad^j Bd): the h-step-ahead prediction maps of an observer."""
    hp = np.asarray(obs.h, dtype=float)
    gp = np.zeros((hp.shape[0], obs.bd.shape[1]))
    for _ in range(h):
        gp = gp + hp @ obs.bd
        hp = hp @ obs.ad
    return hp, gp


@dataclass(frozen=True)
class DynamicFit:
    """Result of :func:`fit_dynamics`: scales, their uncertainties and the criterion.

    Attributes
    ----------
    stiffness_scale, damping_scale : fitted factors on k_j and on beta.
    stiffness_sigma, damping_sigma : their standard uncertainties.
    mse_n2 : mean square innovation (N^2) at the fit; ``mse_start_n2`` with both scales 1.
    samples : innovation samples in the criterion.
    evaluations : observer designs run.
    per_recording : per recording, the scales fitted to it alone (with several recordings).
    notes : a scale whose criterion has its minimum at a search bound is not identified and
        kept at 1; said here.
    """

    stiffness_scale: float
    damping_scale: float
    stiffness_sigma: float
    damping_sigma: float
    mse_n2: float
    mse_start_n2: float
    samples: int
    evaluations: int
    per_recording: list[dict[str, float]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    harmonics: list[dict[str, float]] = field(default_factory=list)
    harmonic_misfit: float = math.nan


def bounded_log_search(fun: Any, bounds: tuple[float, float], xatol: float) -> float:
    """The minimiser of ``fun`` over ``bounds`` (> 0), by a bounded search over its log
    (``xatol`` in log units)."""
    from scipy.optimize import minimize_scalar

    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    res = minimize_scalar(lambda x: fun(math.exp(x)), bounds=(lo, hi), method="bounded",
                          options={"xatol": xatol})
    return math.exp(float(res.x))


def curvature_sigma(fun: Any, x: float, n: int, rel: float = 0.02) -> float:
    """Standard deviation of ``x`` from the curvature of (n/2) log fun at its minimum x."""
    h = rel * x
    f0, fp, fm = (math.log(fun(v)) for v in (x, x + h, x - h))
    curv = 0.5 * n * (fp - 2 * f0 + fm) / (h * h)
    return float(1.0 / math.sqrt(curv)) if curv > 0 else math.inf


@dataclass(frozen=True)
class Harmonic:
    """The complex amplitude (N) of every sensor of one side at one polygon harmonic.

    Attributes
    ----------
    side : ``left`` or ``right``.
    points : 1-based sensor points.
    order : k, the multiple of the tooth-passing frequency.
    frequency_hz : k z omega / 2 pi, omega the recording's mean steady head speed.
    amplitude_n : (q,) complex amplitudes (N) over the steady window (Hann-windowed).
    snr : the harmonic's power over the mean power at four frequencies between harmonics.
    """

    side: str
    points: tuple[int, ...]
    order: int
    frequency_hz: float
    amplitude_n: np.ndarray
    snr: float


def _lockin(y: np.ndarray, t: np.ndarray, f: float, w: np.ndarray) -> np.ndarray:
    e = np.exp(-2j * np.pi * f * t) * w
    return (e @ y) * (2.0 / w.sum())


def polygon_harmonics(conveyor: Conveyor, rec: Recording,
                      min_snr: float = HARMONIC_SNR) -> list[Harmonic]:
    """The polygon harmonics of ``rec``'s steady running that stand out of the noise.

    In steady running the sprockets' polygon action forces the chain at k z omega / 2 pi;
    each harmonic below :data:`HARMONIC_MAX_HZ` (and 0.4 x the sample rate) whose power over
    the sensors exceeds ``min_snr`` times that between harmonics is kept, at most
    :data:`HARMONIC_COUNT` of them (the strongest), on sides with more sensors than
    :data:`N_EXCITATIONS`.
    """
    seg = segments(conveyor, rec)
    t = rec.time[seg.steady]
    if t.size < 16:
        return []
    omega = float(np.mean(np.abs(rec.drive["speed_head"][seg.steady])))
    f0 = conveyor.spec.sprocket.teeth * omega / (2 * math.pi)
    fmax = min(HARMONIC_MAX_HZ, 0.4 * rec.rate_hz)
    w = np.hanning(t.size)
    out: list[Harmonic] = []
    for side in rec.sides:
        pts, y = rec.measured(side)
        if len(pts) <= N_EXCITATIONS:
            continue
        y = y[seg.steady] - conveyor.sensor_offsets_n(side, pts)
        y = np.where(np.isfinite(y), y, np.nanmedian(y, axis=0))
        y = y - y.mean(axis=0)
        found = []
        k = 1
        while k * f0 <= fmax:
            amp = _lockin(y, t, k * f0, w)
            floor = np.mean([np.sum(np.abs(_lockin(y, t, (k + d) * f0, w)) ** 2)
                             for d in (-0.61, -0.37, 0.37, 0.61)])
            snr = float(np.sum(np.abs(amp) ** 2) / max(floor, 1e-300))
            if snr >= min_snr:
                found.append(Harmonic(side, tuple(pts), k, k * f0, amp, snr))
            k += 1
        found.sort(key=lambda h: -h.snr)
        out += sorted(found[:HARMONIC_COUNT], key=lambda h: h.order)
    return out


def _excitations(model: ChainModel) -> np.ndarray:
    """(2n, 3) the polygon forcing's input directions: the head and tail drive forces (the
    model's B) and a stretch of the ring-closing link n at the tail sprocket (equal and
    opposite forces on elements 1 and n), where the take-up moves the sprocket and changes the
    chain's path."""
    n = model.n
    dip = np.zeros((2 * n, 1))
    dip[n, 0] = 1.0 / model.mass_kg[0]
    dip[2 * n - 1, 0] = -1.0 / model.mass_kg[n - 1]
    return np.hstack([model.B.toarray(), dip])


def harmonic_misfit(conveyor: Conveyor, harmonics: Sequence[Harmonic],
                    stiffness_scale: float = 1.0, damping_scale: float = 1.0) -> float:
    """Mean relative misfit of the polygon harmonics by the scaled model.

    For each harmonic, the model's transfer G = H (j w I - A)^-1 E to the sensors from three
    inputs E (:func:`_excitations`: the head and tail sprockets' forces and the tail
    take-up's stretch) is fitted to the measured amplitudes with three free complex
    excitations (the polygon forcing's size and phase are not known, and any impedance at a
    sprocket only scales its excitation), and the residual energy over the harmonic's energy
    is averaged over the harmonics.  Independent of the forcing's size;
    it depends on the model's wave speeds and damping.
    """
    model = _scaled_model(conveyor, stiffness_scale, damping_scale)
    a = model.A.toarray()
    b = _excitations(model)
    eye = np.eye(a.shape[0])
    total = 0.0
    for h in harmonics:
        hm = model.tension_output(list(h.points)).toarray()
        g = hm @ np.linalg.solve(2j * np.pi * h.frequency_hz * eye - a, b)
        x, *_ = np.linalg.lstsq(g, h.amplitude_n, rcond=None)
        r = h.amplitude_n - g @ x
        total += float(np.sum(np.abs(r) ** 2) / np.sum(np.abs(h.amplitude_n) ** 2))
    return total / max(len(harmonics), 1)


def _fit_scales(conveyor: Conveyor, harmonics: Sequence[Harmonic], damping: bool,
                counter: list[int]) -> tuple[float, float]:
    from scipy.optimize import minimize

    lo = np.log([STIFFNESS_BOUNDS[0], DAMPING_BOUNDS[0]])
    hi = np.log([STIFFNESS_BOUNDS[1], DAMPING_BOUNDS[1]])

    def fun(x: np.ndarray) -> float:
        counter[0] += 1
        xc = np.clip(x, lo, hi)
        ds = math.exp(xc[1]) if damping else 1.0
        pen = float(np.sum((x - xc) ** 2))
        return harmonic_misfit(conveyor, harmonics, math.exp(xc[0]), ds) * (1 + pen)

    x0 = np.zeros(2 if damping else 1)
    if damping:
        res = minimize(fun, x0, method="Nelder-Mead",
                       options={"xatol": 1e-3, "fatol": 1e-7, "maxiter": 400})
        x = np.clip(res.x, lo, hi)
        return math.exp(x[0]), math.exp(x[1])
    ks = bounded_log_search(lambda v: fun(np.array([math.log(v), 0.0])), STIFFNESS_BOUNDS, 1e-3)
    return ks, 1.0


def fit_dynamics(conveyor: Conveyor, recordings: Sequence[Recording], *,
                 span_s: float = PEM_SPAN_S, damping: bool = True) -> DynamicFit:
    """Fit the stiffness and damping scales to the polygon harmonics (module docstring).

    ``conveyor`` should already carry the fitted pretension, frictions and offsets
    (:func:`fitted_conveyor` of :func:`fit_static`'s result).  Both scales are searched
    together (Nelder-Mead over their logs, within :data:`STIFFNESS_BOUNDS` and
    :data:`DAMPING_BOUNDS`) to minimise :func:`harmonic_misfit` over the harmonics of every
    recording (:func:`polygon_harmonics`).  A scale at a search bound, or the stiffness more
    than :data:`MAX_REL_SIGMA` uncertain, is not identified and kept at 1; the damping is kept
    too when the stiffness is not identified, and both when no harmonic stands out.  A damping
    scale is kept only if the observer with it predicts the sensors no worse than with the
    described damping (mean square innovation over the first ``span_s``,
    :func:`prediction_error`, the criterion's value reported before and after): the harmonics'
    damping takes up any dissipation at the sprockets, which the innovations judge
    independently.  The innovations are not used for the stiffness, which they do not fix.
    """
    evals = [0]
    harmonics = [h for rec in recordings for h in polygon_harmonics(conveyor, rec)]
    notes: list[str] = []
    n_res = sum(2 * (len(h.points) - N_EXCITATIONS) for h in harmonics)
    if not harmonics or n_res <= 0:
        notes.append("stiffness_scale not identified: no polygon harmonic stands out of the "
                     f"noise (power ratio >= {HARMONIC_SNR:g}) on a side with more than "
                     f"{N_EXCITATIONS} sensors; "
                     "kept at 1 (the description's value)")
        notes.append("damping_scale not identified: kept at 1")
        ks = ds = 1.0
    else:
        ks, ds = _fit_scales(conveyor, harmonics, damping, evals)
        for name, val, (lo, hi) in (("stiffness_scale", ks, STIFFNESS_BOUNDS),
                                    ("damping_scale", ds, DAMPING_BOUNDS)):
            if val < lo * BOUND_MARGIN or val > hi / BOUND_MARGIN:
                notes.append(f"{name} not identified: the harmonic misfit falls all the way "
                             f"to the search bound ({val:.3g}, bounds {lo:g}..{hi:g}); kept "
                             "at 1 (the description's value)")
        if not notes:
            k_sd = curvature_sigma(lambda v: harmonic_misfit(conveyor, harmonics, v, ds), ks,
                                    n_res)
            if not k_sd <= MAX_REL_SIGMA * ks:
                notes.append(f"stiffness_scale not identified: {ks:.3g} +- {k_sd:.2g}, more "
                             f"than {MAX_REL_SIGMA:.0%} uncertain; kept at 1")
        if any(n.startswith("stiffness") for n in notes):
            ks = 1.0
            if damping and not any(n.startswith("damping") for n in notes):
                notes.append("damping_scale not identified: it is fitted with the stiffness "
                             "from the same harmonics; kept at 1")
        if any(n.startswith("damping") for n in notes):
            ds = 1.0
    k_sd = d_sd = math.inf
    if harmonics and n_res > 0:
        k_sd = curvature_sigma(lambda v: harmonic_misfit(conveyor, harmonics, v, ds), ks,
                                n_res)
        d_sd = curvature_sigma(lambda v: harmonic_misfit(conveyor, harmonics, ks, v), ds,
                                n_res, rel=0.05) if damping else 0.0
    per: list[dict[str, float]] = []
    if len(recordings) > 1 and harmonics:
        for rec in recordings:
            hs = polygon_harmonics(conveyor, rec)
            if hs:
                k1, d1 = _fit_scales(conveyor, hs, damping, evals)
                per.append({"stiffness_scale": k1, "damping_scale": d1})
        if len(per) > 1:
            r = len(per)
            k_sd = max(k_sd, float(np.std([p["stiffness_scale"] for p in per], ddof=1))
                       / math.sqrt(r))
            if damping:
                d_sd = max(d_sd, float(np.std([p["damping_scale"] for p in per], ddof=1))
                           / math.sqrt(r))
    best, n = prediction_error(conveyor, recordings, ks, ds, span_s)
    if ds != 1.0:
        undamped, _ = prediction_error(conveyor, recordings, ks, 1.0, span_s)
        if best > undamped:
            notes.append(f"damping_scale not confirmed: the harmonics fit best with x{ds:.3g}, "
                         f"but the observer with it predicts the sensors worse (mean square "
                         f"innovation {best:.4g} N^2 against {undamped:.4g} with the described "
                         "damping); kept at 1")
            ds, best = 1.0, undamped
    start, _ = prediction_error(conveyor, recordings, 1.0, 1.0, span_s)
    used = sorted({(h.order, round(h.frequency_hz, 2)) for h in harmonics})
    misfit = harmonic_misfit(conveyor, harmonics, ks, ds) if harmonics else math.nan
    return DynamicFit(ks, ds, k_sd, d_sd, best, start, n, evals[0], per, notes,
                      [{"order": o, "frequency_hz": f} for o, f in used], misfit)


# --------------------------------------------------------------------- the description
def fitted_conveyor(conveyor: Conveyor, static: StaticFit | None = None,
                    dynamic: DynamicFit | None = None, *,
                    source: str = "<fitted>") -> Conveyor:
    """``conveyor`` with the fitted values written into its description.

    Pretension and frictions into ``tension`` and ``friction``; the offsets into
    ``sensors.offset_n``; the stiffness scale into ``chain.axial_stiffness_n`` (and into every
    ``[[element]]`` stiffness and damping override); the damping scale into ``damping``
    (``ratio`` x damping scale x sqrt(stiffness scale), since the ratio is taken on the first
    mode, whose frequency moves with sqrt(k); or ``coefficient_n_s_per_m`` x both scales).
    """
    data = conveyor.spec.model_dump()
    if static is not None:
        data["tension"]["pretension_n"] = static.values["pretension_n"]
        data["friction"] = _scaled_frictions(data["friction"], static.values["chain_trough"],
                                             static.values["coal_trough"])
        offsets = dict(data["sensors"].get("offset_n") or {})
        if static.offsets_fitted:
            offsets.update(static.offsets_n)
        data["sensors"]["offset_n"] = offsets
    if dynamic is not None:
        ks, ds = dynamic.stiffness_scale, dynamic.damping_scale
        data["chain"]["axial_stiffness_n"] = conveyor.spec.chain.ea_n * ks
        if data["damping"].get("ratio") is not None:
            data["damping"]["ratio"] = min(data["damping"]["ratio"] * ds * math.sqrt(ks), 0.99)
        else:
            data["damping"]["coefficient_n_s_per_m"] *= ds * ks
        for ov in data.get("element", []):
            if ov.get("stiffness_n_per_m") is not None:
                ov["stiffness_n_per_m"] *= ks
            if ov.get("damping_n_s_per_m") is not None:
                ov["damping_n_s_per_m"] *= ks * ds
    return Conveyor.from_dict(data, source=source)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(f"fitted description: value {v!r} is not finite")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"fitted description: cannot write a {type(v).__name__} to TOML")


def _toml_table(prefix: str, table: dict[str, Any], out: list[str]) -> None:
    scalars = {k: v for k, v in table.items()
               if v is not None and not isinstance(v, dict)
               and not (isinstance(v, list) and v and isinstance(v[0], dict))}
    if prefix:
        out.append(f"\n[{prefix}]")
    for k, v in scalars.items():
        out.append(f"{json.dumps(k) if not k.replace('_', '').isalnum() else k} = "
                   f"{_toml_value(v)}")
    for k, v in table.items():
        if isinstance(v, dict):
            _toml_table(f"{prefix}.{k}" if prefix else k, v, out)
    for k, v in table.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                out.append(f"\n[[{prefix + '.' if prefix else ''}{k}]]")
                for kk, vv in item.items():
                    if vv is not None:
                        out.append(f"{kk} = {_toml_value(vv)}")


def description_toml(conveyor: Conveyor, header: Sequence[str] = ()) -> str:
    """The description of ``conveyor`` as TOML text (unset optional fields left out), with
    ``header`` lines as comments at the top; it reads back to the same description."""
    data = conveyor.spec.model_dump()
    out = [f"# {line}" for line in header]
    _toml_table("", data, out)
    text = "\n".join(out) + "\n"
    import tomllib

    again = Conveyor.from_dict(tomllib.loads(text))
    if again.spec != conveyor.spec:
        raise ConfigError("fitted description: the TOML written does not read back to the same "
                          "description (a bug in chainwatch)")
    return text


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_description` found: the static and dynamic fits and the description."""

    static: StaticFit
    dynamic: DynamicFit | None
    conveyor: Conveyor

    def as_json(self) -> dict[str, Any]:
        """JSON-ready summary (values, uncertainties, notes)."""
        s, d = self.static, self.dynamic
        out: dict[str, Any] = {
            "parameters": {k: {"value": s.values[k], "sigma": s.sigma[k], "fitted": s.fitted[k]}
                           for k in s.values},
            "offsets_n": {k: {"value": v, "sigma": s.offsets_sigma_n[k]}
                          for k, v in s.offsets_n.items()},
            "offsets_fitted": s.offsets_fitted,
            "chi2_per_dof": s.chi2_per_dof,
            "residuals": s.residuals,
            "notes": list(s.notes),
            "per_recording": {"static": s.per_recording},
        }
        if d is not None:
            for nm, val, sd in (("stiffness_scale", d.stiffness_scale, d.stiffness_sigma),
                                ("damping_scale", d.damping_scale, d.damping_sigma)):
                ok = not any(n.startswith(nm) for n in d.notes)
                out["parameters"][nm] = {"value": val, "sigma": sd if ok else None,
                                         "fitted": ok}
            out["prediction_error"] = {"mse_n2": d.mse_n2, "mse_start_n2": d.mse_start_n2,
                                       "samples": d.samples}
            out["harmonics"] = {"used": d.harmonics, "misfit": d.harmonic_misfit,
                                "evaluations": d.evaluations}
            out["per_recording"]["dynamic"] = d.per_recording
            out["notes"] += list(d.notes)
        return out


def fit_description(conveyor: Conveyor, recordings: Sequence[Recording],
                    names: Sequence[str] | None = None, *, dynamics: bool = True,
                    span_s: float = PEM_SPAN_S) -> FitResult:
    """Fit the static parameters, then (``dynamics``) the stiffness and damping scales."""
    static = fit_static(conveyor, recordings, names)
    conv = fitted_conveyor(conveyor, static)
    dyn = fit_dynamics(conv, recordings, span_s=span_s) if dynamics else None
    return FitResult(static, dyn, fitted_conveyor(conveyor, static, dyn))
