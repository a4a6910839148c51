"""``chainwatch simulate``: options, SPEC errors, determinism of the written files."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from _shared import TINY_TOML
from chainwatch.errors import ChainwatchError
from chainwatch.prototype.cli import simulate_command
from chainwatch.recording import read_recording


@click.group()
def main() -> None:
    """Stand-in for the main CLI group (errors as the real one: 'error: ...', exit 2)."""


main.add_command(simulate_command)


def _run(*args):
    runner = CliRunner()
    result = runner.invoke(main, ["simulate", *args], catch_exceptions=True)
    if isinstance(result.exception, ChainwatchError):
        return 2, f"error: {result.exception}"
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


@pytest.fixture(scope="module")
def tiny_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("cv") / "tiny.toml"
    path.write_text(TINY_TOML)
    return str(path)


def test_same_seed_identical_files(tmp_path, tiny_toml):
    a, b, c = tmp_path / "a.parquet", tmp_path / "b.parquet", tmp_path / "c.parquet"
    for out, seed in ((a, 7), (b, 7), (c, 8)):
        code, msg = _run(tiny_toml, "--duration", "0.2", "--rate", "500", "--seed", str(seed),
                         "--out", str(out), "--fault", "stuck:left:3@0.1:5kN")
        assert code == 0, msg
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    rec = read_recording(a)
    assert rec.metadata["seed"] == 7
    assert rec.metadata["scenario"]["faults"][0]["kind"] == "stuck"
    assert rec.sensor_points == {"left": [2, 6], "right": []}
    assert rec.time.size == 101


def test_sensors_left_and_right_and_csv(tmp_path, tiny_toml):
    out = tmp_path / "r.csv"
    code, msg = _run(tiny_toml, "--duration", "0.05", "--rate", "200", "--out", str(out),
                     "--sensors", "every:4", "--sensors", "right:1,12",
                     "--drive-mode", "prescribed")
    assert code == 0, msg
    rec = read_recording(out)
    assert rec.sensor_points == {"left": [4, 8, 12], "right": [1, 12]}
    assert (tmp_path / "r.csv.json").is_file()


@pytest.mark.parametrize(("args", "needle"), [
    (["--fault", "breakage:left:37"], "expected"),
    (["--fault", "breakage:left:99@0.1"], "1..12"),
    (["--sensors", "every:x"], "expected '2,4,6'"),
    (["--sensors", "1,2", "--sensors", "3"], "given twice"),
    (["--fault", "sensor-stuck:left:3@0.01"], "no left tension sensor"),
    (["--refine", "1000"], "physics.refine"),
    (["--speed-change", "20:0.7"], "expected TIME:FACTOR:RAMP"),
    (["--speed-change", "0.001:0.7:1"], "before the start-up ramp ends"),
    (["--speed-change", "5:3:1"], "speed factor 3.0 must be in (0, 2]"),
])
def test_bad_input_is_a_one_line_error(tmp_path, tiny_toml, args, needle):
    code, msg = _run(tiny_toml, "--duration", "0.02", "--out", str(tmp_path / "x.parquet"),
                     *args)
    assert code == 2
    assert needle in msg and "\n" not in msg.strip()
