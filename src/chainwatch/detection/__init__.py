"""Chain-fault detection, classification and location (GitHub issue 5).

:mod:`.residuals` (whitened innovations), :mod:`.bank` (hypothesis signatures, windowed GLR),
:mod:`.detector` (sequential tests and classification), :mod:`.calibration` (thresholds for a
target mean time between false alarms), :mod:`.alarms` (JSON-lines events), :mod:`.baselines`
(the paper's trend rule, zero-speed switch, overload trip), :mod:`.campaign` (Monte Carlo on
Dask) and :mod:`.cli`.  The names below are imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chainwatch import lazy_exports

if TYPE_CHECKING:
    from chainwatch.detection.alarms import Alarm, read_alarms, write_alarms
    from chainwatch.detection.calibration import Calibration, calibrate, load_calibration
    from chainwatch.detection.detector import DetectionResult, Detector
    from chainwatch.detection.settings import DetectorSettings

__all__ = ["Alarm", "Calibration", "DetectionResult", "Detector", "DetectorSettings",
           "calibrate", "load_calibration", "read_alarms", "write_alarms"]

_EXPORTS = {
    "Alarm": "chainwatch.detection.alarms",
    "read_alarms": "chainwatch.detection.alarms",
    "write_alarms": "chainwatch.detection.alarms",
    "Calibration": "chainwatch.detection.calibration",
    "calibrate": "chainwatch.detection.calibration",
    "load_calibration": "chainwatch.detection.calibration",
    "DetectionResult": "chainwatch.detection.detector",
    "Detector": "chainwatch.detection.detector",
    "DetectorSettings": "chainwatch.detection.settings",
}

__getattr__ = lazy_exports(__name__, _EXPORTS, globals())
