"""Campaign configs validated up front: one-line errors naming the field, no traceback, no
task submitted for a bad config, a bad ``--workers`` or an unreachable ``--scheduler``."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from _shared import install_campaign_tasks
from chainwatch import fileio
from chainwatch.cli import cli
from chainwatch.detection import campaign as cp
from chainwatch.errors import ConfigError

SHIPPED = sorted((Path(__file__).resolve().parents[1] / "campaigns").glob("*.toml"))
SMALL = ('conveyor = "paper_lab"\nq = [3]\nmodel_error = [0.0]\nfaults = ["breakage"]\n'
         'runs_per_cell = 1\nnominal_runs = 1\n')


def _refused(tmp_path: Path, body: str | bytes, name: str = "c.toml") -> str:
    """The one-line message with which ``load_config`` refuses a file holding ``body``."""
    p = tmp_path / name
    if isinstance(body, bytes):
        p.write_bytes(body)
    else:
        p.write_text(body)
    with pytest.raises(ConfigError) as info:
        cp.load_config(p)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"campaign '{p}': "), msg
    assert f"conveyor '{p}'" not in msg, msg  # the campaign's own head, not the conveyor's
    return msg


def _over_small(lines: str) -> str:
    """The small config with the TOML ``lines`` over it (their keys replace its own)."""
    keys = {ln.split("=")[0].strip() for ln in lines.splitlines() if "=" in ln}
    own = [ln for ln in SMALL.splitlines() if ln.split("=")[0].strip() not in keys]
    return "\n".join(own) + "\n" + lines + "\n"


# (TOML line over the small config, field the message names, text it must hold)
BAD_FIELDS = [
    ("rate_hz = 0", "rate_hz", "greater than or equal to 100"),
    ("rate_hz = -5.0", "rate_hz", "(got -5.0)"),
    ("rate_hz = nan", "rate_hz", "finite number"),
    ("rate_hz = 1e7", "rate_hz", "less than or equal to 20000"),
    ('rate_hz = "1000"', "rate_hz", "valid number"),
    ('seed = "x"', "seed", "valid integer (got 'x')"),
    ("seed = 1.5", "seed", "valid integer"),
    ("seed = -1", "seed", "greater than or equal to 0"),
    ("seed = true", "seed", "valid integer"),
    ("runs_per_cell = -1", "runs_per_cell", "greater than or equal to 0"),
    ("runs_per_cell = 2.0", "runs_per_cell", "valid integer"),
    ("calibration_runs = 0", "calibration_runs", "greater than or equal to 1"),
    ("nominal_runs = -2", "nominal_runs", "greater than or equal to 0"),
    ("nominal_runs = 1000000", "nominal_runs", "less than or equal to 100000"),
    ("stuck_n = [-20e3, 50e3]", "stuck_n", "holding forces in N"),
    ("stuck_n = [20.0, 50.0]", "stuck_n", "e.g. [20e3, 50e3]"),
    ("stuck_n = [50e3, 20e3]", "stuck_n", "low <= high"),
    ("stuck_n = [20e3]", "stuck_n", "must be [low, high]"),
    ("jam_factor = [1.0]", "jam_factor.0", "a jam makes its link stiffer"),
    ("jam_factor = [0.0]", "jam_factor.0", "factor > 1"),
    ("jam_factor = [1.5, 0.9]", "jam_factor.1", "factor > 1"),
    ("jam_factor = []", "jam_factor", "at least 1 item"),
    ("bias_n = [0.0, 5e3]", "bias_n", "0 < low <= high (N)"),
    ("drift_n_s = [5e3, inf]", "drift_n_s.1", "finite number"),
    ("noise_burst_n = [-1.0, 5.0]", "noise_burst_n", "0 < low"),
    ("sensor_noise_n = [0.0, 1000.0]", "sensor_noise_n", "0 < low"),
    ("coal_kg_per_m = [-10.0, 200.0]", "coal_kg_per_m", "0 <= low <= high <= 5000 (kg/m)"),
    ("coal_swing_period_s = 0", "coal_swing_period_s", "greater than 0"),
    ("coal_swing_ramp_s = -1.0", "coal_swing_ramp_s", "greater than 0"),
    ("q = [200]", "q.0", "at most the 146 contact points of conveyor 'paper_lab'"),
    ("q = [0]", "q.0", "greater than or equal to 1"),
    ("q = [3, 3]", "q", "3 is listed twice"),
    ("q = []", "q", "at least 1 item"),
    ("q = 3", "q", "valid list"),
    ('faults = ["breakage", "crack"]', "faults.1", "'breakage', 'stuck', 'jam'"),
    ('faults = ["jam", "jam"]', "faults", "'jam' is listed twice"),
    ("model_error = [1.0]", "model_error.0", "within (-0.5, 0.5)"),
    ("model_error = [-0.5]", "model_error.0", "within (-0.5, 0.5)"),
    ("model_error = [0.1, 0.1001]", "model_error", "the same setup me+0.10"),
    ("after_s = 0", "after_s", "greater than 0"),
    ("nominal_run_s = 0", "nominal_run_s", "greater than 0"),
    ("nominal_run_s = 1.5\ncalibration_run_s = 30.0", "nominal_run_s",
     "end before the detector can arm"),
    ("calibration_run_s = 5.0", "calibration_run_s", "too short to measure the arming"),
    ("nominal_run_s = 4.0", "nominal_run_s", "calibration_run_s not given"),
    ("nominal_run_s = 5000.0", "nominal_run_s", "GiB of true tensions"),
    ("rate_hz = 20000.0\ncalibration_run_s = 200.0", "calibration_run_s", "lower rate_hz"),
    ("after_s = 1e5", "after_s", "fault runs (onset + after_s)"),
    ("onset_s = [1.0, 2.0]", "onset_s", "before the detector can arm"),
    ("onset_s = [3.0, 2.0]", "onset_s", "low <= high"),
    ("onset_after_arm_s = [-0.1, 1.0]", "onset_after_arm_s", "0 <= low"),
    ("speed_factor = [0.5, 3.0]", "speed_factor", "<= 2 (x the steady speed)"),
    ("speed_ramp_s = [0.0, 1.0]", "speed_ramp_s", "0 < low"),
    ("speed_change_every_s = 2.0", "speed_change_every_s", "longer than the longest"),
    ("calibration_speed_changes = 1", "calibration_speed_changes", "valid boolean"),
    ("bank_step = 0", "bank_step", "greater than or equal to 1"),
    ("bank_step = 147", "bank_step", "at most the 146 contact points"),
    ("located_width = 0", "located_width", "greater than or equal to 1"),
    ("located_width = 500", "located_width", "at most the 146 contact points"),
    ("bank_twin_speed = [0.1]", "bank_twin_speed.0", "wave-speed factor"),
    ("bank_twin_speed = []", "bank_twin_speed", "at least 1 item"),
    ("target_mtbfa_s = 0", "target_mtbfa_s", "greater than 0"),
    ("slack_n = -1.0", "slack_n", "greater than or equal to 0"),
    ('conveyor = "no_such_conveyor"', "conveyor", "neither a preset"),
    ("q = [3, 5, 7]\nmodel_error = [0.0, 0.1]\nruns_per_cell = 100000\nnominal_runs = 100000",
     "runs_per_cell",
     "split it into several campaigns"),
    ("detector_settings = 3", "detector_settings", "valid dictionary"),
    ('[detector_settings]\ndrive_ar_order = "x"', "detector_settings",
     "settings.drive_ar_order: must be an integer"),
    ("[detector_settings]\ndrive_ar_orders = 4", "detector_settings",
     "unknown setting 'drive_ar_orders'"),
    ("[detector_settings]\narm_delay_s = 40.0", "nominal_run_s",
     "too short to measure the arming"),
]


@pytest.mark.parametrize("line, field, needle", BAD_FIELDS,
                         ids=[f"{f}:{i}" for i, (_, f, _) in enumerate(BAD_FIELDS)])
def test_a_bad_field_is_refused_in_one_line_naming_it(tmp_path, line, field, needle):
    msg = _refused(tmp_path, _over_small(line))
    assert f"field '{field}': " in msg, msg
    assert needle in msg, msg


def test_a_conveyor_file_that_is_not_text_is_named(tmp_path):
    (tmp_path / "conv.toml").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    msg = _refused(tmp_path, _over_small(f'conveyor = "{tmp_path / "conv.toml"}"'))
    assert "field 'conveyor': " in msg


def test_an_unknown_key_is_named_with_a_near_known_one(tmp_path):
    msg = _refused(tmp_path, SMALL + "calibraton_runs = 4\n")
    assert "unknown key 'calibraton_runs' (did you mean 'calibration_runs'?)" in msg
    assert "known: after_s, bank_step" in msg


@pytest.mark.parametrize("body, needle", [
    (b"", "empty; see campaigns/tiny.toml for the fields"),
    (b"# nothing but comments\n\n   # here\n", "empty; see campaigns/tiny.toml for the fields"),
    (b"\xff\xfe\x00\x81garbage\x00", "not UTF-8 text (byte 0xff at offset 0)"),
    (b"\x00\x01\x02\x03", "not valid TOML: a NUL byte at offset 0"),
    (b"conveyor = = 1\n", "not valid TOML: Invalid value (at line 1, column 12)"),
    (b'conveyor = "paper_lab"\nconveyor = "field_300m"\n', "not valid TOML"),
], ids=["empty", "comments", "binary", "nul", "bad-toml", "key-twice"])
def test_an_empty_or_unreadable_file_is_refused(tmp_path, body, needle):
    assert needle in _refused(tmp_path, body)


def test_json_configs_are_validated_alike(tmp_path):
    assert "empty; see" in _refused(tmp_path, "{}", "c.json")
    assert "must be a JSON object of fields (got list)" in _refused(tmp_path, "[1]", "c.json")
    assert "not valid JSON" in _refused(tmp_path, "{nope", "c.json")
    msg = _refused(tmp_path, '{"conveyor": "paper_lab", "rate_hz": 0}', "c.json")
    assert "field 'rate_hz': " in msg
    p = tmp_path / "ok.json"
    p.write_text(json.dumps({"conveyor": "paper_lab", "q": [3]}))
    assert cp.load_config(p)["q"] == [3]


def test_a_missing_or_too_large_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        cp.load_config(tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match="no such file"):
        cp.load_config(tmp_path)
    big = "# " + "x" * (cp.MAX_CONFIG_BYTES + 10) + "\n" + SMALL
    assert "too large for a campaign config" in _refused(tmp_path, big)


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_campaigns_validate_and_resume_as_stored(path):
    """Every shipped config validates; the stored form (``DIR/config.json``, strict JSON)
    validates back to itself, so a resume with the same config compares equal."""
    cfg = cp.load_config(path)
    stored = json.loads(fileio.strict_json(cfg, indent=1))
    assert cp.validate_config(stored) == cfg == stored
    assert list(cfg) == list(cp.DEFAULTS)


def test_the_defaults_are_the_models():
    fields = cp.CampaignConfig.model_fields
    assert list(fields) == list(cp.DEFAULTS)
    for key, value in cp.DEFAULTS.items():
        assert fields[key].get_default(call_default_factory=True) == value, key


def test_a_dict_is_validated_before_anything_runs(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(ConfigError, match=r"^campaign config: field 'rate_hz': .*\(got 0\)$"):
        cp.run_campaign({"conveyor": "paper_lab", "rate_hz": 0}, out, progress=False)
    with pytest.raises(ConfigError, match="unknown key 'bogus'"):
        cp.run_campaign({"bogus": 1}, out, progress=False)
    cfg = cp.validate_config({"conveyor": "paper_lab", "q": (3,), "model_error": (0.0,)})
    assert cfg["q"] == [3] and cfg["onset_after_arm_s"] == cp.ONSET_AFTER_ARM_DEFAULT
    assert cfg["calibration_run_s"] == cfg["nominal_run_s"]
    for bad in (0, -1, 1.5, True, 10_000):
        with pytest.raises(ConfigError, match="--workers: "):
            cp.run_campaign(cfg, out, n_workers=bad, progress=False)
    assert not out.exists()


def test_a_bad_output_folder_is_refused_before_connecting(tmp_path):
    cfg = cp.validate_config({"conveyor": "paper_lab", "q": [3], "model_error": [0.0]})
    (tmp_path / "f").write_text("a file")
    with pytest.raises(ConfigError, match="is a file, give a folder"):
        cp.run_campaign(cfg, tmp_path / "f", progress=False)
    with pytest.raises(ConfigError, match="is a file, not a folder"):
        cp.run_campaign(cfg, tmp_path / "f" / "o", progress=False)
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "config.json").write_bytes(b"\x00garbage")
    with pytest.raises(ConfigError, match=r"--out: the campaign config '.*config.json': cannot "
                                          r"be read"):
        cp.run_campaign(cfg, tmp_path / "o", progress=False)
    assert (tmp_path / "o" / "config.json").read_bytes() == b"\x00garbage"


def test_an_unreachable_scheduler_fails_fast_in_one_line(tmp_path, monkeypatch):
    assert cp.SCHEDULER_TIMEOUT_S <= 10
    monkeypatch.setattr(cp, "SCHEDULER_TIMEOUT_S", 0.5)
    cfg = cp.validate_config({"conveyor": "paper_lab", "q": [3], "model_error": [0.0]})
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=r"^--scheduler 'tcp://127.0.0.1:1': cannot connect "
                                          r"to a Dask scheduler \(Timed out .*\)$"):
        cp.run_campaign(cfg, tmp_path / "o", scheduler="tcp://127.0.0.1:1", progress=False)
    assert time.monotonic() - t0 < 5.0
    with pytest.raises(ConfigError, match=r"--scheduler 'nowhere': cannot connect to a Dask "
                                          r"scheduler \(missing port number"):
        cp.run_campaign(cfg, tmp_path / "o", scheduler="nowhere", progress=False)
    assert not (tmp_path / "o").exists()  # nothing written for a campaign that never ran


def _local_cluster(local_cluster, attempts: int = 3):
    """An in-process dask cluster without workers; its start is retried: on a loaded worker
    distributed's IO-loop thread can miss its own 10 s start-up wait (``assert loop is not
    None`` in distributed.utils), which says nothing about the campaign under test."""
    for k in range(attempts):
        try:
            return local_cluster(n_workers=0, processes=False, dashboard_address=":0")
        except AssertionError:
            if k == attempts - 1:
                raise
    raise AssertionError("unreachable")


def test_a_scheduler_without_workers_is_refused_and_one_with_a_worker_runs(tmp_path,
                                                                           monkeypatch):
    from dask.distributed import LocalCluster

    monkeypatch.setattr(cp, "SCHEDULER_WORKER_WAIT_S", 0.3)
    _quick_tasks(monkeypatch)
    cfg = cp.validate_config({"conveyor": "paper_lab", "q": [3], "model_error": [0.0],
                              "faults": ["breakage"], "runs_per_cell": 1, "nominal_runs": 0})
    with _local_cluster(LocalCluster) as cluster:
        addr = cluster.scheduler_address
        with pytest.raises(ConfigError, match=rf"--scheduler '{addr}': no worker joined the "
                                              r"scheduler within 0.3 s; start one"):
            cp.run_campaign(cfg, tmp_path / "o", scheduler=addr, progress=False)
        assert not (tmp_path / "o").exists()
        cluster.scale(1)
        cluster.wait_for_workers(1)
        cp.run_campaign(cfg, tmp_path / "o", scheduler=addr, progress=False,
                        echo=lambda *_: None)
    assert (tmp_path / "o" / "results" / "q3_me+0.00_breakage_0000.json").is_file()


# ------------------------------------------------------------------------- CLI
def _cli_refuses(args: list[str], needle: str) -> str:
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2, r.output
    assert isinstance(r.exception, SystemExit)
    assert "Traceback" not in r.output
    line, = r.output.strip().splitlines()
    assert line.startswith("error: ") and needle in line, line
    return line


@pytest.mark.parametrize("body, needle", [
    (_over_small("rate_hz = 0"), "field 'rate_hz': "),
    (_over_small('seed = "x"'), "field 'seed': "),
    (_over_small("jam_factor = [0.0]"), "field 'jam_factor.0': "),
    (_over_small("q = [200]"), "field 'q.0': "),
    ("", "empty; see campaigns/tiny.toml"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not UTF-8 text"),
], ids=["rate0", "seed-str", "jam0", "q200", "empty", "binary"])
def test_cli_refuses_a_bad_config_with_status_2_and_no_traceback(tmp_path, body, needle):
    p = tmp_path / "c.toml"
    if isinstance(body, bytes):
        p.write_bytes(body)
    else:
        p.write_text(body)
    line = _cli_refuses(["campaign", str(p), "--out", str(tmp_path / "o")], needle)
    assert line.startswith(f"error: campaign '{p}': ")
    assert not (tmp_path / "o").exists()


def test_cli_refuses_workers_0_and_a_bogus_scheduler(tmp_path, monkeypatch):
    p = tmp_path / "c.toml"
    p.write_text(SMALL)
    _cli_refuses(["campaign", str(p), "--out", str(tmp_path / "o"), "--workers", "0"],
                 "--workers: must be an integer >= 1 (got 0)")
    _cli_refuses(["campaign", str(p), "--out", str(tmp_path / "o"), "--workers", "-3"],
                 "--workers: must be an integer >= 1 (got -3)")
    monkeypatch.setattr(cp, "SCHEDULER_TIMEOUT_S", 0.5)
    t0 = time.monotonic()
    _cli_refuses(["campaign", str(p), "--out", str(tmp_path / "o"), "--scheduler",
                  "tcp://nowhere:1"],
                 "--scheduler 'tcp://nowhere:1': cannot connect to a Dask scheduler (")
    assert time.monotonic() - t0 < 8.0
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------- task errors
def _quick_tasks(monkeypatch, setup_error: Exception | None = None,
                 run_error: Exception | None = None):
    """Cheap stand-ins for the campaign's tasks (run in threads), raising as asked."""

    def setup_task(cfg, q, me, sdir):
        if setup_error is not None:
            raise setup_error
        Path(sdir).mkdir(parents=True, exist_ok=True)
        cp._atomic_json(Path(sdir) / "calibration.json", {"settings": {"arm_time_s": 1.8}})
        return {}

    def fault_task(cfg, q, me, sdir, tid, kind, index, out_path):
        if run_error is not None:
            raise run_error
        cp._atomic_json(Path(out_path), {"task": tid, "x": float("nan")})
        return tid

    install_campaign_tasks(monkeypatch, cp, setup_task, fault_task)


def test_task_errors_reach_the_main_process_named_and_results_are_strict(tmp_path,
                                                                        monkeypatch):
    cfg = cp.validate_config({"conveyor": "paper_lab", "q": [3], "model_error": [0.0],
                              "faults": ["breakage"], "runs_per_cell": 2, "nominal_runs": 1})
    out = tmp_path / "o"
    run = dict(n_workers=1, processes=False, progress=False, echo=lambda *_: None)
    _quick_tasks(monkeypatch, setup_error=ConfigError("nominal recording: too short"))
    with pytest.raises(ConfigError, match=r"^campaign setup q3_me\+0.00: nominal recording: "
                                          "too short$"):
        cp.run_campaign(cfg, out, **run)
    _quick_tasks(monkeypatch, run_error=ZeroDivisionError("float division by zero"))
    with pytest.raises(ZeroDivisionError):
        cp.run_campaign(cfg, out, **run)
    trace = (out / "failed_task.txt").read_text()
    assert trace.startswith("task q3_me+0.00_") and "Traceback" in trace
    # a result that does not parse is redone; results are strict JSON (NaN as null)
    _quick_tasks(monkeypatch)
    cp.run_campaign(cfg, out, **run)
    broken = out / "results" / "q3_me+0.00_breakage_0001.json"
    broken.write_text('{"task": ')
    lines: list[str] = []
    cp.run_campaign(cfg, out, **{**run, "echo": lines.append})
    assert "(2 already done)" in lines[0]
    for p in (out / "results").glob("*.json"):
        assert json.loads(p.read_text(), parse_constant=pytest.fail)["x"] is None
    stored = json.loads((out / "config.json").read_text(), parse_constant=pytest.fail)
    assert stored == cfg
    # the measured arming is checked against the held-out runs before they are submitted
    cal = out / "setups" / "q3_me+0.00" / "calibration.json"
    cal.write_text(json.dumps({"settings": {"arm_time_s": 40.0}}))
    broken.unlink()
    with pytest.raises(ConfigError, match="nominal_run_s: held-out nominal runs of 30 s end "
                                          r"before setup q3_me\+0.00's measured arming at "
                                          "40.00 s"):
        cp.run_campaign(cfg, out, **run)
    assert not broken.exists()


def test_summary_json_is_strict_and_the_markdown_shows_a_dash(tmp_path):
    cfg = cp.validate_config({"conveyor": "paper_lab", "q": [3], "model_error": [0.0],
                              "faults": ["breakage"], "runs_per_cell": 1, "nominal_runs": 0})
    sdir = tmp_path / "setups" / "q3_me+0.00"
    cp._atomic_json(sdir / "calibration.json", {
        "settings": {"arm_time_s": 1.8}, "arming": {}, "nominal_s": 3600.0, "extra": {},
        "energy": {"threshold": 10.0, "max_nominal": 5.0},
        "channel": {"threshold": 20.0, "max_nominal": 9.0}})
    none = {d: [] for d in cp.DETECTORS}
    cp._atomic_json(tmp_path / "results" / "f0.json", {
        "q": 3, "truth": {"kind": "breakage", "side": "left", "point": 9, "onset": 2.0},
        "alarms": none, "armed_before_onset_s": 0.2})
    s = cp.summarise(tmp_path, cfg)
    assert math.isnan(s["groups"]["3"]["setups"]["q3_me+0.00"]["extrapolated_mtbfa_h"])
    text = (tmp_path / "summary.json").read_text()
    back = json.loads(text, parse_constant=pytest.fail)
    g = back["groups"]["3"]
    assert g["setups"]["q3_me+0.00"]["extrapolated_mtbfa_h"] is None
    assert g["detectors"]["chainwatch"]["by_type"]["breakage"]["delay_median_s"] is None
    md = (tmp_path / "summary.md").read_text()
    assert "| chainwatch | breakage | 1 | 0 % | - | - |" in md
    assert cp.summary_markdown(back) == md  # the stored summary prints the same tables
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "confusion_location_q3.png", "delay_ecdf_q3.png", "detectors_q3.png"]
