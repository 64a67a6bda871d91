"""Winner-takes-all (WTA) regression, goal and soft-assignment classification losses.

Shapes: ``B`` batch items, ``K`` predicted modes, ``T`` future steps, xy in metres in one frame
(the agent frame in training). ``valid [B, T]`` marks the target's valid future steps.

Conventions shared by every loss in :mod:`teachers.losses`:

* Huber is ``smooth_l1`` with ``beta`` (1 m unless a parameter says otherwise), **summed over
  the x and y components** of a waypoint (the LaneGCN/TPCN convention), then averaged over the
  valid steps (the paper's ``1/T sum_t``).
* ``reduction="mean"`` divides the (weighted) sum of per-item losses by the number of items
  that have at least one valid step, **not** by the sum of the weights: a weight multiplies an
  item's loss, so weight 0 contributes nothing and all-ones weights give the plain mean.
  ``"sum"`` returns the weighted sum, ``"none"`` the weighted per-item losses ``[B]``.
* Winner selection never carries gradient: it runs under :func:`torch.no_grad`.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from teachers.errors import LossInputError

Similarity = Literal["fde", "ade"]
Reduction = Literal["mean", "sum", "none"]
ClsForm = Literal["huber", "cross_entropy"]

__all__ = [
    "ClsForm",
    "Reduction",
    "Similarity",
    "average_displacement",
    "check_shape",
    "displacement",
    "final_displacement",
    "goal_loss",
    "huber_xy",
    "last_valid_index",
    "probability_loss",
    "reduce_items",
    "select_winner",
    "softmin_classification_loss",
    "softmin_targets",
    "wta_regression_loss",
]


def check_shape(name: str, tensor: Tensor, expected: tuple[int | None, ...]) -> None:
    """Raise :class:`LossInputError` unless ``tensor`` has ``expected`` shape (None = any).

    Args:
        name: Argument name and its documented shape, used in the message.
        tensor: The tensor to check.
        expected: Expected sizes per dimension; ``None`` accepts any size.

    Raises:
        LossInputError: If the rank or a fixed size differs.
    """
    shape = tuple(tensor.shape)
    ok = len(shape) == len(expected) and all(
        e is None or e == s for e, s in zip(expected, shape, strict=True)
    )
    if not ok:
        want = tuple("*" if e is None else e for e in expected)
        raise LossInputError(f"{name}: expected shape {want}, got {shape}")


def huber_xy(pred_xy: Tensor, target_xy: Tensor, beta: float = 1.0) -> Tensor:
    """Smooth-L1 (Huber) distance between waypoints, summed over x and y.

    Args:
        pred_xy: ``[..., 2]`` waypoints in metres.
        target_xy: ``[..., 2]`` waypoints in metres, broadcastable to ``pred_xy``.
        beta: Transition point between the quadratic and the linear part, metres.

    Returns:
        ``[...]`` Huber distance per waypoint.
    """
    pred_b, target_b = torch.broadcast_tensors(pred_xy, target_xy)
    return F.smooth_l1_loss(pred_b, target_b, reduction="none", beta=beta).sum(dim=-1)


def last_valid_index(valid: Tensor) -> tuple[Tensor, Tensor]:
    """Index of the last valid step of every item.

    Args:
        valid: ``[B, T]`` bool.

    Returns:
        ``(index [B] long, any_valid [B] bool)``; ``index`` is 0 where no step is valid.
    """
    num_steps = valid.shape[-1]
    steps = torch.arange(num_steps, device=valid.device).expand_as(valid)
    index = torch.where(valid, steps, torch.full_like(steps, -1)).amax(dim=-1)
    any_valid = index >= 0
    return index.clamp(min=0), any_valid


def final_displacement(pred_xy: Tensor, target_xy: Tensor, valid: Tensor) -> Tensor:
    """L2 distance at the target's last valid step (FDE), per mode.

    Args:
        pred_xy: ``[B, K, T, 2]`` metres.
        target_xy: ``[B, T, 2]`` metres.
        valid: ``[B, T]`` bool.

    Returns:
        ``[B, K]`` metres; 0 for items without any valid step.
    """
    index, any_valid = last_valid_index(valid)
    batch = torch.arange(pred_xy.shape[0], device=pred_xy.device)
    pred_last = pred_xy[batch, :, index]  # [B, K, 2]
    target_last = target_xy[batch, index]  # [B, 2]
    dist = torch.linalg.vector_norm(pred_last - target_last[:, None], dim=-1)
    return dist * any_valid[:, None]


def average_displacement(pred_xy: Tensor, target_xy: Tensor, valid: Tensor) -> Tensor:
    """Mean L2 distance over the valid steps (ADE), per mode.

    Args:
        pred_xy: ``[B, K, T, 2]`` metres.
        target_xy: ``[B, T, 2]`` metres.
        valid: ``[B, T]`` bool.

    Returns:
        ``[B, K]`` metres; 0 for items without any valid step.
    """
    dist = torch.linalg.vector_norm(pred_xy - target_xy[:, None], dim=-1)  # [B, K, T]
    weight = valid[:, None].to(dist.dtype)
    return (dist * weight).sum(-1) / weight.sum(-1).clamp(min=1.0)


def displacement(pred_xy: Tensor, target_xy: Tensor, valid: Tensor, by: Similarity) -> Tensor:
    """FDE or ADE per mode, see :func:`final_displacement` and :func:`average_displacement`.

    Args:
        pred_xy: ``[B, K, T, 2]`` metres.
        target_xy: ``[B, T, 2]`` metres.
        valid: ``[B, T]`` bool.
        by: ``"fde"`` or ``"ade"``.

    Returns:
        ``[B, K]`` metres.

    Raises:
        LossInputError: If ``by`` is neither ``"fde"`` nor ``"ade"``.
    """
    if by == "fde":
        return final_displacement(pred_xy, target_xy, valid)
    if by == "ade":
        return average_displacement(pred_xy, target_xy, valid)
    raise LossInputError(f"by: expected 'fde' or 'ade', got {by!r}")


def _check_pred_target(pred_xy: Tensor, target_xy: Tensor, valid: Tensor) -> None:
    check_shape("pred_xy [B, K, T, 2]", pred_xy, (None, None, None, 2))
    batch, _, steps, _ = pred_xy.shape
    check_shape("target_xy [B, T, 2]", target_xy, (batch, steps, 2))
    check_shape("valid [B, T]", valid, (batch, steps))
    if valid.dtype != torch.bool:
        raise LossInputError(f"valid [B, T]: expected dtype torch.bool, got {valid.dtype}")


def select_winner(
    pred_xy: Tensor, target_xy: Tensor, valid: Tensor, by: Similarity = "fde"
) -> Tensor:
    """Index of the mode closest to the target (the WTA winner ``k*``), without gradient.

    Ties go to the lowest mode index (``torch.argmin`` returns the first minimum).

    Args:
        pred_xy: ``[B, K, T, 2]`` predicted trajectories, metres.
        target_xy: ``[B, T, 2]`` target trajectory, metres.
        valid: ``[B, T]`` bool, valid target steps.
        by: ``"fde"`` (distance at the last valid step) or ``"ade"`` (mean over valid steps).

    Returns:
        ``[B]`` long, winner index in ``0..K-1`` (0 for items without any valid step).
    """
    _check_pred_target(pred_xy, target_xy, valid)
    with torch.no_grad():
        return displacement(pred_xy.detach(), target_xy.detach(), valid, by).argmin(dim=-1)


def reduce_items(
    item_loss: Tensor, has_target: Tensor, weight: Tensor | None, reduction: Reduction
) -> Tensor:
    """Weight per-item losses and reduce them (see the module docstring).

    Args:
        item_loss: ``[B]`` unweighted loss per item, 0 where ``has_target`` is False.
        has_target: ``[B]`` bool, items that have at least one valid target step.
        weight: ``[B]`` non-negative weights or None (all ones).
        reduction: ``"mean"`` (divide by the number of items with a target), ``"sum"`` or
            ``"none"``.

    Returns:
        Scalar, or ``[B]`` for ``"none"``.

    Raises:
        LossInputError: On a bad weight shape or an unknown reduction.
    """
    mask = has_target.to(item_loss.dtype)
    if weight is not None:
        check_shape("weight [B]", weight, (item_loss.shape[0],))
        mask = mask * weight.to(item_loss.dtype)
    weighted = item_loss * mask
    if reduction == "none":
        return weighted
    if reduction == "sum":
        return weighted.sum()
    if reduction == "mean":
        return weighted.sum() / has_target.sum().clamp(min=1).to(item_loss.dtype)
    raise LossInputError(f"reduction: expected 'mean', 'sum' or 'none', got {reduction!r}")


def wta_regression_loss(
    pred_xy: Tensor,
    target_xy: Tensor,
    valid: Tensor,
    weight: Tensor | None = None,
    *,
    by: Similarity = "fde",
    beta: float = 1.0,
    reduction: Reduction = "mean",
    winner: Tensor | None = None,
) -> Tensor:
    """Huber loss on the winner's waypoints (the paper's ``L_reg^j``).

    Per item: ``1/|valid| sum_{t valid} Huber(pred[k*, t], target[t])`` with ``k*`` from
    :func:`select_winner` (or the given ``winner``); only the winner receives gradient.

    Args:
        pred_xy: ``[B, K, T, 2]`` predicted trajectories, metres.
        target_xy: ``[B, T, 2]`` target trajectory, metres.
        valid: ``[B, T]`` bool, valid target steps.
        weight: ``[B]`` per-item weight (e.g. a teacher's confidence), or None.
        by: Winner criterion, ``"fde"`` or ``"ade"``.
        beta: Huber transition point, metres.
        reduction: See the module docstring.
        winner: ``[B]`` long, the mode each item's target regresses (e.g. a one-to-one
            assignment of several targets to the modes); None: the nearest by ``by``.

    Returns:
        Scalar loss (``[B]`` for ``reduction="none"``).
    """
    if winner is None:
        winner = select_winner(pred_xy, target_xy, valid, by)
    else:
        _check_pred_target(pred_xy, target_xy, valid)
        check_shape("winner [B]", winner, (pred_xy.shape[0],))
    batch = torch.arange(pred_xy.shape[0], device=pred_xy.device)
    per_step = huber_xy(pred_xy[batch, winner], target_xy, beta)  # [B, T]
    step_weight = valid.to(per_step.dtype)
    count = step_weight.sum(-1)
    item_loss = (per_step * step_weight).sum(-1) / count.clamp(min=1.0)
    return reduce_items(item_loss, count > 0, weight, reduction)


def goal_loss(
    goals_xy: Tensor,
    target_goal_xy: Tensor,
    goal_valid: Tensor,
    weight: Tensor | None = None,
    *,
    beta: float = 1.0,
    reduction: Reduction = "mean",
    winner: Tensor | None = None,
) -> Tensor:
    """WTA Huber loss on predicted goals: only the goal nearest (L2) to the target learns.

    Args:
        goals_xy: ``[B, K, 2]`` predicted goal positions, metres.
        target_goal_xy: ``[B, 2]`` target goal (the target's final position), metres.
        goal_valid: ``[B]`` bool, items whose target goal is known.
        weight: ``[B]`` per-item weight, or None.
        beta: Huber transition point, metres.
        reduction: See the module docstring.
        winner: ``[B]`` long, the goal each item's target regresses; None: the nearest.

    Returns:
        Scalar loss (``[B]`` for ``reduction="none"``).
    """
    check_shape("goals_xy [B, K, 2]", goals_xy, (None, None, 2))
    batch_size = goals_xy.shape[0]
    check_shape("target_goal_xy [B, 2]", target_goal_xy, (batch_size, 2))
    check_shape("goal_valid [B]", goal_valid, (batch_size,))
    if winner is None:
        with torch.no_grad():
            dist = torch.linalg.vector_norm(goals_xy.detach() - target_goal_xy[:, None], dim=-1)
            winner = dist.argmin(dim=-1)
    else:
        check_shape("winner [B]", winner, (batch_size,))
    batch = torch.arange(batch_size, device=goals_xy.device)
    item_loss = huber_xy(goals_xy[batch, winner], target_goal_xy, beta)  # [B]
    return reduce_items(item_loss, goal_valid.bool(), weight, reduction)


def softmin_targets(
    pred_xy: Tensor,
    target_xy: Tensor,
    valid: Tensor,
    temperature_m: float = 1.0,
    by: Similarity = "fde",
) -> Tensor:
    """Soft assignment of the modes to a target: ``softmin(displacement / temperature)``.

    Args:
        pred_xy: ``[B, K, T, 2]`` metres.
        target_xy: ``[B, T, 2]`` metres.
        valid: ``[B, T]`` bool.
        temperature_m: Softmin temperature, metres (smaller = closer to a one-hot winner).
        by: Displacement used, ``"fde"`` (TPCN) or ``"ade"``.

    Returns:
        ``[B, K]`` distribution over modes (rows sum to 1), without gradient.

    Raises:
        LossInputError: If ``temperature_m`` is not positive.
    """
    if not temperature_m > 0:
        raise LossInputError(f"temperature_m: expected > 0, got {temperature_m}")
    _check_pred_target(pred_xy, target_xy, valid)
    with torch.no_grad():
        dist = displacement(pred_xy.detach(), target_xy.detach(), valid, by)
        return torch.softmax(-dist / temperature_m, dim=-1)


def softmin_classification_loss(
    scores: Tensor,
    pred_xy: Tensor,
    target_xy: Tensor,
    valid: Tensor,
    temperature_m: float = 1.0,
    weight: Tensor | None = None,
    *,
    by: Similarity = "fde",
    beta: float = 1.0,
    reduction: Reduction = "mean",
    form: ClsForm = "huber",
) -> Tensor:
    """TPCN-style soft-assignment classification loss (the paper's ``L_cls^j``).

    Reading of ``L_cls^j = 1/K sum_k c^j Huber(c^k, c^{k*})``: ``c^k`` is the predicted
    probability of mode ``k`` and ``c^{k*}`` its target probability, obtained (as the paper
    says, "displacement ... converted into probability with the standard softmin") by
    :func:`softmin_targets` of each mode's displacement to the target ``j``; ``c^j`` is the
    target's confidence, passed as ``weight``. The loss therefore is, per item,
    ``1/K sum_k Huber(softmax(scores)_k, softmin(d / temperature)_k)``.

    Classification acts on **probabilities**: ``scores`` are raw logits and are turned into
    probabilities with a softmax over modes before the Huber, so that prediction and target
    live on the same [0, 1] scale. (With ``beta=1`` and differences below 1 the Huber is
    ``0.5 * diff**2``.) The target distribution carries no gradient.

    ``form="cross_entropy"`` replaces the Huber on probabilities by the cross-entropy
    ``-sum_k q_k log softmax(scores)_k`` to the same soft target ``q`` (its gradient on the
    logits is ``p - q``, not ``(p - q) p (1 - p) / K``-like, so the scores learn at the pace
    of the regression; the paper's form is kept as the default).

    Args:
        scores: ``[B, K]`` raw mode scores (logits).
        pred_xy: ``[B, K, T, 2]`` predicted trajectories, metres (only for the target).
        target_xy: ``[B, T, 2]`` target trajectory, metres.
        valid: ``[B, T]`` bool, valid target steps.
        temperature_m: Softmin temperature, metres.
        weight: ``[B]`` per-item weight (a teacher's confidence), or None.
        by: Displacement used for the soft target, ``"fde"`` or ``"ade"``.
        beta: Huber transition point (in probability units).
        reduction: See the module docstring.
        form: ``"huber"`` (the paper's) or ``"cross_entropy"`` (see above).

    Returns:
        Scalar loss (``[B]`` for ``reduction="none"``).

    Raises:
        LossInputError: On mismatched shapes or an unknown ``form``.
    """
    check_shape("scores [B, K]", scores, tuple(pred_xy.shape[:2]))
    target_prob = softmin_targets(pred_xy, target_xy, valid, temperature_m, by)
    item_loss = probability_loss(scores, target_prob, form=form, beta=beta)
    return reduce_items(item_loss, valid.any(dim=-1), weight, reduction)


def probability_loss(scores: Tensor, target_prob: Tensor, *, form: ClsForm = "huber",
                     beta: float = 1.0) -> Tensor:
    """Per-item loss of the mode scores against a target distribution over the modes.

    Args:
        scores: ``[B, K]`` raw mode scores (logits).
        target_prob: ``[B, K]`` target probabilities (rows summing to 1, or all 0 for an
            item without a target), no gradient.
        form: ``"huber"`` (``1/K sum_k Huber(softmax(scores)_k, q_k)``) or
            ``"cross_entropy"`` (``-sum_k q_k log softmax(scores)_k``), see
            :func:`softmin_classification_loss`.
        beta: Huber transition point (in probability units).

    Returns:
        ``[B]`` unweighted loss per item.

    Raises:
        LossInputError: On mismatched shapes or an unknown ``form``.
    """
    check_shape("target_prob [B, K]", target_prob, tuple(scores.shape))
    if form == "huber":
        prob = torch.softmax(scores, dim=-1)
        return F.smooth_l1_loss(prob, target_prob, reduction="none", beta=beta).mean(-1)
    if form == "cross_entropy":
        return -(target_prob * torch.log_softmax(scores, dim=-1)).sum(-1)
    raise LossInputError(f"form: expected 'huber' or 'cross_entropy', got {form!r}")
