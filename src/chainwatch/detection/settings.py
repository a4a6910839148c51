"""The detector's settings: one validated model, every window and time in seconds.

:class:`DetectorSettings` is what a user sets (``--setting NAME=VALUE``, a campaign's
``detector_settings`` table) and what a calibration stores.  Windows are given in seconds so the
same settings mean the same at 500 Hz and at 2 kHz; :meth:`DetectorSettings.in_samples`
converts them once, for one sample interval, into :class:`SampleWindows`.  What each setting
does, with the measurements behind its default, is in ``docs/fault-detection.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from chainwatch.errors import ConfigError

__all__ = ["FAULT_TEST_WINDOWS", "LEGACY_SAMPLE_SETTINGS", "RETIRED_SETTINGS", "DetectorSettings",
           "SampleWindows", "samples"]

#: Settings older calibrations stored in samples: old name -> the setting in seconds.
LEGACY_SAMPLE_SETTINGS = {
    "flat_samples": "flat_s", "dropout_samples": "dropout_s", "defer_step": "defer_step_s",
    "innov_nuisance_window": "innov_nuisance_window_s", "break_window": "break_window_s",
    "stuck_window": "stuck_window_s", "jam_stride": "jam_stride_s",
}
#: The matched-filter fault tests (opt-in) and the window (in :class:`SampleWindows`) of each.
FAULT_TEST_WINDOWS = {"breakage": "break_window", "stuck": "stuck_window"}
#: Settings older calibrations stored that no longer exist (never read).
RETIRED_SETTINGS = ("single_channel_fraction",)


def samples(seconds: float, dt: float) -> int:
    """Whole samples of interval ``dt`` (s) nearest to ``seconds`` (s)."""
    return round(seconds / dt)


@dataclass(frozen=True)
class SampleWindows:
    """The settings' windows in samples of one interval (:meth:`DetectorSettings.in_samples`).

    Attributes
    ----------
    flat, dropout : identical / missing readings in a row that make a sensor stuck / dropped out.
    defer_step : samples a held-back alarm waits per step.
    innov_nuisance_window : samples of the means the nuisance directions are fitted on.
    break_window, stuck_window : the breakage / stuck-scraper tests' windows (0 = off).
    jam_stride : samples between evaluations of the jam tests (0 = off).
    """

    flat: int
    dropout: int
    defer_step: int
    innov_nuisance_window: int
    break_window: int
    stuck_window: int
    jam_stride: int


def _rule(name: str) -> str:
    """What field ``name`` must be, from its type and bounds."""
    f = DetectorSettings.model_fields[name]
    kind = DetectorSettings.settable()[name]
    if kind == "bool":
        return "true or false"
    b = {k: getattr(m, k) for m in f.metadata for k in ("ge", "gt", "le", "lt")
         if getattr(m, k, None) is not None}
    what = "an integer" if kind == "int" else "a finite number"
    lo = f">= {b['ge']:g}" if "ge" in b else f"> {b['gt']:g}" if "gt" in b else ""
    hi = f"<= {b['le']:g}" if "le" in b else f"< {b['lt']:g}" if "lt" in b else ""
    rule = " and ".join(x for x in (lo, hi) if x)
    unit = " of seconds" if name.endswith("_s") else ""
    none = " or None" if f.default is None else ""
    return f"{what}{unit}{' ' + rule if rule else ''}{none}"


def _message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        name = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden" or name not in DetectorSettings.model_fields:
            parts.append(f"settings.{name}: not a setting of the detector")
        else:
            parts.append(f"settings.{name}: must be {_rule(name)} (got {err.get('input')!r})")
    return "; ".join(parts)


_POS = {"gt": 0.0, "allow_inf_nan": False}  # a number > 0
_SHARE = {"gt": 0.0, "le": 1.0}  # a share in (0, 1]


def _f(default: Any, doc: str, **rule: Any) -> Any:
    """A field with its one-line description; without a rule, a finite number >= 0."""
    return Field(default, description=doc, **(rule or {"ge": 0.0, "allow_inf_nan": False}))


class DetectorSettings(BaseModel):
    """Tunable settings of the detector (seconds for every time and window; SI otherwise).

    Invalid values raise :class:`~chainwatch.errors.ConfigError` naming the setting.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    arm_delay_s: float = _f(0.7, "shortest arming delay after the start-up ramp (s)")
    arm_time_s: float | None = _f(None, "arming instant from the recording's start (s); None: "
                                        "measured by the calibration")
    arm_block_s: float = _f(0.25, "block length of the arming measurement (s)", **_POS)
    arm_time_constants: float = _f(0.0, "if > 0, never arm before the ramp's end + this many "
                                        "slowest-mode decay times", ge=0.0, le=100.0)
    energy_drift: float = _f(2.0, "energy CUSUM reference value k (standard deviations)")
    channel_drift: float = _f(1.0, "channel CUSUM reference value k (standard deviations)")
    classify_s: float = _f(0.010, "data after the estimated onset used to classify (s)")
    search_s: float = _f(0.020, "how far before the detection the onset is searched (s)")
    cusum_search_s: float = _f(0.040, "a CUSUM alarm's onset search reaches this far back (s)")
    flat_s: float = _f(0.020, "identical readings this long make a sensor stuck (s)", **_POS)
    dropout_s: float = _f(0.003, "missing readings this long: a sensor dropped out (s)", **_POS)
    min_energy: float = _f(9.0, "signature energy below which a hypothesis is undetectable")
    range_lambda: float = _f(6.0, "GLR drop (lambda units) bounding the point range, at least")
    range_rel: float = _f(0.003, "GLR drop (share of the best lambda) bounding the point range")
    range_widen: int = _f(1, "contact points the point range is widened by each way", ge=0)
    adapt_s: float = _f(2.0, "time constant of the test streams' slow level (s; 0 = frozen)")
    adapt_scale: bool = _f(True, "scale each stream's nominal sd with its slow level", strict=True)
    both_sides_z: float = _f(6.0, "excess energy (sd) the other chain must show: chain fault")
    drive_z: float = _f(6.0, "drive shift (sd) that witnesses a chain fault, at least")
    drive_margin: float = _f(1.2, "drive shift witnessing a chain fault, x the largest nominal")
    chain_lambda_ratio: float = _f(1.5, "factor a chain GLR must beat every sensor GLR by")
    chain_lambda_margin: float = _f(50.0, "margin a chain GLR must beat every sensor GLR by")
    max_defer_s: float = _f(0.060, "longest an alarm is held back for a witness (s)")
    defer_step_s: float = _f(0.002, "step of a held-back alarm's wait (s)", **_POS)
    side_confidence: float = _f(0.9, "likelihood share of the best chain side before an alarm",
                                **_SHARE)
    side_defer_s: float = _f(0.018, "longest a chain alarm waits after onset for its side (s)")
    place_confidence: float = _f(0.9, "likelihood share of the best place before an alarm",
                                 **_SHARE)
    place_defer_s: float = _f(0.0, "longest a chain alarm waits for its place (s; 0 = never)",
                              ge=0.0, le=1.0)
    place_radius: int = _f(3, "contact points around the best place counted as it", ge=0)
    drive_glr_weight: float = _f(0.5, "weight of the drive residual channels in the bank's GLR")
    drive_ar_order: int = _f(0, "order of the drive residuals' whitening filters (0 = none)",
                             ge=0, le=200)
    innov_ar_order: int = _f(0, "order of the innovations' whitening filters (0 = none)",
                             ge=0, le=200)
    innov_nuisance_rank: int = _f(0, "slow directions a side takes out of every test (0 = none)",
                                  ge=0, le=50)
    innov_nuisance_window_s: float = _f(0.1, "length of the means the nuisance directions are "
                                             "fitted on (s)", gt=0.0, le=100.0)
    low_tension_fraction: float = _f(0.05, "share of the pretension below which the chain is "
                                           "noted as maybe slack", ge=0.0, lt=1.0)
    break_window_s: float = _f(0.0, "window of the breakage matched-filter test (s; 0 = off)",
                               ge=0.0, le=1.0)
    stuck_window_s: float = _f(0.0, "window of the stuck-scraper matched filter (s; 0 = off)",
                               ge=0.0, le=1.0)
    jam_stride_s: float = _f(0.004, "interval between jam-test evaluations (s; 0 = no jam test)")
    jam_span_s: float = _f(0.0, "span the jam test integrates over (s; 0 = the bank's window)",
                           ge=0.0, le=10.0)
    jam_nuisance_rank: int = _f(0, "slow directions a side takes out of the jam test alone",
                                ge=0, le=50)
    jam_auto_span: bool = _f(True, "let the calibration try a 0.25 s jam test where the bank "
                                   "window's is off", strict=True)
    jam_long_span_s: float = _f(0.0, "span of the long jam test (s; 0 = none)", ge=0.0, le=10.0)
    jam_classify_s: float = _f(0.25, "data after the onset a jam-test alarm is classified on (s)")
    jam_baseline_s: float = _f(0.5, "baseline removed before a jam alarm is classified (s)",
                               **_POS)
    jam_other_alpha: float = _f(1e-3, "nominal pass probability of the other chain's jam "
                                      "evidence", gt=0.0, lt=1.0)
    jam_defer_s: float = _f(0.5, "more data a jam-test alarm may be decided again on (s; 0 = "
                                 "never)", ge=0.0, le=10.0)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise ConfigError(_message(exc)) from None

    def replace(self, **changes: Any) -> DetectorSettings:
        """A copy with ``changes``, validated."""
        return DetectorSettings(**{**self.as_json(), **changes})

    def as_json(self) -> dict[str, Any]:
        """The settings as a JSON-safe dict (every field)."""
        return self.model_dump()

    def in_samples(self, dt: float) -> SampleWindows:
        """The windows in samples of interval ``dt`` (s).

        Raises
        ------
        ConfigError
            If ``innov_nuisance_window_s`` spans fewer than 2 samples.
        """
        w = SampleWindows(
            flat=max(1, samples(self.flat_s, dt)), dropout=max(1, samples(self.dropout_s, dt)),
            defer_step=max(1, samples(self.defer_step_s, dt)),
            innov_nuisance_window=samples(self.innov_nuisance_window_s, dt),
            break_window=samples(self.break_window_s, dt),
            stuck_window=samples(self.stuck_window_s, dt),
            jam_stride=samples(self.jam_stride_s, dt))
        if w.innov_nuisance_window < 2:
            raise ConfigError(f"settings.innov_nuisance_window_s: {self.innov_nuisance_window_s:g}"
                              f" s is fewer than 2 samples of {dt:g} s")
        return w

    @classmethod
    def settable(cls, arming: bool = True) -> dict[str, str]:
        """The settings a user may give, name -> type name (``float``, ``int``, ``bool``);
        without ``arming`` not the arming instant ``arm_time_s`` (a campaign measures it)."""
        out = {}
        for name, f in cls.model_fields.items():
            if arming or name != "arm_time_s":
                ann = f.annotation
                out[name] = ann.__name__ if isinstance(ann, type) else "float"
        return out

    @classmethod
    def from_stored(cls, stored: dict[str, Any], dt: float) -> DetectorSettings:
        """Settings as a calibration stored them; those an older calibration stored in samples
        (:data:`LEGACY_SAMPLE_SETTINGS`) are converted with its sample interval ``dt`` (s),
        retired ones dropped."""
        d = {k: v for k, v in stored.items() if k not in RETIRED_SETTINGS}
        for old, new in LEGACY_SAMPLE_SETTINGS.items():
            if old in d:
                v = d.pop(old)
                if not (isinstance(v, int | float) and not isinstance(v, bool)
                        and math.isfinite(v)):
                    raise ConfigError(f"settings.{old}: {v!r} must be a number of samples")
                d.setdefault(new, float(v) * dt)
        return cls(**d)
