"""Training one MISC model: data, model and optimiser, seeds, DDP, around the epoch loop.

:func:`train` opens the run directory (:mod:`teachers.train.run_dir`), builds the feature
stores, the model and its AdamW, and runs :func:`teachers.train.engine.run_epochs` with
:class:`OneModel`, the stepper of one model: the losses of
:class:`teachers.train.objective.MISCObjective` over a batch, one AdamW step. The pieces
here (stores, :func:`init_model`, :func:`epoch_order`, :func:`epoch_generator`) are also
those of the batched ensemble trainer. Determinism: parameters come from ``seed``; the batch
order, augmentation and perturbation noise of epoch ``e`` come from generators seeded with
``(seed, e, rank)``, so a resumed run continues exactly as an uninterrupted one and the same
seed on the CPU gives bit-identical checkpoints and metrics.

Multi-process training: launch with ``torchrun --nproc-per-node N -m teachers train ...``;
each process takes every N-th scenario of the epoch's permutation, gradients are averaged by
:class:`torch.nn.parallel.DistributedDataParallel` (gloo on the CPU, nccl on GPUs), and rank 0
validates and writes checkpoints.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from teachers.data.formats.shards import iter_scenarios, make_output_dir, read_manifest
from teachers.data.formats.targets_arrow import load_targets
from teachers.data.view import store_cache
from teachers.data.view.dataset import (
    FeatureStore,
    augment_batch,
    build_feature_store,
    collate_indices,
)
from teachers.errors import ConfigError
from teachers.models.devices import check_amp
from teachers.models.misc import MISCModel
from teachers.train.config import TrainConfig, consistency_ramp
from teachers.train.engine import MemberRun, Validation, resume_run, run_epochs
from teachers.train.objective import MISCObjective
from teachers.train.run_dir import best_checkpoint, open_run, resume_point
from teachers.train.tensorboard import EpochScalars
from teachers.train.val_metrics import metrics_of_model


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
    """Features of the first ``limit`` scenarios (all for 0) of a shard set.

    Kept for the next command of this process while :mod:`teachers.data.view.store_cache` is
    on (a study's worker).
    """
    return store_cache.cached(("store", *store_cache.set_key(path, limit, cfg.features)),
                              lambda: _build_store(path, cfg, limit))


def _build_store(path: str, cfg: TrainConfig, limit: int) -> FeatureStore:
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


def train_device(cfg: TrainConfig, rank: int = 0) -> torch.device:
    """The device a run (or rank) trains on, as ``cfg.device`` names it."""
    if cfg.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device {cfg.device!r} requested but CUDA is not available")
        if cfg.device == "cuda":
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)))
    return torch.device(cfg.device)


def init_model(cfg: TrainConfig, device: torch.device | str = "cpu") -> MISCModel:
    """A fresh model, its parameters drawn from ``cfg.seed`` (the global RNG is reseeded)."""
    torch.manual_seed(cfg.seed)
    return MISCModel(cfg.model).to(device)


def new_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """The run's AdamW over ``model``'s parameters at the peak learning rate.

    ``foreach=True``: on the CPU the multi-tensor path does the single-tensor path's arithmetic
    (the same weights, bit for bit: ``tests/train/test_loop.py``) in fewer Python calls: 1.05x
    the samples/s of the demo member's step against the single-tensor path in the same run
    (``bench/bench_step_profile.py``, which times both; README). A checkpoint written before
    keeps its own setting on resume (same numbers).
    """
    return torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr,
                             weight_decay=cfg.optim.weight_decay, foreach=True)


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



def run_device(cfg: TrainConfig, device: str | None = None, rank: int = 0) -> torch.device:
    """Where a run trains, checked for ``cfg.amp``; deterministic kernels on the CPU.

    Args:
        cfg: The run's config.
        device: Train here instead of where ``cfg.device`` says (None: :func:`train_device`).
        rank: This process's rank under torchrun.
    """
    where = torch.device(device) if device else train_device(cfg, rank)
    check_amp(where, cfg.amp)
    torch.use_deterministic_algorithms(where.type == "cpu", warn_only=True)
    return where


def load_stores(cfg: TrainConfig) -> tuple[FeatureStore, FeatureStore | None]:
    """The training store (with teacher targets if ``loss.teacher``) and the validation one.

    Raises:
        ConfigError: No training scenarios, or teacher targets that do not fit.
    """
    train_store = attach_targets(load_store(cfg.data.train, cfg, cfg.data.max_train_scenarios),
                                 cfg)
    val_store = load_store(cfg.data.val, cfg, cfg.data.max_val_scenarios) if cfg.data.val \
        else None
    if len(train_store) == 0:
        raise ConfigError(f"{cfg.data.train}: no training scenarios")
    return train_store, val_store


def validation(val_store: FeatureStore | None, device: torch.device) -> Validation | None:
    """Each epoch's validation: displacement metrics on ``val_store`` (None: no validation)."""
    if val_store is None or not len(val_store):
        return None
    return functools.partial(metrics_of_model, store=val_store, batch_size=64, device=device)


def member_run(run_dir: Path, cfg: TrainConfig, device: torch.device,
               resume_from: Path | None, start_epoch: int, recorded: bool = True) -> MemberRun:
    """A fresh model of ``cfg`` with its optimizer, loaded from ``resume_from`` if given.

    Args:
        run_dir: The run directory.
        cfg: The run's config (the model's parameters come from its seed).
        device: Where the model lives.
        resume_from: The epoch checkpoint to go on from (see
            :func:`~teachers.train.run_dir.resume_point`), or None.
        start_epoch: The first epoch to train.
        recorded: Whether this process writes the run (rank 0, not a batched ghost): only
            then does it get its TensorBoard writer.
    """
    model = init_model(cfg, device)
    run = MemberRun(run_dir, cfg, model, new_optimizer(model, cfg))
    if resume_from is not None:
        resume_run(run, resume_from)
    if recorded and cfg.log_tensorboard and start_epoch < cfg.optim.epochs:
        run.scalars = EpochScalars(run_dir)
    return run


class OneModel:
    """The :class:`~teachers.train.engine.Stepper` of one model (one torchrun rank of it).

    Args:
        run: The model's run.
        store: The training store.
        device: Where batches go.
        rank: This process's rank under torchrun (its share of every epoch's order).
        world: Processes under torchrun (gradients averaged by DDP).
    """

    def __init__(self, run: MemberRun, store: FeatureStore, device: torch.device,
                 rank: int = 0, world: int = 1) -> None:
        self.run, self.store, self.device, self.rank, self.world = run, store, device, rank, world
        self.configs: Sequence[TrainConfig] = (run.cfg,)
        self.progress_label = ""
        self.checkpoint_extra: Mapping[str, Any] = {}
        cfg = run.cfg
        self.objective: nn.Module = MISCObjective(run.model, cfg.loss, cfg.features.shift_steps,
                                                  amp=cfg.amp)
        if world > 1:
            self.objective = nn.parallel.DistributedDataParallel(self.objective,
                                                                 find_unused_parameters=True)
        self.generator = torch.Generator()
        self.order = np.zeros(0, dtype=np.int64)
        self.epoch = 0

    def begin_epoch(self, epoch: int) -> None:
        """Reseed the global RNG, draw the epoch's generator and order; training mode."""
        cfg = self.run.cfg
        torch.manual_seed(cfg.seed * 100_003 + epoch)
        self.generator = epoch_generator(cfg, epoch, self.rank)
        self.order = epoch_order(cfg, epoch, len(self.store), self.rank, self.world)
        self.epoch = epoch
        self.objective.train()

    def step(self, step: int, lrs: Sequence[float]) -> list[dict[str, float]]:
        """One AdamW step on this rank's batch ``step`` of the epoch at learning rate ``lrs[0]``."""
        cfg, optimizer = self.run.cfg, self.run.optimizer
        for group in optimizer.param_groups:
            group["lr"] = lrs[0]
        batch_size = cfg.optim.batch_size
        idx = self.order[step * batch_size:(step + 1) * batch_size]
        batch = collate_indices(self.store, idx)
        if cfg.augment.enabled:
            batch = augment_batch(batch, self.generator, cfg.augment.flip_prob,
                                  (cfg.augment.scale_min, cfg.augment.scale_max))
        batch = {k: v.to(self.device) for k, v in batch.items()}
        # the step's fractional epoch, as run_epochs computes it for the learning rate
        steps_per_epoch = max(1, len(self.order) // batch_size)
        scale = consistency_ramp(self.epoch + step / steps_per_epoch,
                                 cfg.loss.temporal_ramp_epochs)
        losses = self.objective(batch, generator=self.generator, temporal_scale=scale)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        if cfg.optim.grad_clip_norm > 0:
            nn.utils.clip_grad_norm_(self.run.model.parameters(), cfg.optim.grad_clip_norm)
        optimizer.step()
        return [{key: float(value.detach()) for key, value in losses.items()}]

    def end_epoch(self, lrs: Sequence[float]) -> None:
        """Nothing: the run's model and optimizer are the ones trained."""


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
    where = run_device(cfg, device, rank)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    make_output_dir(run_dir)
    if rank == 0:
        open_run(run_dir, cfg, resume, overwrite)
    train_store, val_store = load_stores(cfg)

    start_epoch, resume_from = resume_point([run_dir]) if resume else (0, [None])
    run = member_run(run_dir, cfg, where, resume_from[0], start_epoch, recorded=rank == 0)
    run_epochs(OneModel(run, train_store, where, rank, world), [run], start_epoch,
               len(train_store), validation(val_store, where), rank, world)
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return TrainResult(run_dir, best_checkpoint(run_dir), run.history)
