"""The edge checks on a plant chainwatch did not write: the oracle plant (a conveyor maker's
simulator, ``../shared/plants/oracle``), described from its datasheet only
(``tests/plants/oracle_datasheet.toml``).  Its scatter seeds here are held out: the checks' bands
were set on chainwatch's own prototype and are not tuned to them."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from _shared import ORACLE
from chainwatch.checks import screen_recording
from chainwatch.cli import cli
from chainwatch.conveyor import load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.recording import read_recording

HERE = Path(__file__).parent
DATASHEET = HERE / "plants" / "oracle_datasheet.toml"
HELD_OUT_SCATTER = (211, 212)

pytestmark = pytest.mark.skipif(
    not (ORACLE / "record.py").is_file(),
    reason=f"the oracle plant is not at {ORACLE} (set CHAINWATCH_ORACLE to its folder)")


def _record(out: Path, *args: str, duration_s: float = 5.0) -> Path:
    subprocess.run([sys.executable, str(ORACLE / "record.py"), "--duration", f"{duration_s:g}",
                    "--no-truth",
                    "--out", str(out), *args], check=True, capture_output=True, timeout=600)
    return out


@pytest.fixture(scope="module")
def oracle_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("oracle")
    return {
        "nominal_q3": _record(d / "n3.parquet", "--seed", "21", "--scatter",
                              str(HELD_OUT_SCATTER[0]), "--sensors", "19,68,117"),
        "nominal_q14": _record(d / "n14.parquet", "--seed", "22", "--scatter",
                               str(HELD_OUT_SCATTER[1]), "--sensors", "10:146:10"),
        "breakage": _record(d / "b.parquet", "--seed", "23", "--scatter",
                            str(HELD_OUT_SCATTER[0]), "--sensors", "19,68,117",
                            "--fault", "break:37@3.01"),
    }


@pytest.fixture(scope="module")
def datasheet():
    return load_conveyor(DATASHEET)


@pytest.mark.parametrize("run", ["nominal_q3", "nominal_q14", "breakage"])
def test_oracle_recordings_pass_every_check_without_a_warning(oracle_runs, datasheet, run):
    rec = read_recording(oracle_runs[run], n=datasheet.n)
    screened, warnings = screen_recording(rec, datasheet)
    assert warnings == []
    for side in ("left",):
        assert np.array_equal(screened.measured(side)[1], rec.measured(side)[1],
                              equal_nan=True)


def test_estimate_runs_on_the_oracle_with_no_warning(oracle_runs, tmp_path):
    res = CliRunner().invoke(cli, ["estimate", str(DATASHEET), str(oracle_runs["nominal_q3"]),
                                   "--out", str(tmp_path / "e.parquet")])
    assert res.exit_code == 0, res.output
    assert "warning" not in res.output and (tmp_path / "e.parquet").is_file()


def _scaled(rec, *, tension=1.0, speed=1.0, torque=1.0):
    drive = dict(rec.drive)
    for col in ("speed_head", "speed_tail"):
        drive[col] = drive[col] * speed
    for col in ("torque_head", "torque_tail"):
        drive[col] = drive[col] * torque
    meas = {s: v * tension for s, v in rec.measured_tension.items()}
    return dataclasses.replace(rec, drive=drive, measured_tension=meas)


@pytest.mark.parametrize(("scale", "needle"), [
    ({"tension": 1e-3}, r"column 'tension_left_19'.*are the tensions in kN\?"),
    ({"tension": -1.0}, r"column 'tension_left_19'.*sign reversed"),
    ({"speed": 60 / (2 * np.pi)}, r"column 'speed_head'.*are the speeds in rpm\?"),
    ({"torque": 1e-3}, r"column 'torque_head'.*are the torques in kN m\?"),
    ({"torque": -1.0}, r"column 'torque_head'.*sign reversed"),
])
def test_unit_slips_on_the_oracle_are_named(oracle_runs, datasheet, scale, needle):
    rec = _scaled(read_recording(oracle_runs["nominal_q3"], n=datasheet.n), **scale)
    with pytest.raises(ConfigError, match=needle):
        screen_recording(rec, datasheet)


def test_fit_and_validate_read_the_oracle_without_truth_columns(tmp_path):
    """A measured recording (no truth columns, no n_points metadata) takes its contact count
    from CONVEYOR, as ``estimate`` and ``detect`` do; 7 s leave the fit its steady second."""
    rec = _record(tmp_path / "n3_7s.parquet", "--seed", "24", "--scatter",
                  str(HELD_OUT_SCATTER[1]), "--sensors", "19,68,117", duration_s=7.0)
    out = tmp_path / "fitted.toml"
    res = CliRunner().invoke(cli, ["fit", str(DATASHEET), str(rec), "--no-dynamics",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert load_conveyor(out).n == 146
    res = CliRunner().invoke(cli, ["validate", str(DATASHEET), str(rec), "--json"])
    assert res.exit_code == 0, res.output
    assert set(json.loads(res.output)["verdicts"]) >= {"noise", "stiffness_mass_damping"}
