"""``teachers train``, ``teachers average`` and ``teachers evaluate``."""

from __future__ import annotations

from pathlib import Path

import click

from teachers.cli.options import device_option, train_config_fields, train_config_options


@click.command()
@train_config_options
@click.option("--targets", "target_shards",
              help="Teacher-target shards (sets data.targets and loss.teacher=true).")
@click.option("--seed", type=int, help="Sets seed.")
@device_option(default=None, help_suffix=" (sets device)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Run directory (config, checkpoints, metrics.csv).")
@click.option("--resume", is_flag=True, help="Continue from the last finished epoch.")
@click.option("--overwrite", is_flag=True,
              help="Replace a run directory made with another config, or on train, val or "
              "target shards remade since (inputs.json records what a run trained on).")
def train(config_path: Path | None, overrides: tuple[str, ...], train_shards: str | None,
          val_shards: str | None, target_shards: str | None, epochs: int | None,
          seed: int | None, device: str | None, out_dir: Path, resume: bool,
          overwrite: bool) -> None:
    """Train the MISC forecaster (goal -> completion -> refinement, DCC and TTC switches)."""
    from teachers.train.config import load_train_config
    from teachers.train.loop import train as run_train

    fields = train_config_fields(train_shards=train_shards, val_shards=val_shards,
                                 target_shards=target_shards, epochs=epochs, seed=seed,
                                 device=device)
    if target_shards:
        fields["loss.teacher"] = True
    cfg = load_train_config(config_path, list(overrides), fields)
    result = run_train(cfg, out_dir, resume=resume, overwrite=overwrite)
    last = result.history[-1] if result.history else {}
    shown = {k: v for k, v in last.items() if k.startswith("val_") or k == "train_total"}
    click.echo(f"best checkpoint: {result.best_checkpoint}")
    click.echo("last epoch: " + ", ".join(f"{k}={v:.3f}" for k, v in shown.items()))



@click.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--last", type=click.IntRange(min=1), required=True,
              help="Average the weights of the run's last N epochs (of its schedule).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Checkpoint to write (default RUN_DIR/average-lastN.pt).")
def average(run_dir: Path, last: int, out_path: Path | None) -> None:
    """Write one checkpoint whose weights are the mean of a finished run's last N epochs."""
    from teachers.train.averaging import average_run

    click.echo(f"wrote {average_run(run_dir, last, out_path)}")

@click.command()
@click.option("--checkpoint", "checkpoints", multiple=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Model checkpoint (repeatable: one table row each).")
@click.option("--shards", type=click.Path(exists=True, path_type=Path), required=True,
              help="Scenario shard set to evaluate on.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Directory for metrics.json and metrics.md.")
@click.option("--max-shift", type=click.IntRange(min=0), default=5, show_default=True,
              help="Temporal inconsistency for s = 1..max-shift (0: skip).")
@click.option("--limit", type=click.IntRange(min=0), default=0,
              help="Evaluate only the first S scenarios (0: all).")
@click.option("--av2-submission", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write an Argoverse 2 submission Parquet (first checkpoint).")
@click.option("--targets", "targets", multiple=True,
              type=click.Path(exists=True, path_type=Path),
              help="Teacher-target shards to evaluate as predictions (repeatable).")
@click.option("--ensemble", "ensemble_dir", type=click.Path(exists=True, file_okay=False,
              path_type=Path), help="Add a row per member of this ensemble directory.")
@click.option("--horizon-s", "horizons_s", multiple=True, type=click.FloatRange(min=0.0,
              min_open=True), help="Also report minADE/minFDE/MR at this horizon, seconds "
              "(repeatable; default: 3, 5, 8 s on Waymo Open Motion scenarios, else none).")
@click.option("--name", "names", multiple=True,
              help="Row names, in order: ensemble members, checkpoints, then targets.")
@device_option()
@click.option("--baseline", type=click.Choice(["cv"]), default=None,
              help="Also rows for the trivial forecasters: constant velocity (K=1) and a fan "
              "of constant turn rates (K=6); learned rows worse than them are named.")
@click.option("--baseline-val", type=click.Path(exists=True, path_type=Path), default=None,
              help="Validation shards the fan is chosen on (its spread and mode "
              "probabilities); without it a default fan with uniform probabilities.")
@click.option("--calibrate-on", type=click.Path(exists=True, path_type=Path), default=None,
              help="Validation shards on which each checkpoint's score temperature is fitted "
              "(the brier-minFDE6 of its tempered probabilities is added as "
              "brier_min_fde_6_cal, and --av2-submission gets them).")
def evaluate(checkpoints: tuple[Path, ...], shards: Path, out_dir: Path, max_shift: int,
             limit: int, av2_submission: Path | None, targets: tuple[Path, ...],
             ensemble_dir: Path | None, horizons_s: tuple[float, ...], names: tuple[str, ...],
             device: str, baseline: str | None, baseline_val: Path | None,
             calibrate_on: Path | None) -> None:
    """Report minADE/minFDE/MR at K=1 and K=6, brier-minFDE6 and temporal inconsistency.

    Rows: each member of --ensemble, each --checkpoint, each --targets set (the clustered
    ensemble used directly as predictions): the teacher-quality report in one table.
    """
    from teachers.evaluate import evaluate_checkpoints

    paths = list(checkpoints)
    members: list[Path] = []
    if ensemble_dir is not None:
        from teachers.data.formats.paths import check_utf8_path

        members = sorted(p for p in ensemble_dir.glob("*/best.pt"))
        for member in members:
            check_utf8_path(member.parent, "member folder")
        paths = members + paths
    if not paths and not targets and not baseline:
        raise click.UsageError("give --checkpoint, --ensemble, --targets or --baseline")
    if names and len(names) != len(paths) + len(targets):
        raise click.BadParameter(f"{len(names)} names for {len(paths) + len(targets)} rows",
                                 param_hint="--name")
    table = evaluate_checkpoints(paths, shards, out_dir, max_shift=max_shift,
                                 limit=limit, av2_submission=av2_submission, device=device,
                                 targets=list(targets), names=list(names) or None,
                                 horizons_s=tuple(horizons_s) or None,
                                 baseline=baseline == "cv", baseline_val=baseline_val,
                                 members=len(members), calibrate_on=calibrate_on)
    click.echo(table)
    click.echo(f"wrote {out_dir / 'metrics.json'} and {out_dir / 'metrics.md'}")
