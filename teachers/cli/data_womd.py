"""``teachers data import womd``: Waymo Open Motion Dataset scenario TFRecords into shards."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.cli.data_options import future_option, lane_radius_option
from teachers.data.sources.base import convert
from teachers.data.sources.womd.adapter import (
    WOMD_FUTURE_STEPS,
    WOMD_SAMPLE_RATE_HZ,
    Decoder,
    WomdAdapter,
    WomdConfig,
)

_INPUT = click.Path(exists=True, file_okay=True, dir_okay=True, path_type=Path)
_OUT = click.Path(file_okay=False, dir_okay=True, writable=True, path_type=Path)


@click.command("womd")
@click.argument("path", type=_INPUT)
@click.option("--out", required=True, type=_OUT, help="Output shard-set directory.")
@lane_radius_option(default_m=100.0)
@future_option(WOMD_SAMPLE_RATE_HZ, WOMD_FUTURE_STEPS, WOMD_FUTURE_STEPS,
               "T, the future to predict after the fixed 1.1 s history (8 s: the dataset's "
               "horizon; less keeps the rest as extra ground truth)")
@click.option("--shard-size", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Scenarios per shard.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes decoding records in parallel; the output does not depend on it.")
@click.option("--decoder", type=click.Choice([d.value for d in Decoder]),
              default=Decoder.WIRE.value, show_default=True,
              help="'wire' decodes the protobuf wire format straight into arrays; 'protobuf' "
              "uses protobuf's parser (slower, the reference). Both write the same shards.")
@click.option("--overwrite", is_flag=True, help="Replace a shard set made from other inputs.")
def import_womd(path: Path, out: Path, lane_radius_m: float, future_steps: int,
                shard_size: int, workers: int, decoder: str, overwrite: bool) -> None:
    """Import Waymo Open Motion Dataset scenarios from PATH, without TensorFlow.

    PATH is a scenario TFRecord file or a directory searched recursively for *.tfrecord*
    (training.tfrecord-00000-of-01000, ...). Each track to predict becomes one scenario
    <scenario_id>/<track_id>: 11 history steps (1.1 s), the future after them (8 s, or
    --future-s / --future-steps). Test-split records
    (history only) import as scenarios without a future (source_ids has_future: false).
    """
    adapter = WomdAdapter(WomdConfig(root=path, lane_radius_m=lane_radius_m,
                                     future_steps=future_steps, decoder=Decoder(decoder)),
                          workers=workers)
    manifest = convert(adapter, out, shard_size=shard_size, overwrite=overwrite)
    shards = manifest.get("shards")
    click.echo(f"wrote {manifest['num_rows']} scenarios in "
               f"{len(shards) if isinstance(shards, list) else 0} shard(s) to {out}")
    stats = adapter.stats
    if stats.records:
        click.echo(f"read {stats.records} record(s): {stats.tracks} tracks, "
                   f"{stats.valid_states} valid states, {stats.lanes} lanes")
    if stats.external_refs_pruned:
        click.echo(f"dropped {stats.external_refs_pruned} lane reference(s) to lanes outside "
                   "their record")
