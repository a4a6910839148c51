"""Validate a conveyor description against the plant's measured nominal running.

``chainwatch validate`` compares, on one recording of nominal running (no truth columns),

* the **steady tension profile** at the sensors (medians over steady running, the
  description's sensor offsets subtracted) with the model's steady running tension
  (:func:`chainwatch.checks.steady_running_tension`), and the **standstill** readings at the
  start with the pretension;
* the **drive torques** (medians) with the model's steady torques
  (:func:`chainwatch.checks.steady_running_torques`), i.e. its resistance;
* the **sensor spectra** (Welch, steady running) with the model's damped modes
  (:mod:`chainwatch.modes`) and with the sprockets' polygon action: in steady running the
  chain is forced at the tooth-passing frequency z omega / 2 pi and its harmonics, so each
  spectral peak is labelled ``polygon k`` (within 3 % of the k-th harmonic), ``mode j`` (within
  5 % of an elastic mode's frequency), or ``unexplained``;
* the **polygon harmonics** (:func:`chainwatch.fit.polygon_harmonics`): the stiffness scale
  whose model spreads them from the sprockets to the sensors best, with the damping as
  described;
* the observer's **innovations** over steady running: their whiteness (autocorrelation at lags
  1..20 against the 95 % band of white noise), their variance against the design's predicted
  innovation covariance S = H P H^T + R, and their means (per-sensor offsets).

Each parameter group gets a verdict (``consistent`` / ``inconsistent``) with the numbers behind
it.  The bands are stated as constants below; they are judgement calls for a datasheet that is
off by some per cent, not statistical tests at a fixed level.

All values SI; contact points 1-based in results.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.checks import steady_running_tension, steady_running_torques
from chainwatch.conveyor import Conveyor
from chainwatch.errors import ConfigError
from chainwatch.estimation import estimate
from chainwatch.fit import (
    MAX_REL_SIGMA,
    N_EXCITATIONS,
    STIFFNESS_BOUNDS,
    block_median,
    bounded_log_search,
    curvature_sigma,
    harmonic_misfit,
    polygon_harmonics,
    segments,
)
from chainwatch.model import ChainModel
from chainwatch.modes import damped_modes
from chainwatch.observer import design_observer
from chainwatch.plots import _pyplot, save_figure
from chainwatch.points import to_index
from chainwatch.recording import Recording
from chainwatch.tdea import default_noise, drive_inputs, outlier_gate_n

__all__ = ["plot_validation", "validate_recording", "validation_figure"]

#: Profile verdict: rms of (measured - model) steady tension within this fraction of the mean
#: tension.
PROFILE_TOLERANCE = 0.03
#: Pretension verdict: mean standstill reading within this fraction of the pretension.
PRETENSION_TOLERANCE = 0.03
#: Resistance verdict: summed measured torque within this fraction of the model's.
TORQUE_TOLERANCE = 0.10
#: Noise verdict: innovation variance over the predicted one within this band.
VARIANCE_BAND = (0.5, 2.0)
#: Stiffness verdict: the stiffness that fits the polygon harmonics best within this fraction
#: of the described one (or two of its standard uncertainties).
STIFFNESS_TOLERANCE = 0.05
#: Whiteness verdict: at most this share of the lags 1..WHITE_LAGS outside the 95 % band.
WHITE_SHARE = 0.2
WHITE_LAGS = 20
#: Sensor verdict: |innovation mean| below this many sensor noise standard deviations.
OFFSET_SIGMAS = 1.0
#: Peak labels: within these relative distances of a tooth-passing harmonic or a mode.
POLYGON_TOL = 0.03
MODE_TOL = 0.05
#: Highest frequency (Hz) of the spectral comparison.
SPECTRUM_MAX_HZ = 200.0


def _peaks(freq: np.ndarray, psd: np.ndarray, tooth_hz: float, modes_hz: np.ndarray,
           fmax: float) -> list[dict[str, Any]]:
    from scipy.signal import find_peaks

    keep = (freq > 0) & (freq <= fmax)
    f, p = freq[keep], psd[keep]
    if f.size < 3:
        return []
    idx, prop = find_peaks(np.log(np.maximum(p, 1e-300)), prominence=1.0)
    out = []
    for i in idx[np.argsort(-prop["prominences"])][:12]:
        fi = float(f[i])
        k = max(1, round(fi / tooth_hz))
        label = "unexplained"
        if abs(fi - k * tooth_hz) <= POLYGON_TOL * k * tooth_hz:
            label = f"polygon {k} (tooth passing x {k}, {k * tooth_hz:.2f} Hz)"
        if modes_hz.size:
            j = int(np.argmin(np.abs(modes_hz - fi)))
            if abs(modes_hz[j] - fi) <= MODE_TOL * modes_hz[j]:
                mode = f"mode at {modes_hz[j]:.2f} Hz"
                label = mode if label == "unexplained" else f"{label}; near {mode}"
        out.append({"frequency_hz": fi, "psd_n2_per_hz": float(p[i]), "label": label})
    return sorted(out, key=lambda d: d["frequency_hz"])


def _harmonic_stiffness(conveyor: Conveyor, rec: Recording) -> dict[str, Any]:
    """The stiffness scale that fits the polygon harmonics best (damping as described)."""
    hs = polygon_harmonics(conveyor, rec)
    used = [{"order": h.order, "frequency_hz": h.frequency_hz, "snr": h.snr} for h in hs]
    n_res = sum(2 * (len(h.points) - N_EXCITATIONS) for h in hs)
    if not hs or n_res <= 0:
        return {"used": used, "best_stiffness_scale": None, "best_stiffness_sigma": None,
                "why": "no polygon harmonic stands out of the noise on a side with more "
                       f"than {N_EXCITATIONS} sensors"}
    ks = bounded_log_search(lambda v: harmonic_misfit(conveyor, hs, v, 1.0), STIFFNESS_BOUNDS, 1e-3)
    sd = curvature_sigma(lambda v: harmonic_misfit(conveyor, hs, v, 1.0), ks, n_res)
    at_bound = ks < STIFFNESS_BOUNDS[0] * 1.02 or ks > STIFFNESS_BOUNDS[1] / 1.02
    out = {"used": used, "misfit_at_1": harmonic_misfit(conveyor, hs, 1.0, 1.0),
           "misfit_at_best": harmonic_misfit(conveyor, hs, ks, 1.0)}
    if at_bound or not sd <= MAX_REL_SIGMA * ks:
        out.update(best_stiffness_scale=None, best_stiffness_sigma=None,
                   why=f"the harmonics do not fix it (best {ks:.3g}, +- {sd:.2g})")
        return out
    out.update(best_stiffness_scale=ks, best_stiffness_sigma=sd)
    return out


def _acf(x: np.ndarray, lags: int) -> np.ndarray:
    x = x[np.isfinite(x)]
    x = x - x.mean()
    d = float(np.dot(x, x))
    if x.size <= lags or d <= 0:
        return np.full(lags, np.nan)
    return np.array([float(np.dot(x[:-k], x[k:])) / d for k in range(1, lags + 1)])


def validate_recording(conveyor: Conveyor, rec: Recording,
                       name: str = "recording") -> dict[str, Any]:
    """Compare ``conveyor``'s model with the nominal running in ``rec`` (module docstring).

    Returns
    -------
    dict
        JSON-ready: ``profile`` (per sensor measured, model, difference (N)), ``standstill``,
        ``torques``, ``spectrum`` (frequencies, mean PSD, peaks with labels, model modes),
        ``innovations`` (per sensor mean, variance ratio, whiteness), ``verdicts`` (per group
        ``consistent``/``inconsistent``/``not judged`` with the numbers and a reason) and
        ``arrays`` for the plot.

    Raises
    ------
    ConfigError
        If the recording has too little steady running (:func:`chainwatch.fit.segments`).
    """
    from scipy.signal import welch

    seg = segments(conveyor, rec)
    if seg.steady.sum() < 0.5 * rec.rate_hz:
        raise ConfigError(f"{name}: less than 0.5 s of steady running (after the ramp and "
                          "settling, at the described speed): record a longer nominal run")
    model_t = steady_running_tension(conveyor)
    model_m = steady_running_torques(conveyor)
    p0 = conveyor.spec.tension.pretension_n
    noise_n = max(conveyor.spec.sensors.noise_n, 1.0)
    out: dict[str, Any] = {"recording": name, "conveyor": conveyor.name,
                           "steady_from_s": seg.steady_start_s,
                           "steady_samples": int(seg.steady.sum()),
                           "standstill_samples": int(seg.standstill.sum())}
    profile, still = [], []
    arrays: dict[str, Any] = {"model_tension_n": model_t.tolist(), "sensors": {}}
    for side in rec.sides:
        pts, y = rec.measured(side)
        if not pts:
            continue
        y = y - conveyor.sensor_offsets_n(side, pts)
        med, se = block_median(y[seg.steady])
        for j, p in enumerate(pts):
            profile.append({"column": f"tension_{side}_{p}", "point": p,
                            "measured_n": float(med[j]), "se_n": float(se[j]),
                            "model_n": float(model_t[to_index(p, conveyor.n)]),
                            "difference_n": float(med[j] - model_t[to_index(p, conveyor.n)])})
        if seg.standstill.sum() >= 5:
            smed, _ = block_median(y[seg.standstill])
            still += [{"column": f"tension_{side}_{p}", "measured_n": float(smed[j]),
                       "difference_n": float(smed[j] - p0)} for j, p in enumerate(pts)]
        arrays["sensors"][side] = {"points": list(pts), "steady_median_n": med.tolist()}
    out["profile"] = profile
    out["standstill"] = still
    diffs = np.array([d["difference_n"] for d in profile])
    mean_t = float(np.mean(np.abs(model_t)))
    rms = float(np.sqrt(np.nanmean(diffs**2)))
    tq = {k: block_median(rec.drive[k][seg.steady][:, None])[0][0]
          for k in ("torque_head", "torque_tail")}
    out["torques"] = {
        "measured_head_n_m": float(tq["torque_head"]),
        "measured_tail_n_m": float(tq["torque_tail"]),
        "model_head_n_m": float(model_m[0]), "model_tail_n_m": float(model_m[1]),
        "ratio_sum": float((tq["torque_head"] + tq["torque_tail"]) / model_m.sum()),
        "measured_head_share": float(
            tq["torque_head"] / (tq["torque_head"] + tq["torque_tail"])),
        "model_head_share": float(model_m[0] / model_m.sum()),
    }
    # spectra
    omega = conveyor.spec.drives.head.speed_rad_s
    tooth_hz = conveyor.spec.sprocket.teeth * omega / (2 * math.pi)
    cols = [rec.measured(s)[1] for s in rec.sides if rec.measured(s)[0]]
    ys = np.column_stack(cols)[seg.steady]
    ys = np.where(np.isfinite(ys), ys, np.nanmedian(ys, axis=0))
    nper = int(min(ys.shape[0], 2 ** math.floor(math.log2(max(8, 2 * rec.rate_hz)))))
    freq, psd = welch(ys, fs=rec.rate_hz, nperseg=nper, axis=0, detrend="linear")
    psd_mean = psd.mean(axis=1)
    model = ChainModel.from_conveyor(conveyor)
    dm = damped_modes(model)
    pos = dm.eigenvalues.imag > 0
    modes_hz = np.sort(dm.frequencies_hz[pos])
    fmax = min(SPECTRUM_MAX_HZ, rec.rate_hz / 2)
    peaks = _peaks(freq, psd_mean, tooth_hz, modes_hz, fmax)
    out["spectrum"] = {"tooth_passing_hz": tooth_hz,
                       "model_modes_hz": modes_hz[modes_hz <= fmax].tolist(),
                       "peaks": peaks}
    arrays["spectrum"] = {"frequency_hz": freq[freq <= fmax].tolist(),
                          "psd_n2_per_hz": psd_mean[freq <= fmax].tolist()}
    # innovations
    u = drive_inputs(rec, conveyor.spec.num_chains)
    noise = default_noise(conveyor)
    inn_rows = []
    ratios, white_bad, acfs = [], [], {}
    for side in rec.sides:
        pts, y = rec.measured(side)
        if not pts:
            continue
        obs, info = design_observer(model, 1.0 / rec.rate_hz, pts, noise=noise, check=False)
        y = y - conveyor.sensor_offsets_n(side, pts)
        res = estimate(obs, y, u, z0=model.rest_state(p0), gate_n=outlier_gate_n(conveyor))
        inn = res.innovations[seg.steady]
        s_diag = np.diag(info.innovation_covariance)
        band = 1.96 / math.sqrt(max(inn.shape[0], 1))
        for j, p in enumerate(pts):
            col = f"tension_{side}_{p}"
            v = inn[:, j]
            m, se = block_median(v[:, None])
            var = float(np.nanvar(v))
            acf = _acf(v, WHITE_LAGS)
            outside = float(np.mean(np.abs(acf) > band)) if np.isfinite(acf).all() else 1.0
            ratios.append(var / s_diag[j])
            white_bad.append(outside)
            acfs[col] = acf.tolist()
            inn_rows.append({"column": col, "mean_n": float(np.nanmean(v)),
                             "median_n": float(m[0]),
                             "median_se_n": float(se[0]), "variance_n2": var,
                             "predicted_variance_n2": float(s_diag[j]),
                             "variance_ratio": var / float(s_diag[j]),
                             "lag1_autocorrelation": float(acf[0]),
                             "share_of_lags_outside_white_band": outside})
    out["innovations"] = {"per_sensor": inn_rows, "white_band": band, "lags": WHITE_LAGS}
    arrays["autocorrelation"] = acfs
    # verdicts
    v: dict[str, Any] = {}
    still_d = np.array([d["difference_n"] for d in still])
    p_ok = still_d.size == 0 or abs(float(np.mean(still_d))) <= PRETENSION_TOLERANCE * p0
    prof_ok = rms <= PROFILE_TOLERANCE * mean_t
    tq_ok = abs(out["torques"]["ratio_sum"] - 1) <= TORQUE_TOLERANCE
    v["pretension_friction"] = {
        "verdict": "consistent" if (p_ok and prof_ok and tq_ok) else "inconsistent",
        "profile_rms_difference_n": rms, "profile_rms_over_mean_tension": rms / mean_t,
        "mean_standstill_difference_n": float(np.mean(still_d)) if still_d.size else None,
        "torque_ratio": out["torques"]["ratio_sum"],
        "reason": (f"steady profile rms {rms:.0f} N ({rms / mean_t:.1%} of the mean tension, "
                   f"band {PROFILE_TOLERANCE:.0%}), summed torque {out['torques']['ratio_sum']:.3f}"
                   f" x the model's (band +-{TORQUE_TOLERANCE:.0%})"
                   + (f", standstill {np.mean(still_d):+.0f} N from the pretension"
                      if still_d.size else ", no standstill samples")
                   + ("; run `chainwatch fit`" if not (p_ok and prof_ok and tq_ok) else "")),
    }
    harm = _harmonic_stiffness(conveyor, rec)
    out["polygon_harmonics"] = harm
    n_mode = sum("mode" in pk["label"] and "polygon" not in pk["label"] for pk in peaks)
    n_poly = sum("polygon" in pk["label"] for pk in peaks)
    n_unexpl = sum(pk["label"] == "unexplained" for pk in peaks)
    white_med = float(np.median(white_bad)) if white_bad else math.nan
    ks, ks_sd = harm.get("best_stiffness_scale"), harm.get("best_stiffness_sigma")
    k_ok = ks is None or abs(ks - 1) <= max(STIFFNESS_TOLERANCE, 2 * ks_sd)
    # judged on the harmonics when they fix the stiffness; else on the spectrum and whiteness
    dyn_ok = k_ok if ks is not None else (n_unexpl == 0 and white_med <= WHITE_SHARE)
    k_text = (f"the polygon harmonics ({len(harm['used'])}) fit best with the stiffness x "
              f"{ks:.3f} +- {ks_sd:.3f} (misfit {harm['misfit_at_best']:.3f} against "
              f"{harm['misfit_at_1']:.3f} as described; band +-{STIFFNESS_TOLERANCE:.0%})"
              if ks is not None else f"stiffness not judged: {harm['why']}")
    v["stiffness_mass_damping"] = {
        "verdict": "consistent" if dyn_ok else "inconsistent",
        "peaks_polygon": n_poly, "peaks_mode": n_mode, "peaks_unexplained": n_unexpl,
        "median_share_of_lags_outside_white_band": white_med,
        "best_stiffness_scale": ks, "best_stiffness_sigma": ks_sd,
        "reason": (f"{k_text}; {n_poly} spectral peaks are the sprockets' polygon action, "
                   f"{n_mode} at a model mode, {n_unexpl} unexplained; innovations: median "
                   f"{white_med:.0%} of lags 1..{WHITE_LAGS} outside the white band "
                   f"(band {WHITE_SHARE:.0%}); polygon forcing is not in the linear model, so "
                   "coloured innovations at its harmonics do not by themselves say the "
                   "stiffness is wrong" + ("" if dyn_ok else "; run `chainwatch fit`")),
    }
    means = np.array([r["median_n"] for r in inn_rows])
    worst = int(np.argmax(np.abs(means))) if means.size else -1
    off_ok = bool(np.all(np.abs(means) <= OFFSET_SIGMAS * noise_n))
    v["sensors"] = {
        "verdict": "consistent" if off_ok else "inconsistent",
        "largest_innovation_median_n": float(means[worst]) if worst >= 0 else None,
        "largest_column": inn_rows[worst]["column"] if worst >= 0 else None,
        "reason": (f"largest innovation median {means[worst]:+.0f} N at "
                   f"{inn_rows[worst]['column']} (band +-{OFFSET_SIGMAS:g} x sensors.noise_n = "
                   f"{OFFSET_SIGMAS * noise_n:.0f} N); an offset, or the profile misfit at "
                   "that point" + ("" if off_ok else ": run `chainwatch fit`")),
    }
    rmed = float(np.median(ratios)) if ratios else math.nan
    noise_ok = VARIANCE_BAND[0] <= rmed <= VARIANCE_BAND[1]
    v["noise"] = {
        "verdict": "consistent" if noise_ok else "inconsistent",
        "median_variance_ratio": rmed,
        "reason": (f"innovation variance {rmed:.2f} x the design's predicted S (median over "
                   f"sensors; band {VARIANCE_BAND[0]:g}..{VARIANCE_BAND[1]:g}); "
                   f"sensors.noise_n = {noise_n:g} N"),
    }
    out["verdicts"] = v
    out["arrays"] = arrays
    return out


def plot_validation(rep: dict[str, Any], path: str | Path) -> Path:
    """:func:`validation_figure` saved as a PNG at ``path``."""
    return save_figure(validation_figure(rep), path)


def validation_figure(rep: dict[str, Any]) -> Any:
    """The figure of a :func:`validate_recording` report, four panels: steady profile (model
    line, measured medians), torques, mean sensor spectrum with the tooth-passing harmonics
    and model modes, innovation autocorrelation."""
    plt = _pyplot()
    fig, axs = plt.subplots(2, 2, figsize=(12, 8), constrained_layout=True)
    ar = rep["arrays"]
    mt = np.asarray(ar["model_tension_n"]) / 1e3
    ax = axs[0, 0]
    ax.plot(np.arange(1, mt.size + 1), mt, "-", label="model steady tension")
    for side, d in ar["sensors"].items():
        ax.plot(d["points"], np.asarray(d["steady_median_n"]) / 1e3, "o",
                label=f"{side} measured")
    ax.set(xlabel="contact point", ylabel="tension (kN)", title="steady running profile")
    ax.legend(fontsize=8)
    ax = axs[0, 1]
    t = rep["torques"]
    x = np.arange(2)
    ax.bar(x - 0.2, [t["model_head_n_m"] / 1e3, t["model_tail_n_m"] / 1e3], 0.4, label="model")
    ax.bar(x + 0.2, [t["measured_head_n_m"] / 1e3, t["measured_tail_n_m"] / 1e3], 0.4,
           label="measured")
    ax.set_xticks(x, ["head", "tail"])
    ax.set(ylabel="torque (kN m)", title="steady drive torques")
    ax.legend(fontsize=8)
    ax = axs[1, 0]
    sp = ar["spectrum"]
    ax.semilogy(sp["frequency_hz"], sp["psd_n2_per_hz"], "-", lw=1)
    fmax = max(sp["frequency_hz"]) if sp["frequency_hz"] else 1.0
    th = rep["spectrum"]["tooth_passing_hz"]
    k = 1
    while k * th <= fmax:
        ax.axvline(k * th, color="tab:orange", lw=0.6, alpha=0.6)
        k += 1
    for f in rep["spectrum"]["model_modes_hz"]:
        ax.axvline(f, color="tab:green", lw=0.6, ls="--", alpha=0.6)
    ax.set(xlabel="frequency (Hz)", ylabel="PSD (N^2/Hz)",
           title="sensor spectrum (orange: tooth passing x k, green dashed: model modes)")
    ax = axs[1, 1]
    for col, acf in ar["autocorrelation"].items():
        ax.plot(np.arange(1, len(acf) + 1), acf, "-", lw=0.8, label=col)
    b = rep["innovations"]["white_band"]
    ax.axhline(b, color="k", ls=":")
    ax.axhline(-b, color="k", ls=":")
    ax.set(xlabel="lag (samples)", ylabel="autocorrelation", title="innovations")
    fig.suptitle(f"validate {rep['conveyor']} on {rep['recording']}")
    return fig
