"""Chain-fault detection, classification and location.

In layers, each importing only its own or lower ones: residual streams and plain data
(:mod:`.residuals` whitened innovations, :mod:`.streams` drive residuals and whitening,
:mod:`.settings`, :mod:`.alarms`); test statistics (:mod:`.bank` hypothesis signatures and
windowed GLR, :mod:`.baselines` the paper's trend rule, zero-speed switch, overload trip);
calibration (:mod:`.calibration` thresholds for a target mean time between false alarms,
:mod:`.training` the prototype runs it needs, :mod:`.model_bank`, :mod:`.limits`); the
detector (:mod:`.detector`: sequential tests and classification); the services
(:mod:`.service`, :mod:`.default_calibration`, :mod:`.notes`); :mod:`.campaign` (Monte Carlo
on Dask) and :mod:`.reproduce`; the command line (:mod:`.cli`, :mod:`.commands`).  The names
below are imported on first use.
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
