"""A real headless browser for the page tests: Debian's chromium (installed with apt-get when
missing and the tests run as root) driven by playwright; the folder screenshots go to."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
#: Where the page tests leave their screenshots for people to look at (``out/screenshots``
#: of the checkout, or $CHAINWATCH_SCREENSHOTS).
SCREENSHOTS = Path(os.environ.get("CHAINWATCH_SCREENSHOTS", "")
                   or Path(__file__).resolve().parent.parent / "out" / "screenshots")


def chromium() -> Path | None:
    """Debian's chromium, installed with apt-get when missing and we may; None when it
    cannot be had."""
    if CHROMIUM.is_file():
        return CHROMIUM
    apt = shutil.which("apt-get")
    if apt and hasattr(os, "geteuid") and os.geteuid() == 0:
        subprocess.run([apt, "install", "-y", "-q", "chromium"], capture_output=True,
                       timeout=600, check=False)
    return CHROMIUM if CHROMIUM.is_file() else None


def playwright_and_chromium():
    """(playwright's sync API, chromium's path), or the test skipped saying why."""
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed: pip install playwright "
        "(it is in the [test] extra)")
    exe = chromium()
    if exe is None:
        pytest.skip(f"no chromium at {CHROMIUM} and it could not be installed "
                    "(apt-get install -y chromium, as root)")
    return sync_api, exe
