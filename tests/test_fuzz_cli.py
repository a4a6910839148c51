"""Fuzz of the command line: random and mutated inputs to every verb.

Each example builds a scratch folder with real inputs (a small conveyor, recordings, a
calibration and its bank, a campaign config), some of them mutated (fields changed, columns
rescaled, rows cut, bytes truncated or replaced), draws the arguments of one verb, runs it
in-process and asserts:

- no Python traceback, and exit status 0 or 2 (1 is an internal error);
- no file that existed before changed, unless it is a named output of the command;
- no file appeared but the named outputs (and their companions: a CSV's sidecar, a
  calibration's bank), and no temporary file was left behind;
- every named output is either complete (it parses: Parquet, CSV with its sidecar, strict
  JSON, PNG, NPZ) or absent; a refused command (exit 2) changed nothing at all.

The examples are derandomized (the same in every run); ``CHAINWATCH_FUZZ_SCALE=10`` runs ten
times as many for a deeper local search.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from chainwatch.cli import cli

SCALE = int(os.environ.get("CHAINWATCH_FUZZ_SCALE", "1"))
REPO = Path(__file__).resolve().parents[1]


def _settings(n: int):
    return settings(max_examples=n * SCALE, deadline=None, derandomize=True,
                    suppress_health_check=list(HealthCheck), database=None)


# ---------------------------------------------------------------------- the inputs


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        if isinstance(v, float) and math.isnan(v):
            return "nan"
        if isinstance(v, float) and math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dump_toml(data: dict) -> str:
    """A TOML text of ``data`` (scalars and lists at the top, then tables, nested tables
    as dotted headers; arrays of tables as [[name]])."""
    lines: list[str] = []

    def table(prefix: str, d: dict) -> None:
        scalars = {k: v for k, v in d.items()
                   if not isinstance(v, dict)
                   and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{json.dumps(k)} = {_toml_value(v)}")
        for k, v in d.items():
            name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
            if isinstance(v, dict):
                table(name, v)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for item in v:
                    lines.append(f"[[{name}]]")
                    for kk, vv in item.items():
                        lines.append(f"{json.dumps(kk)} = {_toml_value(vv)}")

    table("", data)
    return "\n".join(lines) + "\n"


def tiny_conveyor() -> dict:
    text = (resources.files("chainwatch.presets") / "paper_lab.toml").read_text()
    d = tomllib.loads(text)
    d["name"] = "fuzz_tiny"
    d["n_elements"] = 24
    d["sensors"]["left"] = [3, 9, 15, 21]
    d["sensors"]["right"] = [3, 15]
    # the schema's less common fields, so that mutations reach them too
    d["geometry"]["sprocket_element_length_m"] = 0.2
    d["friction"]["chain_trough_return"] = 0.3
    d["drives"]["head"]["ramp_shape"] = "s-curve"
    d["sensors"]["offset_n"] = {"tension_left_9": 150.0}
    d["element"] = [{"index": 8, "resistance_n_s_per_m": 400.0, "length_m": 0.16}]
    return d


@dataclass
class World:
    """Valid inputs made once per session (the slow part: simulations and a calibration)."""

    root: Path
    files: dict[str, Path]


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> World:
    root = tmp_path_factory.mktemp("fuzz_world")
    conv = root / "tiny.toml"
    conv.write_text(dump_toml(tiny_conveyor()))
    runner = CliRunner()

    def ok(*args: str) -> None:
        res = runner.invoke(cli, list(args))
        assert res.exit_code == 0, (args, res.output)

    ok("simulate", str(conv), "--duration", "12", "--seed", "1", "--no-progress",
       "--out", str(root / "n1.parquet"))
    ok("simulate", str(conv), "--duration", "12", "--seed", "2", "--no-progress",
       "--out", str(root / "n2.parquet"))
    ok("simulate", str(conv), "--duration", "3.5", "--seed", "3", "--no-progress",
       "--fault", "breakage:left:6@3.01", "--out", str(root / "f.parquet"))
    ok("simulate", str(conv), "--duration", "3.5", "--seed", "4", "--no-progress",
       "--out", str(root / "f.csv"))
    ok("calibrate", str(conv), str(root / "n1.parquet"), str(root / "n2.parquet"),
       "--out", str(root / "cal.json"))
    camp = root / "campaign.toml"
    camp.write_text((REPO / "campaigns" / "tiny.toml").read_text())
    files = {p.name: p for p in root.iterdir() if p.is_file()}
    return World(root, files)


# ---------------------------------------------------------------------- mutations

BAD_VALUES = [0, -1, 1e12, "x", float("nan"), float("inf"), True, [], {"a": 1}, 2000, 1e-9]


def _leaves(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, (*prefix, k))
        else:
            yield (*prefix, k)


def mutate_toml(data: st.DataObject, src: Path, dst: Path) -> None:
    """A conveyor or campaign TOML with one field changed, deleted or added, or its bytes
    cut or replaced."""
    how = data.draw(st.sampled_from(["set", "delete", "add", "truncate", "garbage", "empty"]))
    raw = src.read_bytes()
    if how == "truncate":
        dst.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
        return
    if how == "garbage":
        dst.write_bytes(data.draw(st.binary(min_size=1, max_size=64)) + b"\xff\xfe\x00")
        return
    if how == "empty":
        dst.write_text(data.draw(st.sampled_from(["", "# nothing\n", "\n\n"])))
        return
    d = tomllib.loads(raw.decode())
    leaves = sorted(_leaves(d))
    path = data.draw(st.sampled_from(leaves))
    node = d
    for k in path[:-1]:
        node = node[k]
    if how == "set":
        node[path[-1]] = data.draw(st.sampled_from(BAD_VALUES))
    elif how == "delete":
        del node[path[-1]]
    else:
        node[data.draw(st.sampled_from(["bogus", "rate", "speed", "ramp_shape",
                                        "chain_trough_carrying", "length_m"]))] = 1.0
    dst.write_text(dump_toml(d))


REC_MUTATIONS = [
    "kn", "negate", "spike", "inf", "huge", "nan_column", "all_nan", "time_offset",
    "time_ms", "time_negative", "rows1", "rows2", "rows50", "gap", "repeat", "drop_column",
    "rename_column", "rpm", "torque_knm", "meta_npoints", "meta_garbage", "truncate_bytes",
    "garbage_bytes", "meta_rate", "string_column",
]


def _read_table(path: Path) -> pa.Table:
    if path.suffix == ".csv":
        return pcsv.read_csv(path)
    return pq.read_table(path)


def _write_table(table: pa.Table, path: Path, meta: dict | None) -> None:
    if path.suffix == ".csv":
        pcsv.write_csv(table, path)
        sidecar = path.with_name(path.name + ".json")
        if meta is not None:
            sidecar.write_text(json.dumps(meta))
        elif sidecar.exists():
            sidecar.unlink()
    else:
        if meta is not None:
            table = table.replace_schema_metadata({b"chainwatch": json.dumps(meta).encode()})
        pq.write_table(table, path)


def _meta(path: Path) -> dict:
    if path.suffix == ".csv":
        return json.loads(path.with_name(path.name + ".json").read_text())
    return json.loads(pq.read_table(path).schema.metadata[b"chainwatch"])


def mutate_recording(data: st.DataObject, src: Path, dst: Path) -> None:
    how = data.draw(st.sampled_from(REC_MUTATIONS))
    if how in ("truncate_bytes", "garbage_bytes"):
        raw = src.read_bytes()
        dst.write_bytes(raw[: len(raw) // 2] if how == "truncate_bytes"
                        else bytes(np.random.default_rng(7).integers(0, 256, 3000, np.uint8)))
        if src.suffix == ".csv":
            shutil.copy(src.with_name(src.name + ".json"), dst.with_name(dst.name + ".json"))
        return
    table = _read_table(src)
    meta = _meta(src)
    cols = {n: table.column(n).to_numpy(zero_copy_only=False).astype(float)
            for n in table.column_names}
    tension = [n for n in cols if n.startswith("tension_")]
    col = data.draw(st.sampled_from(tension))
    row = data.draw(st.integers(0, len(cols["time"]) - 1))
    if how == "kn":
        for n in tension:
            cols[n] = cols[n] / 1e3
    elif how == "negate":
        for n in tension:
            cols[n] = -cols[n]
    elif how in ("spike", "inf", "huge"):
        cols[col][row] = {"spike": 1e12, "inf": np.inf, "huge": 1e308}[how]
    elif how == "nan_column":
        cols[col][:] = np.nan
    elif how == "all_nan":
        for n in tension:
            cols[n][row:] = np.nan
    elif how == "time_offset":
        cols["time"] = cols["time"] + 1000.0
    elif how == "time_ms":
        cols["time"] = cols["time"] * 1000.0
    elif how == "time_negative":
        cols["time"] = cols["time"] - 10.0
    elif how in ("rows1", "rows2", "rows50"):
        k = int(how[4:])
        cols = {n: v[:k] for n, v in cols.items()}
    elif how == "gap":
        keep = np.ones(len(cols["time"]), bool)
        keep[1000:1200] = False
        cols = {n: v[keep] for n, v in cols.items()}
    elif how == "repeat":
        cols["time"][row] = cols["time"][max(row - 1, 0)]
    elif how == "drop_column":
        del cols[data.draw(st.sampled_from(sorted(cols)))]
    elif how == "rename_column":
        name = data.draw(st.sampled_from(sorted(cols)))
        cols["bogus_" + name] = cols.pop(name)
    elif how == "rpm":
        cols["speed_head"] = cols["speed_head"] * 60 / (2 * np.pi)
        cols["speed_tail"] = cols["speed_tail"] * 60 / (2 * np.pi)
    elif how == "torque_knm":
        cols["torque_head"] = cols["torque_head"] / 1e3
        cols["torque_tail"] = cols["torque_tail"] / 1e3
    elif how == "meta_npoints":
        meta["n_points"] = data.draw(st.sampled_from(["abc", -4, 3, 1e9, None, [1]]))
    elif how == "meta_garbage":
        meta = data.draw(st.sampled_from([[], "x", {"num_chains": "two"}, {"rate_hz": 0}]))
    elif how == "meta_rate":
        meta["rate_hz"] = data.draw(st.sampled_from([1.0, 500.0, -1.0, "fast"]))
    elif how == "string_column":
        table = pa.table({**{n: pa.array(v) for n, v in cols.items() if n != col},
                          col: pa.array(["x"] * len(cols[col]))})
        _write_table(table, dst, meta)
        return
    table = pa.table({n: pa.array(v) for n, v in cols.items()})
    if dst.suffix == ".csv" and not isinstance(meta, dict):
        dst.with_name(dst.name + ".json").write_text(json.dumps(meta))
        _write_table(table, dst, None)
        dst.with_name(dst.name + ".json").write_text(json.dumps(meta))
        return
    _write_table(table, dst, meta)


def mutate_calibration(data: st.DataObject, src: Path, dst: Path) -> None:
    how = data.draw(st.sampled_from(["set", "delete", "truncate", "garbage", "bank_garbage",
                                     "bank_truncate", "bank_missing", "bank_other"]))
    raw = src.read_text()
    cal = json.loads(raw)
    bank_src = src.with_name(cal["bank_file"])
    bank_dst = dst.with_suffix(".bank.npz")
    shutil.copy(bank_src, bank_dst)
    cal["bank_file"] = bank_dst.name
    if how == "set":
        leaves = sorted(_leaves(cal))
        path = data.draw(st.sampled_from(leaves))
        node = cal
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = data.draw(st.sampled_from(
            [-1, 0, 1e9, "x", None, [], float("nan"), -1e-3, 1e308]))
    elif how == "delete":
        key = data.draw(st.sampled_from(sorted(cal)))
        del cal[key]
    text = json.dumps(cal)
    if how == "truncate":
        text = text[: data.draw(st.integers(0, len(text) - 1))]
    elif how == "garbage":
        text = "\x00\x01garbage{"
    dst.write_text(text)
    if how == "bank_garbage":
        bank_dst.write_bytes(b"PK\x03\x04 not a zip at all")
    elif how == "bank_truncate":
        raw_b = bank_src.read_bytes()
        bank_dst.write_bytes(raw_b[: len(raw_b) // 3])
    elif how == "bank_missing":
        bank_dst.unlink()
    elif how == "bank_other":
        z = dict(np.load(bank_src))
        z["signatures"] = z["signatures"] * 1.5
        with open(bank_dst, "wb") as f:
            np.savez(f, **z)


# ---------------------------------------------------------------------- one example


def _snapshot(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _strict(text: str):
    def bad(c):
        raise AssertionError(f"non-strict JSON constant {c}")

    return json.loads(text, parse_constant=bad)


def _complete(path: Path, kind: str) -> None:
    """Assert that an output file parses as what it claims to be."""
    if kind == "png":
        raw = path.read_bytes()
        assert raw.startswith(b"\x89PNG\r\n\x1a\n") and raw[-12:-4] == b"\x00\x00\x00\x00IEND"
    elif kind == "jsonl":
        for line in path.read_text().splitlines():
            _strict(line)
    elif kind == "json":
        _strict(path.read_text())
    elif kind == "table":
        if path.suffix.lower() == ".csv":
            pcsv.read_csv(path)
            _strict(path.with_name(path.name + ".json").read_text())
        else:
            pq.read_table(path)
    elif kind == "npz":
        with np.load(path) as z:
            list(z.keys())


class Scratch:
    """A per-example folder: inputs copied or mutated in, outputs named."""

    def __init__(self, world: World, data: st.DataObject):
        self.world, self.data = world, data
        self.dir = Path(tempfile.mkdtemp(dir=world.root, prefix="ex_"))
        self.outputs: dict[Path, str] = {}
        self.companions: set[Path] = set()
        self.dirs: list[Path] = []

    def copy(self, name: str) -> Path:
        src = self.world.files[name]
        dst = self.dir / name
        if not dst.exists():
            shutil.copy(src, dst)
            side = src.with_name(src.name + ".json")
            if src.suffix == ".csv" and side.exists():
                shutil.copy(side, dst.with_name(dst.name + ".json"))
            if name == "cal.json":
                shutil.copy(self.world.root / "cal.bank.npz", self.dir / "cal.bank.npz")
                c = json.loads(dst.read_text())
                c["bank_file"] = "cal.bank.npz"
                dst.write_text(json.dumps(c, indent=1))
        return dst

    def fresh(self, stem: str, suffix: str) -> Path:
        k = len(list(self.dir.iterdir()))
        return self.dir / f"{stem}{k}{suffix}"

    def conveyor(self, presets: bool = True) -> str:
        pool = ["tiny"] * 3 + ["mutated", "missing", "folder"] + (["paper_lab"] if presets
                                                                  else [])
        kind = self.data.draw(st.sampled_from(pool), label="conveyor")
        if kind == "tiny":
            return str(self.copy("tiny.toml"))
        if kind == "paper_lab":
            return "paper_lab"
        if kind == "missing":
            return str(self.dir / "nope.toml")
        if kind == "folder":
            return str(self.dir)
        dst = self.fresh("conv", ".toml")
        mutate_toml(self.data, self.copy("tiny.toml"), dst)
        return str(dst)

    def recording(self) -> str:
        base = self.data.draw(st.sampled_from(["f.parquet", "f.csv", "n1.parquet"]),
                              label="recording")
        if self.data.draw(st.booleans(), label="mutate recording"):
            dst = self.fresh("rec", Path(base).suffix)
            mutate_recording(self.data, self.copy(base), dst)
            return str(dst)
        return str(self.copy(base))

    def calibration(self) -> str:
        kind = self.data.draw(st.sampled_from(["valid", "valid", "mutated", "missing"]),
                              label="calibration")
        if kind == "valid":
            return str(self.copy("cal.json"))
        if kind == "missing":
            return str(self.dir / "nocal.json")
        dst = self.fresh("cal", ".json")
        self.copy("cal.json")
        mutate_calibration(self.data, self.dir / "cal.json", dst)
        return str(dst)

    def out(self, kind: str, suffixes: list[str], inputs: list[str]) -> str:
        """An output path: new, an existing unrelated file, an input, odd places."""
        how = self.data.draw(st.sampled_from(["new"] * 5 + ["existing", "input",
                                              "folder", "under_file", "proc", "suffix"]),
                             label="out")
        suffix = self.data.draw(st.sampled_from(suffixes), label="suffix")
        if how == "input" and inputs:
            p = Path(self.data.draw(st.sampled_from(inputs)))
        elif how == "existing":
            p = self.fresh("old", suffix)
            p.write_bytes(b"precious old content\n")
            if suffix == ".csv":
                p.with_name(p.name + ".json").write_text("{}")
        elif how == "folder":
            p = self.dir
        elif how == "under_file":
            f = self.fresh("afile", ".txt")
            f.write_text("x")
            p = f / f"x{suffix}"
        elif how == "proc":
            p = Path("/proc/chainwatch_fuzz") / f"x{suffix}"
        elif how == "suffix":
            p = self.fresh("out", ".weird")
        else:
            p = self.fresh("out", suffix)
        if p.parent == self.dir or self.dir in p.parents:
            self.outputs[p] = kind
            if p.suffix.lower() == ".csv":
                self.companions.add(p.with_name(p.name + ".json"))
        return str(p)

    def check(self, res, before: dict[str, str]) -> None:
        out = res.output
        assert "Traceback" not in out, out
        assert res.exception is None or isinstance(res.exception, SystemExit), (
            f"{type(res.exception).__name__}: {res.exception}\n{out}")
        assert res.exit_code in (0, 2), out
        after = _snapshot(self.dir)
        named = {str(p.relative_to(self.dir)) for p in (*self.outputs, *self.companions)
                 if self.dir in p.parents}
        under = [str(d.relative_to(self.dir)) for d in self.dirs]

        def allowed(rel: str) -> bool:
            return rel in named or any(rel.startswith(u + "/") for u in under)

        for rel, digest in before.items():
            if after.get(rel) != digest:
                assert res.exit_code == 0 and allowed(rel), (
                    f"{rel} changed or vanished (exit {res.exit_code})\n{out}")
        for rel in after:
            if rel not in before:
                assert ".tmp" not in rel, f"temporary file left: {rel}\n{out}"
                assert res.exit_code == 0 and allowed(rel), (
                    f"unexpected new file {rel} (exit {res.exit_code})\n{out}")
        if res.exit_code == 0:
            for p, kind in self.outputs.items():
                rel = str(p.relative_to(self.dir))
                if p.is_file() and after.get(rel) != before.get(rel):
                    _complete(p, kind)

    def run(self, args: list[str]) -> None:
        before = _snapshot(self.dir)
        res = CliRunner().invoke(cli, args, catch_exceptions=True)
        event(f"exit status {res.exit_code}")
        try:
            self.check(res, before)
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)


def pick(data: st.DataObject, label: str, pool: list[str]) -> str:
    return data.draw(st.sampled_from(pool), label=label)


NUMBERS = ["0", "-1", "nan", "inf", "x", "1e308", ""]

# ---------------------------------------------------------------------- the verbs


@_settings(20)
@given(data=st.data())
def test_fuzz_info(world, data):
    s = Scratch(world, data)
    args = ["info", s.conveyor()]
    if data.draw(st.booleans()):
        args.append("--json")
    s.run(args)


@_settings(20)
@given(data=st.data())
def test_fuzz_simulate(world, data):
    s = Scratch(world, data)
    conv = s.conveyor()
    args = ["simulate", conv, "--no-progress",
            "--duration", pick(data, "duration", ["0.05", "0.2", *NUMBERS, "1e9"]),
            "--rate", pick(data, "rate", ["1000", "500", "0", "-1", "1e7", "nan"]),
            "--seed", pick(data, "seed", ["0", "3", "-1", "x"])]
    for _ in range(data.draw(st.integers(0, 2))):
        args += ["--fault", pick(data, "fault", [
            "breakage:left:6@0.1", "breakage:left:6@5.0", "stuck:right:3@0.1:50",
            "stuck:right:3@0.1:50kN", "jam:left:1@0.1:x0", "jam:left:99@0.1:x1.5",
            "sensor-stuck:left:3@0.1", "bogus", "breakage:up:6@0.1", "breakage:left:6@-1"])]
    if data.draw(st.booleans()):
        args += ["--speed-change", pick(data, "speed", ["0.1:0.7:0.05", "9:0.5:1", "x",
                                                        "0.1:-1:0.1", "0.1:0.5:0"])]
    if data.draw(st.booleans()):
        args += ["--sensors", pick(data, "sensors", ["3,9", "every:2", "0,99", "x", "",
                                                     "right:3", "left:3,3"])]
    if data.draw(st.booleans()):
        args += ["--step", pick(data, "step", ["1e-3", "0", "-1", "nan"])]
    args += ["--out", s.out("table", [".parquet", ".csv"],
                            [conv] if Path(conv).is_file() else [])]
    s.run(args)


@_settings(20)
@given(data=st.data())
def test_fuzz_estimate(world, data):
    s = Scratch(world, data)
    conv, rec = s.conveyor(), s.recording()
    args = ["estimate", conv, rec]
    if data.draw(st.booleans()):
        args += ["--sensors", pick(data, "sensors", ["3,9", "every:2", "0", "x", "right:3"])]
    if data.draw(st.booleans()):
        args += ["--i0", pick(data, "i0", ["1", "2", "0", "-1", "x", "25"])]
    args += ["--out", s.out("table", [".parquet", ".csv"], [rec, conv])]
    if data.draw(st.booleans()):
        args += ["--plot", s.out("png", [".png", ".json"], [rec])]
    s.run(args)


@_settings(16)
@given(data=st.data())
def test_fuzz_detect(world, data):
    s = Scratch(world, data)
    conv, rec, cal = s.conveyor(presets=False), s.recording(), s.calibration()
    args = ["detect", conv, rec, "--calibration", cal]
    if data.draw(st.booleans()):
        args.append("--no-baselines")
    if data.draw(st.booleans()):
        args += ["--sensors", pick(data, "sensors", ["3,9", "0", "x", "right:3,15"])]
    args += ["--out", s.out("jsonl", [".jsonl", ".json"], [rec, cal, conv])]
    if data.draw(st.booleans()):
        args += ["--plot", s.out("png", [".png", ".json"], [rec, cal])]
    s.run(args)


@_settings(6)
@given(data=st.data())
def test_fuzz_calibrate(world, data):
    s = Scratch(world, data)
    conv = s.conveyor(presets=False)
    recs = [s.recording() for _ in range(data.draw(st.integers(1, 2)))]
    args = ["calibrate", conv, *recs,
            "--mtbfa-h", pick(data, "mtbfa", ["24"] * 6 + NUMBERS),
            "--bank-step", pick(data, "step", ["6"] * 6 + ["0", "-1", "x", "1e9"])]
    if data.draw(st.booleans()):
        args += ["--setting", pick(data, "setting", ["bogus=1", "innov_ar_order=x",
                                                     "innov_ar_order=-3", "nonsense",
                                                     "cusum_search_s=nan"])]
    out = s.out("json", [".json"], [*recs, conv])
    s.companions.add(Path(out).with_suffix(".bank.npz"))
    s.run([*args, "--out", out])


@_settings(12)
@given(data=st.data())
def test_fuzz_validate(world, data):
    s = Scratch(world, data)
    conv, rec = s.conveyor(), s.recording()
    args = ["validate", conv, rec]
    if data.draw(st.booleans()):
        args.append("--json")
    if data.draw(st.booleans()):
        args += ["--plot", s.out("png", [".png", ".json"], [rec, conv])]
    s.run(args)


@_settings(10)
@given(data=st.data())
def test_fuzz_fit(world, data):
    s = Scratch(world, data)
    conv = s.conveyor()
    recs = [s.recording() for _ in range(data.draw(st.integers(1, 2)))]
    args = ["fit", conv, *recs, "--out", s.out("toml", [".toml", ".json"], [*recs, conv])]
    if data.draw(st.booleans()):
        args.append("--no-dynamics")
    if data.draw(st.booleans()):
        args += ["--json", s.out("json", [".json", ".toml"], [*recs, conv])]
    s.run(args)


@_settings(12)
@given(data=st.data())
def test_fuzz_limits(world, data):
    s = Scratch(world, data)
    args = ["limits", s.conveyor(presets=False), "--calibration", s.calibration(),
            "--stuck-kn", pick(data, "stuck", ["20,50", "0", "-5", "x", "", "nan"]),
            "--jam-factor", pick(data, "jam", ["1.5", "0", "1", "x", "inf"])]
    if data.draw(st.booleans()):
        args.append("--json")
    s.run(args)


@_settings(20)
@given(data=st.data())
def test_fuzz_campaign(world, data, monkeypatch_session):
    s = Scratch(world, data)
    cfg = s.copy("campaign.toml")
    if data.draw(st.booleans()):
        dst = s.fresh("camp", ".toml")
        mutate_toml(data, cfg, dst)
        cfg = dst
    out = s.dir / "camp_out"
    s.dirs.append(out)
    s.run(["campaign", str(cfg), "--out", str(out),
           "--workers", pick(data, "workers", ["1", "2", "0", "-1", "x"])])


@_settings(8)
@given(data=st.data())
def test_fuzz_heavy_verbs_refuse_bad_input(world, data):
    """demo and reproduce run for minutes on a valid conveyor: only bad ones are fed."""
    s = Scratch(world, data)
    dst = s.fresh("conv", ".toml")
    data.draw(st.just(None))
    dst.write_bytes(pick(data, "bad", ["garbage", "empty", "odd"]).encode())
    verb = pick(data, "verb", ["demo", "reproduce table1", "reproduce faults"])
    out = s.dir / "out"
    s.dirs.append(out)
    s.run([*verb.split(), "--conveyor", str(dst), "--out", str(out)])


@pytest.fixture(scope="module")
def monkeypatch_session():
    """The campaign verb with its Monte Carlo replaced by a stub that writes the summary:
    the fuzz checks the config's validation and the command's edges, not the campaign."""
    mp = pytest.MonkeyPatch()
    import chainwatch.detection.commands.campaign as command

    def stub(cfg, out, **kw):
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "summary.md").write_text("stub\n")
        return {"groups": []}

    mp.setattr(command, "run_campaign", stub)  # the name the campaign command calls
    yield
    mp.undo()
