"""Shared fixtures."""

from __future__ import annotations

import tomllib
from importlib import resources

import pytest


@pytest.fixture
def field_dict() -> dict:
    """The field_300m preset as a plain dict, for building variants."""
    text = (resources.files("chainwatch.presets") / "field_300m.toml").read_text()
    return tomllib.loads(text)
