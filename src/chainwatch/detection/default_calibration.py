"""The simulation-based start: a detector calibrated on nominal prototype simulations of a conveyor
description, for ``chainwatch detect`` without ``--calibration``.

It is not a deployment calibration: its thresholds are fitted on the prototype's running, not on
the face's. The plan (:func:`default_plan`) follows the conveyor: each nominal run lasts twice
the conveyor's settling estimate plus two arming windows (so the arming can be measured on its
stationary second half), at least ``MIN_RUN_S``, at most ``MAX_RUN_S``. A single chain's
hypothesis bank comes from its model (:mod:`chainwatch.detection.model_bank`, with its settings
:func:`~chainwatch.detection.model_bank.model_settings`); a twin chain's from the training
prototype, its positions spaced so that its training runs stay within ``TRAINING_BUDGET_BODY_S``
(:func:`~chainwatch.detection.training.bank_step_within`). The result is cached on disk
(:func:`cache_dir`), keyed by the description, the layout, the sample rate, the settings, the
plan, the package version and sources and the bank version; written atomically and checked when
read (values, the bank's SHA-256, the key), and recomputed when a cached file is not usable.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import chainwatch
from chainwatch.cache import CACHE_ENV
from chainwatch.cache import cache_dir as cache_root
from chainwatch.conveyor import Conveyor
from chainwatch.detection.bank import BANK_VERSION
from chainwatch.detection.calibration import (
    ARM_WINDOW_S,
    FALLBACK_TIME_CONSTANTS,
    calibrate,
    load_calibrated_bank,
    load_calibration,
    settling_estimate_s,
)
from chainwatch.detection.detector import Detector
from chainwatch.detection.model_bank import build_model_bank, model_settings
from chainwatch.detection.settings import DetectorSettings
from chainwatch.detection.training import bank_step_within, build_bank, nominal_recordings
from chainwatch.errors import ChainwatchError, ConfigError

__all__ = ["CACHE_ENV", "DefaultPlan", "cache_dir", "cache_key", "default_detector",
           "default_plan", "start_notice"]

#: Environment variable naming the cache folder (default ``~/.cache/chainwatch``).
#: Format of the cached files; a change makes every older entry a miss.
CACHE_FORMAT = 1
#: Nominal runs of the simulation-based start and their shortest and longest length (s).
RUNS = 4
MIN_RUN_S = 20.0
MAX_RUN_S = 120.0
#: Training budget of the bank (prototype bodies x simulated seconds over its runs): what
#: paper_lab's bank at every third point costs up to 2.5 s arming (4.6e5 at 1.70 s); the
#: prototype runs ~7e3 body-seconds per CPU second (oracle datasheet, n = 146: 80 s of CPU for
#: the whole start, 5.0e5 of them in the bank).
TRAINING_BUDGET_BODY_S = 6.0e5
#: Finest spacing of the bank's positions (points).
LEAST_BANK_STEP = 3
#: First seed of the nominal simulations.
SEED = 1000


@dataclass(frozen=True)
class DefaultPlan:
    """How the simulation-based start is made: ``runs`` nominal simulations of ``run_s``
    seconds each (seeds from ``seed``), a bank no finer than ``least_bank_step`` points within
    ``training_budget_body_s``, its training simulated on ``workers`` threads."""

    runs: int
    run_s: float
    seed: int
    least_bank_step: int
    training_budget_body_s: float
    workers: int

    def key_fields(self) -> dict[str, Any]:
        """What the result depends on (the worker count does not change it)."""
        d = asdict(self)
        d.pop("workers")
        return d


def default_plan(conveyor: Conveyor, workers: int | None = None) -> DefaultPlan:
    """The plan for ``conveyor``: run length 2 x (settling estimate + 2 arming windows),
    rounded up to whole seconds, within [``MIN_RUN_S``, ``MAX_RUN_S``].

    The settling estimate is the conveyor model's (ramp + 3 damping time constants of the
    slowest elastic mode, :func:`~chainwatch.detection.calibration.settling_estimate_s`): it
    leaves out the damping of the drives and the coal, so it is late, and a run twice as long
    has its measured settling well inside its first half.
    """
    est = settling_estimate_s(conveyor, FALLBACK_TIME_CONSTANTS)
    run_s = min(MAX_RUN_S, max(MIN_RUN_S, math.ceil(2.0 * (est + 2.0 * ARM_WINDOW_S))))
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    return DefaultPlan(runs=RUNS, run_s=float(run_s), seed=SEED,
                       least_bank_step=LEAST_BANK_STEP,
                       training_budget_body_s=TRAINING_BUDGET_BODY_S, workers=int(workers))


def cache_dir() -> Path | None:
    """The folder of cached simulation-based starts: ``default-calibrations`` in the cache
    folder of :func:`chainwatch.cache.cache_dir`; None when the cache is off."""
    base = cache_root()
    return None if base is None else base / "default-calibrations"


def code_digest() -> str:
    """SHA-256 (hex) of the package's Python sources: a cached start made by other code is
    another entry, whatever the version number says."""
    h = hashlib.sha256()
    root = Path(chainwatch.__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def cache_key(conveyor: Conveyor, sensors: dict[str, list[int]], dt: float, settings: Any,
              plan: DefaultPlan) -> str:
    """SHA-256 (hex) of everything the simulation-based start depends on: the full
    description, the sensor layout, the sample interval, the detector settings, the plan, the
    package version and sources (:func:`code_digest`), the bank and cache format versions."""
    text = json.dumps({
        "format": CACHE_FORMAT, "chainwatch": chainwatch.__version__, "bank": BANK_VERSION,
        "code": code_digest(),
        "conveyor": conveyor.spec.model_dump(mode="json"),
        "sensors": {s: [int(p) for p in v] for s, v in sorted(sensors.items()) if v},
        "dt_s": float(dt).hex(), "settings": settings.as_json(), "plan": plan.key_fields(),
    }, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def start_notice(conveyor: Conveyor, plan: DefaultPlan) -> str:
    """The line saying what a simulation-based start is and how to calibrate on the face."""
    return (f"note: no --calibration: a simulation-based start, not a deployment calibration: "
            f"the detector is calibrated on {plan.runs} nominal simulations of "
            f"'{conveyor.name}' ({plan.runs} x {plan.run_s:g} s of chainwatch's own prototype, "
            "coal-load swings) and its fault signatures "
            + ("from the conveyor's model" if conveyor.spec.num_chains == 1
               else "on a training prototype")
            + ", not on this face's running; its false-alarm rate holds for the prototype, "
            "not for the face. "
            "For a deployment: record fault-free running of the face (an hour, its usual "
            "loads and speeds), `chainwatch calibrate CONVEYOR nominal*.parquet --out "
            "cal.json`, then `chainwatch detect ... --calibration cal.json`")


def _load_cached(path: Path, key: str, conveyor: Conveyor, sensors: dict[str, list[int]],
                 dt: float):
    """The cached calibration and bank at ``path``, checked; ``None`` when absent."""
    if not path.is_file():
        return None
    cal = load_calibration(path)
    if cal.extra.get("default_calibration_key") != key:
        raise ConfigError("its key is not this setup's")
    cal.check(conveyor, sensors, dt)
    return cal, load_calibrated_bank(cal, path, note=lambda _: None)


def default_detector(conveyor: Conveyor, sensors: dict[str, list[int]], dt: float, *,
                     note: Callable[[str], None], progress: bool = True,
                     use_cache: bool = True, workers: int | None = None):
    """A detector calibrated on nominal prototype simulations of ``conveyor`` (the
    simulation-based start), from the cache when it holds this setup.

    ``note`` receives the lines a user must see (the notice that this is not a deployment
    calibration, where the cache is, a cached file that was not usable).  Returns the
    :class:`~chainwatch.detection.detector.Detector`, its calibration and bank set.
    """
    plan = default_plan(conveyor, workers)
    # a single chain's fault signatures come from its model (as `chainwatch calibrate`'s
    # --bank-source auto), a twin chain's from the training prototype
    model = conveyor.spec.num_chains == 1
    settings = DetectorSettings(**(model_settings(conveyor, sensors) if model else {}))
    key = cache_key(conveyor, sensors, dt, settings, plan)
    label = re.sub(r"[^A-Za-z0-9_.-]", "_", conveyor.name)[:40].lstrip(".") or "conveyor"
    folder = cache_dir()
    use_cache = use_cache and folder is not None
    path = (folder or Path()) / f"{label}-{key[:20]}.json"
    note(start_notice(conveyor, plan))
    if use_cache:
        try:
            got = _load_cached(path, key, conveyor, sensors, dt)
        except (ChainwatchError, OSError, ValueError) as exc:
            note(f"note: the cached simulation-based start {path} is not usable ({exc}); "
                 "recomputing it")
            got = None
        if got is not None:
            cal, bank = got
            det = Detector.from_calibration(conveyor, sensors, dt, cal, bank)
            note(f"note: simulation-based start read from the cache {path}")
            return det
    det = Detector(conveyor, sensors, dt, settings=settings)
    rate = 1.0 / dt

    def bank(d: Detector):
        if model:
            return build_model_bank(d, progress=progress)
        step = bank_step_within(conveyor, d.sensors, rate, d.arm_time_s,
                                plan.training_budget_body_s, least=plan.least_bank_step)
        return build_bank(d, step=step, onset_s=d.arm_time_s, progress=progress,
                          workers=plan.workers)

    calibrate(det, nominal_recordings(conveyor, sensors, plan.runs, plan.run_s, seed=plan.seed,
                                      rate_hz=rate), progress=progress, bank=bank)
    det.calibration.extra["default_calibration_key"] = key
    det.calibration.extra["default_calibration_plan"] = plan.key_fields()
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            det.calibration.save_with_bank(path, det.raw_bank)
            note(f"note: simulation-based start cached in {path} (set {CACHE_ENV} to move it)")
        except OSError as exc:
            note(f"note: could not cache the simulation-based start in {path} ({exc}); the "
                 f"next call recomputes it (set {CACHE_ENV} to a writable folder)")
    return det
