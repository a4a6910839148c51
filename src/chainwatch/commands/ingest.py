"""The work of ``chainwatch import``."""

from __future__ import annotations

from pathlib import Path

import click

from chainwatch.checks import (
    screen_recording,
)
from chainwatch.conveyor import load_conveyor
from chainwatch.errors import ConfigError
from chainwatch.fileio import (
    check_command,
    check_suffix,
    existing_file,
    sha256_file,
)
from chainwatch.ingest import STUCK_S, analyse, build_recordings, load_map, segment_paths
from chainwatch.recording import sidecar_path, write_recording

__all__ = ["cmd_import"]


def cmd_import(conveyor: str, source: str, map_path: str, out: str, on_gap: str,
               max_gap_s: float | None, stuck_s: float | None) -> None:
    """Turn a logger's CSV or Parquet SOURCE into a recording of CONVEYOR (measured data,
    no truth), by the column map --map."""
    check_suffix(out, (".parquet", ".pq", ".csv"), what="recording")
    inputs = [existing_file(conveyor), Path(source), Path(map_path)]
    if Path(source).suffix.lower() == ".csv":
        inputs.append(sidecar_path(source))

    def outputs(paths: list[Path]) -> list[tuple[str, Path | None]]:
        pairs: list[tuple[str, Path | None]] = []
        for p in paths:
            pairs.append(("--out", p))
            if p.suffix.lower() == ".csv":
                pairs.append(("--out (its sidecar)", sidecar_path(p)))
        return pairs

    check_command(inputs, outputs([Path(out)]))
    if max_gap_s is not None and on_gap != "resample":
        raise ConfigError("--max-gap-s: only --on-gap resample uses it")
    conv = load_conveyor(conveyor)
    imap = load_map(map_path)
    an = analyse(conv, source, imap, stuck_s=STUCK_S if stuck_s is None else stuck_s)
    for line in an.report_lines():
        click.echo(line)
    for line in an.notes:
        click.echo(f"note: {line}")
    for run in an.stuck:
        click.echo(f"warning: {run.text()}", err=True)
    extra = {"import": {"source": str(source), "source_sha256": sha256_file(source),
                        "map": imap.model_dump(mode="json", exclude_none=True),
                        "on_gap": on_gap,
                        "stuck": [[r.column, r.t0_s, r.t1_s] for r in an.stuck]}}
    recs, done = build_recordings(an, conv, on_gap=on_gap, max_gap_s=max_gap_s,
                                  extra_metadata=extra)
    for line in done:
        click.echo(line)
    paths = segment_paths(out, len(recs)) if on_gap == "split" and an.irregular \
        else [Path(out)]
    check_command(inputs, outputs(paths))
    screened = []
    for rec, p in zip(recs, paths, strict=True):
        _, warned = screen_recording(rec, conv, name=f"imported recording '{p}'")
        for line in warned:
            click.echo(f"warning: {line}", err=True)
        screened.append(rec)
    for rec, p in zip(screened, paths, strict=True):
        write_recording(rec, p)
        sens = ", ".join(f"{s} {pts}" for s, pts in rec.sensor_points.items() if pts)
        click.echo(f"wrote {p} ({rec.time.size} samples at {rec.rate_hz:.6g} Hz, t = "
                   f"{rec.time[0]:.6f}..{rec.time[-1]:.6f} s; sensors {sens or 'none'})")
