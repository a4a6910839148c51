"""Shared fixtures, and the grouping of tests for parallel runs."""

from __future__ import annotations

import itertools
import os
import tempfile
import tomllib
from importlib import resources

import pytest


def pytest_configure(config):
    """The simulation-based starts the tests make are cached in a folder of this run, not in
    the user's ``~/.cache/chainwatch`` (unless CHAINWATCH_CACHE_DIR is set)."""
    os.environ.setdefault("CHAINWATCH_CACHE_DIR", tempfile.mkdtemp(prefix="chainwatch-cache-"))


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
