"""``teachers predictions import|export``: forecasts made elsewhere in, submissions out."""

from __future__ import annotations

from pathlib import Path
from typing import Any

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


#: Header options of --womd-submission: option -> (parameter, required).
_WOMD_HEADER = {
    "--account-name": ("account_name", True), "--method-name": ("method_name", True),
    "--author": ("authors", True), "--affiliation": ("affiliation", True),
    "--num-model-parameters": ("num_model_parameters", True),
    "--description": ("description", False), "--method-link": ("method_link", False),
    "--public-model-name": ("public_model_names", False),
}


@predictions.command(name="export")
@click.argument("member_dir", type=_DIR)
@click.option("--shards", required=True, type=_DIR,
              help="The scenario shard set the member predicted (for the focal track ids).")
@click.option("--av2-submission", "av2_out", default=None,
              type=click.Path(dir_okay=False, path_type=Path),
              help="The Argoverse 2 submission Parquet file to write (world frame).")
@click.option("--womd-submission", "womd_out", default=None,
              type=click.Path(dir_okay=False, path_type=Path),
              help="The Waymo Open Motion challenge submission to write: one serialized "
                   "MotionChallengeSubmission (T=80 members; 6 modes at 2 Hz, world frame).")
@click.option("--account-name", default=None,
              help="WOMD: the e-mail registered at waymo.com/open (required).")
@click.option("--method-name", default=None,
              help="WOMD: short, unique method name for the leaderboard (required).")
@click.option("--author", "authors", multiple=True,
              help="WOMD: an author; repeat for each (at least one required).")
@click.option("--affiliation", default=None, help="WOMD: the authors' affiliation (required).")
@click.option("--num-model-parameters", default=None,
              help="WOMD: parameter count with a K/M/B/T suffix, e.g. 200K (required).")
@click.option("--description", default=None, help="WOMD: a brief description of the method.")
@click.option("--method-link", default=None, help="WOMD: link to a paper about the method.")
@click.option("--uses-lidar-data", is_flag=True, help="WOMD: the model reads lidar data.")
@click.option("--uses-camera-data", is_flag=True, help="WOMD: the model reads camera data.")
@click.option("--uses-public-model-pretraining", is_flag=True,
              help="WOMD: the model was pre-trained with public LLM/VLMs.")
@click.option("--public-model-name", "public_model_names", multiple=True,
              help="WOMD: a public model used, with its configuration; repeat for each.")
def export_cmd(member_dir: Path, shards: Path, av2_out: Path | None, womd_out: Path | None,
               uses_lidar_data: bool, uses_camera_data: bool,
               uses_public_model_pretraining: bool, **header: Any) -> None:
    """Write MEMBER_DIR (PRED/<member_id>) as an Argoverse 2 or a WOMD submission file."""
    from teachers.data.tools.export_submission import (
        export_av2_submission,
        export_womd_submission,
    )

    if (av2_out is None) == (womd_out is None):
        raise click.UsageError("give exactly one of --av2-submission and --womd-submission")
    flags = uses_lidar_data or uses_camera_data or uses_public_model_pretraining
    given = [opt for opt, (name, _) in _WOMD_HEADER.items() if header[name]]
    if av2_out is not None:
        if given or flags:
            raise click.UsageError(f"{(given or ['--uses-*'])[0]} is a --womd-submission "
                                   "option; an Argoverse 2 submission has no header")
        count = export_av2_submission(member_dir, shards, av2_out)
        click.echo(f"wrote {count} scenarios to {av2_out}")
        return
    assert womd_out is not None
    for opt, (name, required) in _WOMD_HEADER.items():
        if required and not header[name]:
            raise click.UsageError(f"--womd-submission needs {opt}")
    from teachers.data.formats.womd_submission import WomdSubmissionHeader
    from teachers.errors import InvalidValueError

    try:
        fields = WomdSubmissionHeader(
            account_name=header["account_name"], unique_method_name=header["method_name"],
            authors=header["authors"], affiliation=header["affiliation"],
            num_model_parameters=header["num_model_parameters"],
            description=header["description"] or "", method_link=header["method_link"] or "",
            uses_lidar_data=uses_lidar_data, uses_camera_data=uses_camera_data,
            uses_public_model_pretraining=uses_public_model_pretraining,
            public_model_names=header["public_model_names"])
    except InvalidValueError as err:
        raise click.BadParameter(str(err)) from err
    count = export_womd_submission(member_dir, shards, womd_out, fields)
    click.echo(f"wrote {count} tracks to predict to {womd_out}")
