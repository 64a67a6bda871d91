"""The MISC training loop: data, optimiser, schedule, checkpoints, resume and DDP.

Thin plumbing around :class:`teachers.train.objective.MISCObjective` (the losses) and
:func:`teachers.train.val_metrics.metrics_of_model` (validation). Determinism: parameters come from
``seed``; the batch order, augmentation and perturbation noise of epoch ``e`` come from
generators seeded with ``(seed, e, rank)``, so a resumed run continues exactly as an
uninterrupted one and the same seed on the CPU gives bit-identical checkpoints and metrics.

Multi-process training: launch with ``torchrun --nproc-per-node N -m teachers train ...``;
each process takes every N-th scenario of the epoch's permutation, gradients are averaged by
:class:`torch.nn.parallel.DistributedDataParallel` (gloo on the CPU, nccl on GPUs), and rank 0
validates and writes checkpoints.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from teachers.data.formats.shards import (
    atomic_write_json,
    iter_scenarios,
    make_output_dir,
    naming_file,
    read_manifest,
    set_digest,
)
from teachers.data.formats.targets_arrow import load_targets
from teachers.data.view.dataset import (
    FeatureStore,
    augment_batch,
    build_feature_store,
    collate_indices,
)
from teachers.errors import CheckpointError, ConfigError
from teachers.models.devices import check_amp
from teachers.models.misc import MISCModel
from teachers.progress import track
from teachers.train.checkpoint import (
    append_timing,
    epoch_checkpoints,
    load_checkpoint,
    save_checkpoint,
    write_metrics_csv,
)
from teachers.train.config import Schedule, TrainConfig
from teachers.train.objective import MISCObjective
from teachers.train.tensorboard import EpochScalars
from teachers.train.val_metrics import metrics_of_model

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """What a finished run left behind.

    Attributes:
        run_dir: The run directory.
        best_checkpoint: ``best.pt`` (or the last epoch's checkpoint without validation).
        history: One dict of metrics per epoch.
    """

    run_dir: Path
    best_checkpoint: Path
    history: list[dict[str, Any]]


def _dist_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return rank, world


def load_store(path: str, cfg: TrainConfig, limit: int) -> FeatureStore:
    """Features of the first ``limit`` scenarios (all for 0) of a shard set."""
    manifest = read_manifest(Path(path))
    total = manifest["num_rows"] if manifest else None

    def limited() -> Any:
        for i, sc in enumerate(iter_scenarios(Path(path))):
            if limit and i >= limit:
                return
            yield sc

    return build_feature_store(limited(), cfg.features,
                               total=min(total, limit) if (total and limit) else total)


def attach_targets(store: FeatureStore, cfg: TrainConfig) -> FeatureStore:
    """Store with teacher targets (``teacher_xy_m``, ``teacher_conf``, ``teacher_mask``)."""
    if not cfg.loss.teacher:
        return store
    if not cfg.data.targets:
        raise ConfigError("loss.teacher is on but data.targets names no teacher-target shards")
    from teachers.data.formats.targets_arrow import num_targets_of

    # J > K cannot be matched one-to-one to the student's modes: refuse before training.
    num_targets = num_targets_of(Path(cfg.data.targets))
    if num_targets > cfg.model.num_modes:
        raise ConfigError(f"data.targets {cfg.data.targets} holds J={num_targets} teacher "
                          f"targets per scenario, more than the student's model.num_modes="
                          f"K={cfg.model.num_modes}; cluster with --J {cfg.model.num_modes} "
                          "or raise model.num_modes")
    # Targets recorded in another focal frame are moved into the student's.
    targets = load_targets(Path(cfg.data.targets), store.scenario_ids,
                           cfg.features.future_steps, cfg.model.num_modes,
                           frames=(store.arrays["origin_xy_m"], store.arrays["rotation_rad"]))
    arrays = {**store.arrays, "teacher_xy_m": targets.teacher_xy_m,
              "teacher_conf": targets.teacher_conf, "teacher_mask": targets.teacher_mask}
    return FeatureStore(store.scenario_ids, arrays, store.config)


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


def train_device(cfg: TrainConfig, rank: int = 0) -> torch.device:
    """The device a run (or rank) trains on, as ``cfg.device`` names it."""
    if cfg.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device {cfg.device!r} requested but CUDA is not available")
        if cfg.device == "cuda":
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)))
    return torch.device(cfg.device)


def clear_run(run_dir: Path) -> None:
    """Delete a run's epoch checkpoints, ``best.pt``, metrics and timing (its config stays)."""
    for _, path in epoch_checkpoints(run_dir):
        path.unlink()
    for name in ("best.pt", "metrics.csv", "timing.csv"):
        (run_dir / name).unlink(missing_ok=True)


INPUTS_NAME = "inputs.json"
"""A run's record of what it was trained on: the sha256 of each input (see :func:`run_inputs`)."""

INPUT_KEYS = ("train", "val", "targets")


def run_inputs(cfg: TrainConfig) -> dict[str, str | None]:
    """The digest of each of ``cfg.data``'s train, val and targets sets (``inputs.json``)."""
    return {key: set_digest(getattr(cfg.data, key)) for key in INPUT_KEYS}


def changed_inputs(run_dir: Path, cfg: TrainConfig) -> list[str]:
    """Which of ``cfg``'s inputs (train, val, targets) differ from those ``run_dir`` trained on.

    A run without checkpoints has trained on nothing: no input has changed. A run records its
    inputs in ``inputs.json``; one trained before that record existed is judged by time: an
    input whose manifest is newer than the run's first epoch checkpoint was remade after the
    run started, so it counts as changed.
    """
    finished = epoch_checkpoints(run_dir)
    if not finished and not (run_dir / "best.pt").exists():
        return []
    path = run_dir / INPUTS_NAME
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            return list(INPUT_KEYS)
        new = run_inputs(cfg)
        return [key for key in INPUT_KEYS if old.get(key) != new[key]]
    if not finished:
        return list(INPUT_KEYS)
    started = finished[0][1].stat().st_mtime
    return [key for key in INPUT_KEYS
            if (file := naming_file(getattr(cfg.data, key))) is not None
            and file.stat().st_mtime > started]


def run_config_matches(run_dir: Path, cfg: TrainConfig) -> bool:
    """Whether ``run_dir`` holds a run of exactly ``cfg`` on exactly ``cfg``'s inputs.

    ``run_dir/config.json`` must equal ``cfg`` in every field, defaults included: a field
    added to :class:`TrainConfig` since the run was trained makes it another config. And no
    input may have changed since (:func:`changed_inputs`): teacher targets or shards remade
    at the same path make its results stale, not reused.
    """
    path = run_dir / "config.json"
    if not path.is_file():
        return False
    try:
        same = bool(json.loads(path.read_text()) == cfg.to_dict())
    except json.JSONDecodeError:
        return False
    return same and not changed_inputs(run_dir, cfg)


def check_run_dir(run_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> None:
    """Refuse a run directory that holds another run (unless ``overwrite``) or checkpoints.

    Another run is one of another config, or of the same config on inputs changed since it
    trained (:func:`changed_inputs`); ``overwrite`` clears it so that it trains anew. Call
    :func:`record_run` once the directory is accepted.

    Raises:
        CheckpointError: Another run without ``overwrite``, or checkpoints without
            ``resume``.
    """
    config_path = run_dir / "config.json"
    if config_path.exists():
        other_config = json.loads(config_path.read_text()) != cfg.to_dict()
        changed = changed_inputs(run_dir, cfg)
        if other_config or changed:
            if not overwrite:
                what = "another config" if other_config else (
                    "the same config on inputs remade since it trained ("
                    + ", ".join(f"{key} {getattr(cfg.data, key)}" for key in changed) + ")")
                raise CheckpointError(f"{run_dir}: holds a run with {what}; pass "
                                      "--overwrite to replace it or choose another --out")
            clear_run(run_dir)
            (run_dir / INPUTS_NAME).unlink(missing_ok=True)
            return
        if not resume and epoch_checkpoints(run_dir):
            raise CheckpointError(f"{run_dir}: already holds checkpoints; pass --resume to "
                                  "continue the run")


def record_run(run_dir: Path, cfg: TrainConfig) -> None:
    """Write ``run_dir``'s ``config.json`` and ``inputs.json`` (atomically) before training."""
    atomic_write_json(run_dir / "config.json", cfg.to_dict())
    atomic_write_json(run_dir / INPUTS_NAME, run_inputs(cfg))


def init_model(cfg: TrainConfig, device: torch.device | str = "cpu") -> MISCModel:
    """A fresh model, its parameters drawn from ``cfg.seed`` (the global RNG is reseeded)."""
    torch.manual_seed(cfg.seed)
    return MISCModel(cfg.model).to(device)


def new_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """The run's AdamW over ``model``'s parameters at the peak learning rate."""
    return torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr,
                             weight_decay=cfg.optim.weight_decay)


def epoch_order(cfg: TrainConfig, epoch: int, size: int, rank: int = 0,
                world: int = 1) -> np.ndarray:
    """This rank's scenario order of ``epoch``: a permutation of ``range(size)`` from the seed.

    Returns:
        ``[size // world]`` int64 indices (every ``world``-th of the epoch's permutation).
    """
    order = torch.randperm(size, generator=torch.Generator().manual_seed(
        cfg.seed * 1_000_003 + epoch)).numpy()
    return order[: (len(order) // world) * world][rank::world]


def epoch_generator(cfg: TrainConfig, epoch: int, rank: int = 0) -> torch.Generator:
    """The generator of ``epoch``'s augmentation and perturbation noise on ``rank``."""
    return torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch * 7919 + rank)


def epoch_state(cfg: TrainConfig, epoch: int, model: nn.Module, optimizer: torch.optim.Optimizer,
                history: list[dict[str, Any]], best: float,
                extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The checkpoint of a finished epoch (what ``checkpoints/epoch-NNN.pt`` holds).

    ``extra`` adds plain entries (the batched trainer marks its checkpoints).
    """
    return {"epoch": epoch, "model": model.state_dict(),
            "optimizer": _interned(optimizer.state_dict()),
            "history": _interned(history), "best": best,
            "config": _interned(cfg.to_dict()), **_interned(extra or {})}


def record_epoch(run_dir: Path, cfg: TrainConfig, epoch: int, model: MISCModel,
                 optimizer: torch.optim.Optimizer, history: list[dict[str, Any]], best: float,
                 row: dict[str, Any], timing: dict[str, Any], val_store: FeatureStore | None,
                 device: torch.device | str, scalars: EpochScalars | None,
                 elapsed: float, extra: dict[str, Any] | None = None) -> float:
    """Validate a finished epoch and write its row, ``best.pt`` and checkpoint (rank 0).

    Appends ``row`` (plus the validation metrics) to ``history``; ``extra`` goes into the
    checkpoints (see :func:`epoch_state`).

    Returns:
        The best score so far.
    """
    if val_store is not None and len(val_store):
        metrics = metrics_of_model(model, val_store, batch_size=64, device=device)
        row.update({f"val_{k}": v for k, v in metrics.items()})
    history.append(row)
    score = row.get(f"val_{cfg.select_metric.value}", row.get("train_total", math.inf))
    improved = score < best
    best = min(best, score)
    state = epoch_state(cfg, epoch, model, optimizer, history, best, extra)
    # The epoch checkpoint is written last: it marks the epoch finished, so a run
    # killed before it redoes the epoch (same bytes) and never skips best.pt or the
    # epoch's metrics row.
    if improved:
        save_checkpoint(run_dir / "best.pt", state)
    write_metrics_csv(run_dir / "metrics.csv", history)
    if scalars is not None:
        scalars.add(row)
    log.info("%s: epoch %d: %s (%.1f s)", run_dir.name, epoch, ", ".join(
        f"{k}={v:.4g}" for k, v in row.items() if k != "epoch" and isinstance(v, float)),
        elapsed)
    append_timing(run_dir / "timing.csv", timing)
    save_checkpoint(run_dir / "checkpoints" / f"epoch-{epoch:03d}.pt", state)
    return best


def train(cfg: TrainConfig, run_dir: Path, resume: bool = False,
          overwrite: bool = False, device: str | None = None) -> TrainResult:
    """Train one MISC model as configured, writing the run directory.

    Args:
        cfg: The training config (``data.train`` must name a shard set).
        run_dir: Output directory (config, checkpoints, metrics).
        resume: Continue from the last finished epoch in ``run_dir``.
        overwrite: Replace a run made with another config (otherwise an error).
        device: Train here instead of where ``cfg.device`` says (an ensemble's member on its
            GPU of a round robin); not under torchrun, where each rank has its own GPU.

    Returns:
        The run's best checkpoint and metric history.
    """
    if not cfg.data.train:
        raise ConfigError("data.train names no scenario shard set")
    rank, world = _dist_info()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cfg.device.startswith("cuda") else "gloo")
    if world > 1 and overwrite:
        raise ConfigError("--overwrite is not supported under torchrun; clear the run first")
    if device is not None and world > 1:
        raise ConfigError("a device per run is not supported under torchrun; each rank "
                          "trains on its LOCAL_RANK GPU")
    where = torch.device(device) if device is not None else train_device(cfg, rank)
    check_amp(where, cfg.amp)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    torch.use_deterministic_algorithms(where.type == "cpu", warn_only=True)
    make_output_dir(run_dir)
    if rank == 0:
        check_run_dir(run_dir, cfg, resume, overwrite)
        record_run(run_dir, cfg)

    train_store = attach_targets(load_store(cfg.data.train, cfg, cfg.data.max_train_scenarios),
                                 cfg)
    val_store = load_store(cfg.data.val, cfg, cfg.data.max_val_scenarios) if cfg.data.val \
        else None
    if len(train_store) == 0:
        raise ConfigError(f"{cfg.data.train}: no training scenarios")

    model = init_model(cfg, where)
    objective: nn.Module = MISCObjective(model, cfg.loss, cfg.features.shift_steps, amp=cfg.amp)
    if world > 1:
        objective = nn.parallel.DistributedDataParallel(objective, find_unused_parameters=True)
    optimizer = new_optimizer(model, cfg)
    steps_per_epoch = max(1, (len(train_store) // world) // cfg.optim.batch_size)

    history: list[dict[str, Any]] = []
    start_epoch = 0
    best = math.inf
    if resume:
        finished = epoch_checkpoints(run_dir)
        if finished:
            state = load_checkpoint(finished[-1][1])
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            history = list(state["history"])
            start_epoch = int(state["epoch"]) + 1
            best = float(state["best"])
    scalars = EpochScalars(run_dir) if cfg.log_tensorboard and rank == 0 and \
        start_epoch < cfg.optim.epochs else None

    for epoch in range(start_epoch, cfg.optim.epochs):
        torch.manual_seed(cfg.seed * 100_003 + epoch)
        gen = epoch_generator(cfg, epoch, rank)
        order = epoch_order(cfg, epoch, len(train_store), rank, world)
        objective.train()
        sums: dict[str, float] = {}
        started = time.perf_counter()
        steps = range(steps_per_epoch)
        for step in track(steps, f"epoch {epoch + 1}/{cfg.optim.epochs}") if rank == 0 \
                else steps:
            for group in optimizer.param_groups:
                group["lr"] = cfg.optim.lr * lr_factor(epoch + step / steps_per_epoch, cfg)
            idx = order[step * cfg.optim.batch_size:(step + 1) * cfg.optim.batch_size]
            batch = collate_indices(train_store, idx)
            if cfg.augment.enabled:
                batch = augment_batch(batch, gen, cfg.augment.flip_prob,
                                      (cfg.augment.scale_min, cfg.augment.scale_max))
            batch = {k: v.to(where) for k, v in batch.items()}
            losses = objective(batch, generator=gen)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            if cfg.optim.grad_clip_norm > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip_norm)
            optimizer.step()
            for key, value in losses.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach())
        elapsed = time.perf_counter() - started
        # Timings go to timing.csv, not the history, so checkpoints and metrics.csv are
        # bit-identical across runs of the same seed.
        timing = {"epoch": epoch, "epoch_s": elapsed,
                  "train_samples_per_s": steps_per_epoch * cfg.optim.batch_size * world
                  / max(elapsed, 1e-9)}
        row: dict[str, Any] = {"epoch": epoch, "lr": optimizer.param_groups[0]["lr"]}
        row.update({f"train_{k}": v / steps_per_epoch for k, v in sums.items()})
        if world > 1:
            dist.barrier()
        if rank == 0:
            best = record_epoch(run_dir, cfg, epoch, model, optimizer, history, best, row,
                                timing, val_store, where, scalars, elapsed)
        if world > 1:
            dist.barrier()
            # Keep every rank's history in step so a resume on any rank sees the same.
            history = list(load_checkpoint(run_dir / "checkpoints" /
                                           f"epoch-{epoch:03d}.pt")["history"])
    if scalars is not None:
        scalars.close()
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    best_path = run_dir / "best.pt"
    if not best_path.exists():
        finished = epoch_checkpoints(run_dir)
        if not finished:
            raise CheckpointError(f"{run_dir}: training finished without a checkpoint")
        best_path = finished[-1][1]
    return TrainResult(run_dir, best_path, history)
