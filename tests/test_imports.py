"""`chainwatch --help` answers without loading the numerical libraries (imports are lazy)."""

from __future__ import annotations

import os
import subprocess
import sys

HEAVY = ("numpy", "scipy", "numba", "pyarrow", "matplotlib", "statsmodels", "dask", "pandas",
         "pydantic")

PROBE = """
import sys
from click.testing import CliRunner
from chainwatch.cli import cli
for args in (["--help"], ["estimate", "--help"], ["detect", "--help"], ["simulate", "--help"],
             ["report", "--help"]):
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, (args, res.output)
print(",".join(sorted(m for m in {HEAVY} if m in sys.modules)))
"""


def test_help_of_every_command_imports_no_numerical_library():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    res = subprocess.run([sys.executable, "-c", PROBE.replace("{HEAVY}", repr(HEAVY))],
                         env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""


def test_lazy_package_names_still_resolve():
    import chainwatch
    import chainwatch.detection as detection
    import chainwatch.prototype as prototype

    for mod in (chainwatch, detection, prototype):
        for name in mod.__all__:
            assert getattr(mod, name) is not None
    assert chainwatch.load_conveyor("paper_lab").n == 146
    try:
        chainwatch.no_such_name  # noqa: B018
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:
        raise AssertionError("an unknown name must raise AttributeError")
