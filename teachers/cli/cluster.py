"""``teachers cluster``: teacher-target shards from the ensemble's prediction shards."""

from __future__ import annotations

from pathlib import Path

import click



def _n_jobs(ctx: click.Context, param: click.Parameter, value: int) -> int:
    if value == 0 or value < -1:
        raise click.BadParameter(f"{value}: expected -1 (one per core) or a positive count")
    return value


def _scheduler(ctx: click.Context, param: click.Parameter, value: str) -> str:
    if value and not value.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise click.BadParameter(f"{value!r}: expected a Dask scheduler address such as "
                                 "tcp://host:8786")
    return value


@click.command(name="cluster")
@click.option("--predictions", "pred_dir", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Prediction shards, one folder per member: PRED/<member_id>/shard-*.parquet.")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Teacher-target shard set to write (resumes an unfinished one).")
@click.option("--J", "--num-targets", "num_targets", type=click.IntRange(min=1), default=6,
              show_default=True, help="Targets per scenario (fewer where fewer distinct "
              "trajectories).")
@click.option("--method", type=click.Choice(["kmeans", "nms"]), default="kmeans",
              show_default=True, help="Weighted k-means (the paper's) or MTR's endpoint NMS.")
@click.option("--seed", type=int, default=0, show_default=True, help="k-means seeding seed.")
@click.option("--restarts", type=click.IntRange(min=1), default=10, show_default=True,
              help="k-means restarts per scenario (sklearn's n_init).")
@click.option("--max-iter", type=click.IntRange(min=1), default=100, show_default=True,
              help="k-means Lloyd iterations at most.")
@click.option("--tol", type=click.FloatRange(min=0), default=1e-4, show_default=True,
              help="k-means convergence: relative inertia decrease.")
@click.option("--nms-threshold", "nms_threshold_m", type=click.FloatRange(min=0),
              default=2.5, show_default=True, help="NMS endpoint suppression radius, metres.")
@click.option("--chunk-size", type=click.IntRange(min=1), default=4096, show_default=True,
              help="Scenarios clustered at once (memory grows with it).")
@click.option("--allow-missing-members", is_flag=True,
              help="Cluster the members present where some lack a shard or scenario (logged).")
@click.option("--backend", type=click.Choice(["serial", "loky", "dask", "ray"]),
              default="serial", show_default=True, help="Where shard jobs run.")
@click.option("--n-jobs", type=int, default=1, show_default=True, callback=_n_jobs,
              help="Concurrent shard jobs for loky / local Dask workers (-1: one per core).")
@click.option("--scheduler", default="", callback=_scheduler,
              help="Address of a running Dask scheduler (with --backend dask).")
@click.option("--overwrite", is_flag=True,
              help="Replace a target set made from other inputs or another config.")
def cluster(pred_dir: Path, out_dir: Path, num_targets: int, method: str, seed: int,
            restarts: int, max_iter: int, tol: float, nms_threshold_m: float, chunk_size: int,
            allow_missing_members: bool, backend: str, n_jobs: int, scheduler: str,
            overwrite: bool) -> None:
    """Cluster every member's predictions into J weighted teacher targets per scenario."""
    from teachers.cluster.stage import ClusterConfig, Method, cluster_targets
    from teachers.parallel import Backend, ParallelConfig

    if scheduler and backend != "dask":
        raise click.BadParameter("a scheduler address needs --backend dask",
                                 param_hint="--scheduler")
    config = ClusterConfig(num_targets=num_targets, method=Method(method), seed=seed,
                           restarts=restarts, max_iter=max_iter, tol=tol,
                           nms_threshold_m=nms_threshold_m, chunk_size=chunk_size,
                           allow_missing_members=allow_missing_members)
    summary = cluster_targets(pred_dir, out_dir, config,
                              ParallelConfig(Backend(backend), n_jobs, scheduler), overwrite)
    click.echo(f"{summary.num_shards} target shards ({summary.num_written} written now), "
               f"{summary.num_scenarios} scenarios from members {', '.join(summary.members)} "
               f"-> {out_dir}")
    if summary.num_short:
        click.echo(f"{summary.num_short} scenarios have fewer than J={num_targets} targets "
                   "(fewer distinct trajectories)")
