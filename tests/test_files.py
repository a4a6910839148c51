"""Files: nothing recorded is lost, outputs never overwrite inputs, strict JSON, calibrations
and banks validated and tied by a hash.

Inputs are built directly (small :class:`Recording` objects, a hand-made calibration and
bank) so every test runs in well under a second, except the one file-size-limit test, which
runs ``chainwatch simulate`` in a subprocess (a few seconds).
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import hashlib
import json
import math
import os
import re
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from _shared import TINY_TOML
from chainwatch.cli import cli
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.alarms import Alarm, write_alarms
from chainwatch.detection.bank import BANK_VERSION, Bank, load_bank
from chainwatch.detection.calibration import (
    MAX_THRESHOLD,
    SUPPORTED_EXTRAPOLATION,
    Calibration,
    conveyor_hash,
    load_calibrated_bank,
    load_calibration,
)
from chainwatch.detection.notes import mtbfa_support_lines
from chainwatch.detection.service import load_calibration_and_bank
from chainwatch.detection.settings import DetectorSettings
from chainwatch.errors import ConfigError
from chainwatch.fileio import OutputError
from chainwatch.recording import (
    DRIVE_COLUMNS,
    Recording,
    read_recording,
    sidecar_path,
    write_recording,
)
from chainwatch.sequential import CusumCalibration
from chainwatch.tdea import Estimates, write_estimates


def _strict(text: str):
    """``json.loads`` that fails the test on a bare NaN / Infinity."""
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))


def _listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


def _rec(seed: int = 0, t: int = 40) -> Recording:
    """A small synthetic recording (n = 4, one sensor, SI units)."""
    rng = np.random.default_rng(seed)
    true = rng.normal(30e3, 1e3, size=(t, 4))
    return Recording(time=np.arange(t) * 1e-3,
                     drive={k: rng.normal(1.0, 0.1, t) for k in DRIVE_COLUMNS},
                     sensor_points={"left": [2]}, measured_tension={"left": true[:, [1]]},
                     true_tension={"left": true}, metadata={"seed": seed, "gain": float("nan")})


def _estimates(seed: int = 0) -> Estimates:
    rng = np.random.default_rng(seed)
    return Estimates(time=np.arange(30) * 1e-3, tensions={"left": rng.normal(size=(30, 4))},
                     setups={}, metadata={"seed": seed, "radius": float("inf")})


def _half_file(exc):
    """A writer that writes half a file to ``where`` (a path or a file object) and raises."""
    def writer(*args, **kwargs):
        target = args[1] if len(args) > 1 else args[0]
        if hasattr(target, "write"):
            target.write(b"PK\x03\x04half")
        else:
            Path(target).write_bytes(b"PAR1half a file")
        raise exc
    return writer


# --------------------------------------------------------------------- atomic writes
@pytest.mark.parametrize("exc", [OSError(errno.EFBIG, "File too large"), SystemExit(143),
                                 KeyboardInterrupt()],
                         ids=["efbig", "sigterm-systemexit", "ctrl-c"])
def test_interrupted_parquet_write_keeps_the_old_recording(tmp_path, monkeypatch, exc):
    import pyarrow.parquet as pq

    path = write_recording(_rec(1), tmp_path / "victim.parquet")
    old = path.read_bytes()
    monkeypatch.setattr(pq, "write_table", _half_file(exc))
    if isinstance(exc, OSError):
        with pytest.raises(OutputError, match=r"cannot write '.*victim\.parquet': File too "
                                               r"large; nothing was replaced"):
            write_recording(_rec(2, t=80), path)
    else:
        with pytest.raises(type(exc)):
            write_recording(_rec(2, t=80), path)
    assert path.read_bytes() == old
    assert _listing(tmp_path) == ["victim.parquet"]


def test_interrupted_csv_write_keeps_the_old_pair(tmp_path, monkeypatch):
    import pyarrow.csv as pcsv

    path = write_recording(_rec(1), tmp_path / "victim.csv")
    old, old_side = path.read_bytes(), sidecar_path(path).read_bytes()
    monkeypatch.setattr(pcsv, "write_csv", _half_file(OSError(errno.ENOSPC, "full")))
    with pytest.raises(OutputError, match="No space left on device"):
        write_recording(_rec(2), path)
    assert path.read_bytes() == old and sidecar_path(path).read_bytes() == old_side
    assert _listing(tmp_path) == ["victim.csv", "victim.csv.json"]
    assert read_recording(path).metadata["seed"] == 1


def test_a_pair_torn_between_its_two_renames_is_refused_when_read(tmp_path, monkeypatch):
    # the CSV is renamed into place, then the sidecar's rename fails: the new CSV sits beside
    # the old sidecar, whose fingerprint says so
    import chainwatch.fileio as fio

    path = write_recording(_rec(1), tmp_path / "run.csv")
    calls = []
    real = os.replace

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(errno.EIO, "Input/output error")
        real(src, dst)

    monkeypatch.setattr(fio.os, "replace", replace)
    with pytest.raises(OutputError, match=r"cannot write '.*run\.csv\.json': Input/output"):
        write_recording(_rec(2), path)
    monkeypatch.undo()
    assert _listing(tmp_path) == ["run.csv", "run.csv.json"]
    with pytest.raises(ConfigError, match=r"sidecar '.*run\.csv\.json' belongs to another "
                                          r"version of '.*run\.csv'.*re-export the pair"):
        read_recording(path)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_interrupted_estimates_write_keeps_the_old_file(tmp_path, monkeypatch, suffix):
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    path = write_estimates(_estimates(1), tmp_path / f"est{suffix}")
    before = {n: (tmp_path / n).read_bytes() for n in _listing(tmp_path)}
    monkeypatch.setattr(pq, "write_table", _half_file(SystemExit(143)))
    monkeypatch.setattr(pcsv, "write_csv", _half_file(SystemExit(143)))
    with pytest.raises(SystemExit):
        write_estimates(_estimates(2), path)
    assert {n: (tmp_path / n).read_bytes() for n in _listing(tmp_path)} == before


def _fail_fsync(*_):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_interrupted_alarm_calibration_bank_and_plot_writes_keep_the_old_files(tmp_path,
                                                                                monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.figure
    import matplotlib.pyplot as plt

    import chainwatch.fileio as fio
    from chainwatch.plots import save_figure

    alarms = write_alarms([_alarm()], tmp_path / "a.jsonl")
    cal_path = _cal(tmp_path / "cal.json")
    bank_path = _bank().save(tmp_path / "b.npz")
    fig = plt.figure()
    png = save_figure(fig, tmp_path / "p.png")
    before = {n: (tmp_path / n).read_bytes() for n in _listing(tmp_path)}
    with monkeypatch.context() as m:
        m.setattr(fio.os, "fsync", _fail_fsync)  # the text writers' flush fails: disk full
        with pytest.raises(OutputError, match=r"a\.jsonl': No space left"):
            write_alarms([_alarm(), _alarm()], alarms)
        with pytest.raises(OutputError, match=r"cal\.json': No space left"):
            load_calibration(cal_path).save(cal_path)
    with monkeypatch.context() as m:
        m.setattr(np, "savez_compressed", _half_file(OSError(errno.ENOSPC, "full")))
        with pytest.raises(OutputError, match=r"b\.npz': No space left"):
            _bank(seed=2).save(bank_path)
        with pytest.raises(OutputError, match="No space left"):  # calibration + bank as one
            load_calibration(cal_path).save_with_bank(cal_path, _bank(seed=3))
    with monkeypatch.context() as m:
        m.setattr(matplotlib.figure.Figure, "savefig",
                  _half_file(OSError(errno.EFBIG, "too large")))
        with pytest.raises(OutputError, match=r"p\.png': File too large"):
            save_figure(plt.figure(), png)
    assert {n: (tmp_path / n).read_bytes() for n in _listing(tmp_path)} == before


def test_a_file_size_limit_leaves_the_old_recording_and_one_error_line(tmp_path):
    # a real limit (ulimit -f): `chainwatch simulate` over an existing good recording fails
    # with one line and exit status 2; the old file is as it was and no temporary is left
    from chainwatch.prototype import simulate

    conv_path = tmp_path / "tiny.toml"
    conv_path.write_text(TINY_TOML)
    victim = write_recording(simulate(load_conveyor(conv_path), 0.05, 1000.0, 1),
                             tmp_path / "victim.parquet")
    old = victim.read_bytes()
    limit = 16384

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    r = subprocess.run([sys.executable, "-c", "from chainwatch.cli import main; main()",
                        "simulate", str(conv_path), "--duration", "1.0", "--no-progress",
                        "--out", str(victim)], capture_output=True, text=True, timeout=120,
                       preexec_fn=small_files, cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stderr.startswith("error: cannot write") and "File too large" in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert victim.read_bytes() == old
    assert _listing(tmp_path) == ["tiny.toml", "victim.parquet"]


# --------------------------------------------------------------------- CSV sidecars
def test_a_csv_sidecar_is_read_only_with_the_csv_it_was_written_with(tmp_path):
    a = write_recording(_rec(1), tmp_path / "a.csv")
    b = write_recording(_rec(2), tmp_path / "b.csv")
    side = _strict(sidecar_path(a).read_text())
    assert side["csv_sha256"] == hashlib.sha256(a.read_bytes()).hexdigest()
    back = read_recording(a)
    assert back.metadata["seed"] == 1 and "csv_sha256" not in back.metadata
    # written on as Parquet, the fingerprint of the CSV goes nowhere
    write_recording(back, tmp_path / "c.parquet")
    assert "csv_sha256" not in read_recording(tmp_path / "c.parquet").metadata
    a.write_bytes(b.read_bytes())  # the CSV replaced, its sidecar kept
    with pytest.raises(ConfigError, match=r"sidecar '.*a\.csv\.json' belongs to another version "
                                          r"of '.*a\.csv'.*re-export the pair"):
        read_recording(a)
    r = CliRunner().invoke(cli, ["estimate", "paper_lab", str(a), "--out",
                                 str(tmp_path / "e.parquet")])
    assert r.exit_code == 2 and "belongs to another version" in r.output, r.output
    assert r.output.count("\n") == 1


def test_a_hand_made_sidecar_without_a_fingerprint_is_accepted(tmp_path):
    a = write_recording(_rec(1), tmp_path / "a.csv")
    side = json.loads(sidecar_path(a).read_text())
    del side["csv_sha256"]
    sidecar_path(a).write_text(json.dumps(side))
    assert read_recording(a).metadata["seed"] == 1


def test_the_estimates_csv_sidecar_holds_the_csv_fingerprint(tmp_path):
    path = write_estimates(_estimates(1), tmp_path / "est.csv")
    side = _strict(sidecar_path(path).read_text())
    assert side["csv_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert side["seed"] == 1 and side["radius"] is None


# --------------------------------------------------------------------- outputs vs inputs
def _invoke(*args: str):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _refused(r, needle: str) -> None:
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error: ") and r.output.count("\n") == 1, r.output
    assert needle in r.output, r.output


@pytest.fixture
def files(tmp_path):
    """A recording, a CSV recording, a conveyor TOML, a calibration JSON naming a bank."""
    rec = write_recording(_rec(1), tmp_path / "rec.parquet")
    csv = write_recording(_rec(2), tmp_path / "n1.csv")
    conv = tmp_path / "tiny.toml"
    conv.write_text(TINY_TOML)
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"format": "chainwatch-calibration", "bank_file": "other.npz"}))
    (tmp_path / "other.npz").write_bytes(b"bank")
    before = {n: (tmp_path / n).read_bytes() for n in _listing(tmp_path)}
    yield {"dir": tmp_path, "rec": rec, "csv": csv, "conv": conv, "cal": cal}
    assert {n: (tmp_path / n).read_bytes() for n in _listing(tmp_path)} == before, \
        "an input was changed or a file left behind"


@pytest.mark.parametrize(("args", "needle"), [
    (["estimate", "paper_lab", "{rec}", "--out", "{rec}"], "--out '{rec}': is an input"),
    (["estimate", "paper_lab", "{csv}", "--out", "{csv}"], "--out '{csv}': is an input"),
    (["estimate", "paper_lab", "{rec}", "--out", "{dir}/e.csv", "--plot", "{rec}"],
     "--plot '{rec}': a plot (PNG) must end in .png (got '.parquet')"),
    (["detect", "paper_lab", "{rec}", "--out", "{rec}"], "--out '{rec}': is an input"),
    (["detect", "paper_lab", "{csv}", "--out", "{csv}.json"], "is an input of this command"),
    (["detect", "{conv}", "{rec}", "--out", "{conv}"], "--out '{conv}': is an input"),
    (["detect", "paper_lab", "{rec}", "--calibration", "{cal}", "--out", "{cal}"],
     "--out '{cal}': is an input"),
    (["detect", "paper_lab", "{rec}", "--calibration", "{cal}", "--out", "{dir}/other.npz"],
     "is an input of this command ('{dir}/other.npz')"),
    (["detect", "paper_lab", "{rec}", "--calibration", "{cal}", "--out", "{dir}/cal.bank.npz",
      "--plot", "{dir}/p.png"], "--out '{dir}/cal.bank.npz': is an input"),
    (["calibrate", "paper_lab", "{csv}", "{rec}", "--out", "{rec}"],
     "--out '{rec}': is an input"),
    (["calibrate", "paper_lab", "{csv}", "--out", "{csv}.json"], "--out '{csv}.json': is an"),
    (["calibrate", "{dir}/tiny.bank.npz", "{rec}", "--out", "{dir}/tiny.json"],
     "--out (its bank) '{dir}/tiny.bank.npz': is an input"),
    (["simulate", "{dir}/conv.parquet", "--out", "{dir}/conv.parquet"], "is an input"),
    (["simulate", "{dir}/c.csv.json", "--out", "{dir}/c.csv"],
     "--out (its sidecar) '{dir}/c.csv.json': is an input"),
    (["demo", "--conveyor", "{dir}/info.json", "--out", "{dir}"], "is an input"),
    (["reproduce", "faults", "--conveyor", "{dir}/faults_alarms.jsonl", "--out", "{dir}"],
     "is an input"),
    (["reproduce", "table1", "--conveyor", "{dir}/fig9_tension_distribution.png", "--out",
      "{dir}"], "is an input"),
])
def test_an_output_that_is_an_input_is_refused_before_any_work(files, args, needle):
    d = files["dir"]
    names = {k: str(v) for k, v in files.items()}
    # conveyor TOMLs under the names of outputs (a TOML may have any name)
    for name in ("conv.parquet", "c.csv.json", "info.json", "faults_alarms.jsonl",
                 "fig9_tension_distribution.png", "tiny.bank.npz"):
        (d / name).write_text(TINY_TOML)
    before = {n: (d / n).read_bytes() for n in _listing(d)}
    r = _invoke(*[a.format(**names) for a in args])
    _refused(r, needle.format(**names))
    assert {n: (d / n).read_bytes() for n in _listing(d)} == before
    for name in ("conv.parquet", "c.csv.json", "info.json", "faults_alarms.jsonl",
                 "fig9_tension_distribution.png", "tiny.bank.npz"):
        (d / name).unlink()


@pytest.mark.parametrize(("args", "needle"), [
    (["simulate", "paper_lab", "--out", "/proc/x.parquet"], "pseudo filesystem"),
    (["estimate", "paper_lab", "{rec}", "--out", "/proc/self/x.csv"], "pseudo filesystem"),
    (["detect", "paper_lab", "{rec}", "--out", "{conv}/x.jsonl"], "is a file, not a folder"),
    (["detect", "paper_lab", "{rec}", "--out", "{dir}/a.jsonl", "--plot", "{conv}/p.png"],
     "--plot '{conv}/p.png': '{conv}' is a file, not a folder"),
    (["calibrate", "paper_lab", "{rec}", "--out", "{conv}/sub/c.json"],
     "'{conv}' is a file, not a folder"),
    (["demo", "--out", "{conv}"], "'{conv}' is a file, not a folder"),
    (["reproduce", "faults", "--out", "/proc/chainwatch"], "pseudo filesystem"),
    (["reproduce", "table1", "--out", "{conv}"], "is a file, not a folder"),
    (["detect", "paper_lab", "{rec}", "--out", "{dir}/a.json", "--plot", "{dir}/x.json"],
     "--plot '{dir}/x.json': a plot (PNG) must end in .png (got '.json')"),
    (["estimate", "paper_lab", "{rec}", "--out", "{dir}/e.csv", "--plot", "{dir}/x.json"],
     "--plot '{dir}/x.json': a plot (PNG) must end in .png"),
    (["estimate", "paper_lab", "{rec}", "--out", "{dir}/e.txt"],
     "--out '{dir}/e.txt': a file of estimates must end in .parquet, .pq or .csv"),
    (["simulate", "paper_lab", "--out", "{dir}/r.json"],
     "--out '{dir}/r.json': a recording must end in .parquet, .pq or .csv"),
    (["detect", "paper_lab", "{rec}", "--out", "{dir}/a.png", "--plot", "{dir}/a.png"],
     "--plot '{dir}/a.png': is also the file of --out"),
])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(files, args, needle):
    names = {k: str(v) for k, v in files.items()}
    r = _invoke(*[a.format(**names) for a in args])
    _refused(r, needle.format(**names))


def test_a_read_only_folder_is_refused(files, monkeypatch):
    # the folder's permission as a user other than root sees it (root writes anywhere)
    import chainwatch.fileio as fio

    ro = files["dir"] / "ro"
    ro.mkdir()
    try:
        real = os.access
        monkeypatch.setattr(fio.os, "access",
                            lambda p, mode: False if Path(p) == ro else real(p, mode))
        r = _invoke("detect", "paper_lab", files["rec"], "--out", ro / "a.jsonl")
        _refused(r, f"--out '{ro}/a.jsonl': folder '{ro}' is not writable")
    finally:
        ro.rmdir()


# --------------------------------------------------------------------- strict JSON
def _alarm() -> Alarm:
    return Alarm(time=1.5, type="breakage", side="left", point=3, point_low=2, point_high=4,
                 severity=float("inf"), severity_unit="N", confidence=0.9,
                 statistic={"name": "cusum-energy", "value": float("nan"), "threshold": 12.0},
                 onset=1.49, extra={"low_tension": None, "lam": np.float64("nan")})


def test_alarm_lines_are_strict_json(tmp_path):
    path = write_alarms([_alarm(), _alarm()], tmp_path / "a.jsonl")
    lines = path.read_text().splitlines()
    assert len(lines) == 2
    got = _strict(lines[0])
    assert got["statistic"]["value"] is None and got["severity"] is None
    assert got["extra"]["lam"] is None and got["point"] == 3
    assert _strict(json.dumps(_alarm().as_json(), allow_nan=False))["onset"] == 1.49
    assert "ALARM t = 1.500 s: BREAKAGE" in _alarm().line()


def test_recording_estimates_calibration_and_bank_files_are_strict_json(tmp_path):
    import pyarrow.parquet as pq

    rec = write_recording(_rec(1), tmp_path / "r.parquet")
    meta = _strict(pq.read_schema(rec).metadata[b"chainwatch"].decode())
    assert meta["gain"] is None
    csv = write_recording(_rec(1), tmp_path / "r.csv")
    assert _strict(sidecar_path(csv).read_text())["gain"] is None
    est = write_estimates(_estimates(), tmp_path / "e.parquet")
    assert _strict(pq.read_schema(est).metadata[b"chainwatch"].decode())["radius"] is None
    cal = load_calibration(_cal(tmp_path / "c.json"))
    cal.extra["note"] = float("nan")
    cal.arming["measured_s"] = float("nan")
    d = _strict(cal.save(tmp_path / "c2.json").read_text())
    assert d["extra"]["note"] is None and d["arming"]["measured_s"] is None
    assert load_calibration(tmp_path / "c2.json").arming["measured_s"] is None
    bank = _bank()
    bank.meta["lost"] = float("nan")
    with np.load(bank.save(tmp_path / "b.npz")) as f:
        assert _strict(str(f["meta"]))["lost"] is None


def test_info_json_is_strict(tmp_path):
    conv = tmp_path / "tiny.toml"
    conv.write_text(TINY_TOML)
    r = _invoke("info", conv, "--json")
    assert r.exit_code == 0, r.output
    assert _strict(r.output)["n"] > 0


def test_limits_json_is_strict(tmp_path):
    conv = tmp_path / "tiny.toml"
    conv.write_text(TINY_TOML)
    cal = load_calibration(_cal(tmp_path / "cal.json", conveyor=str(conv)))
    cal.save_with_bank(tmp_path / "cal.json", _bank())
    r = _invoke("limits", conv, "--calibration", tmp_path / "cal.json", "--json")
    assert r.exit_code == 0, r.output
    assert "rows" in _strict(r.output)


# --------------------------------------------------------------------- calibration values
def _cusum(threshold: float = 15.0) -> dict:
    return dataclasses.asdict(CusumCalibration(
        threshold=threshold, drift=1.0, mode="up", target_mtbfa_s=172800.0, nominal_s=24.0,
        tail_scale=1.0, excursions_per_s=1.0, base_level=0.0, max_nominal=5.0,
        tail_shape=0.0, confidence=0.9, point_threshold=10.0))


def _cal_dict(conveyor: str = "paper_lab") -> dict:
    """A calibration file's JSON, by hand: left sensors 2 and 6 (2 + 4 drive channels)."""
    conv = load_conveyor(conveyor)
    settings = DetectorSettings().as_json()
    settings["arm_time_s"] = 0.5
    return {"format": "chainwatch-calibration", "conveyor": conv.name,
            "conveyor_hash": conveyor_hash(conv), "sensors": {"left": [2, 6], "right": []},
            "dt_s": 1e-3, "observer": {"stiffness_factor": 1.0, "mass_factor": 1.0},
            "settings": settings, "target_mtbfa_s": 86400.0, "nominal_s": 24.0,
            "n_recordings": 2,
            "norm": {"energy_mean": 0.1, "energy_sd": 1.0, "channel_mean": [1.0] * 6,
                     "channel_sd": [1.0] * 6, "drive_stream_sd": [1.0, 1.0, 1e-3, 1e-3],
                     "channel_weight": [1.0] * 6},
            "energy": _cusum(), "channel": _cusum(), "jam": None, "breakage": None,
            "stuck": None, "jam_long": None,
            "baselines": {"drift": 0.5, "trend_up_threshold": 3.0, "trend_up_tail": _cusum()},
            "arming": {"arm_time_s": 0.5, "measured_s": 0.2, "drive": {"measured_s": None}},
            "bank_file": None, "extra": {"jam_test": "off"}}


def _cal(path: Path, conveyor: str = "paper_lab", **changes) -> Path:
    d = _cal_dict(conveyor)
    d.update(changes)
    path.write_text(json.dumps(d))
    return path


def _bank(seed: int = 1) -> Bank:
    """A small bank in the layout of :func:`_cal_dict` (random signatures)."""
    rng = np.random.default_rng(seed)
    kind = np.array(["breakage", "breakage", "stuck", "stuck", "jam", "jam", "sensor-bias",
                     "sensor-bias"])
    return Bank(kind=kind, side=np.array(["left"] * 8),
                point=np.array([1, 7, 4, 10, 3, 9, 2, 6]),
                channel=np.array([-1, -1, -1, -1, -1, -1, 0, 1]),
                signatures=rng.normal(size=(8, 20, 2)), scale=np.full(8, 1e3), dt=1e-3,
                meta={"version": BANK_VERSION, "sensors": {"left": [2, 6], "right": []}},
                phase=np.array([0, 0, 0, 0, 0, 0, -1, -1]),
                drive_signatures=np.concatenate([rng.normal(size=(6, 20, 4)),
                                                 np.zeros((2, 20, 4))]))


def test_a_hand_made_calibration_loads_and_round_trips(tmp_path):
    cal = load_calibration(_cal(tmp_path / "cal.json"))
    assert cal.energy.threshold == 15.0 and cal.settings["arm_time_s"] == 0.5
    back = load_calibration(cal.save(tmp_path / "again.json"))
    assert back.energy == cal.energy and back.channel == cal.channel
    assert back.settings == cal.settings and back.norm == cal.norm
    saved = _strict((tmp_path / "again.json").read_text())
    assert saved["extra"]["supported_mtbfa_s"] == SUPPORTED_EXTRAPOLATION * 24.0


def _set(d: dict, dotted: str, value) -> None:
    keys = dotted.replace("[", ".").replace("]", "").split(".")
    node = d
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last = keys[-1]
    if value is _DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


_DELETE = object()


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("energy.threshold", -1, "energy.threshold: -1 must be a finite number > 0 and <= 1e+06"),
    ("channel.threshold", 0, "channel.threshold: 0 must be a finite number > 0"),
    ("energy.threshold", float("nan"), "energy.threshold: NaN must be a finite number"),
    ("energy.threshold", 1e9, "energy.threshold: 1000000000.0 must be a finite number > 0 and "
                              "<= 1e+06 (a calibrated threshold; recalibrate)"),
    ("energy.threshold", "12", "energy.threshold: \"12\" must be a finite number"),
    ("jam", _cusum(float("inf")), "jam.threshold: Infinity must be a finite number"),
    ("energy.bogus", 1, "energy.bogus: not a field of a threshold fit"),
    ("energy.mode", "sideways", "energy.mode: \"sideways\" must be \"up\" or \"down\""),
    ("energy.tail_scale", 0, "energy.tail_scale: 0 must be a finite number > 0"),
    ("energy.confidence", 1.5, "energy.confidence: 1.5 must be a number in [0, 1)"),
    ("settings.arm_time_s", -0.5, "settings.arm_time_s: -0.5 must be a finite number >= 0"),
    ("settings.arm_time_s", None, "settings.arm_time_s: null must be a finite number >= 0"),
    ("settings.innov_ar_order", "x", "settings.innov_ar_order: \"x\" must be an integer"),
    ("settings.adapt_scale", 1, "settings.adapt_scale: 1 must be true or false"),
    ("settings.bogus", 1, "settings.bogus: not a setting of this chainwatch's detector"),
    ("settings.energy_drift", float("inf"), "settings.energy_drift: Infinity must be a finite"),
    ("dt_s", 0, "dt_s: 0 must be a finite number > 0 (s)"),
    ("dt_s", -1e-3, "dt_s: -0.001 must be a finite number > 0 (s)"),
    ("observer.mass_factor", 0, "observer.mass_factor: 0 must be a finite number > 0"),
    ("sensors.left[0]", 0, "sensors.left[0]: 0 must be a contact point, an integer >= 1"),
    ("sensors.left[1]", 2.5, "sensors.left[1]: 2.5 must be a contact point"),
    ("sensors.middle", [1], "sensors.middle: a side must be \"left\" or \"right\""),
    ("sensors.left", [2, 2], "sensors.left: a point is listed twice"),
    ("nominal_s", -1, "nominal_s: -1 must be a finite number >= 0 (s)"),
    ("n_recordings", 0, "n_recordings: 0 must be an integer >= 1"),
    ("n_recordings", 1.5, "n_recordings: 1.5 must be an integer >= 1"),
    ("target_mtbfa_s", 0, "target_mtbfa_s: 0 must be a finite number > 0 (s)"),
    ("norm.energy_sd", -1, "norm.energy_sd: -1 must be a finite number > 0"),
    ("norm.channel_sd[2]", 0, "norm.channel_sd[2]: 0 must be a finite number > 0"),
    ("norm.channel_mean", [1.0] * 5, "norm.channel_mean: 5 values, the sensors and drive "
                                     "channels need 6"),
    ("norm.channel_mean[0]", "x", "norm.channel_mean[0]: \"x\" must be a finite number"),
    ("baselines.trend_up_threshold", float("nan"), "baselines.trend_up_threshold: NaN must be"),
    ("arming.measured_s", "soon", "arming.measured_s: \"soon\" must be a finite number"),
    ("bank_sha256", "abc", "bank_sha256: \"abc\" must be a SHA-256 (64 hex digits) or null"),
    ("bank_file", 3, "bank_file: 3 must be a file name or null"),
    ("conveyor", "", "conveyor: \"\" must be a non-empty string"),
    ("extra", [], "extra: [] must be a JSON object"),
    ("energy", _DELETE, "energy: missing (the file is not a complete calibration"),
    ("settings", _DELETE, "settings: missing"),
    ("energy.threshold", _DELETE, "energy.threshold: missing"),
])
def test_a_bad_calibration_value_is_a_one_line_error_naming_the_field(tmp_path, field, value,
                                                                      needle):
    d = _cal_dict()
    _set(d, field, value if value is _DELETE else copy.deepcopy(value))
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ConfigError) as info:
        load_calibration(path)
    msg = str(info.value)
    assert msg.startswith(f"calibration '{path}': ") and "\n" not in msg, msg
    assert needle in msg, msg


def test_max_threshold_is_what_the_bound_says(tmp_path):
    # a threshold at the bound loads; the next float above it is refused, naming the bound
    d = _cal_dict()
    path = tmp_path / "cal.json"
    d["energy"]["threshold"] = MAX_THRESHOLD
    path.write_text(json.dumps(d))
    assert load_calibration(path).energy.threshold == MAX_THRESHOLD
    d["energy"]["threshold"] = math.nextafter(MAX_THRESHOLD, math.inf)
    path.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match=r"energy\.threshold: .* <= "
                       + re.escape(f"{MAX_THRESHOLD:g} ")):
        load_calibration(path)


@pytest.mark.parametrize(("content", "needle"), [
    (None, "no such file"),
    (b"\x00\x01\xff garbage", "cannot be read"),
    (b'{"format": "chainwatch-calibration", "conv', "not JSON (truncated or not a calibration"),
    (b"conveyor = 'paper_lab'\n", "not JSON"),
    (b"", "not JSON"),
    (b"[1, 2]", "format must be 'chainwatch-calibration'"),
    (b'{"format": "chainwatch-campaign"}', "format must be 'chainwatch-calibration'"),
])
def test_an_unreadable_calibration_file_is_a_one_line_error(tmp_path, content, needle):
    path = tmp_path / "cal.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=r"^calibration file '.*cal\.json': ") as info:
        load_calibration(path)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_a_bad_calibration_is_exit_2_at_the_cli(tmp_path):
    d = _cal_dict()
    d["energy"]["threshold"] = -1
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(d))
    r = _invoke("limits", "paper_lab", "--calibration", path)
    _refused(r, f"error: calibration '{path}': energy.threshold: -1 must be a finite number > 0")


# --------------------------------------------------------------------- bank tied by a hash
def test_a_calibration_saved_with_its_bank_records_the_bank_hash(tmp_path):
    cal = load_calibration(_cal(tmp_path / "cal.json"))
    cal_path, bank_path = cal.save_with_bank(tmp_path / "cal.json", _bank())
    assert bank_path == tmp_path / "cal.bank.npz"
    assert _listing(tmp_path) == ["cal.bank.npz", "cal.json"]
    saved = _strict(cal_path.read_text())
    assert saved["bank_file"] == "cal.bank.npz"
    assert saved["bank_sha256"] == hashlib.sha256(bank_path.read_bytes()).hexdigest()
    notes = []
    back, bank = load_calibration_and_bank(str(cal_path), note=notes.append)
    assert notes == [] and back.bank_sha256 == saved["bank_sha256"]
    np.testing.assert_array_equal(bank.signatures, _bank().signatures)
    # save() after the bank is written ties it too (the bank file as it is on disk)
    _bank(seed=5).save(tmp_path / "b5.npz")
    back.bank_file = "b5.npz"
    d = _strict(back.save(tmp_path / "cal5.json").read_text())
    assert d["bank_sha256"] == hashlib.sha256((tmp_path / "b5.npz").read_bytes()).hexdigest()
    load_calibration_and_bank(str(tmp_path / "cal5.json"), note=notes.append)
    assert notes == []


def test_a_bank_from_another_calibration_is_refused(tmp_path):
    cal = load_calibration(_cal(tmp_path / "cal.json"))
    cal_path, bank_path = cal.save_with_bank(tmp_path / "cal.json", _bank())
    _bank(seed=2).save(bank_path)  # another calibration's bank in its place
    with pytest.raises(ConfigError, match=r"bank '.*cal\.bank\.npz' is not the one calibration "
                                          r"'.*cal\.json' was made with \(sha256 [0-9a-f]{12}"
                                          r"\.\.\..*\): recalibrate, or restore the bank"):
        load_calibration_and_bank(str(cal_path))
    r = _invoke("limits", "paper_lab", "--calibration", cal_path)
    _refused(r, "is not the one calibration")


def test_an_older_calibration_without_a_bank_hash_loads_with_a_note(tmp_path):
    _bank().save(tmp_path / "cal.bank.npz")
    path = _cal(tmp_path / "cal.json", bank_file="cal.bank.npz")
    notes = []
    cal, bank = load_calibration_and_bank(str(path), note=notes.append)
    assert cal.bank_sha256 is None and bank.kind.size == 8
    assert len(notes) == 1 and notes[0].startswith(f"note: calibration '{path}' records no "
                                                   "bank_sha256")
    assert "recalibrate to tie them" in notes[0]


@pytest.mark.parametrize(("how", "needle"), [
    ("garbage", "not a readable chainwatch bank file"),
    ("truncated", "BadZipFile"),
    ("empty", "not a readable chainwatch bank file"),
    ("missing_array", "array 'point' is missing"),
    ("bad_meta", "not a readable chainwatch bank file"),
    ("single_array", "a single array, not a bank archive"),
    ("wrong_shape", "array 'scale' has shape (5,)"),
    ("missing_file", "no such file"),
])
def test_a_garbage_or_truncated_bank_is_a_one_line_error(tmp_path, how, needle):
    path = _bank().save(tmp_path / "cal.bank.npz")
    good = path.read_bytes()
    b = _bank()
    if how == "garbage":
        path.write_bytes(os.urandom(500))
    elif how == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "missing_array":
        with path.open("wb") as f:
            np.savez(f, kind=b.kind, side=b.side)
    elif how == "bad_meta":
        with np.load(path) as f:
            arrays = dict(f)
        arrays["meta"] = np.array("{not json")
        with path.open("wb") as f:
            np.savez(f, **arrays)
    elif how == "single_array":
        with path.open("wb") as f:
            np.save(f, np.zeros(3))
    elif how == "wrong_shape":
        dataclasses.replace(b, scale=np.ones(5)).save(path)
    elif how == "missing_file":
        path.unlink()
    with pytest.raises(ConfigError) as info:
        load_bank(path)
    msg = str(info.value)
    assert msg.startswith(f"bank '{path}': ") and "\n" not in msg, msg
    assert needle in msg, msg
    # through a calibration (an older one without the hash, so the bank itself is read)
    cal = _cal(tmp_path / "cal.json", bank_file="cal.bank.npz")
    r = _invoke("limits", "paper_lab", "--calibration", cal)
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    err = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]
    assert len(err) == 1 and (needle in err[0] or "not found" in err[0]), r.output


def test_load_calibrated_bank_names_a_missing_bank(tmp_path):
    cal = load_calibration(_cal(tmp_path / "cal.json"))
    with pytest.raises(ConfigError, match="bank_file: none named"):
        load_calibrated_bank(cal, tmp_path / "cal.json")
    cal.bank_file = str(tmp_path / "gone.npz")
    with pytest.raises(ConfigError, match=r"gone\.npz' not found .*restore it, or recalibrate"):
        load_calibrated_bank(cal, tmp_path / "cal.json")


# --------------------------------------------------------------------- supported MTBFA
def _with_mtbfa(tmp_path: Path, mtbfa_s: float, nominal_s: float,
                target_s: float = 86400.0) -> Calibration:
    # energy and channel tests with unit excursion rates and exponential tails of unit scale
    # above 0: each threshold h gives exp(-h) excursions a second, 2 exp(-h) together
    h = math.log(2 * mtbfa_s)
    d = _cal_dict()
    d["energy"]["threshold"] = d["channel"]["threshold"] = h
    d["nominal_s"], d["target_mtbfa_s"] = nominal_s, target_s
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(d))
    cal = load_calibration(path)
    assert cal.extrapolated_mtbfa_s() == pytest.approx(mtbfa_s)
    return cal


def test_a_calibration_on_seconds_says_its_mtbfa_is_an_extrapolation(tmp_path):
    cal = _with_mtbfa(tmp_path, 1.07e3 * 3600, 24.0)  # 2 x 12 s armed
    f = cal.false_alarm_support()
    assert f["supported_mtbfa_s"] == SUPPORTED_EXTRAPOLATION * 24.0
    assert f["shown_mtbfa_s"] == pytest.approx(24.0 / -math.log(0.05))  # Poisson: none in T
    assert f["extrapolation"] == pytest.approx(1.07e3 * 3600 / 24.0)
    (line,) = mtbfa_support_lines(cal)
    assert line.startswith("warning: the thresholds were fitted on 0.0067 h of nominal "
                           "running; 1.07e+03 h between false alarms, extrapolated by the tail "
                           "fits, is ~160000 x beyond it, not a measured rate"), line
    assert line.endswith("calibrate on at least 2.4 h of nominal running for a 24 h target")
    # stored in the file, the thresholds as they were
    back = load_calibration(cal.save(tmp_path / "saved.json"))
    saved = _strict((tmp_path / "saved.json").read_text())
    assert saved["extra"]["supported_mtbfa_s"] == pytest.approx(240.0)
    assert back.energy.threshold == cal.energy.threshold
    assert back.channel.threshold == cal.channel.threshold


def test_a_calibration_on_enough_running_has_no_caveat(tmp_path):
    assert mtbfa_support_lines(_with_mtbfa(tmp_path, 30 * 3600.0, 4 * 3600.0)) == []
    # the target within the support but the tail fits' extrapolation beyond it: said so
    (line,) = mtbfa_support_lines(_with_mtbfa(tmp_path, 1e4 * 3600.0, 3 * 3600.0))
    assert line.endswith("; the 24 h target is within what it supports"), line
