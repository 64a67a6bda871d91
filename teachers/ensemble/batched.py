"""Batched members: ensemble members of one architecture trained in one process as one model.

Members that differ only in what :data:`PER_MEMBER_KEYS` names (seed, learning rate and its
schedule, weight decay, clipping, augmentation) train together: their parameters are stacked
into ``[N, ...]`` tensors (:func:`torch.func.stack_module_state`) and one
:func:`torch.func.vmap` of :func:`torch.func.functional_call` over the unchanged
:class:`~teachers.train.objective.MISCObjective` computes every member's losses in one
forward; the sum of the members' (independent) losses gives each member its own gradient in
one backward. One feature store (built once) feeds them all.

What each member keeps, read from :mod:`teachers.train.loop` rather than copied:

* initialisation from its seed (:func:`~teachers.train.loop.init_model`), its own batch order
  and augmentation / perturbation generator per epoch (:func:`~teachers.train.loop.epoch_order`,
  :func:`~teachers.train.loop.epoch_generator`), drawn in the order a separate run draws them;
* its learning rate and schedule at every step (:func:`~teachers.train.loop.lr_factor`), its
  weight decay and gradient clipping: AdamW over the stacked tensors (:class:`StackedMembers`)
  is the arithmetic of ``torch.optim.AdamW`` (single-tensor, the CPU default) per member, to
  the bit for equal gradients;
* its run directory exactly as ``teachers train`` writes it
  (:func:`~teachers.train.loop.record_epoch`): config, per-epoch checkpoints with the
  member's own ``torch.optim.AdamW`` state (a member resumes or loads alone), ``best.pt``,
  ``metrics.csv``, ``timing.csv``, ``train.log``.

Numerics: a batched member sees its batches padded to the feature store's full agent and lane
counts (a separate run trims each batch to the agents and lanes it uses; masked everywhere, so
the same function) and vmapped kernels sum in another order, so its weights are not bit-equal
to a separately trained member's. Batched training is deterministic on the CPU (same bytes
twice) and a member's bytes do not depend on which members share its batch (tested for
batches of 2 and more); a batch of one computes otherwise, so a member left alone (the others
of its batch finished before a kill) trains beside a ghost copy of itself whose results are
dropped. Checkpoints carry ``"batched": True``; a killed batched run resumes from the last
epoch every member of the group finished, in a batch again.

Not batched (trained as separate jobs, see :func:`unbatchable_reason`): ``model.dropout > 0``
(dropout masks would come from one global generator, not the member's) and
``loss.matching=hungarian`` (scipy's assignment per item does not vmap).
"""

from __future__ import annotations

import contextlib
import copy
import logging
import math
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.func import functional_call, vmap
from torch.nn.attention import SDPBackend, sdpa_kernel

from teachers.data.formats.shards import config_hash, make_output_dir
from teachers.data.view.dataset import XY_KEYS, FeatureStore, augment_batch
from teachers.errors import CheckpointError, ConfigError, TeachersError
from teachers.models.devices import check_amp
from teachers.models.misc import MISCModel
from teachers.progress import package_log_handlers, track
from teachers.train.checkpoint import epoch_checkpoints, load_checkpoint
from teachers.train.config import Matching, TrainConfig
from teachers.train.loop import (
    check_run_dir,
    epoch_generator,
    epoch_order,
    init_model,
    load_store,
    lr_factor,
    new_optimizer,
    record_epoch,
    record_run,
    train_device,
)
from teachers.train.objective import MISCObjective, draw_spatial
from teachers.train.tensorboard import EpochScalars

logger = logging.getLogger(__name__)

#: Config keys (dotted) in which members of one batch may differ. Everything else (data,
#: features, model, loss, epochs, batch size, device) is shared.
PER_MEMBER_KEYS = ("seed", "num_threads", "log_tensorboard", "optim.lr", "optim.weight_decay",
                   "optim.schedule", "optim.warmup_epochs", "optim.step_epochs",
                   "optim.step_gamma", "optim.grad_clip_norm", "augment.enabled",
                   "augment.flip_prob", "augment.scale_min", "augment.scale_max")


def unbatchable_reason(cfg: TrainConfig) -> str | None:
    """Why a member with this config trains as a separate job, or None if it can be batched."""
    if cfg.model.dropout > 0:
        return (f"model.dropout={cfg.model.dropout}: dropout masks under vmap would not come "
                "from the member's own generator")
    if cfg.loss.temporal and cfg.loss.matching is Matching.HUNGARIAN:
        return "loss.matching=hungarian: scipy's assignment per item does not vmap"
    if cfg.loss.teacher:
        return "loss.teacher: members train without teacher targets"
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return "torchrun: one member per process group"
    return None


def shared_config_key(cfg: TrainConfig) -> str:
    """Hash of everything members of one batch must share (the config minus per-member keys)."""
    values = cfg.to_dict()
    for key in PER_MEMBER_KEYS:
        node = values
        *parents, leaf = key.split(".")
        for part in parents:
            node = node[part]
        node.pop(leaf)
    return config_hash(values)


def batch_groups(configs: Sequence[TrainConfig]) -> list[list[int]]:
    """Indices of the configs that train together, in first-seen order.

    Configs that share everything but :data:`PER_MEMBER_KEYS` form one group; an unbatchable
    config (:func:`unbatchable_reason`) is a group of its own.
    """
    groups: dict[str, list[int]] = {}
    for index, cfg in enumerate(configs):
        key = f"alone-{index}" if unbatchable_reason(cfg) else shared_config_key(cfg)
        groups.setdefault(key, []).append(index)
    return list(groups.values())


class StackedMembers:
    """N members' parameters stacked ``[N, ...]`` with their AdamW state, updated at once.

    The update is ``torch.optim.AdamW``'s single-tensor arithmetic (what it runs on the CPU),
    operation for operation, with a learning rate and weight decay per member; gradient
    clipping is ``clip_grad_norm_`` per member.

    Args:
        models: The members' models (same architecture).
        optimizers: Their ``torch.optim.AdamW`` (fresh, or loaded from a checkpoint).
    """

    def __init__(self, models: Sequence[MISCModel], optimizers: Sequence[torch.optim.AdamW]
                 ) -> None:
        self.size = len(models)
        defaults = optimizers[0].defaults
        self.beta1, self.beta2 = (float(b) for b in defaults["betas"])
        self.eps = float(defaults["eps"])
        self.names = [name for name, _ in models[0].named_parameters()]
        members = [dict(m.named_parameters()) for m in models]
        self.params = {name: torch.stack([p[name].detach() for p in members]).requires_grad_()
                       for name in self.names}
        self.exp_avg: dict[str, Tensor] = {}
        self.exp_avg_sq: dict[str, Tensor] = {}
        steps: set[int] = set()
        for name in self.names:
            states = [opt.state.get(p[name], {}) for opt, p in zip(optimizers, members,
                                                                  strict=True)]
            if all(states):
                self.exp_avg[name] = torch.stack([s["exp_avg"] for s in states])
                self.exp_avg_sq[name] = torch.stack([s["exp_avg_sq"] for s in states])
                steps.update(int(s["step"]) for s in states)
            elif any(states):
                raise CheckpointError(f"parameter {name}: some members hold optimizer state "
                                      "for it and others not")
        if len(steps) > 1:
            raise CheckpointError(f"members are at different optimizer steps {sorted(steps)}")
        self.step_count = steps.pop() if steps else 0

    def _member_view(self, values: Sequence[float], like: Tensor) -> Tensor:
        """``[N, 1, ...]`` float tensor of per-member scalars, broadcastable to ``like``."""
        return torch.tensor(values, dtype=like.dtype, device=like.device).view(
            self.size, *([1] * (like.dim() - 1)))

    def zero_grad(self) -> None:
        """Drop the gradients (``set_to_none``)."""
        for param in self.params.values():
            param.grad = None

    @torch.no_grad()
    def clip_grad_norm(self, max_norms: Sequence[float]) -> None:
        """Scale each member's gradients to total L2 norm ``<= max_norm`` (0: no clipping)."""
        grads = [p.grad for p in self.params.values() if p.grad is not None]
        if not grads or not any(n > 0 for n in max_norms):
            return
        norms = torch.stack([torch.linalg.vector_norm(g.reshape(self.size, -1), 2, dim=1)
                             for g in grads], dim=1)
        total = torch.linalg.vector_norm(norms, 2, dim=1)  # [N]
        limit = torch.tensor(max_norms, dtype=total.dtype, device=total.device)
        coef = torch.where(limit > 0, (limit / (total + 1e-6)).clamp(max=1.0),
                           torch.ones_like(total))
        for grad in grads:
            grad.mul_(coef.view(self.size, *([1] * (grad.dim() - 1))))

    @torch.no_grad()
    def adamw_step(self, lrs: Sequence[float], weight_decays: Sequence[float]) -> None:
        """One AdamW step of every member with its own learning rate and weight decay."""
        self.step_count += 1
        step = self.step_count
        bias_correction1 = 1 - self.beta1 ** step
        bias_correction2_sqrt = (1 - self.beta2 ** step) ** 0.5
        # Per-member scalars computed in Python floats and rounded once, as AdamW's are.
        decay = [1 - lr * wd for lr, wd in zip(lrs, weight_decays, strict=True)]
        neg_step_size = [-(lr / bias_correction1) for lr in lrs]
        for name, param in self.params.items():
            grad = param.grad
            if grad is None:
                continue
            if name not in self.exp_avg:
                self.exp_avg[name] = torch.zeros_like(param)
                self.exp_avg_sq[name] = torch.zeros_like(param)
            exp_avg, exp_avg_sq = self.exp_avg[name], self.exp_avg_sq[name]
            param.mul_(self._member_view(decay, param))
            exp_avg.lerp_(grad, 1 - self.beta1)
            exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
            denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
            # addcdiv_(exp_avg, denom, value=-step_size) computes (value * exp_avg) / denom.
            param.add_((exp_avg * self._member_view(neg_step_size, param)) / denom)

    @torch.no_grad()
    def unstack_into(self, index: int, model: MISCModel, optimizer: torch.optim.AdamW,
                     lr: float) -> None:
        """Copy member ``index``'s weights and AdamW state into its own model and optimizer."""
        for name, param in model.named_parameters():
            param.copy_(self.params[name][index])
            if name in self.exp_avg:
                optimizer.state[param] = {
                    "step": torch.tensor(float(self.step_count)),
                    "exp_avg": self.exp_avg[name][index].clone(),
                    "exp_avg_sq": self.exp_avg_sq[name][index].clone()}
        for group in optimizer.param_groups:
            group["lr"] = lr


def member_batches(store: FeatureStore, configs: Sequence[TrainConfig],
                   indices: Sequence[np.ndarray], generators: Sequence[torch.Generator],
                   ) -> tuple[dict[str, Tensor], tuple[Tensor, Tensor]]:
    """Every member's batch, augmented and with its spatial draws, stacked ``[N, B, ...]``.

    Each member draws from its own generator in the order a separate run does: the batch's
    augmentation, then the spatial perturbation. Batches keep the store's full agent and lane
    counts, so that they stack.

    Args:
        store: The shared feature store.
        configs: The members' configs (augmentation and loss settings).
        indices: Per member, its ``[B]`` scenario indices of this step.
        generators: Per member, its generator of this epoch.

    Returns:
        The stacked batch and ``(flip [N, B] bool, noise [N, B, K, T, 2])`` (zeros where the
        spatial consistency is off).
    """
    stacked = {key: torch.from_numpy(arr[np.stack(indices)]) for key, arr in store.arrays.items()
               if key not in ("origin_xy_m", "rotation_rad")}
    members = []
    for n, cfg in enumerate(configs):
        batch = {key: value[n] for key, value in stacked.items()}
        if cfg.augment.enabled:
            batch = augment_batch(batch, generators[n], cfg.augment.flip_prob,
                                  (cfg.augment.scale_min, cfg.augment.scale_max))
        members.append(batch)
    # Augmentation scales the xy keys only; the rest stay as gathered.
    out = {key: torch.stack([m[key] for m in members]) if key in XY_KEYS else value
           for key, value in stacked.items()}
    cfg0 = configs[0]
    size, modes, steps = len(indices[0]), cfg0.model.num_modes, cfg0.model.future_steps
    if cfg0.loss.spatial and cfg0.model.use_refinement:
        draws = [draw_spatial(cfg.loss, size, modes, steps, gen)
                 for cfg, gen in zip(configs, generators, strict=True)]
        return out, (torch.stack([d[0] for d in draws]), torch.stack([d[1] for d in draws]))
    return out, (torch.zeros(len(configs), size, dtype=torch.bool),
                 torch.zeros(len(configs), size, modes, steps, 2))


def batched_losses(objective: MISCObjective, params: Mapping[str, Tensor],
                   batch: Mapping[str, Tensor], draws: tuple[Tensor, Tensor],
                   ) -> dict[str, Tensor]:
    """Every member's loss terms in one vmapped forward: ``{term: [N]}``.

    Args:
        objective: The objective around a model of the members' architecture (its own
            parameters are not used).
        params: Stacked parameters ``{name: [N, ...]}`` (model parameter names).
        batch: Stacked batch ``{key: [N, B, ...]}``.
        draws: Stacked spatial draws, see :func:`member_batches`.
    """
    prefixed = {f"model.{name}": value for name, value in params.items()}

    def one(member_params: dict[str, Tensor], member_batch: dict[str, Tensor],
            member_draws: tuple[Tensor, Tensor]) -> dict[str, Tensor]:
        out: dict[str, Tensor] = functional_call(objective, member_params, (member_batch,),
                                                 {"spatial_draws": member_draws})
        return out

    # The fused CPU attention kernel has no batching rule (vmap would loop over members).
    with sdpa_kernel(SDPBackend.MATH):
        losses: dict[str, Tensor] = vmap(one)(prefixed, dict(batch), draws)
    return losses


@contextlib.contextmanager
def _members_log(logs: Mapping[str, Path]) -> Iterator[None]:
    """Send the package's log records about each member (or about all) into its log file."""
    ids = set(logs)
    handlers: list[logging.Handler] = []
    with contextlib.ExitStack() as stack:
        for member, path in logs.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            handler = logging.StreamHandler(stack.enter_context(path.open("a", buffering=1)))

            def keep(record: logging.LogRecord, member: str = member) -> bool:
                tagged = getattr(record, "member", None)
                if tagged is not None:
                    return bool(tagged == member)
                prefix = record.getMessage().split(":", 1)[0]
                return prefix == member or prefix not in ids

            handler.addFilter(keep)
            handlers.append(handler)
        with package_log_handlers(handlers):
            yield


def _resume_point(run_dirs: Sequence[Path]) -> tuple[int, list[Path | None]]:
    """First epoch to train (after the last one every member finished) and what to load."""
    finished = [dict(epoch_checkpoints(d)) for d in run_dirs]
    start = min((max(f) + 1 if f else 0) for f in finished)
    paths: list[Path | None] = []
    for run_dir, done in zip(run_dirs, finished, strict=True):
        if start and start - 1 not in done:
            raise CheckpointError(f"{run_dir}: no checkpoint of epoch {start - 1}, which the "
                                  "other members of its batch resume from")
        paths.append(done[start - 1] if start else None)
    return start, paths


def resumes_batched(run_dir: Path) -> bool:
    """Whether ``run_dir``'s last finished epoch was trained batched (so it goes on batched)."""
    finished = epoch_checkpoints(run_dir)
    return bool(finished) and bool(load_checkpoint(finished[-1][1]).get("batched"))


def train_batched(member_ids: Sequence[str], configs: Sequence[TrainConfig], ens_dir: Path,
                  threads: int = 1, device: str | None = None) -> list[tuple[str, float]]:
    """Train (or resume) members of one architecture together; write one run dir each.

    Args:
        member_ids: The members' ids (their run directories under ``ens_dir``).
        configs: Their configs; all share what :func:`shared_config_key` hashes.
        ens_dir: The ensemble directory.
        threads: torch threads of this process while it trains.
        device: Where the group trains, e.g. its GPU of
            :func:`~teachers.models.devices.member_devices` (one batched group per device);
            None: the configs' ``device`` (:func:`~teachers.train.loop.train_device`).

    Returns:
        Per member, ``(status, seconds)``: status ``trained`` or ``resumed``.

    Raises:
        ConfigError: Configs that do not share an architecture and data.
        TeachersError: The trainer's own errors (data, checkpoints), first member id in front.
    """
    keys = {shared_config_key(c) for c in configs}
    if len(keys) != 1:
        raise ConfigError(f"members {', '.join(member_ids)} differ in more than "
                          f"{', '.join(PER_MEMBER_KEYS)}; they cannot train as one batch")
    run_dirs = [ens_dir / mid for mid in member_ids]
    saved_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    started = time.perf_counter()
    try:
        with _members_log({mid: d / "train.log" for mid, d in zip(member_ids, run_dirs,
                                                                   strict=True)}):
            statuses = _train_group(member_ids, configs, run_dirs, device)
            logger.info("%s %s: finished in %.1f s (one batch)",
                        "member" if len(member_ids) == 1 else "members", ", ".join(member_ids),
                        time.perf_counter() - started)
    except TeachersError as err:
        others = ", ".join(member_ids[1:])
        raise type(err)(f"member {member_ids[0]}: {err} (trained in one batch with "
                        f"{others})") from err
    finally:
        torch.set_num_threads(saved_threads)
    seconds = time.perf_counter() - started
    return [(status, seconds) for status in statuses]


def _train_group(member_ids: Sequence[str], configs: Sequence[TrainConfig],
                 run_dirs: Sequence[Path], device_name: str | None = None) -> list[str]:
    """The body of :func:`train_batched`; returns each member's status."""
    real = len(configs)
    if real == 1:  # the ghost: the member again, trained and dropped
        logger.info("member %s: trains beside a ghost copy of itself (a batch of one "
                    "computes otherwise)", member_ids[0])
        configs, run_dirs = [configs[0], configs[0]], [run_dirs[0], run_dirs[0]]
    cfg0 = configs[0]
    device = torch.device(device_name) if device_name else train_device(cfg0)
    check_amp(device, cfg0.amp)
    torch.use_deterministic_algorithms(device.type == "cpu", warn_only=True)
    for run_dir, cfg in zip(run_dirs[:real], configs[:real], strict=True):
        make_output_dir(run_dir)
        check_run_dir(run_dir, cfg, True, False)
        record_run(run_dir, cfg)
    start, resume_from = _resume_point(run_dirs)
    for mid, cfg, path in zip(member_ids, configs[:real], resume_from[:real], strict=True):
        logger.info("member %s: %s in one batch of %d (from epoch %d of %d), config hash %s",
                    mid, "resuming" if path else "training", len(member_ids), start,
                    cfg.optim.epochs, config_hash(cfg.to_dict())[:12], extra={"member": mid})
    train_store = load_store(cfg0.data.train, cfg0, cfg0.data.max_train_scenarios)
    val_store = load_store(cfg0.data.val, cfg0, cfg0.data.max_val_scenarios) if cfg0.data.val \
        else None
    if len(train_store) == 0:
        raise ConfigError(f"{cfg0.data.train}: no training scenarios")

    models = [init_model(cfg, device) for cfg in configs]
    optimizers = [new_optimizer(model, cfg) for model, cfg in zip(models, configs, strict=True)]
    histories: list[list[dict[str, Any]]] = [[] for _ in configs]
    bests = [math.inf for _ in configs]
    for n, path in enumerate(resume_from):
        if path is not None:
            state = load_checkpoint(path)
            models[n].load_state_dict(state["model"])
            optimizers[n].load_state_dict(state["optimizer"])
            histories[n] = list(state["history"])
            bests[n] = float(state["best"])
    statuses = ["resumed" if path else "trained" for path in resume_from[:real]]
    stacked = StackedMembers(models, optimizers)
    objective = MISCObjective(copy.deepcopy(models[0]), cfg0.loss, cfg0.features.shift_steps,
                              amp=cfg0.amp)
    objective.train()
    scalars = [EpochScalars(d) if c.log_tensorboard and start < c.optim.epochs else None
               for d, c in zip(run_dirs[:real], configs[:real], strict=True)]
    batch_size = cfg0.optim.batch_size
    steps_per_epoch = max(1, len(train_store) // batch_size)
    for epoch in range(start, cfg0.optim.epochs):
        generators = [epoch_generator(cfg, epoch) for cfg in configs]
        orders = [epoch_order(cfg, epoch, len(train_store)) for cfg in configs]
        sums: list[dict[str, float]] = [{} for _ in configs]
        lrs = [cfg.optim.lr for cfg in configs]
        began = time.perf_counter()
        for step in track(range(steps_per_epoch), f"epoch {epoch + 1}/{cfg0.optim.epochs}, "
                          f"{len(configs)} members"):
            lrs = [cfg.optim.lr * lr_factor(epoch + step / steps_per_epoch, cfg)
                   for cfg in configs]
            idx = [order[step * batch_size:(step + 1) * batch_size] for order in orders]
            batch, draws = member_batches(train_store, configs, idx, generators)
            batch = {k: v.to(device) for k, v in batch.items()}
            draws = (draws[0].to(device), draws[1].to(device))
            losses = batched_losses(objective, stacked.params, batch, draws)
            stacked.zero_grad()
            losses["total"].sum().backward()
            stacked.clip_grad_norm([cfg.optim.grad_clip_norm for cfg in configs])
            stacked.adamw_step(lrs, [cfg.optim.weight_decay for cfg in configs])
            values = {key: value.detach().cpu().tolist() for key, value in losses.items()}
            for n, member_sums in enumerate(sums):
                for key, per_member in values.items():
                    member_sums[key] = member_sums.get(key, 0.0) + per_member[n]
        elapsed = time.perf_counter() - began
        timing = {"epoch": epoch, "epoch_s": elapsed,
                  "train_samples_per_s": steps_per_epoch * batch_size / max(elapsed, 1e-9)}
        for n, cfg in enumerate(configs[:real]):
            stacked.unstack_into(n, models[n], optimizers[n], lrs[n])
            row: dict[str, Any] = {"epoch": epoch, "lr": optimizers[n].param_groups[0]["lr"]}
            row.update({f"train_{k}": v / steps_per_epoch for k, v in sums[n].items()})
            bests[n] = record_epoch(run_dirs[n], cfg, epoch, models[n], optimizers[n],
                                    histories[n], bests[n], row, dict(timing), val_store,
                                    device, scalars[n], elapsed, {"batched": True})
    for writer in scalars:
        if writer is not None:
            writer.close()
    for run_dir in run_dirs[:real]:
        if not (run_dir / "best.pt").exists() and not epoch_checkpoints(run_dir):
            raise CheckpointError(f"{run_dir}: training finished without a checkpoint")
    return statuses
