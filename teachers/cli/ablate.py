"""``teachers ablate CONFIG``: the paper's ablation tables and Fig. 4 from one config file."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.cli.main import cli


@cli.command()
@click.argument("config_path", metavar="CONFIG",
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--workdir", type=click.Path(file_okay=False, path_type=Path),
              help="Work directory (data, ensemble, targets, runs); overrides the config's.")
@click.option("--jobs", type=click.IntRange(min=1), default=2, show_default=True,
              help="Concurrent jobs (loky processes, one torch thread each).")
@click.option("--train", "train_shards", type=click.Path(exists=True, file_okay=False),
              help="Ready training shard set instead of the config's data import.")
@click.option("--val", "val_shards", type=click.Path(exists=True, file_okay=False),
              help="Ready validation shard set instead of the config's data import.")
@click.option("--test", "test_shards", type=click.Path(exists=True, file_okay=False),
              help="Ready held-out test shard set (with --train/--val): the tables are on it.")
@click.option("--report", type=click.Path(dir_okay=False, path_type=Path),
              help="Markdown report path (default: the config's report).")
@click.option("--figure", type=click.Path(dir_okay=False, path_type=Path),
              help="Fig. 4 PNG path (default: the config's figure).")
@click.option("--report-only", is_flag=True,
              help="Train nothing: write the report from the runs finished so far.")
def ablate(config_path: Path, workdir: Path | None, jobs: int, train_shards: str | None,
           val_shards: str | None, test_shards: str | None, report: Path | None,
           figure: Path | None, report_only: bool) -> None:
    """Run every row of the paper's ablations (resumable), then write the report.

    Prepares the data, trains the teacher ensemble and clusters its targets, trains and
    evaluates every table row (finished runs are skipped, interrupted ones resumed) and writes
    the Markdown report and the Fig. 4 plot from what finished.
    """
    from teachers.ablate import command_line, load_ablation_config, run_ablation, write_outputs

    if (train_shards is None) != (val_shards is None):
        raise click.UsageError("--train and --val go together")
    if test_shards and not train_shards:
        raise click.UsageError("--test goes with --train and --val")
    data = {"train": train_shards, "val": val_shards, "test": test_shards or ""} \
        if train_shards and val_shards else None
    cfg = load_ablation_config(config_path, workdir, data)
    work = Path(cfg.workdir)
    if not report_only:
        run_ablation(cfg, work, jobs, echo=click.echo, command=command_line())
    write_outputs(cfg, work, report, figure)
    click.echo(f"report: {report or cfg.report}")
