"""``teachers data import commonroad``: CommonRoad XML (2018b, 2020a) -> scenario shards."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from teachers.cli.data_options import window_options
from teachers.data.formats.shards import load_scenarios
from teachers.data.sources.base import WindowConfig, convert
from teachers.data.sources.commonroad.adapter import (
    CommonRoadAdapter,
    CommonRoadConfig,
    Grouping,
)
from teachers.data.sources.splits import Split
from teachers.report.makeup import format_makeup, split_makeup


@click.command(name="commonroad")
@click.argument("inputs", nargs=-1, required=True,
                type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Output directory of the shard set.")
@click.option("--split", type=click.Choice([s.value for s in Split]), default=Split.ALL.value,
              show_default=True, help="Which file groups (site + map number) to convert.")
@click.option("--val-fraction", type=click.FloatRange(0.0, 1.0), default=0.2,
              show_default=True, help="Fraction of groups that form the validation split.")
@click.option("--test-fraction", type=click.FloatRange(0.0, 1.0), default=0.0,
              show_default=True, help="Fraction of groups held out as the test split (never "
              "used for a choice); 0: train/val only.")
@click.option("--split-seed", type=int, default=0, show_default=True,
              help="Seed of the group order (with --grouping vehicles: of the draws).")
@click.option("--split-draws", type=click.IntRange(1, 100_000), default=64, show_default=True,
              help="With --grouping vehicles: stratified assignments drawn from the seed; "
              "the one whose splits look most alike (site shares, focal speed, share of slow "
              "windows, all observed) is kept. 1: the stratified assignment at the seed.")
@click.option("--grouping", type=click.Choice([g.value for g in Grouping]),
              default=Grouping.VEHICLES.value, show_default=True,
              help="What keeps files in one split: 'vehicles' joins files that share a vehicle "
              "(found by its motion) and splits per site; 'name+vehicles' also joins files of "
              "one site and map number; 'name' groups by site and map number only (earlier "
              "sets; leaks vehicles on NGSIM).")
@window_options()
@click.option("--time-step-s", type=click.FloatRange(min=0.0, max=10.0), default=0.0,
              show_default=True, help="Override every file's timeStepSize, seconds (0: the "
              "file's own, refused where the recorded motion contradicts it).")
@click.option("--sample-rate-hz", type=click.FloatRange(min=0.1, max=1000.0), default=10.0,
              show_default=True, help="Rate of the shard set: files at other rates are "
              "resampled (coarser ones refused); steps of this rate.")
@click.option("--shard-size", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Scenarios per shard.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes reading files in parallel; the output does not depend on it.")
@click.option("--overwrite", is_flag=True, help="Replace a shard set made from other inputs "
              "or settings.")
def commonroad(inputs: tuple[Path, ...], out_dir: Path, split: str, val_fraction: float,
               test_fraction: float, split_seed: int, split_draws: int, grouping: str,
               window: WindowConfig,
               time_step_s: float, sample_rate_hz: float, shard_size: int, workers: int,
               overwrite: bool) -> None:
    """Cut forecasting windows out of CommonRoad XML files or directories of them."""
    config = CommonRoadConfig(
        **dataclasses.asdict(window), split=Split(split), val_fraction=val_fraction,
        test_fraction=test_fraction, split_seed=split_seed, split_draws=split_draws,
        grouping=Grouping(grouping),
        time_step_s=time_step_s, sample_rate_hz=sample_rate_hz)
    adapter = CommonRoadAdapter(list(inputs), config, workers=workers)
    manifest = convert(adapter, out_dir, shard_size=shard_size, overwrite=overwrite)
    stats = adapter.stats
    if stats.files == 0:
        click.echo(f"{out_dir}: up to date ({manifest['num_rows']} scenarios)")
        return
    splits = [c.split for c in adapter.components] or list(adapter.groups.values())
    groups = {s: splits.count(s) for s in (Split.TRAIN, Split.VAL, Split.TEST)}
    test = f" / {groups[Split.TEST]} test" if test_fraction > 0 else ""
    click.echo(f"wrote {manifest['num_rows']} scenarios in {len(manifest['shards'])} shard(s) "
               f"to {out_dir}: split {split} ({groups[Split.TRAIN]} train / "
               f"{groups[Split.VAL]} val{test} groups), {stats.files} file(s), "
               f"{stats.focal_vehicles} focal vehicle(s)")
    if stats.library_warnings:
        click.echo(f"note: commonroad-io warned {stats.library_warnings} time(s) while reading "
                   f"{stats.library_files} file(s) (first: {stats.library_first}); the messages "
                   "are in the log at DEBUG level")
    joined = [c for c in adapter.components if len(c.files) > 1]
    if joined:
        click.echo(f"groups: {len(adapter.all_files)} file(s) in {len(adapter.components)} "
                   f"group(s); {len(joined)} of them join files that share vehicles "
                   f"({sum(c.shared_tracks for c in joined)} shared track(s)); largest:")
        for c in sorted(joined, key=lambda c: -c.windows)[:5]:
            click.echo(f"  {c.split.value:5s} {len(c.files)} files of {' + '.join(c.groups)} "
                       f"({c.shared_tracks} shared, {c.windows} windows)")
    if adapter.group_split is not None:
        drawn = adapter.group_split
        click.echo(f"split: draw {drawn.draw} of {drawn.draws} kept (imbalance "
                   f"{drawn.balance.score:.3f}: the largest over splits of size + site + slow "
                   "+ speed differences from the whole, observed steps only)")
    click.echo(format_makeup(split_makeup(load_scenarios(out_dir)), f"split {split}"))
    if stats.files_without_windows:
        click.echo(f"note: {len(stats.files_without_windows)} file(s) gave no window (tracks "
                   f"shorter than {config.window_steps} steps)")
