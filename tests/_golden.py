"""The golden detection set: 36 recordings of chainwatch's own prototype and their alarms.

paper_lab with q = 15 and q = 3 sensors a chain on both chains; per layout 5 breakages, 3 stuck
scrapers, 2 jams, 4 sensor faults (bias, drift, stuck, dropout) and 2 nominal runs, and 2 runs
of a plant whose stiffness, chain friction and pretension differ from the description (model
error). Each recording is simulated from its seed, so only the alarms are stored
(``tests/golden/alarms.json``). The detectors are those of :func:`paper_lab_detector`.

``python tests/_golden.py`` writes the file anew; do so only when a change is meant to change
the alarms, and say why in the commit.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).resolve().parent / "golden" / "alarms.json"

#: Fault specifications; ``{s}`` is the layout's first sensor.
FAULTS = (
    "breakage:left:37@3.01", "breakage:right:100@3.21", "breakage:left:5@3.11",
    "breakage:right:140@3.31", "breakage:left:73@3.05",
    "stuck:left:20@3.01:30kN", "stuck:right:90@3.11:50kN", "stuck:left:120@3.21:20kN",
    "jam:left:19@3.01:x2", "jam:right:60@3.11:x1.5",
    "sensor-bias:left:{s}@3.01:20kN", "sensor-drift:right:{s}@3.01:50kN/s",
    "sensor-stuck:left:{s}@3.01", "sensor-dropout:right:{s}@3.01",
)
#: Model error of the "off" plant: stiffness, chain friction and pretension factors.
OFF_PLANT = {"axial_stiffness_n": 1.10, "chain_trough": 0.90, "pretension_n": 1.05}
#: Alarm fields compared; floats to 1e-9 relative.
KEYS = ("type", "subtype", "side", "point", "point_low", "point_high", "time", "onset",
        "severity", "severity_unit", "confidence", "detector")


def specs() -> list[dict[str, Any]]:
    """Every golden recording: name, layout q, duration (s), noise seed, faults, plant."""
    out = []
    for q in (15, 3):
        for i, f in enumerate(FAULTS):
            out.append({"name": f"q{q}_f{i}", "q": q, "duration": 4.5, "seed": 40 + i,
                        "faults": [f], "plant": "description"})
        for i in range(2):
            out.append({"name": f"q{q}_nominal{i}", "q": q, "duration": 8.0, "seed": 20 + i,
                        "faults": [], "plant": "description"})
        out.append({"name": f"q{q}_off_break", "q": q, "duration": 4.5, "seed": 60,
                    "faults": ["breakage:left:50@3.01"], "plant": "off"})
        out.append({"name": f"q{q}_off_nominal", "q": q, "duration": 8.0, "seed": 61,
                    "faults": [], "plant": "off"})
    return out


def paper_lab_detector(q: int):
    """paper_lab detector with q sensors a chain, calibrated on 4 x 20 s nominal runs (coal
    0-150 kg/m) with a coarse hypothesis bank (:func:`bank_kw`); the runs and the bank are
    those of the test process (:func:`_shared.nominal_runs`, :func:`_shared.shared_bank`)."""
    from _shared import nominal_runs, shared_bank
    from chainwatch.conveyor import load_conveyor
    from chainwatch.detection.calibration import calibrate
    from chainwatch.detection.campaign import layout
    from chainwatch.detection.detector import Detector

    conv = load_conveyor("paper_lab")
    pts = layout(conv.n, q)
    d = Detector(conv, {"left": pts, "right": pts}, 1e-3)
    calibrate(d, nominal_runs(conv, d.sensors, 4, 20.0, coal_kg_per_m=(0.0, 150.0)),
              bank=lambda d: shared_bank(d, **bank_kw()))
    return d


def bank_kw() -> dict[str, Any]:
    """The golden detectors' bank: :func:`chainwatch.detection.training.build_bank` keywords (every
    4th position, 40 samples, two scraper phases)."""
    from chainwatch.detection.training import TrainingConfig

    return {"step": 4, "window": 40, "training": TrainingConfig(phases=2)}


def _plant(conv, plant: str):
    from chainwatch.conveyor import Conveyor

    if plant == "description":
        return conv
    d = conv.spec.model_dump()
    d["chain"]["axial_stiffness_n"] *= OFF_PLANT["axial_stiffness_n"]
    d["friction"]["chain_trough"] *= OFF_PLANT["chain_trough"]
    d["tension"]["pretension_n"] *= OFF_PLANT["pretension_n"]
    return Conveyor.from_dict(d)


def recording(spec: dict[str, Any], det):
    """The recording of ``spec`` for the sensors of ``det``."""
    from chainwatch.prototype import simulate

    first = det.sensors["left"][0]
    faults = [f.format(s=first) for f in spec["faults"]]
    return simulate(_plant(det.conveyor, spec["plant"]), spec["duration"], 1000.0,
                    spec["seed"], sensors=det.sensors, faults=faults)


def alarm_fields(alarms) -> list[dict[str, Any]]:
    """The compared fields of each alarm (JSON values)."""
    return [{k: a.as_json().get(k) for k in KEYS} for a in alarms]


def differences(got: list[dict[str, Any]], want: list[dict[str, Any]]) -> list[str]:
    """What differs between two alarm lists, one line a field (empty if the same)."""
    if len(got) != len(want):
        return [f"{len(got)} alarm(s) against {len(want)}: "
                f"{[(a['type'], a['side'], a['point'], a['time']) for a in got]} against "
                f"{[(a['type'], a['side'], a['point'], a['time']) for a in want]}"]
    out = []
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        for k in KEYS:
            x, y = g.get(k), w.get(k)
            if isinstance(x, float) and isinstance(y, float):
                same = math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12)
            else:
                same = x == y
            if not same:
                out.append(f"alarm {i} {k}: {x!r} against {y!r}")
    return out


def main() -> int:
    detectors: dict[int, Any] = {}
    result = {}
    for spec in specs():
        q = spec["q"]
        if q not in detectors:
            print(f"calibrating q = {q}", file=sys.stderr, flush=True)
            detectors[q] = paper_lab_detector(q)
        det = detectors[q]
        res = det.run(recording(spec, det))
        result[spec["name"]] = {"spec": spec, "alarms": alarm_fields(res.alarms)}
        print(f"{spec['name']}: {[(a.type, a.side, a.point, a.time) for a in res.alarms]}",
              file=sys.stderr, flush=True)
    GOLDEN.parent.mkdir(exist_ok=True)
    tmp = GOLDEN.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    tmp.replace(GOLDEN)
    print(f"wrote {GOLDEN} ({len(result)} recordings)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
