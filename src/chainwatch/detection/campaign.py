"""Evaluation campaign: Monte Carlo of faults and long nominal runs, on Dask.

CONFIG (TOML or JSON) keys, with defaults::

    conveyor = "paper_lab"          # preset or TOML path
    q = [15, 3]                     # sensors per chain side (same points on both chains)
    rate_hz = 1000.0
    seed = 1
    faults = ["breakage", "stuck", "jam", "sensor-bias", "sensor-drift", "sensor-stuck",
              "sensor-noise", "sensor-dropout"]
    runs_per_cell = 4               # runs per (q, model error, fault type); 0: nominal only
    stuck_n = [20e3, 50e3]          # holding forces drawn uniformly between
    jam_factor = [1.1, 1.5, 2.0]    # the paper's factors, one drawn per run
    bias_n = [5e3, 20e3]            # sensor bias magnitude (sign random)
    drift_n_s = [20e3, 100e3]
    noise_burst_n = [3e3, 10e3]
    onset_after_arm_s = [0.2, 1.2]  # fault onset range after the setup's measured arming (s)
    onset_s = [low, high]           # or: absolute onset range (s); refused if before arming
    after_s = 1.0                   # simulated time after the onset (a jam is classified on
                                    # 0.25 s after its fitted onset, jam_classify_s, which the
                                    # jam test may find 0.5 s late)
    coal_kg_per_m = [0.0, 200.0]    # coal load range (whole conveyor)
    coal_swing_period_s = 4.0       # nominal runs: a new coal load drawn every period ...
    coal_swing_ramp_s = 1.0         # ... reached over this ramp (the whole conveyor at once)
    sensor_noise_n = [500.0, 1000.0]
    speed_factor = [0.5, 1.2]       # drive speed changes (default none: constant speed): the
                                    # new speed, x the steady speed, drawn uniformly between
    speed_ramp_s = [1.0, 3.0]       # ... reached over a ramp drawn uniformly between (s)
    speed_change_every_s = 20.0     # nominal runs: a change starts every this many seconds;
                                    # fault runs: one change, starting between the end of the
                                    # start-up ramp and the onset (the fault comes during or
                                    # after it)
    calibration_speed_changes = false  # true: the calibration runs change speed as the
                                    # held-out nominal runs do (else the steady speed)
    model_error = [0.0, 0.1, -0.1]  # observer stiffness error (mass error of opposite sign)
    calibration_runs = 8            # nominal runs per setup used to calibrate
    nominal_runs = 8                # held-out nominal runs per setup counted for false alarms
    nominal_run_s = 30.0            # length of each held-out nominal run (s)
    calibration_run_s = 30.0        # length of each calibration run (s; default nominal_run_s)
    bank_step = 3
    bank_twin_speed = [1.0]         # wave-speed factors of the bank's twins (see build_bank)
    target_mtbfa_s = 86400.0
    located_width = 14              # an alarm is *located* when its point range (an arc of the
                                    # ring) spans at most this many contact points
    slack_n = 1000.0                # ground truth: a nominal run *goes slack* when a true
                                    # tension falls below this (N) in its armed time; the
                                    # linear model does not hold there, so the summary counts
                                    # false alarms in taut and in slack runs apart as well
    [detector_settings]             # DetectorSettings fields over their defaults, e.g.
    drive_ar_order = 4              # whiten the drive residuals in time (default 0: not)

The config is validated before any task is submitted (:class:`CampaignConfig`; a bad field is
one line naming it, its rule and its value): strict types and finite numbers; ranges
``[low, high]`` with ``low <= high``; counts >= 0 (``calibration_runs`` >= 1); ``rate_hz`` in
100-20000 Hz; jam factors > 1 (a jam makes its link stiffer); stuck holding forces in N
(>= 100 N); model errors within +-0.5; fault types from the known ones, no value listed twice;
``q``, ``located_width`` and ``bank_step`` at most the conveyor's n; onsets after the
detector's arming floor; calibration runs long enough to measure the arming; the longest run
within the memory a worker holds for it (:data:`MAX_RUN_BYTES`).  An empty file (or one of
comments only) is an error, not the default campaign.

Arming: every setup's calibration measures its arming instant (the end of the start-up
transient on its nominal runs, never before the conveyor's estimate of it,
:func:`chainwatch.detection.calibration.measure_arming`).
Fault onsets are drawn ``onset_after_arm_s`` after it, or from the absolute ``onset_s``, which
is checked against the arming floor when the config is read and against the measured arming
instant after calibration (a config that puts onsets before arming is refused).  The hypothesis
bank's signatures are measured with the fault at the arming instant (in steady running).

Each (q, model error) is a *setup*: a detector calibrated on its own nominal runs and with its
own hypothesis bank measured on a prototype given the same model error (a digital twin no better
than the observer).  Tasks write ``DIR/results/<task_id>.json`` atomically (temporary file +
rename, :mod:`chainwatch.fileio`), so an interrupted campaign rerun with the same DIR skips
what is done (a result file that does not parse is redone); DIR keeps the config
(``DIR/config.json``) and a rerun with another config is refused.  A task's error is raised in
the main process with the task named (an unexpected one with its traceback in
``DIR/failed_task.txt``).  The summary goes to ``DIR/summary.json`` (strict JSON: NaN and
infinities are null), ``DIR/summary.md`` and plots in ``DIR/plots/``, every file written
atomically.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import pickle
import tomllib
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from chainwatch import fileio
from chainwatch.conveyor import _format_validation_error, _Strict, load_conveyor
from chainwatch.detection.alarms import is_located, range_covers
from chainwatch.detection.bank import jam_detectability, load_bank
from chainwatch.detection.calibration import (
    ARM_WINDOW_S,
    SPLIT_CHECK_ALPHA,
    calibrate,
    load_calibration,
    settling_estimate_s,
)
from chainwatch.detection.detector import Detector
from chainwatch.detection.limits import calibrated_limits, limits_markdown
from chainwatch.detection.service import detect_recording
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.streams import jam_test_bank
from chainwatch.detection.training import build_bank, nominal_recordings
from chainwatch.errors import ChainwatchError, ConfigError
from chainwatch.plots import _pyplot
from chainwatch.points import next_point, point_after_travel, ring_distance
from chainwatch.prototype.drives import DriveOptions
from chainwatch.prototype.integrator import speed_reference_series
from chainwatch.prototype.scenario import CoalProfile, simulate
from chainwatch.prototype.sensors import SensorModel
from chainwatch.sequential import CusumCalibration, _survival, excursion_maxima, gpd_fit

__all__ = ["CampaignConfig", "check_workers", "load_config", "run_campaign", "summarise",
           "validate_config"]

CHAIN = ("breakage", "stuck", "jam")
SENSOR = ("sensor-bias", "sensor-drift", "sensor-stuck", "sensor-noise", "sensor-dropout")
DEFAULTS: dict[str, Any] = {
    "conveyor": "paper_lab", "q": [15, 3], "rate_hz": 1000.0, "seed": 1,
    "faults": list(CHAIN + SENSOR), "runs_per_cell": 4, "stuck_n": [20e3, 50e3],
    "jam_factor": [1.1, 1.5, 2.0], "bias_n": [5e3, 20e3], "drift_n_s": [20e3, 100e3],
    "noise_burst_n": [3e3, 10e3], "onset_s": None, "onset_after_arm_s": None, "after_s": 1.0,
    "coal_kg_per_m": [0.0, 200.0], "coal_swing_period_s": 4.0, "coal_swing_ramp_s": 1.0,
    "sensor_noise_n": [500.0, 1000.0],
    "speed_factor": None, "speed_ramp_s": [1.0, 3.0], "speed_change_every_s": 20.0,
    "calibration_speed_changes": False,
    "model_error": [0.0, 0.1, -0.1], "calibration_runs": 8, "nominal_runs": 8,
    "nominal_run_s": 30.0, "calibration_run_s": None, "bank_step": 3, "target_mtbfa_s": 86400.0,
    "bank_twin_speed": [1.0], "located_width": 14, "slack_n": 1000.0,
    "detector_settings": {},
}
ONSET_AFTER_ARM_DEFAULT = [0.2, 1.2]
DETECTORS = ("chainwatch", "trend", "zero_speed", "overload")

#: Sample rates a campaign may simulate at (Hz): the detector's shortest windows (10 ms,
#: ``classify_s``) need 100 Hz; above 1 kHz the prototype integrates one step a sample.
RATE_HZ_RANGE = (100.0, 20_000.0)
#: Most runs of one kind per cell or setup (``runs_per_cell``, ``calibration_runs``,
#: ``nominal_runs``).
MAX_RUNS = 100_000
#: Most fault and nominal runs (tasks) in one campaign folder.
MAX_TASKS = 1_000_000
#: Most bytes of true tensions (every contact point of every chain, float64) one prototype
#: run may hold in a worker: 2 GiB.
MAX_RUN_BYTES = 2 * 2**30
#: Most samples the prototype simulates in one run (:func:`chainwatch.prototype.simulate`).
MAX_RUN_SAMPLES = 5e7
#: Largest campaign config file read (bytes).
MAX_CONFIG_BYTES = 2**20
#: Time to connect to a Dask scheduler given by address (s).
SCHEDULER_TIMEOUT_S = 5.0
#: Time for the first worker to join such a scheduler (s).
SCHEDULER_WORKER_WAIT_S = 60.0
#: The example config named by the message about an empty file.
EXAMPLE_CONFIG = "campaigns/tiny.toml"


# ---------------------------------------------------------------------- config
def _rule(test: Callable[[Any], bool], rule: str) -> AfterValidator:
    """A pydantic check: ``test(value)`` or a ValueError saying ``rule``."""

    def check(v: Any) -> Any:
        if not test(v):
            raise ValueError(rule)
        return v

    return AfterValidator(check)


Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Count = Annotated[int, Field(ge=0, le=MAX_RUNS)]
PositiveCount = Annotated[int, Field(ge=1, le=MAX_RUNS)]
FaultType = Literal["breakage", "stuck", "jam", "sensor-bias", "sensor-drift", "sensor-stuck",
                    "sensor-noise", "sensor-dropout"]


def _range(low_min: float, *, low_open: bool, top: float | None = None, unit: str = "",
           hint: str = "") -> Any:
    """The type of a ``[low, high]`` field: two finite numbers with ``low_min < low`` (or
    ``<=`` when not ``low_open``), ``low <= high`` and ``high <= top`` (if given)."""
    op = "<" if low_open else "<="
    rule = (f"must be [low, high] with {low_min:g} {op} low <= high"
            + (f" <= {top:g}" if top is not None else "") + unit + hint)

    def ok(v: list[float]) -> bool:
        return (len(v) == 2 and (v[0] > low_min if low_open else v[0] >= low_min)
                and v[0] <= v[1] and (top is None or v[1] <= top))

    return Annotated[list[Finite], _rule(ok, rule)]


ForceRange = _range(0.0, low_open=True, unit=" (N)")
StuckRange = _range(100.0, low_open=False, unit=" (N)",
                    hint="; holding forces in N, e.g. [20e3, 50e3] for 20-50 kN")
DriftRange = _range(0.0, low_open=True, unit=" (N/s)")
SecondsRange = _range(0.0, low_open=False, unit=" (s)")
RampRange = _range(0.0, low_open=True, unit=" (s)")
CoalRange = _range(0.0, low_open=False, top=5000.0, unit=" (kg/m)")
SpeedRange = _range(0.0, low_open=True, top=2.0, unit=" (x the steady speed)")
SensorsPerChain = Annotated[int, Field(ge=1)]
ModelError = Annotated[Finite, _rule(lambda v: -0.5 < v < 0.5,
                                     "must be an observer stiffness error within (-0.5, 0.5), "
                                     "e.g. 0.1 for 10 % stiffer")]
JamFactor = Annotated[Finite, _rule(lambda v: 1.0 < v <= 10.0,
                                    "a jam makes its link stiffer: must be a stiffness factor "
                                    "> 1 and <= 10 (the paper's 1.1, 1.5, 2.0)")]
TwinSpeed = Annotated[Finite, _rule(lambda v: 0.5 <= v <= 2.0,
                                    "must be a wave-speed factor in [0.5, 2]")]


def _bad(field: str, rule: str, got: Any) -> ValueError:
    """A model-level error in the form of a field's: ``field 'a.b': rule (got value)``."""
    return ValueError(f"field '{field}': {rule} (got {got!r})")


def _stored_inf(value: float | None) -> float:
    """A float read back from strict JSON, where an infinite value was written as null."""
    return math.inf if value is None else float(value)


def _setup_id(q: int, me: float) -> str:
    return f"q{q}_me{me:+.2f}"


class CampaignConfig(_Strict):
    """A campaign CONFIG, validated: every field of the module docstring with its type and
    rule; unknown fields are refused.

    Types are strict (an integer field takes no float or string, a boolean no 0 or 1);
    numbers are finite.  Forces in N, durations in s, rates in Hz, coal loads in kg/m.  The
    rules that need the conveyor (``q`` and ``located_width`` at most its n contact points,
    onsets and run lengths against the detector's arming, the memory of the longest run)
    are checked against ``conveyor`` loaded here.  :meth:`as_dict` is the dict the campaign
    runs on and stores.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    conveyor: str = DEFAULTS["conveyor"]
    q: Annotated[list[SensorsPerChain], Field(min_length=1)] = DEFAULTS["q"]
    rate_hz: Annotated[float, Field(ge=RATE_HZ_RANGE[0], le=RATE_HZ_RANGE[1],
                                    allow_inf_nan=False)] = DEFAULTS["rate_hz"]
    seed: Annotated[int, Field(ge=0)] = DEFAULTS["seed"]
    faults: Annotated[list[FaultType], Field(min_length=1)] = DEFAULTS["faults"]
    runs_per_cell: Count = DEFAULTS["runs_per_cell"]
    stuck_n: StuckRange = DEFAULTS["stuck_n"]
    jam_factor: Annotated[list[JamFactor], Field(min_length=1)] = DEFAULTS["jam_factor"]
    bias_n: ForceRange = DEFAULTS["bias_n"]
    drift_n_s: DriftRange = DEFAULTS["drift_n_s"]
    noise_burst_n: ForceRange = DEFAULTS["noise_burst_n"]
    onset_s: SecondsRange | None = None
    onset_after_arm_s: SecondsRange | None = None
    after_s: Positive = DEFAULTS["after_s"]
    coal_kg_per_m: CoalRange = DEFAULTS["coal_kg_per_m"]
    coal_swing_period_s: Positive = DEFAULTS["coal_swing_period_s"]
    coal_swing_ramp_s: Positive = DEFAULTS["coal_swing_ramp_s"]
    sensor_noise_n: ForceRange = DEFAULTS["sensor_noise_n"]
    speed_factor: SpeedRange | None = None
    speed_ramp_s: RampRange = DEFAULTS["speed_ramp_s"]
    speed_change_every_s: Positive = DEFAULTS["speed_change_every_s"]
    calibration_speed_changes: bool = DEFAULTS["calibration_speed_changes"]
    model_error: Annotated[list[ModelError], Field(min_length=1)] = DEFAULTS["model_error"]
    calibration_runs: PositiveCount = DEFAULTS["calibration_runs"]
    nominal_runs: Count = DEFAULTS["nominal_runs"]
    nominal_run_s: Positive = DEFAULTS["nominal_run_s"]
    calibration_run_s: Positive | None = None
    bank_step: Annotated[int, Field(ge=1)] = DEFAULTS["bank_step"]
    target_mtbfa_s: Positive = DEFAULTS["target_mtbfa_s"]
    bank_twin_speed: Annotated[list[TwinSpeed], Field(min_length=1, max_length=5)] = (
        DEFAULTS["bank_twin_speed"])
    located_width: Annotated[int, Field(ge=1)] = DEFAULTS["located_width"]
    slack_n: NonNegative = DEFAULTS["slack_n"]
    detector_settings: dict[str, Any] = Field(default_factory=dict)

    @field_validator("conveyor")
    @classmethod
    def _conveyor_loads(cls, v: str) -> str:
        try:
            load_conveyor(v)
        except (ValueError, OSError) as exc:  # ConfigError, undecodable file, unreadable
            raise ValueError(" ".join(str(exc).split())) from None
        return v

    @field_validator("q", "faults")
    @classmethod
    def _distinct(cls, v: list[Any]) -> list[Any]:
        twice = sorted({x for x in v if v.count(x) > 1}, key=str)
        if twice:
            raise ValueError(f"{twice[0]!r} is listed twice")
        return v

    @field_validator("model_error")
    @classmethod
    def _distinct_setups(cls, v: list[float]) -> list[float]:
        ids = [_setup_id(1, me)[3:] for me in v]
        twice = sorted({i for i in ids if ids.count(i) > 1})
        if twice:
            raise ValueError(f"two model errors make the same setup {twice[0]} (the setups "
                             "are named by the model error to 0.01)")
        return v

    @field_validator("detector_settings")
    @classmethod
    def _settings_valid(cls, v: dict[str, Any]) -> dict[str, Any]:
        _detector_settings(v)
        return v

    @model_validator(mode="after")
    def _cross_checks(self) -> CampaignConfig:
        if self.onset_s is not None and self.onset_after_arm_s is not None:
            raise ValueError("field 'onset_s': give onset_s (absolute) or onset_after_arm_s "
                             "(after the measured arming), not both")
        if not self.speed_change_every_s > self.speed_ramp_s[1]:
            raise _bad("speed_change_every_s", "must be a number of seconds longer than the "
                       "longest speed ramp (speed_ramp_s)", self.speed_change_every_s)
        conv = load_conveyor(self.conveyor)
        n, name = conv.n, self.conveyor
        for i, q in enumerate(self.q):
            if q > n:
                raise _bad(f"q.{i}", f"sensors a chain: at most the {n} contact points of "
                           f"conveyor '{name}'", q)
        for field in ("located_width", "bank_step"):
            if getattr(self, field) > n:
                raise _bad(field, f"points: at most the {n} contact points of conveyor "
                           f"'{name}'", getattr(self, field))
        settings = _detector_settings(self.detector_settings)
        floor = conv.startup_ramp_s + settings.arm_delay_s
        n_tau = float(settings.arm_time_constants)
        arm_low = max(floor, settling_estimate_s(conv, n_tau) if n_tau > 0 else 0.0)
        if self.onset_s is not None and self.onset_s[0] <= arm_low:
            raise _bad("onset_s", f"onsets from {self.onset_s[0]:g} s are before the detector "
                       f"can arm ({arm_low:.2f} s on '{name}': the start-up ramp + arm_delay_s, "
                       "never before the conveyor's settling estimate); use onset_after_arm_s",
                       self.onset_s)
        cal_s = self.calibration_run_s or self.nominal_run_s
        cal_field = ("calibration_run_s" if self.calibration_run_s is not None
                     else "nominal_run_s")
        need = max(4 * ARM_WINDOW_S, 2 * (floor + ARM_WINDOW_S))
        if cal_s < need:
            dflt = "" if cal_field == "calibration_run_s" else " (calibration_run_s not given)"
            raise _bad(cal_field, f"calibration runs of {cal_s:g} s{dflt} are too short to measure "
                       f"the arming instant: they need >= {need:.1f} s on '{name}' (a "
                       f"stationary second half of >= {2 * ARM_WINDOW_S:g} s after the arming "
                       f"floor at {floor:.2f} s)", cal_s)
        if self.nominal_runs and not self.nominal_run_s > arm_low:
            raise _bad("nominal_run_s", f"held-out nominal runs of {self.nominal_run_s:g} s end "
                       f"before the detector can arm ({arm_low:.2f} s on '{name}')",
                       self.nominal_run_s)
        # the measured arming comes before the middle of the calibration runs
        arm_high = max(arm_low, 0.5 * cal_s)
        runs = [(cal_field, cal_s)]
        if self.nominal_runs:
            runs.append(("nominal_run_s", self.nominal_run_s))
        if self.runs_per_cell:
            onset = (self.onset_s[1] if self.onset_s is not None else
                     arm_high + (self.onset_after_arm_s or ONSET_AFTER_ARM_DEFAULT)[1])
            runs.append(("after_s", onset + self.after_s))
        per_sample = conv.spec.num_chains * n * 8
        for field, secs in runs:
            samples = secs * self.rate_hz + 1
            if samples * per_sample > MAX_RUN_BYTES or samples > MAX_RUN_SAMPLES:
                what = "fault runs (onset + after_s)" if field == "after_s" else "runs"
                raise _bad(field, f"{what} of up to {secs:g} s at {self.rate_hz:g} Hz hold "
                           f"{samples * per_sample / 2**30:.1f} GiB of true tensions in a "
                           f"worker ({samples:.3g} samples of {n} points x "
                           f"{conv.spec.num_chains} chains), more than "
                           f"{MAX_RUN_BYTES / 2**30:g} GiB or {MAX_RUN_SAMPLES:.0e} samples; "
                           "use shorter runs or a lower rate_hz", secs)
        tasks = len(self.q) * len(self.model_error) * (
            len(self.faults) * self.runs_per_cell + self.nominal_runs)
        if tasks > MAX_TASKS:
            raise _bad("runs_per_cell", f"the campaign would run {tasks} fault and nominal runs "
                       f"(q x model_error x (faults x runs_per_cell + nominal_runs)), more "
                       f"than {MAX_TASKS}; split it into several campaigns", self.runs_per_cell)
        return self

    def as_dict(self) -> dict[str, Any]:
        """The config as the campaign's tasks take it and ``DIR/config.json`` stores it: every
        field, ``onset_after_arm_s`` filled in when no onsets are given and
        ``calibration_run_s`` when not given (``nominal_run_s``)."""
        cfg = self.model_dump()
        if cfg["onset_s"] is None and cfg["onset_after_arm_s"] is None:
            cfg["onset_after_arm_s"] = list(ONSET_AFTER_ARM_DEFAULT)
        if cfg["calibration_run_s"] is None:
            cfg["calibration_run_s"] = cfg["nominal_run_s"]
        return cfg


def validate_config(raw: Mapping[str, Any], source: str = "config") -> dict[str, Any]:
    """Validate a campaign config held in a mapping (a parsed file, or a dict); return it as
    the campaign runs on it (:meth:`CampaignConfig.as_dict`).

    Parameters
    ----------
    raw : the fields (missing ones take their defaults).
    source : how messages name the config, e.g. ``"'campaigns/quick.toml'"``.

    Raises
    ------
    ConfigError
        One line ``campaign <source>: ...`` naming every field that breaks a rule (dotted
        path, e.g. ``field 'q.1'``), the rule and the value; an unknown key is named with the
        known ones.
    """
    head = f"campaign {source}"
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{head}: must be a table of fields (got {type(raw).__name__})")
    # a JSON round trip: tuples become lists, numpy scalars numbers, as in a parsed file
    try:
        data = json.loads(json.dumps(dict(raw), default=fileio.json_default))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{head}: {exc}") from None
    unknown = sorted(set(data) - set(CampaignConfig.model_fields), key=str)
    if unknown:
        near = difflib.get_close_matches(unknown[0], list(CampaignConfig.model_fields), n=1)
        raise ConfigError(f"{head}: unknown key '{unknown[0]}'"
                          + (f" (did you mean '{near[0]}'?)" if near else "")
                          + f"; known: {', '.join(sorted(CampaignConfig.model_fields))}")
    try:
        model = CampaignConfig.model_validate(data)
    except ValidationError as exc:
        # the conveyor's one-line form, headed by the campaign
        text = _format_validation_error(exc, source).removeprefix(f"conveyor {source}: ")
        raise ConfigError(f"{head}: {text}") from None
    return model.as_dict()


def load_config(path: str | Path) -> dict[str, Any]:
    """Read and validate a campaign CONFIG file (TOML, or JSON by its ``.json`` suffix).

    Returns
    -------
    dict
        The config as the campaign runs on it (:func:`validate_config`).

    Raises
    ------
    ConfigError
        One line naming the file and what is wrong: no such file, not readable, not UTF-8
        text, not valid TOML / JSON, empty (or only comments), or a field that breaks a rule
        (:class:`CampaignConfig`).
    """
    path = Path(path)
    head = f"campaign '{path}'"
    if not path.is_file():
        raise ConfigError(f"{head}: no such file")
    try:
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{head}: {size} bytes, too large for a campaign config "
                              f"(at most {MAX_CONFIG_BYTES} bytes); see {EXAMPLE_CONFIG}")
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{head}: cannot be read ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{head}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                          f"{exc.start}); a campaign config is a TOML file, see "
                          f"{EXAMPLE_CONFIG}") from None
    is_json = path.suffix.lower() == ".json"
    if not is_json and "\x00" in text:
        raise ConfigError(f"{head}: not valid TOML: a NUL byte at offset {text.index(chr(0))}"
                          f" (a binary file?); see {EXAMPLE_CONFIG}")
    try:
        raw = json.loads(text) if is_json else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        kind = "JSON" if is_json else "TOML"
        raise ConfigError(f"{head}: not valid {kind}: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ConfigError(f"{head}: nested too deeply to be a campaign config") from None
    if is_json and not isinstance(raw, dict):
        raise ConfigError(f"{head}: must be a JSON object of fields (got "
                          f"{type(raw).__name__}); see {EXAMPLE_CONFIG}")
    if not raw:
        raise ConfigError(f"{head}: empty; see {EXAMPLE_CONFIG} for the fields")
    return validate_config(raw, f"'{path}'")


def _detector_settings(values: Any):
    """:class:`~chainwatch.detection.settings.DetectorSettings` of a campaign's
    ``detector_settings`` table (its fields over their defaults; the arming instant is
    measured, not given); a ValueError (a :class:`ConfigError`) names a bad one."""
    if not isinstance(values, dict):
        raise ConfigError("must be a table of detector settings")
    known = DetectorSettings.settable(arming=False)
    bad = sorted(set(values) - set(known), key=str)
    if bad:
        raise ConfigError(f"unknown setting '{bad[0]}' (known: {', '.join(sorted(known))})")
    try:
        return DetectorSettings(**values)
    except (ConfigError, TypeError, ValueError) as exc:
        raise ConfigError(" ".join(str(exc).split())) from None


def _settings(cfg: dict[str, Any]):
    """The detector settings of a campaign's setups (``detector_settings``, a table of
    :class:`~chainwatch.detection.settings.DetectorSettings` fields over its defaults; the
    arming instant is measured, not given), validated."""
    try:
        return _detector_settings(cfg.get("detector_settings", {}))
    except ConfigError as exc:
        raise ConfigError(f"campaign config detector_settings: {exc}") from None


def check_workers(n_workers: Any) -> None:
    """Refuse a number of local worker processes (``--workers``) that is not an integer
    from 1 to 4 x this machine's cores."""
    top = 4 * (os.cpu_count() or 1)
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ConfigError(f"--workers: must be an integer >= 1 (got {n_workers!r})")
    if n_workers > top:
        raise ConfigError(f"--workers: {n_workers} worker processes on {os.cpu_count()} cores; "
                          f"use at most {top} (or a Dask scheduler, --scheduler, for more "
                          "machines)")


def speed_changes(cfg: dict[str, Any], rng: np.random.Generator, duration_s: float,
                  start_s: float, before_s: float | None = None
                  ) -> tuple[tuple[float, float, float], ...]:
    """The drive speed changes of one run (see the module docstring; none without
    ``speed_factor``): every ``speed_change_every_s`` from then on in a nominal run, or one
    starting between ``start_s`` (the end of the start-up ramp) and ``before_s`` (a fault
    run's onset).  Each (start s, factor, ramp s), as
    :class:`chainwatch.prototype.drives.DriveOptions` takes them."""
    if cfg.get("speed_factor") is None:
        return ()
    lo, hi = cfg["speed_factor"]
    r_lo, r_hi = cfg["speed_ramp_s"]
    if before_s is not None:
        starts = [float(rng.uniform(start_s, max(start_s, before_s)))]
    else:
        every = float(cfg["speed_change_every_s"])
        starts = list(np.arange(max(every, start_s), duration_s, every))
    return tuple((round(float(t), 3), round(float(rng.uniform(lo, hi)), 3),
                  round(float(rng.uniform(r_lo, r_hi)), 3)) for t in starts)


def check_onsets(cfg: dict[str, Any], setup: str, arm_time_s: float) -> None:
    """Refuse absolute ``onset_s`` that start before a setup's measured arming instant."""
    if cfg["onset_s"] is not None and cfg["onset_s"][0] <= arm_time_s:
        raise ConfigError(f"campaign config onset_s: onsets from {cfg['onset_s'][0]:g} s are "
                          f"before setup {setup}'s measured arming at {arm_time_s:.2f} s (the "
                          "start-up transient has not settled); use onset_after_arm_s")


def onset_range(cfg: dict[str, Any], arm_time_s: float) -> tuple[float, float]:
    """Absolute onset range (s) of a setup's fault runs."""
    if cfg["onset_s"] is not None:
        return float(cfg["onset_s"][0]), float(cfg["onset_s"][1])
    lo, hi = cfg["onset_after_arm_s"]
    return arm_time_s + float(lo), arm_time_s + float(hi)


def layout(n: int, q: int) -> list[int]:
    """q sensor points spread evenly round the whole ring (both strands), none on a sprocket.

    A point that falls on a sprocket's contact point (1, tail; n/2 + 1, head) moves one point
    on, onto the strand: no load cell sits inside a sprocket, and the reading there carries
    the tooth engagement (polygon effect) the linear model lacks, which made that channel's
    nominal statistic heavier-tailed than its calibration (false alarms in hours of nominal
    running, all on the head-sprocket sensor).
    """
    pts = np.round(np.linspace(1, n, q + 1)[:-1] + (n / q) / 2).astype(int)
    pts = [int(min(max(p, 1), n)) for p in pts]
    sprockets = {1, n // 2 + 1}
    return sorted({next_point(p, n) if p in sprockets else p for p in pts})


def _atomic_json(path: Path, data: Any) -> None:
    """Write ``data`` to ``path`` as strict JSON (NaN and infinities as null), atomically."""
    fileio.write_text(path, fileio.strict_json(data))


def _read_json(path: Path, what: str) -> Any:
    """A JSON file the campaign wrote, or a ConfigError naming it (``what``: what it is)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{what} '{path}': cannot be read ({' '.join(str(exc).split())}); "
                          "delete it and rerun the campaign to redo it") from None


def _done(path: Path) -> bool:
    """Whether a task's result file is there and complete (JSON that parses)."""
    try:
        return isinstance(json.loads(path.read_text(encoding="utf-8")), dict)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False


# ---------------------------------------------------------------------- worker side
_CACHE: dict[str, Any] = {}


def _detector(cfg: dict[str, Any], q: int, me: float, sdir: str):
    key = sdir
    cal_path = Path(sdir) / "calibration.json"
    if key in _CACHE and (_CACHE[key].calibration is not None or not cal_path.is_file()):
        return _CACHE[key]
    conv = load_conveyor(cfg["conveyor"])
    pts = layout(conv.n, q)
    det = Detector(conv, {"left": pts, "right": pts}, 1.0 / cfg["rate_hz"],
                   stiffness_factor=1.0 + me, mass_factor=1.0 - me, settings=_settings(cfg))
    if cal_path.is_file():
        cal = load_calibration(cal_path)
        det.settings = DetectorSettings(**cal.settings)
        det.calibration = cal
        det.bank = load_bank(cal.bank_file)
    _CACHE[key] = det
    return det


def setup_task(cfg: dict[str, Any], q: int, me: float, sdir: str) -> dict[str, Any]:
    """Calibrate a setup on its nominal runs and measure its hypothesis bank."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        det = _detector(cfg, q, me, sdir)
        seed0 = cfg["seed"] * 100000 + 1000

        def changes(i: int) -> tuple:
            if not cfg.get("calibration_speed_changes"):
                return ()
            return speed_changes(cfg, np.random.default_rng([seed0 + i, 1]),
                                 cfg["calibration_run_s"], det.conveyor.startup_ramp_s)

        recs = nominal_recordings(det.conveyor, det.sensors, cfg["calibration_runs"],
                                  cfg["calibration_run_s"], seed=seed0,
                                  rate_hz=cfg["rate_hz"],
                                  coal_kg_per_m=tuple(cfg["coal_kg_per_m"]),
                                  swing_period_s=cfg["coal_swing_period_s"],
                                  swing_ramp_s=cfg["coal_swing_ramp_s"],
                                  noise_n=tuple(cfg["sensor_noise_n"]), speed_changes=changes)
        lowest: list[tuple[np.ndarray, np.ndarray]] = []  # ground truth, read after arming

        def watched(recs):
            for rec in recs:
                lowest.append((rec.time, _lowest_true_tension(rec)))
                yield rec

        twin = tuple(float(f) for f in cfg["bank_twin_speed"])
        cal = calibrate(det, watched(recs), target_mtbfa_s=cfg["target_mtbfa_s"],
                        bank=lambda d: build_bank(d, step=cfg["bank_step"], onset_s=d.arm_time_s,
                                                  twin_speed=twin))
        check_onsets(cfg, _setup_id(q, me), det.arm_time_s)
        bank = det.raw_bank
        bank.save(Path(sdir) / "bank.npz")
        cal.bank_file = "bank.npz"
        cal.save(Path(sdir) / "calibration.json")
        cal.bank_file = str(Path(sdir) / "bank.npz")
        det.bank = bank
        _atomic_json(Path(sdir) / "truth.json", {"calibration_runs": [
            _slack_record(t, low, det.arm_time_s, cfg["slack_n"]) for t, low in lowest]})
    return {"setup": sdir, "threshold_energy": cal.energy.threshold,
            "threshold_channel": cal.channel.threshold,
            "extrapolated_mtbfa_s": cal.extrapolated_mtbfa_s(), "nominal_s": cal.nominal_s,
            "arm_time_s": det.arm_time_s}


def _draw(cfg: dict[str, Any], kind: str, rng: np.random.Generator, n: int,
          sensors: list[int], arm_time_s: float) -> tuple[str, dict[str, Any]]:
    side = str(rng.choice(["left", "right"]))
    onset = float(np.round(rng.uniform(*onset_range(cfg, arm_time_s)), 3))
    if kind in CHAIN:
        point = int(rng.integers(1, n + 1))
    else:
        point = int(rng.choice(sensors))
    truth: dict[str, Any] = {"kind": kind, "side": side, "point": point, "onset": onset}
    if kind == "breakage":
        spec = f"breakage:{side}:{point}@{onset}"
    elif kind == "stuck":
        lvl = float(rng.uniform(*cfg["stuck_n"]))
        truth["severity"] = lvl
        spec = f"stuck:{side}:{point}@{onset}:{lvl:.0f}N"
    elif kind == "jam":
        fac = float(rng.choice(cfg["jam_factor"]))
        truth["severity"] = fac
        spec = f"jam:{side}:{point}@{onset}:x{fac:g}"
    elif kind == "sensor-bias":
        b = float(rng.uniform(*cfg["bias_n"])) * float(rng.choice([-1, 1]))
        truth["severity"] = b
        spec = f"sensor-bias:{side}:{point}@{onset}:{b:.0f}N"
    elif kind == "sensor-drift":
        r = float(rng.uniform(*cfg["drift_n_s"])) * float(rng.choice([-1, 1]))
        truth["severity"] = r
        spec = f"sensor-drift:{side}:{point}@{onset}:{r:.0f}N/s"
    elif kind == "sensor-noise":
        s = float(rng.uniform(*cfg["noise_burst_n"]))
        truth["severity"] = s
        spec = f"sensor-noise:{side}:{point}@{onset}:{s:.0f}N"
    else:
        spec = f"{kind}:{side}:{point}@{onset}"
    truth["spec"] = spec
    return spec, truth


def _run_all(det, rec) -> dict[str, Any]:
    res, base = detect_recording(det, rec)
    out = {"chainwatch": [a.as_json() for a in res.alarms]}
    for k, v in base.items():
        out[k] = [a.as_json() for a in v]
    return out


def fault_task(cfg: dict[str, Any], q: int, me: float, sdir: str, task_id: str,
               kind: str, index: int, out_path: str) -> str:
    """Simulate one faulty run, run every detector on it, write the result JSON."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        det = _detector(cfg, q, me, sdir)
        key = [cfg["seed"], q, round(me * 100) + 50, (CHAIN + SENSOR).index(kind), index]
        rng = np.random.default_rng(key)
        check_onsets(cfg, _setup_id(q, me), det.arm_time_s)
        spec, truth = _draw(cfg, kind, rng, det.conveyor.n, det.sensors["left"],
                            det.arm_time_s)
        coal = float(rng.uniform(*cfg["coal_kg_per_m"]))
        noise = float(rng.uniform(*cfg["sensor_noise_n"]))
        seed = int(rng.integers(0, 2**31))
        # speed changes from a stream of their own: the other draws stay those of the same
        # config without them
        changes = speed_changes(cfg, np.random.default_rng([*key, 1]),
                                truth["onset"] + cfg["after_s"], det.conveyor.startup_ramp_s,
                                truth["onset"])
        if changes:
            truth["speed_changes"] = [list(c) for c in changes]
        rec = simulate(det.conveyor, truth["onset"] + cfg["after_s"], cfg["rate_hz"], seed,
                       sensors=det.sensors, faults=[spec], coal=CoalProfile.uniform(coal),
                       sensor_model=SensorModel(noise_n=noise),
                       drives=DriveOptions(speed_changes=changes))
        alarms = _run_all(det, rec)
        first = min(det.arm_index(rec.time), rec.time.size - 1)
        armed_s = max(0.0, truth["onset"] - rec.time[first])
    _atomic_json(Path(out_path), {"task": task_id, "setup": _setup_id(q, me), "q": q,
                                  "model_error": me, "truth": truth, "coal_kg_per_m": coal,
                                  "sensor_noise_n": noise, "seed": seed, "alarms": alarms,
                                  "armed_before_onset_s": armed_s})
    return task_id


def nominal_task(cfg: dict[str, Any], q: int, me: float, sdir: str, task_id: str, index: int,
                 out_path: str) -> str:
    """One held-out nominal run with coal swings: every alarm is a false alarm."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        det = _detector(cfg, q, me, sdir)
        seed = cfg["seed"] * 100000 + 50000 + 1000 * q + index + round(me * 100) * 7
        changes = speed_changes(cfg, np.random.default_rng([seed, 1]), cfg["nominal_run_s"],
                                det.conveyor.startup_ramp_s)
        rec = next(nominal_recordings(det.conveyor, det.sensors, 1, cfg["nominal_run_s"],
                                      seed=seed,
                                      rate_hz=cfg["rate_hz"],
                                      coal_kg_per_m=tuple(cfg["coal_kg_per_m"]),
                                      swing_period_s=cfg["coal_swing_period_s"],
                                      swing_ramp_s=cfg["coal_swing_ramp_s"],
                                      noise_n=tuple(cfg["sensor_noise_n"]),
                                      speed_changes=changes))
        alarms = _run_all(det, rec)
        first = det.arm_index(rec.time)
        armed_s = float(rec.time[-1] - rec.time[first]) if first < rec.time.size else 0.0
        tails = _tail_record(det, rec)
        truth = _slack_record(rec.time, _lowest_true_tension(rec), det.arm_time_s,
                              cfg["slack_n"])
    extra = {"speed_changes": [list(c) for c in changes]} if changes else {}
    _atomic_json(Path(out_path), {"task": task_id, "setup": _setup_id(q, me), "q": q,
                                  "model_error": me, "nominal": True, "alarms": alarms,
                                  "armed_s": armed_s, "tails": tails, "truth_tension": truth,
                                  **extra})
    return task_id


def _lowest_true_tension(rec) -> np.ndarray:
    """(T,) the lowest ground-truth tension (N) over every contact point of both chains."""
    return np.min([rec.true_tensions(s).min(axis=1) for s in rec.true_tension], axis=0)


def _slack_record(time: np.ndarray, lowest: np.ndarray, arm_time_s: float,
                  slack_n: float) -> dict[str, Any]:
    """Ground truth of a nominal run after arming: its lowest true tension (N), the seconds
    with a true tension below ``slack_n`` (N) and whether it went slack at all."""
    armed = time >= arm_time_s - 1e-12  # as Detector.arm_index
    if not armed.any():
        return {"lowest_n": None, "slack_s": 0.0, "slack": False}
    dt = float(np.median(np.diff(time))) if time.size > 1 else 0.0
    below = int(np.count_nonzero(lowest[armed] < slack_n))
    return {"lowest_n": float(lowest[armed].min()), "slack_s": below * dt, "slack": below > 0}


def _tail_record(det, rec) -> dict[str, Any]:
    """Per test of ``det``'s calibration, the seconds of a held-out nominal run's armed path
    and its excursion maxima above the tail fit's base level (for :func:`_tail_check`)."""
    cal = det.calibration
    out = {}
    for name, path in det.nominal_paths(rec).items():
        fit = getattr(cal, name)
        m = excursion_maxima(path)
        out[name] = {"seconds": float(path.size * det.path_step_s(name)),
                     "maxima": [float(v) for v in m[m >= fit.base_level]]}
    return out


def _held_out_tails(noms: list[dict], cals: dict[str, dict], q: int):
    """Per setup of layout ``q`` with held-out nominal runs, yield (setup id, its calibration,
    {test: (held-out seconds, excursion maxima above the fit's base level)}), a test being
    None when some run lacks its record (:func:`_tail_record`)."""
    for sid, c in cals.items():
        if not sid.startswith(f"q{q}_"):
            continue
        mine = [r["tails"] for r in noms if r.get("setup") == sid and "tails" in r]
        if not mine:
            continue
        tests: dict[str, tuple[float, np.ndarray] | None] = {}
        for name in ("energy", "channel", "jam", "jam_long", "breakage", "stuck"):
            if c.get(name) is None:
                continue
            tests[name] = None if any(name not in t for t in mine) else (
                sum(t[name]["seconds"] for t in mine),
                np.array([v for t in mine for v in t[name]["maxima"]], dtype=float))
        yield sid, c, tests


def _held_out_mtbfa(noms: list[dict], cals: dict[str, dict], q: int,
                    min_excess: int = 20) -> dict[str, float]:
    """Per setup of layout ``q``, the mean time between false alarms (h) at its thresholds by
    tails fitted on its held-out nominal runs alone: for each test a generalised Pareto law
    (:func:`chainwatch.sequential.gpd_fit`) on the held-out excursion maxima above the
    calibration's base level, its rate at the threshold, summed over the tests.  An estimate
    independent of the calibration runs; a setup with a test of fewer than ``min_excess``
    held-out excesses is left out."""
    out: dict[str, float] = {}
    for sid, c, tests in _held_out_tails(noms, cals, q):
        rate, ok = 0.0, True
        for name, data in tests.items():
            if data is None:
                ok = False
                break
            secs, maxima = data
            fit = c[name]
            y = maxima - fit["base_level"]
            y = y[y >= 0]
            if y.size < min_excess:
                ok = False
                break
            shape, scale = gpd_fit(y)
            held = CusumCalibration(**{**fit, "tail_shape": shape, "tail_scale": scale,
                                       "excursions_per_s": y.size / secs})
            rate += held.expected_excursions(max(fit["threshold"], fit["base_level"]), 1.0)
        if ok:
            out[sid] = 1.0 / rate / 3600 if rate > 0 else math.inf
    return out


def _held_out_mtbfa_pooled(noms: list[dict], cals: dict[str, dict], q: int,
                           min_excess: int = 20) -> float | None:
    """The mean time between false alarms (h) of a setup of layout ``q`` by tails fitted on
    the held-out nominal runs of all its setups together: per test the held-out excesses over
    each setup's base level in units of that setup's threshold minus its base level (the
    setups' thresholds are set for one target rate, so their tails line up in these units),
    one generalised Pareto law fitted to them all, its rate at 1 (the thresholds) per
    held-out second, summed over the tests.  More excesses than a setup's own
    (:func:`_held_out_mtbfa`), so a steadier estimate of the layout's rate; ``None`` when a
    test has fewer than ``min_excess`` excesses or some run lacks its record."""
    pooled: dict[str, tuple[float, list[np.ndarray]]] = {}
    for _sid, c, tests in _held_out_tails(noms, cals, q):
        for name, data in tests.items():
            if data is None:
                return None
            secs, maxima = data
            fit = c[name]
            span = float(fit["threshold"]) - float(fit["base_level"])
            if not span > 0:
                return None
            u = (maxima - fit["base_level"]) / span
            s0, us = pooled.get(name, (0.0, []))
            pooled[name] = (s0 + secs, [*us, u[u >= 0]])
    if not pooled:
        return None
    rate = 0.0
    for secs, parts in pooled.values():
        u = np.concatenate(parts)
        if u.size < min_excess or not secs > 0:
            return None
        shape, scale = gpd_fit(u)
        rate += u.size / secs * _survival(1.0, shape, scale)
    return 1.0 / rate / 3600 if rate > 0 else math.inf


def _tail_check(noms: list[dict], cals: dict[str, dict], q: int,
                counts: tuple[float, ...] = (10.0, 3.0, 1.0)) -> list[dict[str, Any]]:
    """The calibration's false-alarm tails against held-out nominal running, per test: for
    each setup of layout ``q`` the levels its fit expects to be exceeded ``counts`` times in
    that setup's held-out seconds, and at its threshold; expected and observed excursions
    summed over the setups (a tail fitted too light shows more than expected)."""
    rows: dict[tuple[str, str], list[float]] = {}
    for _sid, c, tests in _held_out_tails(noms, cals, q):
        for name, data in tests.items():
            if data is None:
                continue
            secs, maxima = data
            fit = CusumCalibration(**c[name])
            levels = [(f"{k:g} expected", fit.level_for(k, secs)) for k in counts]
            levels.append(("threshold", fit.threshold))
            for label, lv in levels:
                acc = rows.setdefault((name, label), [0.0, 0.0, 0.0])
                acc[0] += fit.expected_excursions(lv, secs)
                acc[1] += float(np.sum(maxima >= lv))
                acc[2] += secs
    return [{"test": name, "level": label, "expected": v[0], "observed": int(v[1]),
             "hours": v[2] / 3600} for (name, label), v in rows.items()]


# ---------------------------------------------------------------------- driver
class _Failed:
    """A task's exception carried back as the task's result, so that no worker logs a
    traceback: its type name, message, formatted traceback and (when it pickles) itself."""

    def __init__(self, exc: Exception) -> None:
        self.kind = type(exc).__name__
        self.message = " ".join(str(exc).split())
        self.chainwatch = isinstance(exc, ChainwatchError)
        self.trace = traceback.format_exc()
        try:
            self.exc: Exception | None = pickle.loads(pickle.dumps(exc))
        except Exception:
            self.exc = None


def _guarded(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a worker, an exception returned as :class:`_Failed`."""
    try:
        return fn(*args)
    except Exception as exc:
        return _Failed(exc)


def _outcome(result: Any, what: str, out: Path, echo: Callable[[str], Any]) -> Any:
    """A task's result; a failed task's exception raised in the main process: a chainwatch
    error with the task named, any other after its traceback is written to
    ``DIR/failed_task.txt``."""
    if not isinstance(result, _Failed):
        return result
    exc = result.exc
    if result.chainwatch and exc is not None:
        exc.args = (f"campaign {what}: {result.message}",)
        raise exc
    with_trace = f"{what}: {result.kind}: {result.message}\n\n{result.trace}"
    try:
        path = fileio.write_text(out / "failed_task.txt", with_trace)
        echo(f"campaign: {what} failed; its traceback is in {path}")
    except OSError:
        pass
    raise exc if exc is not None else RuntimeError(f"{result.kind}: {result.message}")


def _check_out(out: Path, cfg: dict[str, Any]) -> None:
    """Refuse an output folder that is a file or cannot be written, or that holds a
    campaign with another config (a key missing there counts as its default)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out '{out}': is a file, give a folder")
    fileio.check_writable(out / "config.json", "--out")
    stored = out / "config.json"
    if not stored.is_file():
        return
    old = _read_json(stored, "--out: the campaign config")
    if not isinstance(old, dict):
        raise ConfigError(f"--out: '{stored}' is not a campaign config; use a new folder")
    diff = sorted(k for k in set(old) | set(cfg)
                  if old.get(k, DEFAULTS.get(k)) != cfg.get(k, DEFAULTS.get(k)))
    if diff:
        raise ConfigError(f"--out: '{out}' holds a campaign with another config ({diff[0]}: "
                          f"{old.get(diff[0])!r} there, {cfg.get(diff[0])!r} now); resume "
                          "with the same config or use a new folder")


def _connect(scheduler: str | None, n_workers: int, processes: bool):
    """A Dask client, and the local cluster it runs on (None for ``scheduler``).  A scheduler
    that cannot be reached within :data:`SCHEDULER_TIMEOUT_S`, or that no worker joins within
    :data:`SCHEDULER_WORKER_WAIT_S`, is a ConfigError."""
    from dask.distributed import Client, LocalCluster

    if not scheduler:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes,
                               dashboard_address=":0")
        return Client(cluster), cluster
    try:
        client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, ValueError, TypeError, TimeoutError) as exc:
        raise ConfigError(f"--scheduler '{scheduler}': cannot connect to a Dask scheduler "
                          f"({' '.join(str(exc).split())})") from None
    try:
        client.wait_for_workers(1, timeout=SCHEDULER_WORKER_WAIT_S)
    except (OSError, TimeoutError):
        client.close()
        raise ConfigError(f"--scheduler '{scheduler}': no worker joined the scheduler within "
                          f"{SCHEDULER_WORKER_WAIT_S:g} s; start one (`dask worker "
                          f"{scheduler}`)") from None
    return client, None


def _check_setups(cfg: dict[str, Any], sdirs: dict[tuple[int, float], str]) -> None:
    """Against every calibrated setup's measured arming instant: absolute onsets after it
    (:func:`check_onsets`) and held-out nominal runs that outlast it."""
    for (q, me), sdir in sdirs.items():
        path = Path(sdir) / "calibration.json"
        if not path.is_file():
            continue
        cal = _read_json(path, "calibration")
        arm = cal.get("settings", {}).get("arm_time_s") if isinstance(cal, dict) else None
        if not isinstance(arm, int | float):
            continue
        sid = _setup_id(q, me)
        check_onsets(cfg, sid, float(arm))
        if cfg["nominal_runs"] and not cfg["nominal_run_s"] > arm:
            raise ConfigError(f"campaign config nominal_run_s: held-out nominal runs of "
                              f"{cfg['nominal_run_s']:g} s end before setup {sid}'s measured "
                              f"arming at {arm:.2f} s; make them longer")


def run_campaign(cfg: dict[str, Any], out_dir: str | Path, *, scheduler: str | None = None,
                 n_workers: int = 2, processes: bool = True, progress: bool = True,
                 echo=print) -> dict[str, Any]:
    """Run (or resume) a campaign into ``out_dir``; return the summary.

    Everything is checked in this process before a task is submitted: the config
    (:func:`validate_config`), ``n_workers`` (:func:`check_workers`), the folder (a file, not
    writable, or a campaign of another config there), the scheduler (reached within
    :data:`SCHEDULER_TIMEOUT_S`), and after calibration each setup's arming against the
    onsets and run lengths.  A task's error is raised here, the task named.

    Raises
    ------
    ConfigError
        For any of the above, one line.
    """
    from dask.distributed import as_completed

    check_workers(n_workers)
    cfg = validate_config(cfg)
    out = Path(out_dir)
    _check_out(out, cfg)
    client, cluster = _connect(scheduler, n_workers, processes)
    try:
        try:
            (out / "results").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out '{out}': cannot create its results folder "
                              f"({exc.strerror or exc})") from None
        fileio.write_text(out / "config.json", fileio.strict_json(cfg, indent=1))
        setups = [(q, float(me)) for q in cfg["q"] for me in cfg["model_error"]]
        sdirs = {s: str((out / "setups" / _setup_id(*s)).resolve()) for s in setups}
        todo = [s for s in setups if not (Path(sdirs[s]) / "calibration.json").is_file()]
        tasks = []
        for q, me in setups:
            sid = _setup_id(q, me)
            for kind in cfg["faults"]:
                for i in range(cfg["runs_per_cell"]):
                    tid = f"{sid}_{kind}_{i:04d}"
                    tasks.append(("fault", q, me, tid, kind, i))
            for i in range(cfg["nominal_runs"]):
                tasks.append(("nominal", q, me, f"{sid}_nominal_{i:04d}", None, i))
        pending = [t for t in tasks if not _done(out / "results" / f"{t[3]}.json")]
        echo(f"campaign: {len(setups)} setups ({len(todo)} to calibrate), {len(tasks)} tasks "
             f"({len(tasks) - len(pending)} already done) -> {out}")
        bar = None
        if progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), TimeRemainingColumn())
            bar.start()
        try:
            if todo:
                t_s = bar.add_task("calibrating setups", total=len(todo)) if bar else None
                names = {client.submit(_guarded, setup_task, cfg, q, me, sdirs[(q, me)],
                                       pure=False): f"setup {_setup_id(q, me)}"
                         for q, me in todo}
                for f in as_completed(list(names)):
                    _outcome(f.result(), names[f], out, echo)
                    if bar:
                        bar.advance(t_s)
            _check_setups(cfg, sdirs)
            t_r = bar.add_task("fault and nominal runs", total=len(pending)) if bar else None
            names = {}
            for kind_t, q, me, tid, kind, i in pending:
                path = str(out / "results" / f"{tid}.json")
                if kind_t == "fault":
                    f = client.submit(_guarded, fault_task, cfg, q, me, sdirs[(q, me)], tid,
                                      kind, i, path, pure=False)
                else:
                    f = client.submit(_guarded, nominal_task, cfg, q, me, sdirs[(q, me)], tid,
                                      i, path, pure=False)
                names[f] = f"task {tid}"
            for f in as_completed(list(names)):
                _outcome(f.result(), names[f], out, echo)
                if bar:
                    bar.advance(t_r)
        finally:
            if bar:
                bar.stop()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return summarise(out, cfg)


# ---------------------------------------------------------------------- summary
def poisson_upper(k: int, conf: float = 0.95) -> float:
    """One-sided upper confidence bound of a Poisson mean given k events (chi-square)."""
    from scipy.stats import chi2

    return float(chi2.ppf(conf, 2 * (k + 1)) / 2)


def _truth_point(t: dict[str, Any], a: dict[str, Any], n: int, geometry: tuple[float, float]
                 ) -> int:
    """Where chain fault ``t`` is at the onset alarm ``a`` states (``a["onset"]``, else its
    time): the prototype's faulty link (breakage, jam) or held scraper (stuck) moves on with
    the chain at its speed, so an alarm that dates the fault's onset later (a jam found by the
    jam test 0.3-1 s after it began) is compared with where the fault then was; in a run with
    speed changes (``t["speed_changes"]``) at the speed of the set point meanwhile.  Sensor
    faults stay at their sensor.  ``geometry``: steady chain speed (m/s), contact-point spacing
    (m).
    """
    if t["kind"] not in CHAIN:
        return int(t["point"])
    speed, spacing = geometry
    when = a.get("onset")
    when = float(a["time"] if when is None else when)
    if not t.get("speed_changes"):
        dist = speed * (when - float(t["onset"]))
    else:
        ch = np.array(t["speed_changes"], dtype=float).reshape(-1, 3)
        lo, hi = sorted((float(t["onset"]), when))
        grid = np.linspace(lo, hi, max(2, round((hi - lo) / 1e-3) + 1))
        factor = speed_reference_series(grid, 1.0, 0.0, np.ascontiguousarray(ch[:, 0]),
                                        np.ascontiguousarray(ch[:, 1]),
                                        np.ascontiguousarray(ch[:, 2]))
        area = float(np.sum(0.5 * (factor[1:] + factor[:-1]) * np.diff(grid)))
        dist = speed * area * (1.0 if when >= float(t["onset"]) else -1.0)
    return point_after_travel(int(t["point"]), dist, spacing, n)


def _fault_metrics(kind: str, rk: list[dict], det: str, n: int, width: int,
                   geometry: tuple[float, float]) -> dict[str, Any]:
    det_n, delays, correct, side_ok, loc_err, loc_err_all = 0, [], 0, 0, [], []
    covered, ranged = 0, 0
    sensor_to_chain, other_sensor = 0, 0
    by_sev: dict[str, list[int]] = {}
    want = "sensor" if kind.startswith("sensor") else kind
    for r in rk:
        t = r["truth"]
        post = [a for a in r["alarms"][det] if a["time"] >= t["onset"]]
        sev_key = str(t.get("severity")) if kind == "jam" else "all"
        by_sev.setdefault(sev_key, [0, 0])[1] += 1
        if kind in SENSOR and any(a["type"] in CHAIN for a in post):
            sensor_to_chain += 1
        # a sensor alarm naming a healthy sensor drops it: as costly as a false alarm
        if kind in SENSOR and any(a["type"] == "sensor" and (a["side"], a.get("point"))
                                  != (t["side"], t["point"]) for a in post):
            other_sensor += 1
        if not post:
            continue
        a = post[0]
        det_n += 1
        by_sev[sev_key][0] += 1
        delays.append(a["time"] - t["onset"])
        correct += a["type"] == want
        side_ok += a["side"] == t["side"]
        if a.get("point") is not None and a["type"] == want:
            p_true = _truth_point(t, a, n, geometry)
            err = ring_distance(int(a["point"]), p_true, n)
            loc_err_all.append(err)
            cov = range_covers(a, p_true, n)
            if cov is not None:
                ranged += 1
                covered += bool(cov)
            if is_located(a, n, width - 1):
                loc_err.append(err)
    dl = np.array(delays)
    return {
        "runs": len(rk), "detected": det_n, "detection_rate": det_n / len(rk),
        "delay_median_s": float(np.median(dl)) if dl.size else None,
        "delay_p95_s": float(np.percentile(dl, 95)) if dl.size else None,
        "classification_accuracy": correct / det_n if det_n else None,
        "side_accuracy": side_ok / det_n if det_n else None,
        "located": len(loc_err),
        "located_fraction": len(loc_err) / correct if correct else None,
        "location_within_3": float(np.mean(np.array(loc_err) <= 3)) if loc_err else None,
        "location_error_median": float(np.median(loc_err)) if loc_err else None,
        "location_within_3_all": (float(np.mean(np.array(loc_err_all) <= 3))
                                  if loc_err_all else None),
        "range_covers_truth": covered / ranged if ranged else None,
        "reported_as_chain_fault": sensor_to_chain if kind in SENSOR else None,
        "other_sensor_alarmed": other_sensor if kind in SENSOR else None,
        "detection_by_severity": {k: v[0] / v[1] for k, v in by_sev.items()},
        "delays": delays,
        "location_errors": loc_err,
    }


def summarise(out_dir: str | Path, cfg: dict[str, Any]) -> dict[str, Any]:
    """Metrics per sensor layout (q) and detector from ``DIR/results``; writes summary + plots.

    Per q and detector: per fault type the detection rate, delay median / p95, classification
    and side accuracy, the located alarms (see :func:`is_located`) and their share within
    +-3 points, and (sensor faults) the runs with any chain-fault alarm after the onset; and
    the false alarms over all armed fault-free time (held-out nominal runs plus the armed time
    before each fault onset) with the one-sided 95 % Poisson upper bound.  Per setup the
    calibration's measured arming instant, thresholds and extrapolated mean time between false
    alarms.
    """
    out = Path(out_dir)
    conv = load_conveyor(cfg["conveyor"])
    n = conv.n
    geometry = (conv.chain_speed_m_s, conv.loop_length_m / n)
    width = int(cfg.get("located_width", DEFAULTS["located_width"]))
    rows = [_read_json(p, "campaign result")
            for p in sorted((out / "results").glob("*.json"))]
    cals = {}
    for p in sorted((out / "setups").glob("*/calibration.json")):
        cals[p.parent.name] = _read_json(p, "calibration")
    summary: dict[str, Any] = {"conveyor": cfg["conveyor"], "located_width": width,
                               "slack_n": cfg.get("slack_n", DEFAULTS["slack_n"]),
                               "groups": {}}
    if cfg.get("speed_factor") is not None:
        summary["speed_changes"] = {k: cfg.get(k, DEFAULTS[k]) for k in (
            "speed_factor", "speed_ramp_s", "speed_change_every_s", "calibration_speed_changes")}
    for q in cfg["q"]:
        grp: dict[str, Any] = {"detectors": {}, "setups": {}}
        rq = [r for r in rows if r["q"] == q]
        faults = [r for r in rq if "truth" in r]
        noms = [r for r in rq if r.get("nominal")]
        for sid, c in cals.items():
            if not sid.startswith(f"q{q}_"):
                continue
            arm = c.get("arming", {})
            grp["setups"][sid] = {
                "arm_time_s": c["settings"].get("arm_time_s"),
                "settling_conveyor_estimate_s": arm.get("conveyor_estimate_s"),
                "calibration_nominal_h": c["nominal_s"] / 3600,
                "extrapolated_mtbfa_h": _stored_inf(
                    c["extra"].get("extrapolated_mtbfa_s", math.nan)) / 3600,
                "energy_threshold": c["energy"]["threshold"],
                "energy_max_nominal": c["energy"]["max_nominal"],
                "channel_threshold": c["channel"]["threshold"],
                "channel_max_nominal": c["channel"]["max_nominal"],
                "threshold_at_nominal_max": bool(
                    c["energy"]["threshold"] <= c["energy"]["max_nominal"] * (1 + 1e-6)
                    or c["channel"]["threshold"] <= c["channel"]["max_nominal"] * (1 + 1e-6)),
            }
            # the calibration's split check of each test's tail (sequential.split_check):
            # the tests whose runs do not pin it (absent in calibrations made before it)

            checks = c["extra"].get("split_check")
            grp["setups"][sid]["split_check_failed"] = None if checks is None else sorted(
                name for name, v in checks.items()
                if v is not None and v["p_value"] < SPLIT_CHECK_ALPHA)
            for name in ("jam", "jam_long", "breakage", "stuck"):  # GLRs above their median
                t = c.get(name)
                grp["setups"][sid][f"{name}_threshold"] = None if t is None else t["threshold"]
                grp["setups"][sid][f"{name}_max_nominal"] = (None if t is None
                                                             else t["max_nominal"])
        nominal_h = sum(r["armed_s"] for r in noms) / 3600
        pre_h = sum(r["armed_before_onset_s"] for r in faults) / 3600
        grp["nominal_runs"] = len(noms)
        grp["nominal_hours"] = nominal_h
        grp["pre_onset_hours"] = pre_h
        by_state = _by_chain_state(noms)
        grp["chain_state"] = {state: {"runs": len(rs),
                                      "hours": sum(r["armed_s"] for r in rs) / 3600}
                              for state, rs in by_state.items()}
        grp["chain_state_calibration"] = _calibration_chain_state(out, q)
        for det in DETECTORS:
            d: dict[str, Any] = {"by_type": {}}
            false = [a for r in noms for a in r["alarms"][det]]
            fa_nom = len(false)
            false += [a for r in faults for a in r["alarms"][det]
                      if a["time"] < r["truth"]["onset"]]
            fa_pre = len(false) - fa_nom
            fa_chain = sum(a["type"] in CHAIN for a in false)
            for kind in cfg["faults"]:
                rk = [r for r in faults if r["truth"]["kind"] == kind]
                if rk:
                    d["by_type"][kind] = _fault_metrics(kind, rk, det, n, width, geometry)
            fa, hours = fa_nom + fa_pre, nominal_h + pre_h
            d["false_alarms"] = fa
            d["hours_monitored"] = hours
            d["false_alarms_per_hour"] = fa / hours if hours else None
            d["false_alarms_per_hour_ucb95"] = poisson_upper(fa) / hours if hours else None
            d["chain_false_alarms"] = fa_chain
            d["chain_false_alarms_per_hour_ucb95"] = (poisson_upper(fa_chain) / hours
                                                      if hours else None)
            d["sensor_false_alarms"] = fa - fa_chain
            d["false_alarm_points"] = sorted({f"{a.get('side')}:{a.get('point')}"
                                              for a in false})
            d["nominal_false_alarms"] = fa_nom
            d["nominal_false_alarms_per_hour_ucb95"] = (poisson_upper(fa_nom) / nominal_h
                                                        if nominal_h else None)
            # alarms whose onset came after low estimated tension (extra.low_tension): the
            # detector's own flag of a possibly slack chain, false alarms and faults' first
            d["false_alarms_low_tension"] = sum("low_tension" in a.get("extra", {})
                                                for a in false)
            firsts = [next((a for a in r["alarms"][det] if a["time"] >= r["truth"]["onset"]),
                           None) for r in faults]
            d["faults_detected"] = sum(a is not None for a in firsts)
            d["faults_first_alarm_low_tension"] = sum(
                a is not None and "low_tension" in a.get("extra", {}) for a in firsts)
            d["by_chain_state"] = {state: {
                "false_alarms": sum(len(r["alarms"][det]) for r in rs),
                "runs_with_false_alarms": sum(bool(r["alarms"][det]) for r in rs)}
                for state, rs in by_state.items()}
            d["sensor_runs_reported_as_chain"] = sum(
                m["reported_as_chain_fault"] or 0 for k, m in d["by_type"].items()
                if k in SENSOR)
            d["sensor_runs_other_sensor_alarmed"] = sum(
                m["other_sensor_alarmed"] or 0 for k, m in d["by_type"].items()
                if k in SENSOR)
            grp["detectors"][det] = d
        grp["extrapolated_mtbfa_h"] = [v["extrapolated_mtbfa_h"] for v in grp["setups"].values()]
        grp["jam_detectability"] = _jam_detectability(out, q, cfg)
        grp["physical_limits"] = _physical_limits(out, q, cfg, n)
        grp["tail_check"] = _tail_check(noms, cals, q)
        grp["held_out_mtbfa_h"] = _held_out_mtbfa(noms, cals, q)
        grp["held_out_mtbfa_pooled_h"] = _held_out_mtbfa_pooled(noms, cals, q)
        summary["groups"][str(q)] = grp
        _plots(out / "plots", q, grp, faults, n, width, geometry)
    fileio.write_text(out / "summary.json", fileio.strict_json(summary, indent=1))
    fileio.write_text(out / "summary.md", summary_markdown(summary))
    return summary


def _by_chain_state(noms: list[dict]) -> dict[str, list[dict]]:
    """Held-out nominal runs by their ground truth: ``taut``, ``slack`` (a true tension below
    the campaign's ``slack_n`` in the armed time) or ``unknown`` (results made before the
    campaign recorded it)."""
    out: dict[str, list[dict]] = {"taut": [], "slack": [], "unknown": []}
    for r in noms:
        t = r.get("truth_tension")
        out["unknown" if t is None else "slack" if t["slack"] else "taut"].append(r)
    return out


def _calibration_chain_state(out: Path, q: int) -> dict[str, Any] | None:
    """The calibration runs' ground truth over the setups of layout ``q``: how many went
    slack after arming, and their lowest true tension (N); None if no setup recorded it."""
    runs = []
    for p in sorted((out / "setups").glob(f"q{q}_*/truth.json")):
        runs += _read_json(p, "calibration ground truth")["calibration_runs"]
    if not runs:
        return None
    lows = [r["lowest_n"] for r in runs if r["lowest_n"] is not None]
    return {"runs": len(runs), "slack_runs": sum(r["slack"] for r in runs),
            "lowest_n": min(lows) if lows else None}


def _reference_setup(out: Path, q: int) -> Path | None:
    """The calibrated setup (bank and calibration written) of layout q that the summary's
    physical statements are made on: the one without model error, else the first."""
    dirs = [d for d in sorted((out / "setups").glob(f"q{q}_*"))
            if (d / "bank.npz").is_file() and (d / "calibration.json").is_file()]
    if not dirs:
        return None
    return next((d for d in dirs if d.name == _setup_id(q, 0.0)), dirs[0])


def _jam_detectability(out: Path, q: int, cfg: dict[str, Any]) -> dict[str, Any] | None:
    """:func:`chainwatch.detection.bank.jam_detectability` of the layout's setup without model
    error (else the first), on the tension channels the jam test uses (with the jam test's
    nuisance directions projected out, ``settings.jam_nuisance_rank``, if it has them)."""
    sdir = _reference_setup(out, q)
    if sdir is None:
        return None
    norm = load_calibration(sdir / "calibration.json").norm
    bank = jam_test_bank(load_bank(sdir / "bank.npz"), norm)
    factors = tuple(float(f) for f in cfg["jam_factor"])
    res = jam_detectability(bank, factors, target_mtbfa_s=cfg["target_mtbfa_s"])
    res["setup"] = sdir.name + (" (the jam test's nuisance directions projected out)"
                                if norm.get("jam_nuisance") else "")
    # over the longer spans a test of the jam's lasting change could integrate: the
    # classification span and 1 s (the jammed link moves on with the chain meanwhile, which
    # the tail ignores: on paper_lab, at 1 m/s, it crosses most of its scraper segment in 1 s)
    res["spans"] = {f"{s:g}": jam_detectability(bank, factors, target_mtbfa_s=cfg["target_mtbfa_s"],
                                                span_s=s)
                    for s in (DetectorSettings().jam_classify_s, 1.0)}
    return res


def _physical_limits(out: Path, q: int, cfg: dict[str, Any], n: int) -> dict[str, Any] | None:
    """:func:`~chainwatch.detection.limits.calibrated_limits` of the layout's setup without model
    error (else the first): its bank with the drive channels at their nominal sd."""
    sdir = _reference_setup(out, q)
    if sdir is None:
        return None
    res = calibrated_limits(load_bank(sdir / "bank.npz"), n,
                            load_calibration(sdir / "calibration.json").norm,
                            stuck_n=tuple(cfg["stuck_n"]), jam_factor=tuple(cfg["jam_factor"]),
                            kinds=tuple(k for k in CHAIN if k in cfg["faults"]),
                            target_mtbfa_s=cfg["target_mtbfa_s"])
    res["setup"] = sdir.name
    return res


def _fmt(x: Any, scale: float = 1.0, fmt: str = "{:.1f}") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return fmt.format(x * scale)


def _chain_state_lines(grp: dict[str, Any], slack_n: float | None) -> list[str]:
    """Markdown: the held-out nominal runs' false alarms apart by the chain's true state."""
    cs = grp.get("chain_state")
    if not cs or cs["taut"]["runs"] + cs["slack"]["runs"] == 0:
        return []
    below = f"{slack_n / 1e3:g} kN" if slack_n is not None else "slack_n"
    lines = [f"Ground truth of the held-out nominal runs: {cs['slack']['runs']} of "
             f"{cs['taut']['runs'] + cs['slack']['runs']} go slack (a true tension below "
             f"{below} after arming: the linear model does not hold there), "
             f"{cs['taut']['runs']} stay taut ({cs['taut']['hours']:.3f} h)"
             + (f"; {cs['unknown']['runs']} runs made before this was recorded"
                if cs["unknown"]["runs"] else "") + "."]
    cc = grp.get("chain_state_calibration")
    if cc:
        lines[-1] += (f"  Calibration runs: {cc['slack_runs']} of {cc['runs']} go slack"
                      + (f" (lowest true tension {cc['lowest_n'] / 1e3:.1f} kN)"
                         if cc["lowest_n"] is not None else "") + ".")
    lines += ["", "| detector | FA in taut runs (runs) | 95 % upper bound per taut hour | "
              "FA in slack runs (runs) |", "|---|---|---|---|"]
    hours = cs["taut"]["hours"]
    for det, d in grp["detectors"].items():
        t, sl = d["by_chain_state"]["taut"], d["by_chain_state"]["slack"]
        ucb = poisson_upper(t["false_alarms"]) / hours if hours else None
        lines.append(f"| {det} | {t['false_alarms']} ({t['runs_with_false_alarms']}) | "
                     f"{_fmt(ucb, 1, '{:.2f}')} | "
                     f"{sl['false_alarms']} ({sl['runs_with_false_alarms']}) |")
    d = grp["detectors"].get("chainwatch")
    if d and "false_alarms_low_tension" in d:
        lines += ["", f"Our detector flags {d['false_alarms_low_tension']} of its "
                  f"{d['false_alarms']} false alarms and {d['faults_first_alarm_low_tension']} "
                  f"of its {d['faults_detected']} detected faults' first alarms as coming after "
                  "low estimated tension (`extra.low_tension`: the chain may have been slack)."]
    return [*lines, ""]


def _split_cell(failed: list[str] | None) -> str:
    """The setups table's split-check cell: the tests whose tails the calibration's runs do
    not pin, "none", or "-" for a calibration made before the check."""
    if failed is None:
        return "-"
    return ", ".join(failed) if failed else "none"


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary as markdown tables (one section per q)."""
    width = summary.get("located_width", DEFAULTS["located_width"])
    lines = [f"# Campaign summary: {summary['conveyor']}", ""]
    sc = summary.get("speed_changes")
    if sc:
        lines += [f"Drive speed changes: to {sc['speed_factor'][0]:g}-{sc['speed_factor'][1]:g} "
                  f"x the steady speed over {sc['speed_ramp_s'][0]:g}-{sc['speed_ramp_s'][1]:g}"
                  f" s, every {sc['speed_change_every_s']:g} s in the held-out nominal runs and "
                  "once before each fault's onset; calibrated "
                  + ("with the same changes." if sc.get("calibration_speed_changes")
                     else "at the steady speed."), ""]
    for q, grp in summary["groups"].items():
        lines += [f"## q = {q} sensors per chain", ""]
        lines += ["| setup | arming (s) | conveyor estimate (s) | calibration (h) | energy h / "
                  "nominal max | channel h / nominal max | jam h / nominal max | breakage h / "
                  "nominal max | stuck h / nominal max | extrapolated MTBFA (h, tail fit at the "
                  "thresholds) | tails not pinned by the runs (split check) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for sid, st in grp["setups"].items():
            flag = (" (a threshold is the nominal maximum, above its tail-fit value)"
                    if st["threshold_at_nominal_max"] else "")
            glr = {name: ("off" if st.get(f"{name}_threshold") is None else
                          f"{st[f'{name}_threshold']:.1f} / {st[f'{name}_max_nominal']:.1f}")
                   for name in ("jam", "jam_long", "breakage", "stuck")}
            if st.get("jam_long_threshold") is not None:
                glr["jam"] += f"; long {glr['jam_long']}"
            lines.append(f"| {sid} | {_fmt(st['arm_time_s'], 1, '{:.2f}')} | "
                         f"{_fmt(st['settling_conveyor_estimate_s'], 1, '{:.2f}')} | "
                         f"{st['calibration_nominal_h']:.3f} | "
                         f"{st['energy_threshold']:.1f} / {st['energy_max_nominal']:.1f} | "
                         f"{st['channel_threshold']:.1f} / {st['channel_max_nominal']:.1f} | "
                         f"{glr['jam']} | {glr['breakage']} | {glr['stuck']} | "
                         f"{_fmt(st['extrapolated_mtbfa_h'], 1, '{:.3g}')}{flag} | "
                         f"{_split_cell(st.get('split_check_failed'))} |")
        lines.append("")
        if any(st.get(f"{name}_threshold") is not None for st in grp["setups"].values()
               for name in ("jam", "breakage", "stuck")):
            lines += ["The jam (and long jam, 'long'), breakage and stuck tests' thresholds and "
                      "nominal maxima are of their GLR above its nominal median "
                      "(`norm.jam_base`, ...).", ""]
        lines.append(f"Fault-free armed time: {grp['nominal_hours']:.3f} h in "
                     f"{grp['nominal_runs']} held-out nominal runs + {grp['pre_onset_hours']:.3f}"
                     " h before the fault onsets.")
        lines.append("")
        lines += ["| detector | false alarms | hours | per hour | 95 % upper bound per hour | "
                  "MTBFA 95 % lower bound (h) | chain-type FA (95 % bound per hour) | "
                  "sensor-type FA | FA side:point | sensor runs -> chain alarm | "
                  "sensor runs -> another sensor's alarm |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for det in DETECTORS:
            d = grp["detectors"][det]
            ucb = d["false_alarms_per_hour_ucb95"]
            pts = ", ".join(d["false_alarm_points"][:6]) + (
                " ..." if len(d["false_alarm_points"]) > 6 else "")
            lines.append(f"| {det} | {d['false_alarms']} | {d['hours_monitored']:.3f} | "
                         f"{_fmt(d['false_alarms_per_hour'], 1, '{:.2f}')} | "
                         f"{_fmt(ucb, 1, '{:.2f}')} | "
                         f"{_fmt(1 / ucb if ucb else None, 1, '{:.2f}')} | "
                         f"{d['chain_false_alarms']} "
                         f"({_fmt(d['chain_false_alarms_per_hour_ucb95'], 1, '{:.2f}')}) | "
                         f"{d['sensor_false_alarms']} | {pts or '-'} | "
                         f"{d['sensor_runs_reported_as_chain']} | "
                         f"{d.get('sensor_runs_other_sensor_alarmed', '-')} |")
        lines.append("")
        lines += _chain_state_lines(grp, summary.get("slack_n"))
        tc = grp.get("tail_check")
        if tc:
            hours = max(r["hours"] for r in tc)
            lines += ["False-alarm tails against the held-out nominal runs (the thresholds "
                      "extrapolate a generalised Pareto tail, never lighter than exponential, "
                      "of each test's excursion maxima fitted on the calibration runs, to the "
                      "upper confidence bound of a bootstrap over those runs): at the levels "
                      "each setup's fit expects to be exceeded 10, 3 and 1 times in its "
                      "held-out time, and at its threshold, "
                      "the excursions expected and seen, summed over the setups "
                      f"({hours:.3f} h). More seen than expected: a tail fitted too light, the "
                      "extrapolated MTBFA too long.", "",
                      "| test | level | expected | seen |", "|---|---|---|---|"]
            for r in tc:
                lines.append(f"| {r['test']} | {r['level']} | {r['expected']:.2f} | "
                             f"{r['observed']} |")
            lines.append("")
            hm = grp.get("held_out_mtbfa_h") or {}
            if hm:
                lines += ["Fitted on the held-out runs alone (a generalised Pareto tail above "
                          "the same base levels, every test), the mean time between false "
                          "alarms at the thresholds: " + ", ".join(
                              f"{sid} {_fmt(v, 1, '{:.3g}')} h" for sid, v in hm.items())
                          + ".", ""]
            hp = grp.get("held_out_mtbfa_pooled_h")
            if hp is not None:
                lines += ["Fitted on the held-out runs of all the layout's setups together "
                          "(each setup's excesses in units of its threshold above its base "
                          f"level): {hp:.3g} h between false alarms of a setup.", ""]
        if not any(grp["detectors"][d]["by_type"] for d in DETECTORS):
            continue
        lines.append(f"Located: the first alarm's point range spans <= {width} points; "
                     "'within +-3' is over the located alarms of the right type, "
                     "'(all)' over every alarm of the right type that names a point; "
                     "'range holds truth': the range (an arc of the ring) contains the true "
                     "point. The true point of a chain fault is where its link or scraper, "
                     "moving on with the chain, is at the onset the alarm states.")
        lines.append("")
        lines.append("| detector | fault | runs | detected | delay median (ms) | delay p95 (ms)"
                     " | class. acc. | side acc. | located | loc. within +-3 | (all) "
                     "| range holds truth | sensor->chain | sensor->other sensor |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for det in DETECTORS:
            d = grp["detectors"][det]
            for kind, m in d["by_type"].items():
                lines.append(
                    f"| {det} | {kind} | {m['runs']} | {m['detection_rate'] * 100:.0f} % | "
                    f"{_fmt(m['delay_median_s'], 1e3)} | {_fmt(m['delay_p95_s'], 1e3)} | "
                    f"{_fmt(m['classification_accuracy'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['side_accuracy'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['located_fraction'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['location_within_3'], 100, '{:.0f} %')} | "
                    f"{_fmt(m['location_within_3_all'], 100, '{:.0f} %')} | "
                    f"{_fmt(m.get('range_covers_truth'), 100, '{:.0f} %')} | "
                    f"{_fmt(m['reported_as_chain_fault'], 1, '{:.0f}')} | "
                    f"{_fmt(m.get('other_sensor_alarmed'), 1, '{:.0f}')} |")
        ours = grp["detectors"]["chainwatch"]["by_type"]
        errs = {k: ours[k].get("location_errors") for k in CHAIN if k in ours}
        if sum(len(v or []) for v in errs.values()):
            pooled = np.concatenate([np.asarray(v, dtype=float) for v in errs.values() if v])
            lines += ["", "All located chain faults (chainwatch; "
                      + ", ".join(f"{k} {len(v or [])}" for k, v in errs.items())
                      + f"): {np.mean(pooled <= 3) * 100:.0f} % within +-3 points "
                      f"({int(np.sum(pooled <= 3))} / {pooled.size})."]
        jam = ours.get("jam")
        if jam:
            lines += ["", "Jam detection rate by stiffness factor (chainwatch): " + ", ".join(
                f"x{k}: {v * 100:.0f} %" for k, v in sorted(jam["detection_by_severity"].items()))]
        jd = grp.get("jam_detectability")
        if jd:
            shares = ", ".join(f"{k}: {v['share'] * 100:.0f} %" for k, v in jd.items()
                               if k.startswith("x"))
            lines += ["", f"Jam physical detectability ({jd['setup']}): share of the jam "
                      f"positions whose noise-free GLR energy over {jd['window_s'] * 1e3:.0f} ms "
                      f"reaches lambda* = {jd['lambda_star']:.1f}, the level an ideal matched "
                      f"filter over all {jd['hypotheses']} jam hypotheses needs for the target "
                      f"false-alarm rate: {shares}."]
            for span, d in jd.get("spans", {}).items():
                shares = ", ".join(f"{k}: {v['share'] * 100:.0f} %" for k, v in d.items()
                                   if k.startswith("x"))
                lines.append(f"Over {float(span) * 1e3:.0f} ms of its lasting change (the "
                             f"signature continued by its tail): {shares}.")
        pl = grp.get("physical_limits")
        if pl and pl["rows"]:
            lines += ["", *limits_markdown(pl, pl["setup"])]
        lines.append("")
    return "\n".join(lines) + "\n"


def _save_png(fig: Any, path: Path) -> None:
    """Save ``fig`` as a PNG at ``path`` atomically (:mod:`chainwatch.fileio`) and close it."""
    try:
        with fileio.atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        _pyplot().close(fig)


def _plots(pdir: Path, q: int, grp: dict[str, Any], faults: list[dict], n: int,
           width: int, geometry: tuple[float, float]) -> None:
    plt = _pyplot()
    dets = grp["detectors"]
    kinds = list(dets["chainwatch"]["by_type"])
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(3.2 * max(len(kinds), 1), 3),
                             constrained_layout=True, squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=False):
        for det in DETECTORS:
            m = dets[det]["by_type"].get(kind)
            dl = np.sort(np.array(m["delays"] if m else [])) * 1e3
            if dl.size:
                ax.step(dl, np.arange(1, dl.size + 1) / m["runs"], where="post", label=det)
        ax.set_title(kind, fontsize=9)
        ax.set_xscale("symlog", linthresh=10)
        ax.set_xlabel("delay (ms)")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("fraction detected")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=7)
    _save_png(fig, pdir / f"delay_ecdf_q{q}.png")
    # confusion matrix of our detector
    labels = ["breakage", "jam", "stuck", "sensor", "missed"]
    true_l = ["breakage", "jam", "stuck", "sensor"]
    cm = np.zeros((len(true_l), len(labels)))
    errs = []
    for r in faults:
        t = r["truth"]
        want = "sensor" if t["kind"].startswith("sensor") else t["kind"]
        post = [a for a in r["alarms"]["chainwatch"] if a["time"] >= t["onset"]]
        got = post[0]["type"] if post else "missed"
        cm[true_l.index(want), labels.index(got)] += 1
        if post and got == want and want != "sensor" and is_located(post[0], n, width - 1):
            errs.append(ring_distance(int(post[0]["point"]),
                                   _truth_point(t, post[0], n, geometry), n))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5), constrained_layout=True)
    a1.imshow(cm, cmap="Blues")
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            a1.text(j, i, f"{cm[i, j]:.0f}", ha="center", va="center", fontsize=8)
    a1.set_xticks(range(len(labels)), labels, fontsize=8)
    a1.set_yticks(range(len(true_l)), true_l, fontsize=8)
    a1.set_xlabel("reported")
    a1.set_ylabel("true")
    a1.set_title(f"chainwatch confusion matrix, q = {q}")
    if errs:
        a2.hist(errs, bins=np.arange(-0.5, max(errs) + 1.5, 1))
    a2.axvline(3.5, color="tab:red", ls="--", label="+-3 points")
    a2.set_xlabel("location error (contact points)")
    a2.set_ylabel(f"located chain faults (range <= {width} points)")
    a2.legend(fontsize=8)
    a2.set_title("location error")
    _save_png(fig, pdir / f"confusion_location_q{q}.png")
    # every detector side by side: detection rate per fault type, false alarms with bound
    fig, (b1, b2) = plt.subplots(1, 2, figsize=(11, 3.5), constrained_layout=True,
                                 gridspec_kw={"width_ratios": [3, 1]})
    x = np.arange(len(kinds))
    bw = 0.8 / len(DETECTORS)
    for i, det in enumerate(DETECTORS):
        rates = [dets[det]["by_type"][k]["detection_rate"] for k in kinds]
        b1.bar(x + (i - (len(DETECTORS) - 1) / 2) * bw, rates, bw, label=det)
    b1.set_xticks(x, kinds, fontsize=7, rotation=20)
    b1.set_ylabel("detection rate")
    b1.set_ylim(0, 1.05)
    b1.legend(fontsize=7)
    b1.set_title(f"q = {q}: detection (first alarm after the onset, any type)", fontsize=9)
    for i, det in enumerate(DETECTORS):
        d = dets[det]
        if d["hours_monitored"]:
            b2.errorbar([i], [d["false_alarms_per_hour"]], fmt="o",
                        yerr=[[0.0], [d["false_alarms_per_hour_ucb95"]
                                      - d["false_alarms_per_hour"]]], capsize=4)
    b2.axhline(1 / 24, color="tab:red", ls="--", lw=1, label="1 per 24 h")
    b2.set_xticks(range(len(DETECTORS)), DETECTORS, fontsize=7, rotation=20)
    b2.set_ylabel("false alarms per hour (95 % upper bound)")
    b2.set_yscale("symlog", linthresh=0.01)
    b2.set_ylim(bottom=0.0)
    b2.legend(fontsize=7)
    b2.set_title(f"{dets['chainwatch']['hours_monitored']:.2f} h fault-free", fontsize=9)
    _save_png(fig, pdir / f"detectors_q{q}.png")
