"""``teachers ensemble-train`` and ``teachers predict``: stages 1-2 of the teacher pipeline."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from teachers.cli.options import (
    device_option,
    parallel_config,
    parallel_options,
    train_config_fields,
    train_config_options,
)


class CommaList(click.ParamType):
    """A comma-separated list of ints or floats, e.g. ``0,1,2`` or ``1e-3,5e-4``."""

    name = "list"

    def __init__(self, item: type, min_value: float | None = None,
                 max_value: float | None = None) -> None:
        self.item = item
        self.min_value, self.max_value = min_value, max_value
        self.name = f"{item.__name__},..."

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> list[Any]:
        """Parse and range-check every item."""
        if isinstance(value, list):
            return value
        items = []
        for raw in str(value).split(","):
            raw = raw.strip()
            try:
                item = self.item(raw)
            except ValueError:
                self.fail(f"{raw!r} is not a valid {self.item.__name__}", param, ctx)
            if isinstance(item, float) and not math.isfinite(item):
                self.fail(f"{raw!r} is not finite", param, ctx)
            if self.min_value is not None and not item > self.min_value or \
                    self.max_value is not None and not item < self.max_value:
                self.fail(f"{raw} is outside ({self.min_value}, {self.max_value})", param, ctx)
            items.append(item)
        if not items:
            self.fail("empty list", param, ctx)
        if len(set(items)) != len(items):
            self.fail(f"{value!r} repeats a value", param, ctx)
        return items


def _table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w)
                       for i, (h, w) in enumerate(zip(header, widths, strict=True)))]
    for row in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(row, widths, strict=True))))
    return "\n".join(lines)


@click.command(name="ensemble-train")
@train_config_options
@click.option("--members", "count", type=click.IntRange(min=1),
              help="Number of members: the first N of the grid or list (default: all).")
@click.option("--seeds", type=CommaList(int), metavar="0,1,2",
              help="Seeds of the grid (default: the base seed, or N seeds from it).")
@click.option("--lrs", type=CommaList(float, 0.0, 1.0), metavar="1e-3,5e-4",
              help="Learning rates of the grid (default: the base optim.lr).")
@click.option("--list", "list_path", type=click.Path(exists=True, dir_okay=False,
              path_type=Path), help="YAML list of per-member override dicts instead of a grid.")
@click.option("--out", "ens_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Ensemble directory (one run directory per member).")
@click.option("--member-index", "member_indices", type=click.IntRange(min=0), multiple=True,
              help="Train only the member at this 0-based position of the grid or list (one "
              "member per batch task, e.g. a Kubernetes Indexed Job's completion index); "
              "repeat it to train several (batched together where they can be); a later run "
              "without it skips the finished members and records them all.")
@click.option("--separate", is_flag=True,
              help="Train every member as a process of its own, even members that could "
              "train together as one batched model (the default where they share an "
              "architecture and differ in seed, lr, schedule or augmentation only).")
@click.option("--overwrite", is_flag=True,
              help="Retrain a member whose run directory holds another config (its "
              "checkpoints, metrics and evaluation are deleted) instead of refusing it.")
@parallel_options()
def ensemble_train(config_path: Path | None, overrides: tuple[str, ...],
                   train_shards: str | None, val_shards: str | None, epochs: int | None,
                   count: int | None, seeds: list[int] | None, lrs: list[float] | None,
                   list_path: Path | None, ens_dir: Path, member_indices: tuple[int, ...],
                   separate: bool, overwrite: bool, backend: str, jobs: int,
                   scheduler: str) -> None:
    """Train N MISC members without teacher targets, differing by seed and learning rate.

    Members are the first N of the seed x lr grid (seeds outer) or of the --list file, named
    like m00-seed0-lr1e-03. Finished members are skipped and interrupted ones resumed.
    Members that share an architecture train in one process as one batched model (one
    feature pipeline, one forward for all; serial and loky backends) unless --separate.
    """
    from teachers.ensemble.members import (
        ENSEMBLE_FILE,
        grid_members,
        list_members,
        load_base_values,
        load_member_list,
        train_ensemble,
    )

    if list_path and (seeds or lrs):
        raise click.UsageError("--list and --seeds/--lrs are exclusive: a list names every "
                               "member's overrides itself")
    fields = train_config_fields(train_shards=train_shards, val_shards=val_shards,
                                 epochs=epochs)
    parallel = parallel_config(backend, jobs, scheduler)
    base = load_base_values(config_path, list(overrides), fields)
    if list_path:
        members = list_members(base, load_member_list(list_path), count, where=str(list_path))
    else:
        members = grid_members(base, seeds, lrs, count)
    if member_indices:
        for index in member_indices:
            if index >= len(members):
                raise click.BadParameter(f"{index}: the ensemble has {len(members)} members "
                                         f"(indices 0..{len(members) - 1})",
                                         param_hint="--member-index")
        if len(set(member_indices)) != len(member_indices):
            raise click.BadParameter(f"{list(member_indices)}: an index given twice",
                                     param_hint="--member-index")
        members = [members[index] for index in member_indices]
    summaries = train_ensemble(members, ens_dir, parallel, batched=not separate,
                               overwrite=overwrite)
    rows = [[s.member_id, s.status, str(s.epochs),
             "-" if math.isnan(s.best_val_min_fde_6) else f"{s.best_val_min_fde_6:.3f}",
             f"{s.seconds:.1f}"] for s in summaries]
    click.echo(_table(["member", "status", "epochs", "best_val_minFDE6_m", "seconds"], rows))
    counts = {k: sum(s.status == k for s in summaries) for k in ("trained", "resumed", "skipped")}
    click.echo(f"{len(summaries)} members in {ens_dir / ENSEMBLE_FILE}: " +
               ", ".join(f"{v} {k}" for k, v in counts.items()))


@click.command()
@click.option("--ensemble", "ens_dir", type=click.Path(exists=True, file_okay=False,
              path_type=Path), required=True, help="Ensemble directory (ensemble-train --out).")
@click.option("--shards", type=click.Path(exists=True, file_okay=False, path_type=Path),
              required=True, help="Scenario shard set directory to predict.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Prediction directory: OUT/<member_id>/shard-NNNNN.parquet.")
@click.option("--members", "member_ids", multiple=True, metavar="ID[,ID...]",
              help="Members to predict with (repeatable or comma-separated; default: all).")
@click.option("--batch-size", type=click.IntRange(min=1), default=64, show_default=True,
              help="Scenarios per forward pass.")
@device_option()
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="torch threads per job (a job: one scenario shard, its members).")
@click.option("--overwrite", is_flag=True,
              help="Replace prediction sets made from another checkpoint or shard set.")
@click.option("--batched", is_flag=True,
              help="Members sharing an architecture in one vmapped forward per batch (for a "
              "GPU; on the CPU slower, and not bit-equal to the per-member default).")
@click.option("--amp", is_flag=True,
              help="bfloat16 autocast (CUDA, or a CPU with native bfloat16).")
@parallel_options()
def predict(ens_dir: Path, shards: Path, out_dir: Path, member_ids: tuple[str, ...],
            batch_size: int, device: str, threads: int, overwrite: bool, batched: bool,
            amp: bool, backend: str, jobs: int, scheduler: str) -> None:
    """Write every member's predictions (K trajectories + probabilities) as shards.

    Prediction shard NNNNN of each member holds the scenarios of scenario shard NNNNN, in the
    focal agent frame. Shards already written are kept; a stale set is refused.
    """
    from teachers.ensemble.predict import predict_ensemble

    chosen = [m.strip() for item in member_ids for m in item.split(",") if m.strip()]
    parallel = parallel_config(backend, jobs, scheduler)
    summaries = predict_ensemble(ens_dir, shards, out_dir, chosen or None, batch_size, device,
                                 threads, overwrite, parallel, batched=batched, amp=amp)
    rows = [[s.member_id, str(s.shards_written), str(s.shards_kept), str(s.num_scenarios),
             f"{s.seconds:.1f}"] for s in summaries]
    click.echo(_table(["member", "written", "kept", "scenarios", "seconds"], rows))
    click.echo(f"{len(summaries)} members' predictions in {out_dir}")
