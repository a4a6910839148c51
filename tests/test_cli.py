"""Command-line interface: presets, info (text and JSON), demo, and one-line errors."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from chainwatch.cli import cli


def run(*args):
    return CliRunner().invoke(cli, list(args))


def test_presets_command():
    res = run("presets")
    assert res.exit_code == 0
    assert "paper_lab" in res.output and "field_300m" in res.output


def test_info_json_fields():
    res = run("info", "field_300m", "--json")
    assert res.exit_code == 0, res.output
    rep = json.loads(res.output)
    n = rep["n"]
    assert n == 146
    for key in ("element_mass_kg", "element_stiffness_n_per_m", "natural_frequencies_hz",
                "steady_tension_n"):
        assert len(rep[key]) == n, key
    f = np.array(rep["natural_frequencies_hz"])
    assert f[0] == 0.0 and np.all(np.diff(f) >= 0)
    t = np.array(rep["steady_tension_n"])
    # carrying strand: minimum at point 1, maximum at point n/2 (the paper's Fig 9 statement)
    assert np.argmin(t[: n // 2]) == 0 and np.argmax(t) == n // 2 - 1
    assert rep["safety_factor"] == rep["breaking_force_n"] / t.max()


def test_info_text():
    res = run("info", "paper_lab")
    assert res.exit_code == 0
    assert "safety factor" in res.output and "lowest elastic" in res.output


def test_info_toml_path_with_bad_field(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(
        "n_elements = 145\n[chain]\nwire_diameter_m = 0.034\npitch_m = 0.126\n"
        "mass_per_m_kg = 22.7\n"
        "[geometry]\nloop_length_m = 100.0\n[damping]\nratio = 0.03\n[sprocket]\nteeth = 7\n"
        "[drives.head]\nspeed_rad_s = 3.0\n[drives.tail]\nspeed_rad_s = 3.0\n"
        "[tension]\npretension_n = 2e4\n"
    )
    res = run("info", str(p))
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "n_elements" in lines[0] and "even" in lines[0]
    assert "Traceback" not in res.output


def test_unknown_conveyor_one_line():
    res = run("info", "nonexistent")
    assert res.exit_code == 2
    assert res.output.strip().count("\n") == 0 and "neither a preset" in res.output


def test_demo_writes_plot(tmp_path):
    res = run("demo", "--out", str(tmp_path))
    assert res.exit_code == 0, res.output
    # the detector it calibrates says which jam test it runs (15 sensors: the 60 ms one)
    assert "jam test on: a x2.0 jam is physically detectable" in res.output, res.output
    png = tmp_path / "steady_tension.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # and its report: one page holding the figures, a row per alarm it found
    page = (tmp_path / "report.html").read_text()
    alarms = (tmp_path / "alarms.jsonl").read_text().splitlines()
    assert page.count('<tr class="alarm-row">') == len(alarms)
    assert page.count("data:image/png;base64,") == len(list(tmp_path.glob("report_*.png"))) >= 4
