"""``teachers targets export``: teacher targets in the world frame, for any trainer."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.data.tools.export_targets import export_targets

_DIR = click.Path(exists=True, file_okay=False, path_type=Path)


@click.group(name="targets")
def targets() -> None:
    """Teacher-target shard sets: export them for trainers outside this package."""


@targets.command(name="export")
@click.argument("targets_path", metavar="TARGETS",
                type=click.Path(exists=True, path_type=Path))
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The Parquet file to write (submission layout, world frame).")
@click.option("--shards", type=_DIR, default=None,
              help="The scenario shard set, to fill track_id with each focal track.")
def export_cmd(targets_path: Path, out: Path, shards: Path | None) -> None:
    """Write the target set TARGETS in the world frame, in the submission layout."""
    rows = export_targets(targets_path, out, shards)
    click.echo(f"wrote {rows} targets to {out}")
