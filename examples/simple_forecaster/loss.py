"""The example's own loss: winner-takes-all Huber regression plus a soft score target.

Written out here (not imported from ``teachers.losses``) so the example stands for any model
with its own loss. It uses the conventions of ``teachers.losses.wta``, so that the ground truth
and the teacher terms of :func:`teachers.losses.teacher.teacher_target_loss` share one scale
(the paper's ``c_0 = 1`` next to the teachers' ``c_j``):

* winner ``k*``: the mode with the smallest displacement at the last valid step (FDE), no
  gradient;
* regression: smooth-L1 (beta 1 m) of the winner, summed over x and y, averaged over the valid
  steps, then over the items that have a valid step;
* scores: cross-entropy of ``softmax(scores)`` to ``softmin(FDE / temperature_m)``.

With these choices it equals ``teacher_target_loss`` with ``J = 0`` and
``cls_form="cross_entropy"`` (``tests/test_examples.py`` checks this).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def final_displacement_m(pred_xy: Tensor, gt_xy: Tensor, gt_valid: Tensor) -> Tensor:
    """``[B, K]`` distance of every mode to the ground truth at its last valid step (0: none).

    Args:
        pred_xy: ``[B, K, T, 2]`` metres.
        gt_xy: ``[B, T, 2]`` metres.
        gt_valid: ``[B, T]`` bool.
    """
    steps = torch.arange(gt_valid.shape[1], device=gt_valid.device)
    last = torch.where(gt_valid, steps, -1).amax(dim=1)
    rows = torch.arange(pred_xy.shape[0], device=pred_xy.device)
    index = last.clamp(min=0)
    dist = torch.linalg.vector_norm(pred_xy[rows, :, index] - gt_xy[rows, index][:, None], dim=-1)
    return dist * (last >= 0)[:, None]


def wta_loss(pred_xy: Tensor, scores: Tensor, gt_xy: Tensor, gt_valid: Tensor,
             temperature_m: float = 1.0) -> dict[str, Tensor]:
    """Winner-takes-all regression and score loss against the ground truth.

    Args:
        pred_xy: ``[B, K, T, 2]`` predicted trajectories, metres.
        scores: ``[B, K]`` mode logits.
        gt_xy: ``[B, T, 2]`` ground truth, metres, same frame.
        gt_valid: ``[B, T]`` bool.
        temperature_m: Softmin temperature of the score target, metres.

    Returns:
        ``{"reg": scalar, "cls": scalar}``.
    """
    with torch.no_grad():
        fde_m = final_displacement_m(pred_xy.detach(), gt_xy, gt_valid)
        winner = fde_m.argmin(dim=1)
        soft_target = torch.softmax(-fde_m / temperature_m, dim=1)
    rows = torch.arange(pred_xy.shape[0], device=pred_xy.device)
    huber = F.smooth_l1_loss(pred_xy[rows, winner], gt_xy, reduction="none", beta=1.0).sum(-1)
    step_weight = gt_valid.to(huber.dtype)
    count = step_weight.sum(dim=1)
    has_gt = count > 0
    reg = (huber * step_weight).sum(dim=1) / count.clamp(min=1.0)
    cls = -(soft_target * torch.log_softmax(scores, dim=1)).sum(dim=1)
    items = has_gt.sum().clamp(min=1).to(huber.dtype)
    return {"reg": (reg * has_gt).sum() / items, "cls": (cls * has_gt).sum() / items}
