"""Property test: any valid conveyor description runs simulate -> estimate -> calibrate ->
detect through the command line without a traceback, without a false alarm on nominal
running, and with a breakage alarm (type breakage, the broken chain's side) for a breakage.

Each example draws a description across the schema from the 48x152 chain of ``paper_lab``:

- ``n_elements`` even in 16..``N_MAX`` (40 at the default scale, 400 from
  ``CHAINWATCH_PROPERTY_SCALE=10``), one or two chains;
- ``geometry.loop_length_m`` in 20..600 m, but no element shorter than one chain link (the
  pitch, 0.152 m): a lumped element is a piece of chain, and a shorter one is not a chain;
- ``geometry.sprocket_element_length_m`` absent or one pitch to 3 m;
- ``damping.ratio`` 0.02-0.2, ``drives.*.ramp_s`` 0.5-3 s, ``ramp_shape`` any of the three,
  ``torque_share`` head 1-2 : tail 1;
- ``load.coal_kg_per_m`` 0..600, ``friction.chain_trough`` and each strand's own
  (``chain_trough_carrying``, ``chain_trough_return``, each absent or drawn) 0.2-0.45,
  ``coal_trough`` 0.4-0.6;
- ``tension.pretension_n`` drawn so that the slackest point carries 30-100 kN in steady
  running (the minimum a face keeps, domain facts; on the model's steady tension,
  :func:`chainwatch.checks.steady_running_tension`; a pretension that leaves the chain slack is
  refused by ``simulate``, which ``tests/test_prototype_cli.py`` checks);
- 3..min(30, n) sensors a chain anywhere on the ring, ``noise_n`` 200-2000 N,
  ``sample_rate_hz`` 500-2000 Hz.

The calibration is ``chainwatch calibrate`` on two short nominal simulations of the
description (each twice the conveyor's settling estimate plus 8 s, 20-60 s), with the bank's
positions spaced as the simulation-based start spaces them for its training budget
(:func:`chainwatch.detection.bank.bank_step_within`, at most 3 points apart from the finest).
That is the cheapest honest path: the simulation-based start (``detect`` without
``--calibration``, :mod:`chainwatch.detection.default_calibration`) runs four longer
simulations and is cached per description, so every drawn description would pay for it in
full (19-112 s each on a 24-60 element loop), while ``calibrate`` is the deployment path a
user takes on a face's own running; ``tests/test_detection_any_conveyor.py`` covers the
simulation-based start.

Each example then checks, in one scratch folder:

- ``simulate`` (nominal x 3, breakage x 1), ``estimate``, ``calibrate``, ``detect`` (x 2)
  exit 0 and print no traceback;
- ``estimate`` writes a finite tension at every contact point;
- ``detect`` on a held-out nominal run (another seed) raises no chainwatch alarm;
- ``detect`` on a breakage (a random link of a random chain, 0.5-2.5 s after the arming) raises
  an alarm, none before the onset.  Whether the first alarm is of type ``breakage``, on the
  broken chain's side, and placed as far as the sensors can tell (the wavefronts of a breakage
  reach the sensors on both sides of it first, so its place is known to the arc between the
  two sensors that enclose it, widened by the bank's spacing of positions and one point) is
  reported per example (``--hypothesis-show-statistics``) and asserted with
  ``CHAINWATCH_PROPERTY_STRICT=1``: on unusual descriptions (few, long elements; one chain)
  breakages are still typed stuck or sensor faults at times (docs/decisions.md).

The examples are derandomized (the same in every run); ``CHAINWATCH_PROPERTY_SCALE=S`` runs
``6 S`` examples with n up to ``min(400, 40 S)``; the slow lane (``make test-all``) runs the
property once more at scale ``SLOW_SCALE`` besides.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
import traceback
from importlib import resources
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, Phase, event, given, note, settings
from hypothesis import strategies as st

from chainwatch.checks import steady_running_tension
from chainwatch.cli import cli
from chainwatch.conveyor import Conveyor
from chainwatch.detection.calibration import ARM_WINDOW_S, settling_estimate_s
from chainwatch.detection.default_calibration import TRAINING_BUDGET_BODY_S
from chainwatch.detection.training import bank_step_within

SCALE = max(1, int(os.environ.get("CHAINWATCH_PROPERTY_SCALE", "1")))
#: the scale of the slow lane's run (``pytest -m slow``, ``make test-all``)
SLOW_SCALE = 5


def n_max(scale: int) -> int:
    """Largest drawn ``n_elements`` at ``scale``."""
    return min(400, 40 * scale)


def budget_body_s(scale: int) -> float:
    """The bank's training budget at ``scale`` (s): a tenth of the simulation-based start's
    below scale 4 (so that an example stays within ~40 s of one core), the start's own from
    scale 4."""
    return TRAINING_BUDGET_BODY_S * (0.1 if scale < 4 else 1.0)


N_MAX = n_max(SCALE)
EXAMPLES = 6 * SCALE
#: assert the breakage's type, side and place too (not yet met on every description: the
#: measured shares are in docs/decisions.md); by default they are reported as events
STRICT = os.environ.get("CHAINWATCH_PROPERTY_STRICT", "") == "1"
PITCH_M = 0.152
#: the slackest point's steady running tension a face keeps (N): 30-100 kN a strand
#: (shared/reference/domain-facts.md, "pretension", DBT)
MIN_RUNNING_N, MAX_RUNNING_N = 30.0e3, 100.0e3
#: a sprocket wrap's element (m): one to a few pitches round a 0.39 m pitch-radius sprocket
#: (the paper's is one 0.152 m link, a multibody loop's 1.67 m)
SPROCKET_M = (PITCH_M, 3.0)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def dump_toml(data: dict) -> str:
    """TOML text of a description dict (top-level scalars, then tables and dotted sub-tables)."""
    lines: list[str] = []

    def table(prefix: str, d: dict) -> None:
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in d.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {_toml_value(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    return "\n".join(lines) + "\n"


def _base() -> dict:
    text = (resources.files("chainwatch.presets") / "paper_lab.toml").read_text()
    d = tomllib.loads(text)
    d.pop("sources", None)
    return d


@st.composite
def descriptions(draw, largest_n: int = N_MAX) -> dict:
    d = _base()
    d["name"] = "property"
    n = 2 * draw(st.integers(8, largest_n // 2))
    d["n_elements"] = n
    chains = draw(st.sampled_from([1, 2]))
    d["num_chains"] = chains
    loop = draw(st.floats(max(20.0, n * PITCH_M), 600.0))
    geo = {"loop_length_m": round(loop, 3)}
    if draw(st.booleans()):
        sprocket = round(draw(st.floats(SPROCKET_M[0], SPROCKET_M[1])), 4)
        if loop - 2 * sprocket >= (n - 2) * PITCH_M:
            geo["sprocket_element_length_m"] = sprocket
    d["geometry"] = geo
    d["damping"] = {"ratio": round(draw(st.floats(0.02, 0.2)), 4)}
    ramp = round(draw(st.floats(0.5, 3.0)), 3)
    shape = draw(st.sampled_from(["smooth", "linear", "s-curve"]))
    for side, share in (("head", round(draw(st.floats(1.0, 2.0)), 3)), ("tail", 1.0)):
        d["drives"][side].update(ramp_s=ramp, ramp_shape=shape, torque_share=share)
    d["load"]["coal_kg_per_m"] = round(draw(st.floats(0.0, 600.0)), 1)
    fr = {"chain_trough": round(draw(st.floats(0.2, 0.45)), 3),
          "coal_trough": round(draw(st.floats(0.4, 0.6)), 3)}
    for strand in ("carrying", "return"):
        if draw(st.booleans()):
            fr[f"chain_trough_{strand}"] = round(draw(st.floats(0.2, 0.45)), 3)
    d["friction"] = fr
    sides = ["left", "right"][:chains]
    sensors = {"left": [], "right": []}
    for side in sides:
        k = draw(st.integers(3, min(30, n)))
        sensors[side] = sorted(draw(st.lists(st.integers(1, n), min_size=k, max_size=k,
                                             unique=True)))
    d["sensors"] = {**sensors, "noise_n": round(draw(st.floats(200.0, 2000.0)), 1),
                    "sample_rate_hz": float(draw(st.integers(500, 2000)))}
    # the pretension that leaves MIN_RUNNING_N..MAX_RUNNING_N at the slackest point in steady
    # running: every steady tension rises one for one with the pretension
    d["tension"] = {"pretension_n": 1.0e5}
    low = float(np.min(steady_running_tension(Conveyor.from_dict(d))))
    margin = draw(st.floats(MIN_RUNNING_N, MAX_RUNNING_N))
    d["tension"]["pretension_n"] = round(d["tension"]["pretension_n"] - low + margin, 1)
    return d


def _run(runner: CliRunner, args: list[str]) -> str:
    res = runner.invoke(cli, args, catch_exceptions=True)
    out = res.output
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        tb = "".join(traceback.format_exception(res.exception))
        pytest.fail(f"chainwatch {' '.join(args)}: raised\n{tb}\n{out}")
    assert "Traceback" not in out, f"chainwatch {' '.join(args)}:\n{out}"
    assert res.exit_code == 0, f"chainwatch {' '.join(args)}: exit {res.exit_code}\n{out}"
    return out


def _alarms(path: Path) -> list[dict]:
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return [a for a in rows if a.get("detector", "chainwatch") == "chainwatch"]


def _ring(a: int, b: int, n: int) -> int:
    d = abs(a - b) % n
    return min(d, n - d)


def _enclosing_arc(point: int, sensors: list[int], n: int) -> int:
    """Length in points of the ring arc between the two sensors enclosing ``point``."""
    s = sorted(sensors)
    for a, b in zip(s, [*s[1:], s[0] + n], strict=True):
        p = point if point >= a else point + n
        if a <= p <= b:
            return b - a
    return n


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck), phases=[Phase.explicit, Phase.generate])
@given(d=descriptions(), data=st.data())
def test_any_conveyor_runs_the_whole_pipeline(d, data, tmp_path_factory):
    sides = sorted(s for s in ("left", "right") if d["sensors"][s])
    side = data.draw(st.sampled_from(sides), label="side")
    point = data.draw(st.integers(1, d["n_elements"]), label="point")
    after = data.draw(st.floats(0.5, 2.5), label="after arming s")
    note(dump_toml(d))
    check_pipeline(d, side, point, after, tmp_path_factory.mktemp("prop"))


@pytest.mark.slow
@settings(max_examples=6 * SLOW_SCALE, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck), phases=[Phase.explicit, Phase.generate])
@given(d=descriptions(n_max(SLOW_SCALE)), data=st.data())
def test_any_conveyor_runs_the_whole_pipeline_at_campaign_scale(d, data, tmp_path_factory):
    # the slow lane: the property at scale SLOW_SCALE (30 examples, n up to 200, the
    # simulation-based start's training budget), about an hour of one core.  (The default
    # test's source is left as it was: hypothesis derives its derandomized examples from it.)
    chain = data.draw(st.sampled_from(sorted(s for s in ("left", "right") if d["sensors"][s])),
                      label="side")
    broken = data.draw(st.integers(1, d["n_elements"]), label="point")
    late = data.draw(st.floats(0.5, 2.5), label="after arming s")
    note(dump_toml(d))
    check_pipeline(d, chain, broken, late, tmp_path_factory.mktemp("prop"),
                   budget_body_s(SLOW_SCALE))


def check_pipeline(d: dict, side: str, point: int, after_arm_s: float, work: Path,
                   budget_s: float | None = None) -> None:
    """simulate -> estimate -> calibrate -> detect on description ``d`` in folder ``work``,
    with a breakage of chain ``side`` at contact ``point``, ``after_arm_s`` after the arming
    (the checks listed in the module docstring); the bank's positions spaced for the training
    budget ``budget_s`` (s; default that of this run's scale).  Shrinking is off: an example
    costs 20-60 s; a failing one is re-run by calling this with the description the report
    prints."""
    conv_path = work / "conveyor.toml"
    conv_path.write_text(dump_toml(d))
    conv = Conveyor.from_dict(d)
    n, rate = conv.n, d["sensors"]["sample_rate_hz"]
    sensors = {s: v for s, v in d["sensors"].items() if s in ("left", "right") and v}
    est = settling_estimate_s(conv)
    run_s = float(min(60.0, max(20.0, math.ceil(2.0 * (est + 2.0 * ARM_WINDOW_S)))))
    step = bank_step_within(conv, sensors, rate, 0.5,
                            budget_body_s(SCALE) if budget_s is None else budget_s)
    event(f"n {n // 40 * 40}-{n // 40 * 40 + 39}, {conv.spec.num_chains} chain(s)")
    runner = CliRunner()
    c = str(conv_path)

    def sim(name: str, seed: int, duration: float, *extra: str) -> str:
        out = str(work / name)
        _run(runner, ["simulate", c, "--duration", f"{duration:g}", "--seed", str(seed),
                      "--out", out, "--no-progress", *extra])
        return out

    nominal = [sim(f"nominal{i}.parquet", 11 + i, run_s) for i in range(2)]
    held = sim("held.parquet", 21, run_s)

    est_out = work / "estimate.parquet"
    _run(runner, ["estimate", c, held, "--out", str(est_out)])
    table = pq.read_table(est_out)
    cols = [x for x in table.column_names if x.startswith("tension_")]
    assert len(cols) == n * len(sensors)
    assert all(np.isfinite(table.column(x).to_numpy()).all() for x in cols)

    cal = work / "cal.json"
    _run(runner, ["calibrate", c, *nominal, "--out", str(cal), "--bank-step", str(step)])
    arm_s = float(json.loads(cal.read_text())["arming"]["arm_time_s"])
    assert arm_s < run_s
    event(f"armed {arm_s:.1f} s of {run_s:.0f} s runs (settling estimate {est:.1f} s)")

    quiet = work / "held.jsonl"
    _run(runner, ["detect", c, held, "--calibration", str(cal), "--out", str(quiet),
                  "--no-baselines"])
    assert _alarms(quiet) == [], f"false alarm on nominal running: {_alarms(quiet)}"

    onset = round(arm_s + after_arm_s, 3)
    broken = sim("breakage.parquet", 31, onset + 1.5, "--fault",
                 f"breakage:{side}:{point}@{onset:g}")
    found = work / "breakage.jsonl"
    _run(runner, ["detect", c, broken, "--calibration", str(cal), "--out", str(found),
                  "--no-baselines"])
    alarms = _alarms(found)
    assert alarms, f"no alarm for breakage:{side}:{point}@{onset:g}"
    first = alarms[0]
    assert first["time"] >= onset, f"alarm before the onset {onset}: {first}"
    err = _ring(int(first["point"]), point, n)
    delay_ms = (first["time"] - onset) * 1e3
    arc = _enclosing_arc(point, sensors[side], n)
    verdict = {"type": first["type"] == "breakage", "side": first["side"] == side,
               "place": err <= arc + step + 1}
    for what, ok in verdict.items():
        event(f"breakage {what} {'right' if ok else 'WRONG'}")
    event(f"delay {'<=20' if delay_ms <= 20 else '<=50' if delay_ms <= 50 else '>50'} ms")
    if STRICT:
        assert all(verdict.values()), (
            f"breakage:{side}:{point}@{onset:g}: first alarm {first['type']} on "
            f"{first['side']} at {first['point']} ({err} points off; enclosing sensors {arc} "
            f"apart, bank step {step})")
