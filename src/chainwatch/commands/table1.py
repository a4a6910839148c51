"""The work of ``chainwatch reproduce table1`` (Table 1 and Fig 9)."""

from __future__ import annotations

import warnings
from pathlib import Path

import click

from chainwatch.conveyor import load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.fileio import (
    check_command,
    existing_file,
    strict_json,
)
from chainwatch.reproduce import plot_fig9, table1

__all__ = ["cmd_table1"]


def cmd_table1(conveyor: str, as_json: bool, seed: int, model_error: float,
               out_dir: str) -> None:
    """Table 1 (zeta_F per I0 and q, ARMA delta_F) and Fig 9."""
    if not 0 <= model_error < 1:
        raise ConfigError(f"--model-error: must be in [0, 1) (got {model_error})")
    fig9 = Path(out_dir) / "fig9_tension_distribution.png"
    check_command([existing_file(conveyor)], [("--out", fig9)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = table1(load_conveyor(conveyor), seed=seed, model_error=model_error)
    path = plot_fig9(res, fig9)
    if as_json:
        payload = res.as_json()
        payload["warnings"] = sorted({str(w.message) for w in caught})
        payload["fig9"] = str(path)
        click.echo(strict_json(payload))
        return
    click.echo(res.text())
    for msg in sorted({str(w.message) for w in caught}):
        click.echo(f"note: {msg}")
    click.echo(f"wrote {path}")
