"""Batched members: ensemble members of one architecture trained in one process as one model.

Members that differ only in what :data:`PER_MEMBER_KEYS` names (seed, learning rate and its
schedule, weight decay, clipping, augmentation) train together: their parameters are stacked
into ``[N, ...]`` tensors (:func:`torch.func.stack_module_state`) and one
:func:`torch.func.vmap` of :func:`torch.func.functional_call` over the unchanged
:class:`~teachers.train.objective.MISCObjective` computes every member's losses in one
forward; the sum of the members' (independent) losses gives each member its own gradient in
one backward. One feature store (built once) feeds them all.

What each member keeps, read from :mod:`teachers.train` rather than copied:

* initialisation from its seed (:func:`~teachers.train.loop.init_model`), its own batch order
  and augmentation / perturbation generator per epoch (:func:`~teachers.train.loop.epoch_order`,
  :func:`~teachers.train.loop.epoch_generator`), drawn in the order a separate run draws them;
* its learning rate and schedule at every step (:func:`~teachers.train.engine.lr_factor`), its
  weight decay and gradient clipping: AdamW over the stacked tensors (:class:`StackedMembers`)
  is the arithmetic of ``torch.optim.AdamW`` (single-tensor, the CPU default) per member, to
  the bit for equal gradients;
* its run directory exactly as ``teachers train`` writes it: the same epoch loop
  (:func:`~teachers.train.engine.run_epochs`, driven here by :class:`StackedStepper`) writes
  config, per-epoch checkpoints with the member's own ``torch.optim.AdamW`` state (a member
  resumes or loads alone), ``best.pt``, ``metrics.csv``, ``timing.csv``, ``train.log``.

Numerics: a batched member sees its batches padded to the feature store's full agent and lane
counts (a separate run trims each batch to the agents and lanes it uses; masked everywhere, so
the same function) and vmapped kernels sum in another order, so its weights are not bit-equal
to a separately trained member's. Batched training is deterministic on the CPU (same bytes
twice) and a member's bytes do not depend on which members share its batch (tested for
batches of 2 and more); a batch of one computes otherwise, so a member left alone (the others
of its batch finished before a kill) trains beside a ghost copy of itself whose results are
dropped. Checkpoints carry ``"batched": True``; a killed batched run resumes from the last
epoch every member of the group finished, in a batch again.

Hungarian temporal matching runs batched by scoring every permutation of the modes
(:func:`~teachers.losses.assignment.assignment_by_enumeration`; SciPy's solver does not vmap):
the same pairs wherever the optimum is unique.

Not batched (trained as separate jobs, see :func:`unbatchable_reason`): ``model.dropout > 0``
(dropout masks would come from one global generator, not the member's),
``loss.matching=hungarian`` with more than
:data:`~teachers.losses.assignment.MAX_ENUMERATED_MODES` modes and
``loss.temporal_ramp_epochs > 0`` (the stacked step keeps the full temporal weight) and
``loss.teacher_assignment=hungarian`` (SciPy's assignment of the teachers). Members with
teacher targets (``loss.teacher``, each teacher pulling its nearest mode) share the store's
targets, checked once when read.
"""

from __future__ import annotations

import copy
import logging
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor
from torch.func import functional_call, vmap
from torch.nn.attention import SDPBackend, sdpa_kernel

from teachers.data.formats.shards import config_hash, make_output_dir
from teachers.data.view.dataset import XY_KEYS, FeatureStore, augment_batch
from teachers.errors import CheckpointError, ConfigError, TeachersError
from teachers.losses.assignment import MAX_ENUMERATED_MODES
from teachers.models.misc import MISCModel
from teachers.train.checkpoint import load_checkpoint
from teachers.train.config import Matching, TeacherAssignment, TrainConfig
from teachers.train.engine import MemberRun, run_epochs
from teachers.train.loop import (
    epoch_generator,
    epoch_order,
    load_stores,
    member_run,
    run_device,
    validation,
)
from teachers.train.objective import MISCObjective, draw_spatial
from teachers.train.run_dir import (
    LOG_NAME,
    best_checkpoint,
    epoch_checkpoints,
    open_run,
    resume_point,
    run_logs,
)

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
    if (cfg.loss.temporal and cfg.loss.matching is Matching.HUNGARIAN
            and cfg.model.num_modes > MAX_ENUMERATED_MODES):
        return (f"loss.matching=hungarian with model.num_modes={cfg.model.num_modes}: batched "
                f"members solve it by enumerating permutations, up to "
                f"{MAX_ENUMERATED_MODES} modes")
    if cfg.loss.teacher and cfg.loss.teacher_assignment is not TeacherAssignment.WTA:
        return (f"loss.teacher_assignment={cfg.loss.teacher_assignment.value}: SciPy's "
                "assignment of the teachers to the modes does not vmap")
    if cfg.loss.temporal and cfg.loss.temporal_ramp_epochs > 0:
        return "loss.temporal_ramp_epochs: the batched step does not ramp the temporal weight"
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


def resumes_batched(run_dir: Path) -> bool:
    """Whether ``run_dir``'s last finished epoch was trained batched (so it goes on batched)."""
    finished = epoch_checkpoints(run_dir)
    return bool(finished) and bool(load_checkpoint(finished[-1][1]).get("batched"))


def train_batched(member_ids: Sequence[str], configs: Sequence[TrainConfig], ens_dir: Path,
                  threads: int = 1, device: str | None = None,
                  overwrite: bool = False) -> list[tuple[str, float]]:
    """Train (or resume) members of one architecture together; write one run dir each.

    Args:
        member_ids: The members' ids (their run directories under ``ens_dir``).
        configs: Their configs; all share what :func:`shared_config_key` hashes.
        ens_dir: The ensemble directory.
        threads: torch threads of this process while it trains.
        device: Where the group trains, e.g. its GPU of
            :func:`~teachers.models.devices.member_devices` (one batched group per device);
            None: the configs' ``device`` (:func:`~teachers.train.loop.train_device`).
        overwrite: Clear a run directory that holds another config (or the same config on
            inputs remade since) so that it trains anew, as ``teachers train --overwrite``;
            False refuses it.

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
        with run_logs({mid: d / LOG_NAME for mid, d in zip(member_ids, run_dirs,
                                                            strict=True)}):
            statuses = _train_group(member_ids, configs, run_dirs, device, overwrite)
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


class StackedStepper:
    """The :class:`~teachers.train.engine.Stepper` of members stacked into one model.

    Every step trains each member on its own batch (its own order and generator) in one
    vmapped forward (:func:`batched_losses`) and one AdamW step of the stacked parameters
    (:class:`StackedMembers`); after an epoch the first ``recorded`` members' models and
    optimizers get their weights and AdamW state back (:meth:`StackedMembers.unstack_into`).

    Args:
        members: The members' runs, their models loaded (a ghost copy included, see the
            module docstring).
        recorded: How many of ``members`` are recorded (the ghost is not).
        store: The shared training store.
        device: Where the group trains.
    """

    def __init__(self, members: Sequence[MemberRun], recorded: int, store: FeatureStore,
                 device: torch.device) -> None:
        self.members, self.recorded, self.store, self.device = members, recorded, store, device
        self.configs: Sequence[TrainConfig] = [m.cfg for m in members]
        self.progress_label = f", {len(members)} members"
        self.checkpoint_extra: Mapping[str, Any] = {"batched": True}
        self.stacked = StackedMembers([m.model for m in members],
                                      [cast(torch.optim.AdamW, m.optimizer) for m in members])
        cfg0 = members[0].cfg
        self.objective = MISCObjective(copy.deepcopy(members[0].model), cfg0.loss,
                                       cfg0.features.shift_steps, amp=cfg0.amp, vmapped=True)
        self.objective.train()
        self.generators: list[torch.Generator] = []
        self.orders: list[np.ndarray] = []

    def begin_epoch(self, epoch: int) -> None:
        """Draw every member's generator and batch order of ``epoch``."""
        self.generators = [epoch_generator(cfg, epoch) for cfg in self.configs]
        self.orders = [epoch_order(cfg, epoch, len(self.store)) for cfg in self.configs]

    def step(self, step: int, lrs: Sequence[float]) -> list[dict[str, float]]:
        """One batched AdamW step of every member on its batch ``step`` at its ``lrs[n]``."""
        batch_size = self.configs[0].optim.batch_size
        idx = [order[step * batch_size:(step + 1) * batch_size] for order in self.orders]
        batch, draws = member_batches(self.store, self.configs, idx, self.generators)
        batch = {k: v.to(self.device) for k, v in batch.items()}
        draws = (draws[0].to(self.device), draws[1].to(self.device))
        losses = batched_losses(self.objective, self.stacked.params, batch, draws)
        self.stacked.zero_grad()
        losses["total"].sum().backward()
        self.stacked.clip_grad_norm([cfg.optim.grad_clip_norm for cfg in self.configs])
        self.stacked.adamw_step(lrs, [cfg.optim.weight_decay for cfg in self.configs])
        values = {key: value.detach().cpu().tolist() for key, value in losses.items()}
        return [{key: per_member[n] for key, per_member in values.items()}
                for n in range(len(self.configs))]

    def end_epoch(self, lrs: Sequence[float]) -> None:
        """Copy each recorded member's weights and AdamW state into its model and optimizer."""
        for n in range(self.recorded):
            member = self.members[n]
            self.stacked.unstack_into(n, member.model,
                                      cast(torch.optim.AdamW, member.optimizer), lrs[n])


def _train_group(member_ids: Sequence[str], configs: Sequence[TrainConfig],
                 run_dirs: Sequence[Path], device_name: str | None = None,
                 overwrite: bool = False) -> list[str]:
    """The body of :func:`train_batched`; returns each member's status."""
    real = len(configs)
    if real == 1:  # the ghost: the member again, trained and dropped
        logger.info("member %s: trains beside a ghost copy of itself (a batch of one "
                    "computes otherwise)", member_ids[0])
        configs, run_dirs = [configs[0], configs[0]], [run_dirs[0], run_dirs[0]]
    cfg0 = configs[0]
    device = run_device(cfg0, device_name)
    for run_dir, cfg in zip(run_dirs[:real], configs[:real], strict=True):
        make_output_dir(run_dir)
        open_run(run_dir, cfg, True, overwrite)
    start, resume_from = resume_point(run_dirs)
    for mid, cfg, path in zip(member_ids, configs[:real], resume_from[:real], strict=True):
        logger.info("member %s: %s in one batch of %d (from epoch %d of %d), config hash %s",
                    mid, "resuming" if path else "training", len(member_ids), start,
                    cfg.optim.epochs, config_hash(cfg.to_dict())[:12], extra={"member": mid})
    train_store, val_store = load_stores(cfg0)
    members = [member_run(run_dir, cfg, device, path, start, recorded=n < real)
               for n, (run_dir, cfg, path) in enumerate(zip(run_dirs, configs, resume_from,
                                                            strict=True))]
    run_epochs(StackedStepper(members, real, train_store, device), members[:real], start,
               len(train_store), validation(val_store, device))
    for run_dir in run_dirs[:real]:
        best_checkpoint(run_dir)  # raises where training left no checkpoint
    return ["resumed" if path else "trained" for path in resume_from[:real]]
