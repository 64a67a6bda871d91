"""``teachers pipeline run FILE``: a whole run from a YAML stage list; ``status``: where it is."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click


@click.group()
def pipeline() -> None:
    """Run pipelines (data -> members -> predict -> cluster -> student -> evaluate)."""


def _overrides(variables: tuple[str, ...]) -> dict[str, str]:
    """``--var KEY=VALUE`` options as a mapping."""
    overrides = {}
    for item in variables:
        if "=" not in item:
            raise click.BadParameter(f"{item!r} is not KEY=VALUE", param_hint="--var")
        key, value = item.split("=", 1)
        overrides[key] = value
    return overrides


def _file_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """PATH, ``--workdir`` and ``--var``: the pipeline file as :func:`load_pipeline` reads it."""
    fn = click.option("--var", "variables", multiple=True, metavar="KEY=VALUE",
                      help="Override one of the pipeline's vars (repeatable).")(fn)
    fn = click.option("--workdir", type=click.Path(file_okay=False, path_type=Path),
                      help="Override the pipeline's workdir.")(fn)
    return click.argument("path", type=click.Path(exists=True, dir_okay=False,
                                                  path_type=Path))(fn)


@pipeline.command(name="run")
@_file_options
@click.option("--force", is_flag=True, help="Run every stage, even those up to date.")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Stages run at once, each in a reusable worker process (1: one after the "
              "other, output shown).")
def run(path: Path, workdir: Path | None, variables: tuple[str, ...], force: bool,
        jobs: int) -> None:
    """Run the stages of PATH that are not up to date, then print its summary files."""
    from teachers.pipeline.runner import load_pipeline, run_pipeline

    spec = load_pipeline(path, workdir, _overrides(variables))
    run_pipeline(spec, force=force, echo=click.echo, jobs=jobs)
    for item in spec.summary:
        target = Path(item)
        if target.suffix in (".md", ".txt") and target.exists():
            click.echo(f"\n{target}:\n")
            click.echo(target.read_text())
        else:
            click.echo(f"{'written' if target.exists() else 'missing'}: {target}")


@pipeline.command(name="status")
@_file_options
def status(path: Path, workdir: Path | None, variables: tuple[str, ...]) -> None:
    """Show each stage of PATH as done, started, changed or to run; starts nothing.

    Give it the --workdir and --var the run was given, from the folder it ran in.
    """
    from teachers.pipeline.runner import load_pipeline
    from teachers.pipeline.status import format_status, pipeline_status

    spec = load_pipeline(path, workdir, _overrides(variables))
    click.echo(format_status(spec, pipeline_status(spec)), nl=False)
