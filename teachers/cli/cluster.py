"""``teachers cluster``: teacher-target shards from the ensemble's prediction shards."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.cli.options import default_of, parallel_config, parallel_options
from teachers.cluster.config import ClusterConfig, Method, NmsFill, Weighting


@click.command(name="cluster")
@click.option("--predictions", "pred_dir", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Prediction shards, one folder per member: PRED/<member_id>/shard-*.parquet.")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Teacher-target shard set to write (resumes an unfinished one).")
@click.option("--J", "--num-targets", "num_targets", type=click.IntRange(min=1),
              default=default_of(ClusterConfig, "num_targets"),
              show_default=True, help="Targets per scenario (fewer where fewer distinct "
              "trajectories).")
@click.option("--method", type=click.Choice([m.value for m in Method]),
              default=default_of(ClusterConfig, "method"),
              show_default=True, help="Weighted k-means (the paper's) or endpoint NMS with "
              "score-aware weighting (MTR's ensembling; a target is a member's mode, its "
              "confidence the summed weight of the modes it suppressed).")
@click.option("--seed", type=int, default=default_of(ClusterConfig, "seed"), show_default=True,
              help="k-means seeding seed.")
@click.option("--restarts", type=click.IntRange(min=1),
              default=default_of(ClusterConfig, "restarts"), show_default=True,
              help="k-means restarts per scenario (sklearn's n_init).")
@click.option("--max-iter", type=click.IntRange(min=1),
              default=default_of(ClusterConfig, "max_iter"), show_default=True,
              help="k-means Lloyd iterations at most.")
@click.option("--tol", type=click.FloatRange(min=0), default=default_of(ClusterConfig, "tol"),
              show_default=True,
              help="k-means convergence: relative inertia decrease.")
@click.option("--nms-threshold-m", "--nms-threshold", "nms_threshold_m",
              type=click.FloatRange(min=0),
              default=default_of(ClusterConfig, "nms_threshold_m"), show_default=True,
              help="NMS endpoint suppression radius, metres (inclusive).")
@click.option("--nms-fill", type=click.Choice([f.value for f in NmsFill]),
              default=default_of(ClusterConfig, "nms_fill"), show_default=True,
              help="Where NMS forms fewer than J groups: fill the empty slots with the "
              "heaviest suppressed modes of distinct endpoints, or leave them empty.")
@click.option("--chunk-size", type=click.IntRange(min=1),
              default=default_of(ClusterConfig, "chunk_size"), show_default=True,
              help="Scenarios clustered at once (memory grows with it).")
@click.option("--weighting", type=click.Choice([w.value for w in Weighting]),
              default=default_of(ClusterConfig, "weighting"), show_default=True,
              help="What a member's trajectory weighs: its score (the paper's) or an equal "
              "share of its member's modes (confidences then count trajectories).")
@click.option("--allow-missing-members", is_flag=True,
              help="Cluster the members present where some lack a shard or scenario (logged).")
@parallel_options(default_backend="serial")
@click.option("--overwrite", is_flag=True,
              help="Replace a target set made from other inputs or another config.")
def cluster(pred_dir: Path, out_dir: Path, num_targets: int, method: str, seed: int,
            restarts: int, max_iter: int, tol: float, nms_threshold_m: float, nms_fill: str,
            chunk_size: int, weighting: str, allow_missing_members: bool, backend: str, jobs: int,
            scheduler: str, overwrite: bool) -> None:
    """Cluster every member's predictions into J weighted teacher targets per scenario."""
    from teachers.cluster.stage import cluster_targets

    config = ClusterConfig(num_targets=num_targets, method=Method(method), seed=seed,
                           restarts=restarts, max_iter=max_iter, tol=tol,
                           nms_threshold_m=nms_threshold_m, nms_fill=NmsFill(nms_fill),
                           chunk_size=chunk_size,
                           allow_missing_members=allow_missing_members,
                           weighting=Weighting(weighting))
    summary = cluster_targets(pred_dir, out_dir, config,
                              parallel_config(backend, jobs, scheduler), overwrite)
    click.echo(f"{summary.num_shards} target shards ({summary.num_written} written now), "
               f"{summary.num_scenarios} scenarios from members {', '.join(summary.members)} "
               f"-> {out_dir}")
    if summary.num_short:
        click.echo(f"{summary.num_short} scenarios have fewer than J={num_targets} targets "
                   "(fewer distinct trajectories)")
