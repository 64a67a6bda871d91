"""``teachers data simulate``: seeded SUMO traffic as scenario shards (the default dataset)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from teachers.cli.data_options import window_options
from teachers.data.sources.base import WindowConfig, convert
from teachers.data.sources.sumo.adapter import SAMPLE_RATE_HZ, SumoAdapter, SumoConfig
from teachers.data.sources.sumo.network import GENERATED_NETWORKS, OSM_NETWORKS, check_network_name
from teachers.errors import ConfigError, UnknownNetworkError

_NETWORK_HELP = ("Road network: " + ", ".join(GENERATED_NETWORKS) + " (netgenerate) or "
                 + ", ".join(f"osm:{name}" for name in sorted(OSM_NETWORKS))
                 + " (OpenStreetMap cities shipped with SUMO).")


def _network(ctx: click.Context, param: click.Parameter, value: str) -> str:
    try:
        check_network_name(value)
    except UnknownNetworkError as err:
        raise click.BadParameter(str(err), ctx=ctx, param=param) from err
    return value


@click.command()
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of network generation, demand, routing and simulation.")
@click.option("--duration", "duration_s", type=click.FloatRange(min=0, min_open=True),
              default=300.0, show_default=True, help="Simulated seconds.")
@click.option("--network", default="grid", show_default=True, callback=_network,
              help=_NETWORK_HELP)
@click.option("--net-file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Simulate this .net.xml instead of --network.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Output shard set directory.")
@click.option("--lanechange-duration", "lanechange_duration_s",
              type=click.FloatRange(min=0), default=2.0, show_default=True,
              help="Seconds a lane change takes (0: instantaneous).")
@click.option("--demand-period", "demand_period_s",
              type=click.FloatRange(min=0, min_open=True), default=None,
              help="Mean seconds between departures [default: sized to the network for "
                   "moderate traffic].")
@window_options(SAMPLE_RATE_HZ)
@click.option("--agent-radius", "agent_radius_m", type=click.FloatRange(min=0, min_open=True),
              default=80.0, show_default=True,
              help="Metres around the focal vehicle within which other vehicles are kept.")
@click.option("--non-junction-fraction", type=click.FloatRange(0.0, 1.0), default=0.25,
              show_default=True,
              help="Fraction of windows without a junction in the future that are kept.")
@click.option("--shard-size", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Scenarios per shard.")
@click.option("--overwrite", is_flag=True, help="Replace a shard set made with other settings.")
@click.option("--keep-sumo-files", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Keep SUMO's network, routes, FCD and logs in this directory.")
@click.pass_context
def simulate(ctx: click.Context, seed: int, duration_s: float, network: str,
             net_file: Path | None, out_dir: Path, lanechange_duration_s: float,
             demand_period_s: float | None, window: WindowConfig, agent_radius_m: float,
             non_junction_fraction: float, shard_size: int, overwrite: bool,
             keep_sumo_files: Path | None) -> None:
    """Simulate seeded traffic with SUMO and cut it into forecasting windows."""
    network_given = ctx.get_parameter_source("network") != click.core.ParameterSource.DEFAULT
    if net_file is not None and network_given:
        raise click.UsageError("--network and --net-file exclude each other; pass one")
    try:
        cfg = SumoConfig(
            seed=seed, duration_s=duration_s, network=network,
            net_file=str(net_file) if net_file else None,
            lanechange_duration_s=lanechange_duration_s, demand_period_s=demand_period_s,
            **dataclasses.asdict(window), agent_radius_m=agent_radius_m,
            non_junction_fraction=non_junction_fraction)
    except ConfigError as err:
        raise click.UsageError(str(err)) from err
    adapter = SumoAdapter(cfg, workdir=keep_sumo_files)
    manifest = convert(adapter, out_dir, shard_size=shard_size, overwrite=overwrite)
    stats = adapter.stats
    if stats.windows == 0:
        click.echo(f"{out_dir}: up to date ({manifest['num_rows']} scenarios)")
        return
    click.echo(f"{out_dir}: {stats.windows} scenarios from {duration_s:g} s of "
               f"{cfg.network_label} traffic (seed {seed}): {stats.inserted} vehicles, "
               f"{stats.teleports} teleports, junction fraction {stats.junction_fraction:.2f}")
