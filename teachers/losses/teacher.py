"""Teacher-Target Constraints: WTA regression and classification against ``J + 1`` targets.

The targets are the ground truth (target 0, confidence ``c_0 = 1``) followed by ``J`` teacher
trajectories from the self-ensemble, each with its confidence ``c_j``. For every target the
usual WTA losses of :mod:`teachers.losses.wta` are computed (winner ``k*`` = the mode nearest
to that target) and multiplied by the target's confidence; the paper then sums over targets:
``L_reg = sum_j L_reg^j``, ``L_cls = sum_j L_cls^j``.

Normalisation: per item, the confidence-weighted losses are **summed over the targets** (no
renormalisation of the confidences, so the ground truth keeps weight 1 next to the teachers'
``sum_j c_j``); the batch reduction divides by the number of items that have at least one
target (a valid ground-truth step, or a present teacher with confidence > 0). With ``J = 0``
the result equals :func:`~teachers.losses.wta.wta_regression_loss` and
:func:`~teachers.losses.wta.softmin_classification_loss` on the ground truth.

Which mode a teacher pulls (``assignment``): ``"wta"`` (the paper) lets every target pick its
nearest mode, so several teachers can pull one mode and leave others without a target, as
nearest-neighbour matching does in the temporal consistency; ``"hungarian"`` assigns the
teachers of an item one-to-one to the modes with the least total displacement
(:func:`assign_teachers`), while the ground truth keeps its WTA winner.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from teachers.errors import LossInputError
from teachers.losses.wta import (
    ClsForm,
    Similarity,
    check_shape,
    displacement,
    goal_loss,
    probability_loss,
    softmin_classification_loss,
    wta_regression_loss,
)

__all__ = ["TeacherAssignment", "assign_teachers", "teacher_target_loss"]

#: How teachers pick the mode they pull, see the module docstring.
TeacherAssignment = Literal["wta", "hungarian"]


def assign_teachers(
    pred_xy: Tensor, teacher_xy_m: Tensor, present: Tensor, by: Similarity = "fde"
) -> Tensor:
    """One-to-one assignment of each item's present teachers to modes (no gradient).

    Per item, the present teachers and the ``K`` modes are matched by
    ``scipy.optimize.linear_sum_assignment`` on the displacement of every mode from every
    teacher (``by``: FDE or ADE, metres), i.e. the matching of least total displacement;
    with more present teachers than modes the ``K`` of least total cost get one.

    Args:
        pred_xy: ``[B, K, T, 2]`` predicted trajectories, metres.
        teacher_xy_m: ``[B, J, T, 2]`` teacher trajectories, same frame, metres; every step of
            a present teacher is valid.
        present: ``[B, J]`` bool, teachers that take part.
        by: ``"fde"`` or ``"ade"``.

    Returns:
        ``[B, J]`` long, the mode of each teacher; ``-1`` for an absent teacher and for one
        left without a mode.

    Raises:
        LossInputError: On a non-finite displacement of a present teacher.
    """
    check_shape("pred_xy [B, K, T, 2]", pred_xy, (None, None, None, 2))
    batch_size, _, num_steps, _ = pred_xy.shape
    check_shape("teacher_xy_m [B, J, T, 2]", teacher_xy_m, (batch_size, None, num_steps, 2))
    num_teachers = teacher_xy_m.shape[1]
    check_shape("present [B, J]", present, (batch_size, num_teachers))
    out = np.full((batch_size, num_teachers), -1, dtype=np.int64)
    if num_teachers == 0:
        return torch.as_tensor(out, device=pred_xy.device)
    with torch.no_grad():
        valid = torch.ones(batch_size, num_steps, dtype=torch.bool, device=pred_xy.device)
        cost = torch.stack([displacement(pred_xy.detach(), teacher_xy_m[:, j].detach(), valid, by)
                            for j in range(num_teachers)], dim=1)  # [B, J, K]
    cost_np = cost.double().cpu().numpy()
    present_np = present.bool().cpu().numpy()
    for item in range(batch_size):
        rows = np.flatnonzero(present_np[item])
        if rows.size == 0:
            continue
        item_cost = cost_np[item, rows]
        if not np.isfinite(item_cost).all():
            raise LossInputError("assign_teachers: non-finite teacher displacement (NaN/inf) "
                                 f"in batch item {item}")
        picked, modes = linear_sum_assignment(item_cost)
        out[item, rows[picked]] = modes
    return torch.as_tensor(out, device=pred_xy.device)


def teacher_target_loss(
    pred_xy: Tensor,
    scores: Tensor,
    gt_xy: Tensor,
    gt_valid: Tensor,
    teacher_xy_m: Tensor,
    teacher_conf: Tensor,
    teacher_mask: Tensor,
    *,
    goals_xy: Tensor | None = None,
    by: Similarity = "fde",
    temperature_m: float = 1.0,
    beta: float = 1.0,
    cls_form: ClsForm = "huber",
    teacher_cls: bool = True,
    assignment: TeacherAssignment = "wta",
    conf_scores: bool = False,
    check_values: bool = True,
) -> dict[str, Tensor]:
    """Confidence-weighted WTA losses summed over the ground truth and the teacher targets.

    Call it once per stage (trajectory completion and refinement) to get the paper's
    ``L_reg^j`` and ``L_Delta reg^j`` terms; the classification term belongs to the stage
    that predicts ``scores``.

    Args:
        pred_xy: ``[B, K, T, 2]`` predicted trajectories, agent frame, metres.
        scores: ``[B, K]`` raw mode scores (logits), see
            :func:`~teachers.losses.wta.softmin_classification_loss`.
        gt_xy: ``[B, T, 2]`` ground-truth future, same frame, metres.
        gt_valid: ``[B, T]`` bool, valid ground-truth steps.
        teacher_xy_m: ``[B, J, T, 2]`` teacher trajectories, same frame, metres (``J >= 0``);
            every step of a present teacher is valid.
        teacher_conf: ``[B, J]`` teacher confidences ``c_j >= 0`` (e.g. cluster weights).
        teacher_mask: ``[B, J]`` bool, teachers that exist for the item.
        goals_xy: ``[B, K, 2]`` predicted goals, metres; if given, a ``"goal"`` entry is added
            (WTA on each target's final position, valid where the target's last step is),
            with the same denominator as ``"reg"`` (items with any target).
        by: Winner and soft-target criterion, ``"fde"`` or ``"ade"``.
        temperature_m: Softmin temperature of the soft classification target, metres.
        beta: Huber transition point, metres.
        cls_form: Form of the classification term, see
            :func:`~teachers.losses.wta.softmin_classification_loss`.
        teacher_cls: Classification against every target (the paper's loop over ``J + 1``);
            False scores against the ground truth only, the teachers acting on the
            trajectories (regression, goals) alone.
        assignment: ``"wta"`` (each teacher regresses its nearest mode and goal) or
            ``"hungarian"`` (the teachers regress the modes and goals that
            :func:`assign_teachers` gives them on ``pred_xy``); the ground truth is WTA
            either way, and the classification term is the same (a teacher left without a
            mode, where ``J > K``, drops out of every term).
        conf_scores: With ``"hungarian"`` only: one more classification term, the scores
            against the teachers' own confidences on the modes they were assigned
            (``q_k = c_j / sum_j c_j`` for the teacher ``j`` of mode ``k``, 0 for a mode
            without one), weighted by ``sum_j c_j``: the ensemble's probabilities distilled
            into the scores. Same ``cls_form``.
        check_values: Refuse negative or non-finite confidences (a check on the values,
            which :func:`torch.func.vmap` cannot run: batched members pass False, their
            targets checked when they were read, see
            :func:`~teachers.data.formats.targets_arrow.load_targets`).

    Returns:
        ``{"reg": scalar, "cls": scalar}`` (plus ``"goal"`` with ``goals_xy``).

    Raises:
        LossInputError: On mismatched shapes or (with ``check_values``) negative / non-finite
            confidences.
    """
    check_shape("pred_xy [B, K, T, 2]", pred_xy, (None, None, None, 2))
    batch_size, num_modes, num_steps, _ = pred_xy.shape
    check_shape("scores [B, K]", scores, (batch_size, num_modes))
    check_shape("gt_xy [B, T, 2]", gt_xy, (batch_size, num_steps, 2))
    check_shape("gt_valid [B, T]", gt_valid, (batch_size, num_steps))
    check_shape("teacher_xy_m [B, J, T, 2]", teacher_xy_m, (batch_size, None, num_steps, 2))
    num_teachers = teacher_xy_m.shape[1]
    check_shape("teacher_conf [B, J]", teacher_conf, (batch_size, num_teachers))
    check_shape("teacher_mask [B, J]", teacher_mask, (batch_size, num_teachers))
    if goals_xy is not None:
        check_shape("goals_xy [B, K, 2]", goals_xy, (batch_size, num_modes, 2))
    if check_values and (not bool(torch.isfinite(teacher_conf).all())
                         or bool((teacher_conf < 0).any())):
        raise LossInputError(
            f"teacher_conf [B, J]: expected finite values >= 0, got min "
            f"{teacher_conf.min().item() if teacher_conf.numel() else 'n/a'}"
        )

    if assignment not in ("wta", "hungarian"):
        raise LossInputError(f"assignment: expected 'wta' or 'hungarian', got {assignment!r}")
    if conf_scores and assignment != "hungarian":
        raise LossInputError("conf_scores needs assignment='hungarian' (a mode per teacher)")

    present_all = teacher_mask.bool() & (teacher_conf > 0)  # [B, J]
    assigned = (assign_teachers(pred_xy, teacher_xy_m, present_all, by)
                if assignment == "hungarian" and num_teachers else None)
    gt_weight = torch.ones(batch_size, dtype=pred_xy.dtype, device=pred_xy.device)
    targets: list[tuple[Tensor, Tensor, Tensor, Tensor | None]] = [
        (gt_xy, gt_valid.bool(), gt_weight, None)]
    for j in range(num_teachers):
        present = present_all[:, j]
        mode = None
        if assigned is not None:
            present = present & (assigned[:, j] >= 0)
            mode = assigned[:, j].clamp(min=0)
        valid = present[:, None].expand(batch_size, num_steps)
        weight = teacher_conf[:, j].to(pred_xy.dtype) * present.to(pred_xy.dtype)
        targets.append((teacher_xy_m[:, j], valid, weight, mode))

    reg = pred_xy.new_zeros(batch_size)
    cls = pred_xy.new_zeros(batch_size)
    goal = pred_xy.new_zeros(batch_size)
    has_target = torch.zeros(batch_size, dtype=torch.bool, device=pred_xy.device)
    for index, (target_xy, valid, weight, mode) in enumerate(targets):
        has_target = has_target | valid.any(dim=-1)  # not |=: vmap (batched members)
        reg = reg + wta_regression_loss(
            pred_xy, target_xy, valid, weight, by=by, beta=beta, reduction="none", winner=mode
        )
        if teacher_cls or index == 0:
            cls = cls + softmin_classification_loss(
                scores, pred_xy, target_xy, valid, temperature_m, weight,
                by=by, beta=beta, reduction="none", form=cls_form,
            )
        if goals_xy is not None:
            # the goal is the final position: unknown when the final step is invalid
            goal = goal + goal_loss(
                goals_xy, target_xy[:, -1], valid[:, -1], weight, beta=beta, reduction="none",
                winner=mode,
            )

    if conf_scores and assigned is not None:
        taken = present_all & (assigned >= 0)  # [B, J]
        conf = teacher_conf.to(pred_xy.dtype) * taken.to(pred_xy.dtype)
        mode_conf = pred_xy.new_zeros(batch_size, num_modes).scatter_add(
            1, assigned.clamp(min=0), conf)  # [B, K]
        total = mode_conf.sum(-1)
        target_prob = mode_conf / total.clamp(min=1e-12)[:, None]
        cls = cls + total * probability_loss(scores, target_prob, form=cls_form, beta=beta)
    count = has_target.sum().clamp(min=1).to(pred_xy.dtype)
    out = {"reg": reg.sum() / count, "cls": cls.sum() / count}
    if goals_xy is not None:
        out["goal"] = goal.sum() / count
    return out
