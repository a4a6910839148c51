"""The work of ``chainwatch campaign``."""

from __future__ import annotations

from pathlib import Path

import click

from chainwatch.detection.campaign import check_workers, load_config, run_campaign

__all__ = ["cmd_campaign"]


def cmd_campaign(config: str, out: str, scheduler: str | None, workers: int) -> None:
    """Run the evaluation campaign of CONFIG (Monte Carlo of faults + nominal runs)."""
    check_workers(workers)
    cfg = load_config(config)
    summary = run_campaign(cfg, out, scheduler=scheduler, n_workers=workers,
                           echo=click.echo)
    click.echo((Path(out) / "summary.md").read_text())
    click.echo(f"wrote {Path(out) / 'summary.json'}, summary.md and plots/ "
               f"({len(summary['groups'])} sensor layouts)")
