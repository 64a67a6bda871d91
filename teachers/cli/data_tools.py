"""``teachers data inspect`` and ``teachers data plot``: shard sets for people."""

from __future__ import annotations

import json
from pathlib import Path

import click

from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.shards import iter_scenarios, read_manifest
from teachers.data.tools.summary import find_scenario, plot_scenario, summarize_scenarios
from teachers.report.makeup import format_makeup, split_makeup


@click.command()
@click.argument("shards", type=click.Path(exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def inspect(shards: Path, as_json: bool) -> None:
    """Print counts and summary statistics of a shard set (directory) or one shard file.

    Also the set's make-up (sites, median focal speed, turning and intersection shares) and,
    for a split import, the file groups that shared vehicles joined.
    """
    scenarios = list(iter_scenarios(shards))
    summary = summarize_scenarios(scenarios)
    makeup = split_makeup(scenarios)
    summary["makeup"] = makeup.to_json()
    manifest = read_manifest(shards) if shards.is_dir() else None
    components: list[dict[str, object]] = []
    if manifest:
        summary["manifest"] = {k: manifest[k] for k in ("kind", "schema_version",
                                                        "config_hash", "package_version")}
        summary["manifest"]["num_shards"] = len(manifest["shards"])
        components = list(manifest.get("config", {}).get("components", []))
        if components:
            summary["joined_groups"] = components
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
        return
    click.echo(f"{shards}: {summary['num_scenarios']} scenarios")
    click.echo("  " + format_makeup(makeup, "make-up"))
    for c in components:
        click.echo(f"  joined ({c['split']}): {' + '.join(map(str, c['groups']))} "  # type: ignore[call-overload]
                   f"({c['shared_tracks']} shared tracks, {c['windows']} windows)")
    for key, value in summary.items():
        if key in ("num_scenarios", "makeup", "joined_groups"):
            continue
        if isinstance(value, dict) and {"mean", "min", "max"} <= set(value):
            click.echo(f"  {key:24s} mean {value['mean']:8.2f}  min {value['min']:8.2f}  "
                       f"max {value['max']:8.2f}")
        elif isinstance(value, dict):
            click.echo(f"  {key:24s} " + ", ".join(f"{k}: {v}" for k, v in value.items()))
        else:
            click.echo(f"  {key:24s} {value:.3f}" if isinstance(value, float)
                       else f"  {key:24s} {value}")


@click.command()
@click.argument("scenario_id")
@click.option("--shards", type=click.Path(exists=True, path_type=Path), required=True,
              help="Shard set directory or shard file holding the scenario.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="PNG file to write.")
def plot(scenario_id: str, shards: Path, out_path: Path) -> None:
    """Draw a scenario's lanes, histories and future to a PNG ("auto": a turning one)."""
    refuse_overlap(out_path, {"--shards": shards}, "output file")
    scenario = find_scenario(iter_scenarios(shards), scenario_id, str(shards))
    plot_scenario(scenario, out_path)
    click.echo(f"wrote {out_path}")


@click.command(name="plot")
@click.argument("scenario_id")
@click.option("--shards", type=click.Path(exists=True, path_type=Path), required=True,
              help="Scenario shard set holding the scenario.")
@click.option("--predictions", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Prediction directory (PRED/<member>/shard-*.parquet): members' modes.")
@click.option("--targets", type=click.Path(exists=True, path_type=Path),
              help="Teacher-target shard set: teacher targets with confidences.")
@click.option("--checkpoint", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Student checkpoint: its prediction.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="PNG file to write.")
def plot_teachers(scenario_id: str, shards: Path, predictions: Path | None,
                  targets: Path | None, checkpoint: Path | None, out_path: Path) -> None:
    """Draw a scenario with members' modes, teacher targets and a student's prediction.

    SCENARIO_ID "auto" picks the first scenario whose future turns left or right.
    """
    from teachers.plotting import teacher_overlays

    refuse_overlap(out_path, {"--shards": shards, "--predictions": predictions,
                              "--targets": targets, "--checkpoint": checkpoint}, "output file")
    scenario = find_scenario(iter_scenarios(shards), scenario_id, str(shards))
    extra = teacher_overlays(scenario, predictions, targets, checkpoint)
    plot_scenario(scenario, out_path, extra)
    click.echo(f"wrote {out_path}")
