"""``teachers report``: one static HTML page of a run (members, teachers, student)."""

from __future__ import annotations

from pathlib import Path

import click

_DIR = click.Path(exists=True, file_okay=False, path_type=Path)


@click.command()
@click.argument("runs", nargs=-1, type=_DIR)
@click.option("--eval", "eval_dir", type=_DIR, required=True,
              help="`teachers evaluate` output directory (metrics.json).")
@click.option("--shards", type=click.Path(exists=True, path_type=Path), required=True,
              help="The scenario shard set that evaluation ran on.")
@click.option("--student", type=_DIR,
              help="The student's run directory (best.pt, metrics.csv): run on --shards.")
@click.option("--predictions", type=_DIR,
              help="Members' prediction shards of --shards (PRED/<member>/shard-*.parquet).")
@click.option("--targets", type=click.Path(exists=True, path_type=Path),
              help="Teacher-target shards of --shards.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Directory for index.html and img/.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the gallery's random scenarios.")
@click.option("--device", default="cpu", show_default=True, help="Where the student runs.")
def report(runs: tuple[Path, ...], eval_dir: Path, shards: Path, student: Path | None,
           predictions: Path | None, targets: Path | None, out_dir: Path, seed: int,
           device: str) -> None:
    """Write a self-contained HTML report of RUNS (member runs or ensemble directories).

    The page holds the evaluation table, every run's training curves, the calibration of the
    mode scores, minFDE by scenario kind and speed, a gallery of scenarios, the teachers'
    spread and coverage, and Fig. 4; it opens from disk with no server or network.
    """
    from teachers.report.inputs import load_inputs
    from teachers.report.page import render

    inputs = load_inputs(eval_dir, shards, list(runs), student, predictions, targets, device)
    path = render(inputs, out_dir, seed=seed)
    click.echo(f"wrote {path}")
