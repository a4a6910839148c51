"""The on-disk design cache (chainwatch.cache) and the cached observer design.

A cached design must be the stored bytes or not used at all: hits only for exactly the same
inputs, misses on every input the design depends on, corrupt or mismatching entries ignored
with a warning and recomputed, estimates from a cached design bit-identical to a fresh one.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import chainwatch.observer as observer_mod
from _observer_helpers import simulate_linear, uniform_ring
from chainwatch.cache import (
    CACHE_ENV,
    DesignCache,
    cache_dir,
    default_cache,
    fingerprint,
)
from chainwatch.conveyor import load_conveyor
from chainwatch.errors import CacheWarning, NotDetectableError
from chainwatch.estimation import estimate
from chainwatch.observer import NoiseModel, design_observer
from chainwatch.tdea import build_observer, estimate_recording

N_SMALL = 24
PTS_SMALL = [3, 9, 15, 21]


# --------------------------------------------------------------------------- helpers
class _Counter:
    """Counts calls of the Riccati solve and the modal test (monkeypatched in)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.dare = 0
        self.pbh = 0
        solve, pbh = observer_mod._solve_dare, observer_mod.model_observability

        def counted_solve(*args, **kwargs):
            self.dare += 1
            return solve(*args, **kwargs)

        def counted_pbh(*args, **kwargs):
            self.pbh += 1
            return pbh(*args, **kwargs)

        monkeypatch.setattr(observer_mod, "_solve_dare", counted_solve)
        monkeypatch.setattr(observer_mod, "model_observability", counted_pbh)


@pytest.fixture
def counter(monkeypatch):
    return _Counter(monkeypatch)


@pytest.fixture
def small_conveyor():
    """paper_lab with 24 elements and four sensors: a 48-state design."""
    base = load_conveyor("paper_lab")
    sensors = base.spec.sensors.model_dump()
    sensors["left"] = PTS_SMALL
    return base.replace(n_elements=N_SMALL, sensors=sensors)


def _entry(cache: DesignCache) -> Path:
    files = sorted((cache.root / "observer").glob("*.npz"))
    assert len(files) == 1
    return files[0]


# --------------------------------------------------------------------------- the store
def test_fingerprint_distinguishes_every_bit_and_type():
    a = np.linspace(0.0, 1.0, 5)
    b = a.copy()
    b[2] = np.nextafter(b[2], 2.0)  # one ulp
    assert fingerprint(a) == fingerprint(a.copy())
    assert fingerprint(a) != fingerprint(b)
    assert fingerprint(a) != fingerprint(a.astype(np.float32))
    assert fingerprint(a) != fingerprint(a.reshape(5, 1))
    assert fingerprint(np.array(1.0)) != fingerprint(np.array([1.0]))
    assert fingerprint(1.0) != fingerprint(1)
    assert fingerprint(1e-3) != fingerprint(np.nextafter(1e-3, 1.0))
    assert fingerprint({"x": 1, "y": 2}) == fingerprint({"y": 2, "x": 1})
    assert fingerprint(("a", "b")) != fingerprint(("ab",))
    m = sp.random(6, 6, density=0.4, random_state=1, format="coo")
    assert fingerprint(m) == fingerprint(m.tocsr()) == fingerprint(m.tocsc())
    assert fingerprint(NoiseModel()) != fingerprint(NoiseModel(sensor_noise_n=501.0))
    with pytest.raises(TypeError, match="object"):
        fingerprint(object())


def test_store_and_load_round_trip_bit_identical(tmp_path):
    cache = DesignCache(tmp_path)
    rng = np.random.default_rng(0)
    arrays = {"p": rng.normal(size=(7, 7)), "k": np.arange(3), "name": np.array("closed loop")}
    key = cache.key("demo", {"x": arrays["p"]})
    assert cache.load("demo", key) is None
    path = cache.store("demo", key, arrays)
    assert path == cache.path("demo", key) and path.is_file()
    got = cache.load("demo", key)
    assert set(got) == set(arrays)
    for name, val in arrays.items():
        assert got[name].dtype == val.dtype
        assert got[name].tobytes() == val.tobytes()
    assert not list(path.parent.glob("*.tmp*")) and len(list(path.parent.iterdir())) == 1


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_a_corrupt_entry_is_ignored_with_a_warning(tmp_path, damage):
    cache = DesignCache(tmp_path)
    key = cache.key("demo", {"x": 1})
    path = cache.store("demo", key, {"a": np.arange(2000.0)})
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        # inside the array's bytes (past the zip and npy headers): the zip CRC or the
        # manifest's checksum must catch it
        data[len(data) // 3] ^= 0x40
    elif damage == "garbage":
        data = bytearray(b"not a zip file at all" * 10)
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    with pytest.warns(CacheWarning, match="ignored"):
        assert cache.load("demo", key) is None


def test_an_entry_under_another_key_is_not_used(tmp_path):
    cache = DesignCache(tmp_path)
    key_a = cache.key("demo", {"rate_hz": 1000.0})
    key_b = cache.key("demo", {"rate_hz": 500.0})
    src = cache.store("demo", key_a, {"a": np.ones(3)})
    shutil.copy(src, cache.path("demo", key_b))  # a file renamed onto another key
    with pytest.warns(CacheWarning, match="key does not match"):
        assert cache.load("demo", key_b) is None
    assert cache.load("demo", key_a) is not None


def test_an_array_that_does_not_match_its_checksum_is_refused(tmp_path):
    cache = DesignCache(tmp_path)
    key = cache.key("demo", {"x": 2})
    path = cache.store("demo", key, {"a": np.ones(3)})
    with np.load(path) as npz:  # rewrite the entry with one array changed, manifest kept
        parts = {name: npz[name] for name in npz.files}
    parts["a"] = parts["a"] * 2
    np.savez(path, **parts)
    with pytest.warns(CacheWarning, match="checksum"):
        assert cache.load("demo", key) is None


def test_cache_folder_from_the_environment(tmp_path):
    assert cache_dir({CACHE_ENV: str(tmp_path)}) == tmp_path
    for off in ("off", "OFF", "0", "none", "false", "no"):
        assert cache_dir({CACHE_ENV: off}) is None
    assert cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "chainwatch"
    assert cache_dir({}) == Path.home() / ".cache" / "chainwatch"


def test_an_unwritable_cache_warns_and_goes_on(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cache = DesignCache(blocker / "sub")  # a folder below a file cannot be made
    with pytest.warns(CacheWarning, match="cannot store"):
        assert cache.store("demo", cache.key("demo", {}), {"a": np.ones(1)}) is None


# --------------------------------------------------------------------------- the observer
def test_cached_design_skips_the_solve_and_check_and_is_bit_identical(tmp_path, counter):
    model = uniform_ring(N_SMALL, f=300.0)
    model = type(model)(model.mass_kg * np.linspace(0.9, 1.1, N_SMALL), model.stiffness_n_per_m,
                        model.damping_n_s_per_m, model.resistance_n_s_per_m, 0.39, 0.39)
    cache = DesignCache(tmp_path)
    _, info1 = design_observer(model, 1e-3, PTS_SMALL, cache=cache)
    assert (counter.dare, info1.cached) == (1, False)
    obs2, info2 = design_observer(model, 1e-3, PTS_SMALL, cache=cache)
    assert (counter.dare, counter.pbh, info2.cached) == (1, 0, True)
    fresh, _ = design_observer(model, 1e-3, PTS_SMALL)
    for name in ("ad", "bd", "h", "gain", "covariance", "r", "process_covariance"):
        assert getattr(obs2, name).tobytes() == getattr(fresh, name).tobytes(), name
    assert (obs2.output != fresh.output).nnz == 0
    assert obs2.sensor_names == fresh.sensor_names and obs2.output_points == fresh.output_points
    assert info2.spectral_radius == info1.spectral_radius
    assert info2.detectability == info1.detectability == "closed loop"
    # identical estimates, bit for bit
    y, u, _ = simulate_linear(fresh, model, 400, seed=3)
    z0 = model.steady_state(model.steady_torques(1.3, (2 / 3, 1 / 3)), 250e3)
    e_fresh = estimate(fresh, y, u, z0=z0)
    e_cached = estimate(obs2, y, u, z0=z0)
    assert e_cached.tensions.tobytes() == e_fresh.tensions.tobytes()
    assert e_cached.innovations.tobytes() == e_fresh.innovations.tobytes()
    # the modal report is still there on demand
    assert info2.observability is not None and info2.observability.detectable
    assert counter.pbh == 1


def test_the_key_changes_with_every_input_of_the_design(tmp_path, counter, small_conveyor):
    cache = DesignCache(tmp_path)
    conv = small_conveyor

    def design(c=conv, pts=PTS_SMALL, dt=1e-3, noise=None, **kw):
        return build_observer(c, pts, dt, noise=noise, cache=cache, **kw).info

    assert not design().cached
    assert design().cached
    solves = counter.dare
    changed = {
        "rate": dict(dt=1 / 500),
        "layout": dict(pts=[3, 9, 15, 22]),
        "fewer sensors": dict(pts=[3, 9, 15]),
        "noise": dict(noise=NoiseModel(force_psd_n2_s=114.0, sensor_noise_n=600.0)),
        "stiffness (description)": dict(c=conv.replace(chain={
            **conv.spec.chain.model_dump(), "axial_stiffness_n": 1.7e8})),
        "mass (description)": dict(c=conv.replace(chain={
            **conv.spec.chain.model_dump(), "mass_per_m_kg": 50.0})),
        "friction (description)": dict(c=conv.replace(friction={
            **conv.spec.friction.model_dump(), "chain_trough": 0.3})),
        "model error": dict(stiffness_factor=1.1),
        "lumped": dict(i0=2),
    }
    for what, kw in changed.items():
        info = design(**kw)
        assert not info.cached, what
        assert counter.dare == solves + 1, what
        solves = counter.dare
        assert design(**kw).cached, what  # and then it is a hit
    # a description field the observer does not depend on reuses the design
    pre = conv.replace(tension={**conv.spec.tension.model_dump(), "pretension_n": 45000.0})
    assert design(c=pre).cached
    assert len(list((tmp_path / "observer").glob("*.npz"))) == 1 + len(changed)


def test_corrupt_entry_is_recomputed_and_replaced(tmp_path, counter, small_conveyor):
    cache = DesignCache(tmp_path)
    first = build_observer(small_conveyor, PTS_SMALL, 1e-3, cache=cache)
    path = _entry(cache)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.warns(CacheWarning, match="ignored"):
        again = build_observer(small_conveyor, PTS_SMALL, 1e-3, cache=cache)
    assert not again.info.cached and counter.dare == 2
    assert again.observer.gain.tobytes() == first.observer.gain.tobytes()
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)  # the entry was written anew
        assert build_observer(small_conveyor, PTS_SMALL, 1e-3, cache=cache).info.cached


def test_disabled_cache_designs_every_time(tmp_path, counter, small_conveyor, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, "off")
    assert default_cache() is None
    for _ in range(2):
        assert not build_observer(small_conveyor, PTS_SMALL, 1e-3).info.cached
    assert counter.dare == 2
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "c"))
    assert not build_observer(small_conveyor, PTS_SMALL, 1e-3).info.cached
    assert build_observer(small_conveyor, PTS_SMALL, 1e-3).info.cached
    assert counter.dare == 3
    assert not build_observer(small_conveyor, PTS_SMALL, 1e-3, cache=None).info.cached


def test_a_refused_layout_is_never_cached(tmp_path):
    cache = DesignCache(tmp_path)
    model = uniform_ring(12, f=0.0)  # free uniform velocity: invisible to tension sensors
    for _ in range(2):
        with pytest.raises(NotDetectableError, match="unobservable"):
            design_observer(model, 1e-3, [1, 5, 9], cache=cache)
    assert not (tmp_path / "observer").exists()


def test_estimate_recording_reports_the_cache_and_gives_identical_estimates(
        tmp_path, small_conveyor, monkeypatch):
    from chainwatch.prototype import simulate

    rec = simulate(small_conveyor, 0.3, 1000.0, seed=2)
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "c"))
    cold = estimate_recording(small_conveyor, rec)
    warm = estimate_recording(small_conveyor, rec)
    assert cold.metadata["sides"]["left"]["design_cached"] is False
    assert warm.metadata["sides"]["left"]["design_cached"] is True
    assert warm.tensions["left"].tobytes() == cold.tensions["left"].tobytes()
    path = next((tmp_path / "c" / "observer").glob("*.npz"))
    path.write_bytes(b"broken")
    again = estimate_recording(small_conveyor, rec)
    assert any("cache" in w and "ignored" in w for w in again.metadata["warnings"])
    assert again.tensions["left"].tobytes() == cold.tensions["left"].tobytes()


def test_second_estimate_command_reads_the_cache(tmp_path, small_conveyor):
    """Two `chainwatch estimate` runs of one setup: the second reads the design from the
    cache folder named by the environment and writes the same numbers."""
    import pyarrow.parquet as pq

    from chainwatch.prototype import simulate
    from chainwatch.recording import write_recording

    toml = tmp_path / "small.toml"
    toml.write_text(_toml(small_conveyor))
    rec = write_recording(simulate(small_conveyor, 0.3, 1000.0, seed=4), tmp_path / "rec.parquet")
    env = {**os.environ, CACHE_ENV: str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join(sys.path)}
    outs = []
    for k in range(2):
        out = tmp_path / f"est{k}.parquet"
        res = subprocess.run([sys.executable, "-m", "chainwatch.cli", "estimate", str(toml),
                              str(rec), "--out", str(out)], env=env, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        outs.append(pq.read_table(out))
    meta = [json.loads(t.schema.metadata[b"chainwatch"])["sides"]["left"] for t in outs]
    assert [m["design_cached"] for m in meta] == [False, True]
    assert outs[0].equals(outs[1])
    assert len(list((tmp_path / "cache" / "observer").glob("*.npz"))) == 1


def _toml(conv) -> str:
    """A TOML text of ``conv``'s description (flat tables and arrays, as the presets)."""
    data = conv.spec.model_dump(exclude_none=True)

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines, tables = [], []

    def emit(prefix, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)
                   and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        if prefix:
            tables.append(f"[{prefix}]")
            tables.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        else:
            lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in d.items():
            if isinstance(v, dict):
                emit(f"{prefix}.{k}" if prefix else k, v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    tables.append(f"[[{prefix + '.' if prefix else ''}{k}]]")
                    tables.extend(f"{kk} = {value(vv)}" for kk, vv in item.items())

    emit("", data)
    return "\n".join(lines + tables) + "\n"


def test_the_folder_is_kept_below_its_size_least_recently_used_first(tmp_path):
    one = np.zeros(1000)  # 8 kB of data per entry
    cache = DesignCache(tmp_path, max_bytes=3 * 8000 + 3 * 2000)  # three entries and headers
    keys = [cache.key("demo", {"i": i}) for i in range(5)]
    for i, key in enumerate(keys[:3]):
        cache.store("demo", key, {"a": one})
        os.utime(cache.path("demo", key), ns=(10**18 + i * 10**9,) * 2)  # distinct ages
    assert cache.load("demo", keys[0]) is not None  # used: now the most recent
    cache.store("demo", keys[3], {"a": one})
    assert cache.load("demo", keys[1]) is None  # the least recently used went
    assert all(cache.load("demo", k) is not None for k in (keys[0], keys[2], keys[3]))
    huge = DesignCache(tmp_path / "small", max_bytes=10)
    path = huge.store("demo", keys[4], {"a": one})  # the entry just written is always kept
    assert path.is_file() and huge.entries() == [path]
