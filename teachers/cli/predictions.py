"""``teachers predictions import|export``: forecasts made elsewhere in, submissions out."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.data.tools.import_predictions import ImportFormat, import_predictions

_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)
_DIR = click.Path(exists=True, file_okay=False, path_type=Path)


@click.group(name="predictions")
def predictions() -> None:
    """Import forecasts of any model as an ensemble member; export predictions."""


@predictions.command(name="import")
@click.argument("path", type=_FILE)
@click.option("--format", "fmt", type=click.Choice([f.value for f in ImportFormat]),
              default=ImportFormat.AV2.value, show_default=True,
              help="av2: an Argoverse 2 submission (world frame); plain: the documented "
                   "layout with a frame column (docs/BYO.md).")
@click.option("--shards", required=True, type=_DIR,
              help="The scenario shard set the forecasts are for.")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Predictions directory PRED; the member goes to PRED/<member-id>.")
@click.option("--member-id", default=None,
              help="The member's id (default: the file name without its suffix).")
@click.option("--allow-missing", is_flag=True,
              help="Accept scenarios of the shards that the file does not forecast.")
@click.option("--overwrite", is_flag=True,
              help="Replace a member set made from another file or shard set.")
def import_cmd(path: Path, fmt: str, shards: Path, out_dir: Path, member_id: str | None,
               allow_missing: bool, overwrite: bool) -> None:
    """Import the forecasts in PATH (Parquet) as an ensemble member for `teachers cluster`."""
    summary = import_predictions(path, ImportFormat(fmt), shards, out_dir,
                                 member_id or path.stem, allow_missing, overwrite)
    state = "wrote" if summary.written else "kept (already imported)"
    click.echo(f"{state} member {summary.member_id}: {summary.num_scenarios} scenarios, "
               f"K={summary.num_modes}, T={summary.future_steps} -> {summary.member_dir}")
    if summary.num_missing:
        click.echo(f"{summary.num_missing} scenarios of {shards} have no forecast")


@predictions.command(name="export")
@click.argument("member_dir", type=_DIR)
@click.option("--shards", required=True, type=_DIR,
              help="The scenario shard set the member predicted (for the focal track ids).")
@click.option("--av2-submission", "out", required=True,
              type=click.Path(dir_okay=False, path_type=Path),
              help="The Argoverse 2 submission Parquet file to write (world frame).")
def export_cmd(member_dir: Path, shards: Path, out: Path) -> None:
    """Write MEMBER_DIR (PRED/<member_id>) as an Argoverse 2 submission file."""
    from teachers.data.tools.export_submission import export_av2_submission

    count = export_av2_submission(member_dir, shards, out)
    click.echo(f"wrote {count} scenarios to {out}")
