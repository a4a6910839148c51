"""Shared fixtures, and the grouping of tests for parallel runs."""

from __future__ import annotations

import itertools
import os
import shutil
import tempfile
import tomllib
from importlib import resources

import pytest

_CACHE_DIR: str | None = None


def pytest_configure(config):
    """Observer designs and simulation-based starts are cached in a fresh folder per test
    process (never the user's cache), so every run starts cold and the commands the tests run
    use the cache as a user's would."""
    global _CACHE_DIR
    _CACHE_DIR = tempfile.mkdtemp(prefix="chainwatch-test-cache-")
    os.environ["CHAINWATCH_CACHE_DIR"] = _CACHE_DIR


def pytest_unconfigure(config):
    if _CACHE_DIR is not None:
        shutil.rmtree(_CACHE_DIR, ignore_errors=True)


@pytest.fixture(scope="session")
def paper_lab_det15():
    """paper_lab detector, 15 sensors a chain, calibrated as for the golden alarms."""
    from _golden import paper_lab_detector

    return paper_lab_detector(15)


@pytest.fixture(scope="session")
def paper_lab_det3():
    """paper_lab detector, 3 sensors a chain, calibrated as for the golden alarms."""
    from _golden import paper_lab_detector

    return paper_lab_detector(3)


@pytest.fixture
def field_dict() -> dict:
    """The field_300m preset as a plain dict, for building variants."""
    text = (resources.files("chainwatch.presets") / "field_300m.toml").read_text()
    return tomllib.loads(text)


def pytest_collection_modifyitems(config, items):
    """Tests that share a module- or session-scoped fixture of this suite (directly or through
    another fixture) go to one xdist group, so that `pytest -n 2 --dist loadgroup` builds each such
    fixture (a calibration, a simulation) once; the other tests are spread freely."""
    parent: dict[str, str] = {}

    def find(a: str) -> str:
        while parent.setdefault(a, a) != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    shared: dict[int, list[str]] = {}
    for k, item in enumerate(items):
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        keys = []
        for name in info.names_closure:
            defs = info.name2fixturedefs.get(name)
            if (defs and defs[-1].scope in ("module", "session", "package")
                    and defs[-1].baseid.startswith("tests")):
                keys.append(f"{defs[-1].baseid}::{name}")
        shared[k] = keys
        for a, b in itertools.pairwise(keys):
            parent[find(a)] = find(b)
    for k, keys in shared.items():
        if keys:
            items[k].add_marker(pytest.mark.xdist_group(find(keys[0])))
