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
    from chainwatch.detection.cli import parse_settings

    st = parse_settings(["innov_ar_order=50", "adapt_scale=false", "channel_drift=1.5"])
    assert (st.innov_ar_order, st.adapt_scale, st.channel_drift) == (50, False, 1.5)
    assert parse_settings([]).innov_ar_order == 0
    for bad, msg in ((["innov_ar_order"], "is not NAME=VALUE"),
                     (["nope=1"], "unknown setting 'nope'"),
                     (["arm_time_s=3"], "unknown setting 'arm_time_s'"),
                     (["innov_ar_order=4.5"], "innov_ar_order: '4.5' is not an integer"),
                     (["adapt_scale=maybe"], "adapt_scale: 'maybe' is not true or false"),
                     (["innov_ar_order=-3"], "innov_ar_order: must be an integer")):
        with pytest.raises(ConfigError, match=msg):
            parse_settings(bad)
    r = CliRunner().invoke(cli, ["calibrate", "paper_lab", "x.parquet", "--out", "c.json",
                                 "--setting", "nope=1"])
    assert r.exit_code == 2 and r.output.startswith("error: --setting: unknown setting 'nope'"), \
        r.output
