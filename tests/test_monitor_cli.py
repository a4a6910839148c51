"""`chainwatch monitor` and `chainwatch replay` from the command line: the two-terminal path on
the embedded broker (no broker installed), and the refusals (one line, exit status 2)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from _golden import recording, specs
from _monitor_feed import compare
from chainwatch.cli import cli
from chainwatch.detection.alarms import Alarm
from chainwatch.monitor.broker import free_port
from chainwatch.recording import write_recording

CLI = [sys.executable, "-c", "from chainwatch.cli import main; main()"]
SPECS = {s["name"]: s for s in specs()}


def _run(*args, cwd, timeout=120):
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def test_monitor_and_replay_on_the_embedded_broker(paper_lab_det15, tmp_path):
    det = paper_lab_det15
    rec = recording(SPECS["q15_f0"], det)
    write_recording(rec, tmp_path / "run.parquet")
    det.calibration.save_with_bank(tmp_path / "cal.json", det.raw_bank)
    port = free_port()
    left = ",".join(map(str, det.sensors["left"]))
    (tmp_path / "monitor.toml").write_text(
        f'[mqtt]\nurl = "embedded"\nembedded_port = {port}\n'
        f'[[conveyor]]\nid = "cw-01"\nconveyor = "paper_lab"\ncalibration = "cal.json"\n'
        f'sensors = ["{left}", "right:{left}"]\n')
    mon = subprocess.Popen([*CLI, "monitor", "monitor.toml"], cwd=tmp_path,
                           stdout=subprocess.DEVNULL, stderr=open(tmp_path / "mon.log", "w"))
    try:
        deadline = time.time() + 120
        while time.time() < deadline and "connected" not in (tmp_path / "mon.log").read_text():
            time.sleep(0.2)
        # no --sensors: the replay takes the monitor's retained layout
        rep = _run("replay", "run.parquet", "--mqtt", f"mqtt://127.0.0.1:{port}",
                   "--protocol", "3.1.1", "--speed", "3", cwd=tmp_path)
        assert rep.returncode == 0, rep.stderr
        assert "the monitor's layout of cw-01: left 15 sensors, right 15 sensors" in rep.stderr
        time.sleep(2.0)
    finally:
        mon.send_signal(signal.SIGTERM)
        mon.wait(30)
    log = (tmp_path / "mon.log").read_text()
    assert mon.returncode == 0, log[-2000:]
    listed = _run("alarms", "list", "--store", "alarms.sqlite", "--json", cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    rows = [json.loads(line) for line in listed.stdout.splitlines()]
    got = [Alarm(**{k: v for k, v in r.items() if k in Alarm.__dataclass_fields__})
           for r in rows]
    t0 = got[0].onset - rec.time[0] - det.run(rec).alarms[0].onset if got else 0.0
    assert compare(got, det.run(rec).alarms, epoch0=t0) == []
    assert rows[0]["state"] == "raised" and rows[0]["tail_distance_m"] > 0


@pytest.mark.parametrize("text, says", [
    ('[[conveyor]]\nid = "a"\nconveyor = "paper_lab"\nsensors = ["1"]\nrate_hz = -1\n',
     "conveyor[0].rate_hz: Input should be greater than 0"),
    ('[mqtt]\nurl = "http://x"\n[[conveyor]]\nid = "a"\nconveyor = "paper_lab"\n'
     'sensors = ["1"]\n', "mqtt.url"),
    ('[[conveyor]]\nid = "a"\nconveyor = "paper_lab"\nsensors = ["1"]\n'
     '[[conveyor]]\nid = "a"\nconveyor = "paper_lab"\nsensors = ["1"]\n',
     "conveyor id 'a' appears more than once"),
    ('[[conveyor]]\nid = "a"\nconveyor = "paper_lab"\nsensors = ["1"]\nsource = "replay"\n',
     "conveyor[0].recording: a replay source needs a recording"),
    ("[monitor\n", "not valid TOML"),
])
def test_a_bad_configuration_is_one_line_and_exit_2(tmp_path, text, says):
    (tmp_path / "m.toml").write_text(text)
    res = CliRunner().invoke(cli, ["monitor", str(tmp_path / "m.toml")])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and says in lines[0], res.output
    assert "Traceback" not in res.output


def test_replay_to_no_broker_is_one_line_and_exit_2(tmp_path):
    from chainwatch.conveyor import load_conveyor
    from chainwatch.prototype import simulate

    rec = simulate(load_conveyor("paper_lab"), 0.2, 1000.0, 1, sensors={"left": [1, 2]})
    write_recording(rec, tmp_path / "r.parquet")
    path = str(tmp_path / "r.parquet")
    res = CliRunner().invoke(cli, ["replay", path, "--mqtt", f"mqtt://127.0.0.1:{free_port()}"])
    assert res.exit_code == 2 and res.output.count("error:") == 1, res.output
    assert "cannot connect" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(cli, ["replay", path, "--mqtt", "http://x"])
    assert res.exit_code == 2 and "is not mqtt://HOST[:PORT]" in res.output
