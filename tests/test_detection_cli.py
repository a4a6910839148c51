"""CLI of the detection package: errors are one line, the campaign config is validated."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from chainwatch.cli import cli
from chainwatch.errors import ConfigError


def test_campaign_rejects_unknown_key(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('conveyor = "paper_lab"\nbogus = 1\n')
    r = CliRunner().invoke(cli, ["campaign", str(cfg), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "unknown key 'bogus'" in r.output


def test_detect_refuses_bad_calibration_file(tmp_path):
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate
    from chainwatch.recording import write_recording

    conv = load_conveyor("paper_lab")
    rec = write_recording(simulate(conv, 0.05, 1000.0, 1), tmp_path / "r.parquet")
    bad = tmp_path / "cal.json"
    bad.write_text('{"format": "something-else"}')
    r = CliRunner().invoke(cli, ["detect", "paper_lab", str(rec), "--calibration", str(bad),
                                 "--out", str(tmp_path / "a.jsonl")])
    assert r.exit_code == 2
    assert r.output.startswith("error: calibration file")


def test_calibrate_settings_are_parsed_by_their_field_type():
    from chainwatch.detection.service import parse_settings

    st = parse_settings(["innov_ar_order=50", "adapt_scale=false", "channel_drift=1.5"])
    assert (st.innov_ar_order, st.adapt_scale, st.channel_drift) == (50, False, 1.5)
    assert parse_settings([]).innov_ar_order == 0
    assert parse_settings(["arm_time_s=4.5"]).arm_time_s == 4.5
    for bad, msg in ((["innov_ar_order"], "is not NAME=VALUE"),
                     (["nope=1"], "unknown setting 'nope'"),
                     (["arm_time_s=nan"], "settings.arm_time_s: must be a finite number"),
                     (["innov_ar_order=4.5"], "innov_ar_order: '4.5' is not an integer"),
                     (["adapt_scale=maybe"], "adapt_scale: 'maybe' is not true or false"),
                     (["innov_ar_order=-3"], "innov_ar_order: must be an integer")):
        with pytest.raises(ConfigError, match=msg):
            parse_settings(bad)
    r = CliRunner().invoke(cli, ["calibrate", "paper_lab", "x.parquet", "--out", "c.json",
                                 "--setting", "nope=1"])
    assert r.exit_code == 2 and r.output.startswith("error: --setting: unknown setting 'nope'"), \
        r.output


def test_split_check_lines_warn_only_for_tails_the_runs_do_not_pin():
    from types import SimpleNamespace

    from chainwatch.detection.calibration import SPLIT_CHECK_ALPHA
    from chainwatch.detection.notes import split_check_lines

    ok = {"counts": [10.0, 3.0, 1.0], "expected": [[10.0, 3.0, 1.0]] * 2,
          "observed": [[9, 4, 1], [11, 2, 0]], "p_value": 1.0}
    bad = {**ok, "observed": [[40, 30, 22], [8, 2, 1]], "p_value": SPLIT_CHECK_ALPHA / 10}
    cal = SimpleNamespace(extra={"split_check": {"energy": ok, "stuck": bad, "jam": None}})
    lines = split_check_lines(cal)
    assert lines[0].startswith("tail split check")
    assert "energy 9/4/1 and 11/2/0 seen where 10/3/1 and 10/3/1 expected" in lines[0]
    assert "jam too few runs or excursions to check" in lines[0]
    assert len(lines) == 2 and lines[1].startswith("warning: the stuck test's false-alarm tail")
    assert "40/30/22 and 8/2/1 excursions" in lines[1]
    assert split_check_lines(cal, warnings_only=True) == lines[1:]
    # a calibration made before the check prints nothing
    assert split_check_lines(SimpleNamespace(extra={})) == []
