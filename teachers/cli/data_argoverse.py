"""``teachers data import av2`` and ``teachers data import av1``: Argoverse into shards."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.cli.data_options import lane_radius_option
from teachers.data.sources.argoverse1 import Argoverse1Adapter, Argoverse1Config, find_vector_maps
from teachers.data.sources.argoverse2 import Argoverse2Adapter, Argoverse2Config
from teachers.data.sources.base import convert
from teachers.errors import TeachersError

_DIR = click.Path(exists=True, file_okay=False, dir_okay=True, path_type=Path)
_OUT = click.Path(file_okay=False, dir_okay=True, writable=True, path_type=Path)


def _check_map_dir(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    # Fail at parse time on a map directory without vector maps, before any CSV is read.
    if value is not None:
        try:
            find_vector_maps(value)
        except TeachersError as err:
            raise click.BadParameter(str(err), ctx=ctx, param=param) from err
    return value


def _report(manifest: dict[str, object], out: Path) -> None:
    shards = manifest.get("shards")
    click.echo(f"wrote {manifest['num_rows']} scenarios in "
               f"{len(shards) if isinstance(shards, list) else 0} shard(s) to {out}")


@click.command("av2")
@click.argument("directory", type=_DIR)
@click.option("--out", required=True, type=_OUT, help="Output shard-set directory.")
@lane_radius_option(default_m=100.0)
@click.option("--shard-size", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Scenarios per shard.")
@click.option("--overwrite", is_flag=True, help="Replace a shard set made from other inputs.")
def import_av2(directory: Path, out: Path, lane_radius_m: float, shard_size: int,
               overwrite: bool) -> None:
    """Import Argoverse 2 motion-forecasting scenarios from DIRECTORY.

    DIRECTORY holds <id>/scenario_<id>.parquet and <id>/log_map_archive_<id>.json (searched
    recursively).
    """
    adapter = Argoverse2Adapter(Argoverse2Config(root=directory, lane_radius_m=lane_radius_m))
    manifest = convert(adapter, out, shard_size=shard_size, overwrite=overwrite)
    _report(manifest, out)
    if adapter.external_refs_pruned:
        click.echo(f"dropped {adapter.external_refs_pruned} successor/predecessor reference(s) "
                   "to lanes outside their log map archive")


@click.command("av1")
@click.argument("directory", type=_DIR)
@click.option("--out", required=True, type=_OUT, help="Output shard-set directory.")
@click.option("--map-dir", type=_DIR, default=None, callback=_check_map_dir,
              help="Directory of pruned_argoverse_<CITY>_<id>_vector_map.xml; without it the "
                   "scenarios have no lanes.")
@lane_radius_option(default_m=100.0)
@click.option("--shard-size", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Scenarios per shard.")
@click.option("--overwrite", is_flag=True, help="Replace a shard set made from other inputs.")
def import_av1(directory: Path, out: Path, map_dir: Path | None, lane_radius_m: float,
               shard_size: int, overwrite: bool) -> None:
    """Import Argoverse 1 forecasting CSVs from DIRECTORY (searched recursively)."""
    if map_dir is None:
        click.echo("warning: no --map-dir given: the Argoverse 1 scenarios will have no lanes",
                   err=True)
    adapter = Argoverse1Adapter(Argoverse1Config(root=directory, map_dir=map_dir,
                                                 lane_radius_m=lane_radius_m))
    _report(convert(adapter, out, shard_size=shard_size, overwrite=overwrite), out)
