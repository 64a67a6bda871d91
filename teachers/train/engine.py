"""The epoch loop of every training: one model, or ensemble members stacked into one.

:func:`run_epochs` trains from the resume epoch to the last: at every step it sets each
model's learning rate from its schedule (:func:`lr_factor`) and hands the step to a
:class:`Stepper`; after every epoch it records each :class:`MemberRun` in its run directory
(:func:`record_epoch`: validation, ``metrics.csv``, ``best.pt``, the epoch checkpoint, the
log line). A stepper is what differs between trainings: the forward and losses over a
batch, the optimizer step, and how its per-member views (``MemberRun.model`` and
``.optimizer``, what is validated and checkpointed) are brought up to date. One model is
:class:`teachers.train.loop.OneModel`; members stacked with ``torch.func`` are
:class:`teachers.ensemble.batched.StackedStepper`.

Determinism: the loop draws no random numbers itself; a stepper draws its epoch's generators
in :meth:`Stepper.begin_epoch`, so a run resumed from epoch ``e`` (:func:`resume_run`) goes
on exactly as an uninterrupted one.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.distributed as dist

from teachers.errors import CheckpointError
from teachers.models.misc import MISCModel
from teachers.progress import track
from teachers.train.checkpoint import check_resumable, load_checkpoint, save_checkpoint
from teachers.train.config import Schedule, TrainConfig
from teachers.train.run_dir import (
    BEST_NAME,
    METRICS_NAME,
    TIMING_NAME,
    append_timing,
    epoch_checkpoint,
    write_metrics_csv,
)
from teachers.train.tensorboard import EpochScalars

log = logging.getLogger(__name__)

Validation = Callable[[MISCModel], dict[str, float]]
"""The validation metrics of a model after an epoch (``{metric: value}``)."""


def lr_factor(epoch_progress: float, cfg: TrainConfig) -> float:
    """Multiplier of the peak learning rate at a (fractional) epoch."""
    opt = cfg.optim
    if opt.warmup_epochs > 0 and epoch_progress < opt.warmup_epochs:
        return (epoch_progress + 1e-3) / opt.warmup_epochs
    if opt.schedule is Schedule.CONSTANT:
        return 1.0
    if opt.schedule is Schedule.STEP:
        return float(opt.step_gamma ** int(epoch_progress // opt.step_epochs))
    span = max(opt.epochs - opt.warmup_epochs, 1e-6)
    done = min(max(epoch_progress - opt.warmup_epochs, 0.0) / span, 1.0)
    return 0.5 * (1.0 + math.cos(math.pi * done)) * 0.99 + 0.01


@dataclass
class MemberRun:
    """One model of a training as its run directory records it (mutable: it trains).

    Attributes:
        run_dir: Its run directory.
        cfg: Its config.
        model: Its model: what is validated and checkpointed after an epoch.
        optimizer: Its ``torch.optim.AdamW`` (checkpointed with the model).
        history: One row of metrics per finished epoch.
        best: The best score so far (lower is better).
        scalars: Its TensorBoard writer, or None.
    """

    run_dir: Path
    cfg: TrainConfig
    model: MISCModel
    optimizer: torch.optim.Optimizer
    history: list[dict[str, Any]] = field(default_factory=list)
    best: float = math.inf
    scalars: EpochScalars | None = None


class Stepper(Protocol):
    """What :func:`run_epochs` drives: one model, or N members trained as one.

    Attributes:
        configs: The config of each model it trains, in its order (the first ones are the
            recorded :class:`MemberRun` s; a batched stepper may train more).
        progress_label: Appended to the progress bar's ``epoch e/E``.
        checkpoint_extra: Plain entries added to every checkpoint (see :func:`epoch_state`).
    """

    configs: Sequence[TrainConfig]
    progress_label: str
    checkpoint_extra: Mapping[str, Any]

    def begin_epoch(self, epoch: int) -> None:
        """Draw the epoch's batch orders and generators; put the models in training mode."""

    def step(self, step: int, lrs: Sequence[float]) -> list[dict[str, float]]:
        """Train one batch at learning rates ``lrs`` (one per config).

        Returns:
            Per config, its loss terms of the batch (``{term: value}``).
        """

    def end_epoch(self, lrs: Sequence[float]) -> None:
        """Bring the recorded runs' models and optimizers up to date (last step's ``lrs``)."""


def _interned(obj: Any) -> Any:
    """``obj`` (dicts and lists of plain values) with every string interned.

    pickle writes a string once per object and refers back to it after, so equal strings held
    by distinct objects give other bytes; a resumed run holds unpickled copies (history,
    optimizer groups) where an uninterrupted one holds literals. Interning makes checkpoint
    bytes depend on values only.
    """
    if isinstance(obj, str):
        return sys.intern(obj)
    if isinstance(obj, dict):
        return {_interned(k): _interned(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_interned(v) for v in obj]
    return obj


def epoch_state(run: MemberRun, epoch: int,
                extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The checkpoint of a finished epoch (what ``checkpoints/epoch-NNN.pt`` holds).

    ``extra`` adds plain entries (the batched trainer marks its checkpoints).
    """
    return {"epoch": epoch, "model": run.model.state_dict(),
            "optimizer": _interned(run.optimizer.state_dict()),
            "history": _interned(run.history), "best": run.best,
            "config": _interned(run.cfg.to_dict()), **_interned(dict(extra or {}))}


def resume_run(run: MemberRun, checkpoint: Path) -> None:
    """Load ``run``'s model, optimizer, history and best score from an epoch checkpoint.

    Raises:
        CheckpointError: Unreadable or refused checkpoint, or one the run cannot go on from
            (:func:`~teachers.train.checkpoint.check_resumable`), naming it.
    """
    state = load_checkpoint(checkpoint)
    check_resumable(checkpoint, state, run.cfg)
    run.model.load_state_dict(state["model"])
    try:
        run.optimizer.load_state_dict(state["optimizer"])
    except (ValueError, KeyError, TypeError, RuntimeError) as err:
        raise CheckpointError(f"{checkpoint}: its optimizer state does not fit the run's "
                              f"optimizer ({err})") from err
    run.history = list(state["history"])
    run.best = float(state["best"])


def record_epoch(run: MemberRun, epoch: int, row: dict[str, Any], timing: dict[str, Any],
                 validate: Validation | None, elapsed: float,
                 extra: Mapping[str, Any] | None = None) -> None:
    """Validate a finished epoch and write its row, ``best.pt`` and checkpoint (rank 0).

    Appends ``row`` (plus the validation metrics) to ``run.history`` and updates
    ``run.best``; ``extra`` goes into the checkpoints (see :func:`epoch_state`).
    """
    if validate is not None:
        metrics = validate(run.model)
        row.update({f"val_{k}": v for k, v in metrics.items()})
    run.history.append(row)
    score = row.get(f"val_{run.cfg.select_metric.value}", row.get("train_total", math.inf))
    # Epochs before cfg.first_selectable_epoch are recorded but never kept as best.pt.
    improved = epoch >= run.cfg.first_selectable_epoch and score < run.best
    if improved:
        run.best = score
    state = epoch_state(run, epoch, extra)
    # The epoch checkpoint is written last: it marks the epoch finished, so a run
    # killed before it redoes the epoch (same bytes) and never skips best.pt or the
    # epoch's metrics row.
    if improved:
        save_checkpoint(run.run_dir / BEST_NAME, state)
    write_metrics_csv(run.run_dir / METRICS_NAME, run.history)
    if run.scalars is not None:
        run.scalars.add(row)
    log.info("%s: epoch %d: %s (%.1f s)", run.run_dir.name, epoch, ", ".join(
        f"{k}={v:.4g}" for k, v in row.items() if k != "epoch" and isinstance(v, float)),
        elapsed)
    append_timing(run.run_dir / TIMING_NAME, timing)
    save_checkpoint(epoch_checkpoint(run.run_dir, epoch), state)


def run_epochs(stepper: Stepper, runs: Sequence[MemberRun], start_epoch: int, train_size: int,
               validate: Validation | None, rank: int = 0, world: int = 1) -> None:
    """Train ``runs`` from ``start_epoch`` to their last epoch, recording every epoch.

    Args:
        stepper: What trains a batch (``stepper.configs[i]`` is ``runs[i].cfg``).
        runs: The recorded runs (they share epochs and batch size).
        start_epoch: The first epoch to train (see :func:`~teachers.train.run_dir.
            resume_point`).
        train_size: Training scenarios in all (``world`` ranks together).
        validate: Each epoch's validation of a model (None: no validation).
        rank: This process's rank under torchrun; only rank 0 records.
        world: Processes under torchrun.
    """
    epochs, batch_size = runs[0].cfg.optim.epochs, runs[0].cfg.optim.batch_size
    steps_per_epoch = max(1, (train_size // world) // batch_size)
    for epoch in range(start_epoch, epochs):
        stepper.begin_epoch(epoch)
        sums: list[dict[str, float]] = [{} for _ in runs]
        started = time.perf_counter()
        steps = range(steps_per_epoch)
        lrs: list[float] = []
        for step in track(steps, f"epoch {epoch + 1}/{epochs}{stepper.progress_label}") \
                if rank == 0 else steps:
            lrs = [cfg.optim.lr * lr_factor(epoch + step / steps_per_epoch, cfg)
                   for cfg in stepper.configs]
            values = stepper.step(step, lrs)
            for member_sums, member_values in zip(sums, values, strict=False):
                for key, value in member_values.items():
                    member_sums[key] = member_sums.get(key, 0.0) + value
        elapsed = time.perf_counter() - started
        stepper.end_epoch(lrs)
        # Timings go to timing.csv, not the history, so checkpoints and metrics.csv are
        # bit-identical across runs of the same seed.
        timing = {"epoch": epoch, "epoch_s": elapsed,
                  "train_samples_per_s": steps_per_epoch * batch_size * world
                  / max(elapsed, 1e-9)}
        if world > 1:
            dist.barrier()
        if rank == 0:
            for run, member_sums in zip(runs, sums, strict=True):
                row: dict[str, Any] = {"epoch": epoch,
                                       "lr": run.optimizer.param_groups[0]["lr"]}
                row.update({f"train_{k}": v / steps_per_epoch for k, v in member_sums.items()})
                record_epoch(run, epoch, row, dict(timing), validate, elapsed,
                             stepper.checkpoint_extra)
        if world > 1:
            dist.barrier()
            # Keep every rank's history in step so a resume on any rank sees the same.
            for run in runs:
                run.history = list(load_checkpoint(epoch_checkpoint(run.run_dir, epoch))
                                   ["history"])
    for run in runs:
        if run.scalars is not None:
            run.scalars.close()
