"""The MISC training objective: the paper's total loss as one module over a batch.

``L = L_reg + L_cls + L_cons`` (section Learning), with

* ``L_reg``: confidence-weighted WTA Huber against the ground truth and the ``J`` teacher
  targets, for the trajectory-completion output and the refined output (and the goals);
* ``L_cls``: the softmin soft-assignment classification of the refined scores;
* ``L_cons = L_temp + L_spa``: temporal consistency between the reference window and the window
  shifted by ``s`` (same network, the map encoded once for both), and spatial consistency of
  the refinement head under a flip + noise perturbation ``Z``.

Wrapping the whole objective in one module lets :class:`DistributedDataParallel` see a single
forward per step although the model runs on two windows and the refinement head twice.
"""

from __future__ import annotations

import functools
from typing import cast

import torch
from torch import Tensor, nn

from teachers.losses.consistency import (
    SpatialPerturbation,
    spatial_consistency_loss,
    temporal_consistency_loss,
)
from teachers.losses.teacher import teacher_target_loss
from teachers.losses.wta import Similarity, select_winner
from teachers.models.devices import autocast
from teachers.models.layers import MapCache
from teachers.models.misc import MISCModel, MISCOutput
from teachers.train.config import LossConfig, Matching

#: The WTA regression's winner criterion (:func:`teacher_target_loss`'s ``by``); the ``winner``
#: matching of the temporal consistency picks its mode by the same.
WTA_BY: Similarity = "fde"


class MISCObjective(nn.Module):
    """Computes every enabled loss term for a batch.

    Args:
        model: The forecaster.
        loss: Switches and weights.
        shift_steps: ``s`` of the temporal consistency (the batch's shifted window).
        share_map: Encode the map once for both windows (False re-encodes it, for benchmarks).
        amp: Run the model's forward passes under bfloat16 autocast
            (:func:`~teachers.models.devices.autocast`, CUDA or CPU), the losses in float32 on
            its outputs.
        vmapped: The forward runs under :func:`torch.func.vmap` (batched members): Hungarian
            temporal matching by enumerating permutations instead of SciPy
            (:func:`~teachers.losses.consistency.match_trajectories`), and no check on the
            teacher confidences' values (:func:`teacher_target_loss`; the store's targets
            were checked when read).
    """

    def __init__(self, model: MISCModel, loss: LossConfig, shift_steps: int,
                 share_map: bool = True, amp: bool = False, vmapped: bool = False) -> None:
        super().__init__()
        self.vmapped = vmapped
        self.model = model
        self.loss = loss
        self.shift_steps = shift_steps
        self.share_map = share_map
        self.amp = amp

    def _forward(self, batch: dict[str, Tensor], window: str,
                 map_cache: MapCache | None = None) -> MISCOutput:
        """``self.model(batch, window, map_cache)``, under autocast when ``amp``."""
        if not self.amp:
            return self.model(batch, window=window, map_cache=map_cache)
        with autocast(batch["agent_xy_m"].device, True):
            out = self.model(batch, window=window, map_cache=map_cache)
        return cast(MISCOutput, {k: v.float() if isinstance(v, Tensor) else v
                                 for k, v in out.items()})

    def _refine(self, phi: Tensor, traj_xy: Tensor, hist_xy: Tensor) -> Tensor:
        """The refinement offsets of ``self.model.refine``, under autocast when ``amp``."""
        with autocast(phi.device, self.amp):
            delta, _ = self.model.refine(phi, traj_xy, hist_xy)
        return delta.float() if self.amp else delta

    def _teachers(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        gt = batch["future_xy_m"]
        if self.loss.teacher and "teacher_xy_m" in batch:
            conf = batch["teacher_conf"] * self.loss.teacher_weight
            return batch["teacher_xy_m"], conf, batch["teacher_mask"]
        size, steps = gt.shape[0], gt.shape[1]
        # torch.zeros, not gt.new_zeros: under torch.func.vmap (batched members) new_zeros of a
        # batched tensor is batched, and the loss's validity check of these would not vmap.
        return (torch.zeros(size, 0, steps, 2, dtype=gt.dtype, device=gt.device),
                torch.zeros(size, 0, dtype=gt.dtype, device=gt.device),
                torch.zeros(size, 0, dtype=torch.bool, device=gt.device))

    def forward(self, batch: dict[str, Tensor], generator: torch.Generator | None = None,
                spatial_draws: tuple[Tensor, Tensor] | None = None,
                temporal_scale: float = 1.0) -> dict[str, Tensor]:
        """Loss terms of one batch.

        Args:
            batch: A collated (and augmented) batch, see :mod:`teachers.data.view.features`.
            generator: CPU generator of the spatial perturbation.
            spatial_draws: The perturbation's random draws made beforehand, ``(flip [B] bool,
                noise [B, K, T, 2])`` as :func:`draw_spatial` makes them from ``generator``
                (same values, same order), instead of drawing here: random ops do not run
                under :func:`torch.func.vmap`, which trains batched members.
            temporal_scale: Multiplier of ``loss.temporal_weight`` in ``total`` (the ramp of
                :func:`~teachers.train.config.consistency_ramp`; 1: the full weight).

        Returns:
            ``total`` plus each enabled term (``reg``, ``goal``, ``cls``, ``temporal``,
            ``spatial``), all scalars; ``total`` is their weighted sum.
        """
        cfg, model_cfg = self.loss, self.model.config
        out = self._forward(batch, "ref")
        gt, valid = batch["future_xy_m"], batch["future_valid"]
        teacher_xy_m, teacher_conf, teacher_mask = self._teachers(batch)
        # both stages: the same targets and settings
        stage_loss = functools.partial(
            teacher_target_loss, gt_xy=gt, gt_valid=valid, teacher_xy_m=teacher_xy_m,
            teacher_conf=teacher_conf, teacher_mask=teacher_mask, by=WTA_BY,
            temperature_m=cfg.cls_temperature_m, cls_form=cfg.cls_loss.value,
            teacher_cls=cfg.teacher_cls, assignment=cfg.teacher_assignment.value,
            conf_scores=cfg.teacher_conf_scores, check_values=not self.vmapped)
        stage1 = stage_loss(out["traj_stage1_xy"], out["scores"],
                            goals_xy=out["goals_xy"] if model_cfg.use_goal else None)
        terms: dict[str, Tensor] = {"reg": stage1["reg"], "cls": stage1["cls"]}
        if model_cfg.use_refinement:
            final = stage_loss(out["traj_xy"], out["scores"])
            terms["reg"] = terms["reg"] + final["reg"]
            terms["cls"] = final["cls"]
        if model_cfg.use_goal:
            terms["goal"] = stage1["goal"]
        if cfg.temporal:
            cache = out["map_cache"] if self.share_map else None
            # stop-grad: the shifted window's forward records no graph (and its output is
            # detached in the loss, for a model that returns a leaf as it is)
            with torch.set_grad_enabled(not cfg.temporal_stop_grad and torch.is_grad_enabled()):
                shifted = self._forward(batch, "shift", cache)
            has_window = batch["shift_agent_valid"][:, 0, -1]
            winner = None
            if cfg.matching is Matching.WINNER:
                # the mode the regression of out["traj_xy"] trains on the ground truth
                winner = select_winner(out["traj_xy"], gt, valid, WTA_BY)
                has_window = has_window & valid.any(dim=-1)
            terms["temporal"] = temporal_consistency_loss(
                out["traj_xy"], shifted["traj_xy"], self.shift_steps, cfg.matching.value,
                cfg.similarity.value, has_window, winner=winner,
                stop_grad_shifted=cfg.temporal_stop_grad, beta=cfg.temporal_beta_m,
                solver="enumerate" if self.vmapped else "scipy")
        if cfg.spatial and model_cfg.use_refinement:
            size = gt.shape[0]
            if spatial_draws is None:
                perturbation = SpatialPerturbation.random(
                    size, 0.5 if cfg.spatial_flip else 0.0, cfg.spatial_noise_sigma_m,
                    generator)
                noise_gen = generator if gt.device.type == "cpu" else None
                traj_z, hist_z = perturbation.apply(out["traj_stage1_xy"].detach(),
                                                    out["hist_xy"], noise_gen)
            else:
                # perturb_inputs' arithmetic with its noise given: flip, then add sigma * noise.
                flip, noise = spatial_draws
                perturbation = SpatialPerturbation(flip=flip)
                traj_z, hist_z = perturbation.apply(out["traj_stage1_xy"].detach(),
                                                    out["hist_xy"])
                if cfg.spatial_noise_sigma_m > 0:
                    traj_z = traj_z + cfg.spatial_noise_sigma_m * noise
            delta_z = self._refine(out["phi"], traj_z, hist_z)
            terms["spatial"] = spatial_consistency_loss(out["delta_xy"],
                                                        perturbation.inverse_offsets(delta_z))
        weights = {"reg": cfg.reg_weight, "cls": cfg.cls_weight, "goal": cfg.goal_weight,
                   "temporal": cfg.temporal_weight * temporal_scale,
                   "spatial": cfg.spatial_weight}
        total = sum((weights[k] * v for k, v in terms.items()), gt.new_zeros(()))
        return {"total": total, **terms}


def draw_spatial(loss: LossConfig, batch_size: int, num_modes: int, future_steps: int,
                 generator: torch.Generator | None) -> tuple[Tensor, Tensor]:
    """The spatial perturbation's random draws of one batch, as :class:`MISCObjective` makes them.

    Draws from ``generator`` exactly what the objective's forward draws on the CPU, in the same
    order (the flip per item, then the anchor noise), so a forward given these draws computes
    the same losses as one given the generator.

    Args:
        loss: The loss config (``spatial_flip``, ``spatial_noise_sigma_m``).
        batch_size: B.
        num_modes: K.
        future_steps: T.
        generator: The step's CPU generator (after the batch's augmentation drew from it).

    Returns:
        ``(flip [B] bool, noise [B, K, T, 2] float32)``; the noise is zeros (and nothing is
        drawn for it) when ``spatial_noise_sigma_m`` is 0.
    """
    flip = torch.rand(batch_size, generator=generator) < (0.5 if loss.spatial_flip else 0.0)
    shape = (batch_size, num_modes, future_steps, 2)
    noise = torch.randn(shape, generator=generator) if loss.spatial_noise_sigma_m > 0 else \
        torch.zeros(shape)
    return flip, noise
