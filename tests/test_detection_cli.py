"""CLI of the detection package: errors are one line, the campaign config is validated."""

from __future__ import annotations

from click.testing import CliRunner

from chainwatch.cli import cli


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
