"""``teachers ablate CONFIG``: the paper's ablation tables and Fig. 4 from one config file.

A thin front to the pipeline runner: ``teachers ablate CONFIG`` (short for ``teachers ablate
run CONFIG``) writes the study's pipeline file, runs it and writes the report;
``teachers ablate report CONFIG`` writes the report alone; ``teachers ablate diagnose CONFIG``
evaluates the outside rows and the fit check of a finished study (training nothing) and
writes the report. The hidden subcommands are the study's own stages (see
:mod:`teachers.ablate.stages`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

_CONFIG = click.argument("config_path", metavar="CONFIG",
                         type=click.Path(exists=True, dir_okay=False, path_type=Path))


class _DefaultRun(click.Group):
    """A group whose first argument, when not a subcommand, is ``run``'s (``ablate CONFIG``)."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        """Put ``run`` in front of arguments that do not name a subcommand."""
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


def _study_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Options that choose the work directory and data of a study (run, report, pipeline)."""
    for option in reversed([
        click.option("--workdir", type=click.Path(file_okay=False, path_type=Path),
                     help="Work directory (data, ensemble, targets, runs); overrides the "
                     "config's."),
        click.option("--train", "train_shards", type=click.Path(exists=True, file_okay=False),
                     help="Ready training shard set instead of the config's data import."),
        click.option("--val", "val_shards", type=click.Path(exists=True, file_okay=False),
                     help="Ready validation shard set instead of the config's data import."),
        click.option("--test", "test_shards", type=click.Path(exists=True, file_okay=False),
                     help="Ready held-out test shard set (with --train/--val): the tables are "
                     "on it."),
    ]):
        fn = option(fn)
    return fn


def _report_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    fn = click.option("--figure", type=click.Path(dir_okay=False, path_type=Path),
                      help="Fig. 4 PNG path (default: the config's figure).")(fn)
    return click.option("--report", type=click.Path(dir_okay=False, path_type=Path),
                        help="Markdown report path (default: the config's report).")(fn)


def _load(config_path: Path, workdir: Path | None, train_shards: str | None,
          val_shards: str | None, test_shards: str | None) -> Any:
    from teachers.ablate import load_ablation_config

    if (train_shards is None) != (val_shards is None):
        raise click.UsageError("--train and --val go together")
    if test_shards and not train_shards:
        raise click.UsageError("--test goes with --train and --val")
    data = {"train": train_shards, "val": val_shards, "test": test_shards or ""} \
        if train_shards and val_shards else None
    return load_ablation_config(config_path, workdir, data)


#: ``--jobs`` of the commands that run stages.
_JOBS = click.option("--jobs", type=click.IntRange(min=1), default=2, show_default=True,
                     help="Stages at once (worker processes; one torch thread each).")


@click.group(cls=_DefaultRun)
def ablate() -> None:
    """Run the paper's ablations from one config (``teachers ablate CONFIG``), or report them."""


@ablate.command(name="run")
@_CONFIG
@_study_options
@_JOBS
@_report_options
@click.option("--report-only", is_flag=True,
              help="Train nothing: write the report from the runs finished so far.")
def run(config_path: Path, workdir: Path | None, train_shards: str | None,
        val_shards: str | None, test_shards: str | None, jobs: int, report: Path | None,
        figure: Path | None, report_only: bool) -> None:
    """Run every row of the paper's ablations (resumable), then write the report.

    Writes the study's pipeline (WORKDIR/ablate/pipeline.yaml: data, teacher ensemble,
    teacher targets, every table row, evaluations) and runs the stages that are not up to
    date, then writes the Markdown report and the Fig. 4 plot from what finished.
    """
    from teachers.ablate import command_line, run_ablation, write_outputs

    cfg = _load(config_path, workdir, train_shards, val_shards, test_shards)
    work = Path(cfg.workdir)
    if report_only:
        write_outputs(cfg, work, report, figure)
    else:
        run_ablation(cfg, work, jobs, echo=click.echo, command=command_line(), report=report,
                     figure=figure)
    click.echo(f"report: {report or cfg.report}")
    _warn_stale(cfg)


@ablate.command(name="report")
@_CONFIG
@_study_options
@_report_options
def report_command(config_path: Path, workdir: Path | None, train_shards: str | None,
                   val_shards: str | None, test_shards: str | None, report: Path | None,
                   figure: Path | None) -> None:
    """Write the report and figures from the runs finished under the work directory."""
    from teachers.ablate import write_outputs

    cfg = _load(config_path, workdir, train_shards, val_shards, test_shards)
    write_outputs(cfg, Path(cfg.workdir), report, figure)
    click.echo(f"report: {report or cfg.report}")
    _warn_stale(cfg)


@ablate.command(name="diagnose")
@_CONFIG
@_study_options
@_JOBS
@_report_options
def diagnose_command(config_path: Path, workdir: Path | None, train_shards: str | None,
                     val_shards: str | None, test_shards: str | None, jobs: int,
                     report: Path | None, figure: Path | None) -> None:
    """Evaluate the outside rows and the fit check of the finished runs, then report.

    Runs only the diagnosis stages (WORKDIR/ablate/diagnosis.yaml: the config's
    outside_rows and its fit_check_scenarios train windows for every finished run of the
    diagnosis rows); nothing is trained, the study's own stages are not run.
    """
    from teachers.ablate.stages import run_diagnosis

    cfg = _load(config_path, workdir, train_shards, val_shards, test_shards)
    run_diagnosis(cfg, Path(cfg.workdir), jobs, echo=click.echo, report=report, figure=figure)
    click.echo(f"report: {report or cfg.report}")
    _warn_stale(cfg)


@ablate.command(name="pipeline")
@_CONFIG
@_study_options
def pipeline_command(config_path: Path, workdir: Path | None, train_shards: str | None,
                     val_shards: str | None, test_shards: str | None) -> None:
    """Write the study's pipeline file (for ``teachers pipeline run``) and print its path."""
    from teachers.ablate import ablation_pipeline

    cfg = _load(config_path, workdir, train_shards, val_shards, test_shards)
    click.echo(str(ablation_pipeline(cfg, Path(cfg.workdir))))


def _splits(ctx: click.Context, param: click.Parameter,
            value: tuple[str, ...]) -> list[tuple[str, str, int]]:
    out = []
    for item in value:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise click.BadParameter(f"{item!r}: expected NAME=SHARDS")
        out.append((name, path, 0))
    if not out or out[0][0] != "val":
        raise click.BadParameter("the first split must be val=SHARDS (the report split last)")
    return out


_CALIBRATE = click.option(
    "--calibrate-on", default="", metavar="SPLIT",
    help="Fit each model's score temperature on this split (val) and add the tempered "
         "brier-minFDE6 (brier_min_fde_6_cal) to every split's metrics; empty: none.")
_SPLITS = click.option("--split", "splits", multiple=True, required=True, callback=_splits,
                       metavar="NAME=SHARDS", help="A split to evaluate on (repeatable; val "
                       "first, the report split last).")


@ablate.command(name="run-one", hidden=True)
@click.option("--config", "config_path", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="The run's full TrainConfig (JSON, written by the study's pipeline).")
@click.option("--out", "run_dir", required=True, type=click.Path(file_okay=False),
              help="Run directory.")
@click.option("--max-shift", type=click.IntRange(min=0), required=True,
              help="Inconsistency curve s = 1..max-shift.")
@click.option("--inconsistency-scenarios", type=click.IntRange(min=0), default=0,
              help="Scenarios of the curve, from the report split (0: all).")
@_SPLITS
@_CALIBRATE
def run_one(config_path: Path, run_dir: str, max_shift: int, inconsistency_scenarios: int,
            splits: list[tuple[str, str, int]], calibrate_on: str) -> None:
    """Train (resume, or skip) one table run and evaluate it: RUN/result.json."""
    from teachers.ablate.jobs import run_job

    values = json.loads(config_path.read_text())
    result = run_job(run_dir, values, max_shift, inconsistency_scenarios, splits, calibrate_on)
    click.echo(f"{run_dir}: best epoch {result['best_epoch']}, "
               + ", ".join(f"{name} minFDE6 {r['metrics']['min_fde_6']:.3f}"
                           for name, r in result["splits"].items()))


@ablate.command(name="train-batch", hidden=True)
@click.option("--config", "config_paths", required=True, multiple=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="A run's full TrainConfig (JSON, written by the study's pipeline); "
                   "repeatable, one per --out, in the same order.")
@click.option("--out", "run_dirs", required=True, multiple=True,
              type=click.Path(file_okay=False), help="The run's directory (repeatable).")
def train_batch(config_paths: tuple[Path, ...], run_dirs: tuple[str, ...]) -> None:
    """Train (resume, or skip) table runs that differ only in their seed, as one batch."""
    from teachers.ablate.jobs import train_batch_job

    if len(config_paths) != len(run_dirs):
        raise click.UsageError(f"{len(config_paths)} --config for {len(run_dirs)} --out; "
                               "expected one config per run directory")
    status = train_batch_job(list(run_dirs),
                             [json.loads(path.read_text()) for path in config_paths])
    for run_dir, state in status.items():
        click.echo(f"{run_dir}: {state}")


@ablate.command(name="eval-member", hidden=True)
@click.argument("member_dir", type=click.Path(exists=True, file_okay=False))
@_SPLITS
@_CALIBRATE
def eval_member(member_dir: str, splits: list[tuple[str, str, int]], calibrate_on: str) -> None:
    """Evaluate one finished ensemble member on every split: MEMBER/result.json."""
    from teachers.ablate.jobs import member_eval_job

    result = member_eval_job(member_dir, splits, calibrate_on)
    click.echo(f"{member_dir}: " + ", ".join(f"{name} minFDE6 {r['metrics']['min_fde_6']:.3f}"
                                             for name, r in result["splits"].items()))


@ablate.command(name="eval-baselines", hidden=True)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Directory of the baselines' results (cv/, cv-fan/).")
@click.option("--features", default="{}", show_default=True,
              help="FeatureConfig values as JSON (the study's base features).")
@click.option("--max-shift", default=0, show_default=True, type=click.IntRange(min=0),
              help="Constant velocity's inconsistency curve s = 1..N on the last split "
                   "(0: none).")
@click.option("--inconsistency-scenarios", "incons_limit", default=0, show_default=True,
              type=click.IntRange(min=0), help="Windows of that curve (0: all).")
@_SPLITS
def eval_baselines(out_dir: str, features: str, max_shift: int, incons_limit: int,
                   splits: list[tuple[str, str, int]]) -> None:
    """Constant velocity and the turn-rate fan (chosen on val) on every split."""
    from teachers.ablate.jobs import baseline_eval_job

    results = baseline_eval_job(out_dir, splits, json.loads(features), max_shift,
                                incons_limit)
    for name, result in results.items():
        click.echo(f"{name}: " + ", ".join(
            f"{split} minFDE1 {r['metrics']['min_fde_1']:.3f}"
            for split, r in result["splits"].items()))


def _named_paths(ctx: click.Context, param: click.Parameter,
                 value: tuple[str, ...]) -> dict[str, str]:
    out = {}
    for item in value:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise click.BadParameter(f"{item!r}: expected SPLIT=PATH")
        out[name] = path
    return out


@ablate.command(name="eval-outside", hidden=True)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Directory of the row's result (result.json).")
@click.option("--features", default="{}", show_default=True,
              help="FeatureConfig values as JSON (the study's base features).")
@_SPLITS
@click.option("--predictions", multiple=True, required=True, callback=_named_paths,
              metavar="SPLIT=DIR", help="The prediction shard set of a split (repeatable).")
@click.option("--ids-from", multiple=True, callback=_named_paths, metavar="SPLIT=SHARDS",
              help="The shard set whose scenario ids a split's predictions must hold, where "
              "the evaluated set is a subset of it.")
def eval_outside(out_dir: str, features: str, splits: list[tuple[str, str, int]],
                 predictions: dict[str, str], ids_from: dict[str, str]) -> None:
    """Another model's forecasts on every split, evaluated like a run: OUT/result.json."""
    from teachers.ablate.jobs import outside_eval_job

    result = outside_eval_job(out_dir, splits, predictions, json.loads(features), ids_from)
    click.echo(f"{out_dir}: " + ", ".join(
        f"{name} minFDE6 {r['metrics'].get('min_fde_6', math.nan):.3f}"
        for name, r in result["splits"].items()))


@ablate.command(name="fit-check", hidden=True)
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="The fit-check result (JSON).")
@_SPLITS
def fit_check(run_dir: str, out_path: str, splits: list[tuple[str, str, int]]) -> None:
    """A finished run's best.pt on the fit check's train windows and val (nothing trained)."""
    from teachers.ablate.jobs import fit_check_job

    result = fit_check_job(run_dir, out_path, splits)
    click.echo(f"{run_dir}: " + ", ".join(
        f"{name} minFDE6 {r['metrics'].get('min_fde_6', math.nan):.3f}"
        for name, r in result["splits"].items()))


@ablate.command(name="eval-teacher", hidden=True)
@click.argument("targets", type=click.Path(exists=True, file_okay=False))
@click.option("--shards", required=True, type=click.Path(exists=True, file_okay=False),
              help="The report split's shard set the targets were made for.")
@click.option("--features", default="{}", show_default=True,
              help="FeatureConfig values as JSON (the study's base features).")
def eval_teacher(targets: str, shards: str, features: str) -> None:
    """Evaluate a teacher-target set as predictions: TARGETS.result.json beside it."""
    from teachers.ablate.jobs import teacher_eval_job

    result = teacher_eval_job(targets, shards, 0, json.loads(features))
    click.echo(f"{targets}: minFDE6 {result['metrics']['min_fde_6']:.3f}")


@ablate.command(name="link-members", hidden=True)
@click.option("--predictions", "pred_dir", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Prediction folder of every member.")
@click.option("--members", required=True, metavar="ID,ID,...", help="Members of the draw.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False,
              path_type=Path), help="Folder of links to write.")
def link_members_command(pred_dir: Path, members: str, out_dir: Path) -> None:
    """A prediction folder of some members only (links), for ``teachers cluster``."""
    from teachers.ablate.jobs import link_members

    chosen = [m for m in members.split(",") if m]
    link_members(pred_dir, chosen, out_dir)
    click.echo(f"{out_dir}: {len(chosen)} members")


@ablate.command(name="subset", hidden=True)
@click.argument("source", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--count", type=click.IntRange(min=1), required=True, help="Scenarios to keep.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False,
              path_type=Path), help="Shard set to write.")
def subset_command(source: Path, count: int, out_dir: Path) -> None:
    """An evenly spaced subset of COUNT scenarios of a shard set."""
    from teachers.ablate.jobs import subset_shards

    subset_shards(source, out_dir, count)
    click.echo(f"{out_dir}: {count} of {source}")


def _warn_stale(cfg: Any) -> None:
    """Say which finished runs were trained with a config that no longer matches."""
    from teachers.ablate import stale_runs

    stale = stale_runs(cfg, Path(cfg.workdir))
    if stale:
        more = ", ..." if len(stale) > 3 else ""
        click.echo(f"warning: {len(stale)} finished runs were trained with a config that no "
                   f"longer matches the plan ({', '.join(stale[:3])}{more}); the report shows "
                   "them, `teachers ablate CONFIG` retrains them", err=True)
