"""Dual consistency constraints: trajectory matching, temporal and spatial consistency losses.

Temporal: the original window predicts ``pred_xy [B, K, T, 2]`` for future steps ``1..T``; the
window shifted by ``s`` steps predicts ``shift_xy [B, K, T, 2]`` for steps ``1+s..T+s``, in the
**same frame** (the caller transforms it). Shifted step ``t`` is original step ``t + s``, so the
``T - s`` overlapping waypoints are ``pred_xy[:, :, s:]`` and ``shift_xy[:, :, :T - s]``.

Spatial: a perturbation ``Z`` (a flip of the y axis of the agent frame plus Gaussian noise) is
applied to the refinement head's inputs; the caller runs the head on ``Z(inputs)`` and maps
the predicted offsets back with ``Z^{-1}``; :func:`spatial_consistency_loss` compares them with
the offsets predicted for the clean inputs.

Matchings: ``forward``, ``backward`` and ``bidirectional`` pair by nearest neighbour (many-to-one:
several modes of one window may pull towards one mode of the other, and every mode is pulled,
which collapses the modes onto each other); ``hungarian`` is one-to-one (a permutation);
``winner`` pairs only the original window's WTA winner (the mode the regression trains on the
ground truth) with its nearest shifted mode, so the other modes get no consistency gradient.

Huber conventions and reductions are those of :mod:`teachers.losses.wta`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from teachers.errors import LossInputError
from teachers.losses.assignment import assignment_by_enumeration
from teachers.losses.wta import Reduction, Similarity, check_shape, huber_xy, reduce_items

#: Matchings that pair the two windows from their predictions alone (the loss and the metric).
MatchingStrategy = Literal["forward", "backward", "bidirectional", "hungarian"]
MATCHING_STRATEGIES: tuple[str, ...] = ("forward", "backward", "bidirectional", "hungarian")
#: The loss's matchings: those plus ``"winner"``, which also needs the original window's WTA
#: winner (from the ground truth, so the inconsistency metric, which has none, cannot use it).
LossMatching = Literal["forward", "backward", "bidirectional", "hungarian", "winner"]
LOSS_MATCHINGS: tuple[str, ...] = (*MATCHING_STRATEGIES, "winner")
#: How ``"hungarian"`` is solved: SciPy per item, or every permutation scored in tensor
#: operations (:func:`~teachers.losses.assignment.assignment_by_enumeration`, which runs under
#: :func:`torch.func.vmap`).
AssignmentSolver = Literal["scipy", "enumerate"]

__all__ = [
    "LOSS_MATCHINGS",
    "MATCHING_STRATEGIES",
    "AssignmentSolver",
    "LossMatching",
    "MatchingStrategy",
    "SpatialPerturbation",
    "TrajectoryPairs",
    "flip_y",
    "match_trajectories",
    "overlap",
    "overlap_cost",
    "perturb_inputs",
    "spatial_consistency_loss",
    "temporal_consistency_loss",
    "unperturb_offsets",
]


class TrajectoryPairs(NamedTuple):
    """Matched mode pairs between the original and the shifted window, ``P`` pairs per item.

    Attributes:
        idx_a: ``[B, P]`` long, mode index in the original window.
        idx_b: ``[B, P]`` long, mode index in the shifted window.
        pair_mask: ``[B, P]`` bool, False for a pair to ignore (a duplicate in bidirectional).
    """

    idx_a: Tensor
    idx_b: Tensor
    pair_mask: Tensor


def _check_windows(pred_xy: Tensor, shift_xy: Tensor, shift_steps: int) -> None:
    check_shape("pred_xy [B, K, T, 2]", pred_xy, (None, None, None, 2))
    check_shape("shift_xy [B, K, T, 2]", shift_xy, tuple(pred_xy.shape))
    num_steps = pred_xy.shape[2]
    if isinstance(shift_steps, bool) or not isinstance(shift_steps, int):
        raise LossInputError(f"shift_steps: expected an int, got {type(shift_steps).__name__}")
    if not 0 <= shift_steps < num_steps:
        raise LossInputError(
            f"shift_steps: expected 0 <= s < T = {num_steps} (at least one overlapping "
            f"waypoint), got {shift_steps}"
        )


def overlap(pred_xy: Tensor, shift_xy: Tensor, shift_steps: int) -> tuple[Tensor, Tensor]:
    """The ``T - s`` overlapping waypoints of the two windows, aligned step by step.

    Args:
        pred_xy: ``[B, K, T, 2]`` original window's trajectories, metres.
        shift_xy: ``[B, K, T, 2]`` shifted window's trajectories, same frame, metres.
        shift_steps: Shift ``s`` in steps, ``0 <= s < T``.

    Returns:
        ``(pred_overlap [B, K, T-s, 2], shift_overlap [B, K, T-s, 2])``: original steps
        ``s..T-1`` and shifted steps ``0..T-s-1``.

    Raises:
        LossInputError: On mismatched shapes or an out-of-range shift.
    """
    _check_windows(pred_xy, shift_xy, shift_steps)
    num_steps = pred_xy.shape[2]
    return pred_xy[:, :, shift_steps:], shift_xy[:, :, : num_steps - shift_steps]


def overlap_cost(
    pred_xy: Tensor, shift_xy: Tensor, shift_steps: int, similarity: Similarity = "fde"
) -> Tensor:
    """Distance between every original mode and every shifted mode on the overlap, detached.

    Args:
        pred_xy: ``[B, K, T, 2]`` metres.
        shift_xy: ``[B, K, T, 2]`` metres.
        shift_steps: Shift ``s`` in steps.
        similarity: ``"fde"`` (L2 distance at the last overlapping waypoint) or ``"ade"``
            (mean L2 distance over the overlapping waypoints).

    Returns:
        ``[B, K, K]`` metres, ``cost[b, m, n]`` between original mode ``m`` and shifted ``n``.

    Raises:
        LossInputError: On an unknown similarity.
    """
    pred_ov, shift_ov = overlap(pred_xy.detach(), shift_xy.detach(), shift_steps)
    with torch.no_grad():
        if similarity == "fde":
            diff = pred_ov[:, :, None, -1] - shift_ov[:, None, :, -1]  # [B, K, K, 2]
            return torch.linalg.vector_norm(diff, dim=-1)
        if similarity == "ade":
            diff = pred_ov[:, :, None] - shift_ov[:, None]  # [B, K, K, T-s, 2]
            return torch.linalg.vector_norm(diff, dim=-1).mean(dim=-1)
    raise LossInputError(f"similarity: expected 'fde' or 'ade', got {similarity!r}")


def _check_winner(winner: Tensor | None, batch_size: int) -> Tensor:
    """Check the shape and dtype of ``winner [B]``.

    Its range is left to ``torch.gather``, which raises on an index outside ``0..K-1``: a
    data-dependent check would not run under :func:`torch.func.vmap` (batched members).
    """
    if winner is None:
        raise LossInputError("strategy 'winner': needs winner [B], the original window's WTA "
                             "winner (teachers.losses.wta.select_winner), got None")
    check_shape("winner [B]", winner, (batch_size,))
    if winner.dtype != torch.long:
        raise LossInputError(f"winner [B]: expected dtype torch.int64, got {winner.dtype}")
    return winner


def match_trajectories(
    pred_xy: Tensor,
    shift_xy: Tensor,
    shift_steps: int,
    strategy: LossMatching = "bidirectional",
    similarity: Similarity = "fde",
    winner: Tensor | None = None,
    solver: AssignmentSolver = "scipy",
) -> TrajectoryPairs:
    """Pair the modes of the original and the shifted window on their overlap (no gradient).

    Strategies (``P`` pairs per item):

    * ``"forward"`` (``P = K``): each original mode ``m`` to its nearest shifted mode.
    * ``"backward"`` (``P = K``): each shifted mode ``n`` to its nearest original mode.
    * ``"bidirectional"`` (``P = 2K``): the union of forward (first ``K`` columns) and
      backward (last ``K``) pairs. A pair found by both (mutual nearest neighbours) is kept
      once: its backward copy has ``pair_mask`` False.
    * ``"hungarian"`` (``P = K``): the one-to-one assignment of least total cost
      (``scipy.optimize.linear_sum_assignment`` per item, on the CPU, or with ``solver=
      "enumerate"`` every permutation scored at once, which vmaps; the same pairs wherever
      the optimum is unique): ``idx_a`` is ``0..K-1`` and ``idx_b`` a permutation of it.
    * ``"winner"`` (``P = 1``): only ``(winner, nearest shifted mode of the winner)``, the
      forward pair of the winner's row. The partner is the nearest shifted mode, not the
      shifted window's own winner: on the overlap both winners are the modes the WTA
      regression pulls to the same ground-truth waypoints (the shifted window is a training
      window too), so pairing them would mostly repeat the regression, while the nearest
      mode is the shifted window's version of the winner's hypothesis. It needs no shifted
      ground truth either, and ``winner`` differs from ``forward`` only in which rows enter.

    Ties in nearest-neighbour search go to the lowest mode index.

    Args:
        pred_xy: ``[B, K, T, 2]`` original window's trajectories, metres.
        shift_xy: ``[B, K, T, 2]`` shifted window's trajectories, same frame, metres.
        shift_steps: Shift ``s`` in steps, ``0 <= s < T``.
        strategy: One of ``LOSS_MATCHINGS``.
        similarity: ``"fde"`` (paper's choice) or ``"ade"``, see :func:`overlap_cost`.
        winner: ``[B]`` long, the original window's WTA winner per item
            (:func:`teachers.losses.wta.select_winner`); needed by ``"winner"`` only.
        solver: How ``"hungarian"`` is solved (:data:`AssignmentSolver`). ``"enumerate"``
            makes no data-dependent check (it runs under vmap): a non-finite cost gives some
            permutation, and the loss of those pairs is not finite either.

    Returns:
        :class:`TrajectoryPairs` ``(idx_a [B, P], idx_b [B, P], pair_mask [B, P])``.

    Raises:
        LossInputError: On an unknown strategy or solver, a non-finite cost for
            ``"hungarian"`` solved by SciPy, ``K`` above
            :data:`~teachers.losses.assignment.MAX_ENUMERATED_MODES` for ``"enumerate"``, or a
            missing or malformed ``winner`` for ``"winner"``.
    """
    cost = overlap_cost(pred_xy, shift_xy, shift_steps, similarity)  # [B, K, K]
    batch_size, num_modes, _ = cost.shape
    modes = torch.arange(num_modes, device=cost.device).expand(batch_size, num_modes)
    all_pairs = torch.ones(batch_size, num_modes, dtype=torch.bool, device=cost.device)
    if strategy == "forward":
        return TrajectoryPairs(modes, cost.argmin(dim=2), all_pairs)
    if strategy == "backward":
        return TrajectoryPairs(cost.argmin(dim=1), modes, all_pairs)
    if strategy == "bidirectional":
        fwd_b = cost.argmin(dim=2)  # [B, K] shifted partner of original m
        bwd_a = cost.argmin(dim=1)  # [B, K] original partner of shifted n
        # backward pair (bwd_a[n], n) duplicates forward pair (bwd_a[n], fwd_b[bwd_a[n]])
        duplicate = torch.gather(fwd_b, 1, bwd_a) == modes
        return TrajectoryPairs(
            torch.cat([modes, bwd_a], dim=1),
            torch.cat([fwd_b, modes], dim=1),
            torch.cat([all_pairs, ~duplicate], dim=1),
        )
    if strategy == "hungarian" and solver == "enumerate":
        return TrajectoryPairs(modes, assignment_by_enumeration(cost), all_pairs)
    if strategy == "hungarian" and solver != "scipy":
        raise LossInputError(f"solver: expected 'scipy' or 'enumerate', got {solver!r}")
    if strategy == "hungarian":
        cost_np = cost.cpu().numpy()
        if not np.isfinite(cost_np).all():
            raise LossInputError("match_trajectories: non-finite trajectory distance (NaN/inf)")
        cols = np.zeros((batch_size, num_modes), dtype=np.int64)
        for item, item_cost in enumerate(cost_np):
            cols[item] = linear_sum_assignment(item_cost)[1]  # rows come back as 0..K-1
        idx_b = torch.as_tensor(cols, device=cost.device)
        return TrajectoryPairs(modes, idx_b.long(), all_pairs)
    if strategy == "winner":
        row = _check_winner(winner, batch_size).to(cost.device)[:, None]  # [B, 1]
        partner = torch.gather(cost, 1, row[:, :, None].expand(-1, -1, num_modes)).argmin(-1)
        return TrajectoryPairs(row, partner, all_pairs[:, :1])
    raise LossInputError(f"strategy: expected one of {LOSS_MATCHINGS}, got {strategy!r}")


def temporal_consistency_loss(
    pred_xy: Tensor,
    shift_xy: Tensor,
    shift_steps: int,
    strategy: LossMatching = "bidirectional",
    similarity: Similarity = "fde",
    sample_mask: Tensor | None = None,
    *,
    winner: Tensor | None = None,
    stop_grad_shifted: bool = False,
    beta: float = 1.0,
    reduction: Reduction = "mean",
    solver: AssignmentSolver = "scipy",
) -> Tensor:
    """Huber loss between matched trajectories on their overlap (the paper's ``L_temp``).

    The paper sums Huber over pairs and overlapping steps; here each pair's Huber is averaged
    over the ``T - s`` overlapping steps and the pairs of an item are averaged (ignoring masked
    duplicates), so the scale does not depend on ``K``, ``s`` or the strategy's pair count. The
    matching carries no gradient; by default the Huber term sends gradient to **both**
    windows (both are predictions of the same network, neither is the reference). Only the
    modes of the pairs get gradient: under ``"winner"`` the one pair of the original window's
    winner, so the other ``K - 1`` original modes (and every unmatched shifted mode) get none.

    Args:
        pred_xy: ``[B, K, T, 2]`` original window's trajectories, metres.
        shift_xy: ``[B, K, T, 2]`` shifted window's trajectories, same frame, metres.
        shift_steps: Shift ``s`` in steps, ``0 <= s < T``.
        strategy: Matching strategy, see :func:`match_trajectories`.
        similarity: Matching similarity, ``"fde"`` or ``"ade"``.
        sample_mask: ``[B]`` bool, items that have a shifted window, or None (all); under
            ``"winner"`` also False where the item has no winner (no valid ground truth).
        winner: ``[B]`` long WTA winner of the original window, for ``"winner"`` (see
            :func:`match_trajectories`).
        stop_grad_shifted: Detach ``shift_xy`` so that only the original window learns.
        beta: Huber transition point, metres.
        reduction: See :mod:`teachers.losses.wta`.
        solver: How ``"hungarian"`` is solved, see :func:`match_trajectories`.

    Returns:
        Scalar loss (``[B]`` for ``reduction="none"``).
    """
    pairs = match_trajectories(pred_xy, shift_xy, shift_steps, strategy, similarity, winner,
                               solver)
    shift_src = shift_xy.detach() if stop_grad_shifted else shift_xy
    pred_ov, shift_ov = overlap(pred_xy, shift_src, shift_steps)
    batch = torch.arange(pred_xy.shape[0], device=pred_xy.device)[:, None]
    per_pair = huber_xy(pred_ov[batch, pairs.idx_a], shift_ov[batch, pairs.idx_b], beta)
    per_pair = per_pair.mean(dim=-1)  # [B, P], mean over overlapping steps
    pair_weight = pairs.pair_mask.to(per_pair.dtype)
    item_loss = (per_pair * pair_weight).sum(-1) / pair_weight.sum(-1).clamp(min=1.0)
    if sample_mask is None:
        has_target = torch.ones(pred_xy.shape[0], dtype=torch.bool, device=pred_xy.device)
    else:
        check_shape("sample_mask [B]", sample_mask, (pred_xy.shape[0],))
        has_target = sample_mask.bool()
    return reduce_items(item_loss, has_target, None, reduction)


def _flip_sign(xy: Tensor, flip: bool | Tensor) -> Tensor:
    """``[..., 2]`` multiplier (1, +-1) that negates y where ``flip`` (bool or ``[B]`` bool)."""
    ones = torch.ones((), dtype=xy.dtype, device=xy.device)
    if isinstance(flip, Tensor):
        check_shape("flip [B]", flip, (xy.shape[0],))
        y_sign = torch.where(flip.bool(), -ones, ones).reshape(-1, *([1] * (xy.dim() - 2)))
    else:
        y_sign = -ones if flip else ones
    return torch.stack(torch.broadcast_tensors(ones, y_sign), dim=-1)


def flip_y(xy: Tensor) -> Tensor:
    """Mirror positions or offsets across the x axis: ``(x, y) -> (x, -y)``.

    In the agent frame (x along the heading) this is the left-right flip of the scene. It is
    its own inverse and applies to positions and to offsets alike.

    Args:
        xy: ``[..., 2]`` metres.

    Returns:
        ``[..., 2]`` metres, a new tensor.
    """
    return xy * _flip_sign(xy, True)


def perturb_inputs(
    traj_xy: Tensor,
    hist_xy: Tensor,
    flip: bool | Tensor,
    noise_sigma_m: float,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Spatial perturbation ``Z`` of the refinement head's inputs.

    The flip mirrors both the first-stage trajectories and the history; the Gaussian noise
    (i.i.d. per coordinate, standard deviation ``noise_sigma_m``) is added to the first-stage
    trajectories only, as the paper perturbs "the trajectories from the first stage". Noise is
    drawn after the flip, from ``generator`` (on ``traj_xy``'s device).

    Args:
        traj_xy: ``[B, K, T, 2]`` first-stage (anchor) trajectories, agent frame, metres.
        hist_xy: ``[B, M, 2]`` agent history, agent frame, metres.
        flip: Mirror the y axis: a bool for the whole batch or ``[B]`` bool per item.
        noise_sigma_m: Noise standard deviation, metres (0 for none).
        generator: Seeded generator for reproducible noise, or None (global RNG).

    Returns:
        ``(traj_z [B, K, T, 2], hist_z [B, M, 2])`` in metres.

    Raises:
        LossInputError: On bad shapes or a negative ``noise_sigma_m``.
    """
    check_shape("traj_xy [B, K, T, 2]", traj_xy, (None, None, None, 2))
    check_shape("hist_xy [B, M, 2]", hist_xy, (traj_xy.shape[0], None, 2))
    if not noise_sigma_m >= 0:
        raise LossInputError(f"noise_sigma_m: expected >= 0, got {noise_sigma_m}")
    traj_z = traj_xy * _flip_sign(traj_xy, flip)
    hist_z = hist_xy * _flip_sign(hist_xy, flip)
    if noise_sigma_m > 0:
        noise = torch.randn(
            traj_xy.shape, generator=generator, dtype=traj_xy.dtype, device=traj_xy.device
        )
        traj_z = traj_z + noise_sigma_m * noise
    return traj_z, hist_z


def unperturb_offsets(delta_z: Tensor, flip: bool | Tensor) -> Tensor:
    """Inverse ``Z^{-1}`` for offsets predicted on perturbed inputs.

    Offsets are differences of positions, so additive noise does not enter their inverse; only
    the flip is undone (y negated back).

    Args:
        delta_z: ``[B, K, T, 2]`` offsets predicted for the perturbed inputs, metres.
        flip: The ``flip`` passed to :func:`perturb_inputs`.

    Returns:
        ``[B, K, T, 2]`` offsets in the original frame, metres.
    """
    return delta_z * _flip_sign(delta_z, flip)


@dataclass(frozen=True)
class SpatialPerturbation:
    """One spatial perturbation ``Z``: a y-axis flip and Gaussian noise on anchors.

    Attributes:
        flip: Mirror the y axis (bool for the batch, or a ``[B]`` bool tensor per item).
        noise_sigma_m: Standard deviation of the noise added to the anchors, metres.
    """

    flip: bool | Tensor = False
    noise_sigma_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.noise_sigma_m >= 0:
            raise LossInputError(f"noise_sigma_m: expected >= 0, got {self.noise_sigma_m}")

    @classmethod
    def random(
        cls,
        batch_size: int,
        flip_prob: float,
        noise_sigma_m: float,
        generator: torch.Generator | None = None,
    ) -> SpatialPerturbation:
        """Draw a per-item flip with probability ``flip_prob`` (on the CPU).

        Args:
            batch_size: ``B``.
            flip_prob: Probability of flipping an item, in [0, 1].
            noise_sigma_m: Noise standard deviation, metres.
            generator: Seeded CPU generator, or None.

        Returns:
            A perturbation with ``flip`` a ``[B]`` bool tensor.
        """
        if not 0.0 <= flip_prob <= 1.0:
            raise LossInputError(f"flip_prob: expected in [0, 1], got {flip_prob}")
        flip = torch.rand(batch_size, generator=generator) < flip_prob
        return cls(flip=flip, noise_sigma_m=noise_sigma_m)

    def apply(
        self, traj_xy: Tensor, hist_xy: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """``Z(traj, hist)``, see :func:`perturb_inputs`.

        Args:
            traj_xy: ``[B, K, T, 2]`` anchors, metres.
            hist_xy: ``[B, M, 2]`` history, metres.
            generator: Seeded generator for the noise, or None.

        Returns:
            ``(traj_z [B, K, T, 2], hist_z [B, M, 2])``.
        """
        flip = self.flip.to(traj_xy.device) if isinstance(self.flip, Tensor) else self.flip
        return perturb_inputs(traj_xy, hist_xy, flip, self.noise_sigma_m, generator)

    def inverse_offsets(self, delta_z: Tensor) -> Tensor:
        """``Z^{-1}`` for offsets, see :func:`unperturb_offsets`.

        Args:
            delta_z: ``[B, K, T, 2]`` offsets on perturbed inputs, metres.

        Returns:
            ``[B, K, T, 2]`` offsets in the original frame, metres.
        """
        flip = self.flip.to(delta_z.device) if isinstance(self.flip, Tensor) else self.flip
        return unperturb_offsets(delta_z, flip)


def spatial_consistency_loss(
    delta_xy: Tensor,
    delta_perturbed_back_xy: Tensor,
    valid: Tensor | None = None,
    *,
    stop_grad_clean: bool = False,
    beta: float = 1.0,
    reduction: Reduction = "mean",
) -> Tensor:
    """``L_spa = Huber(Delta, Z^{-1}(Reg(Z(traj, hist))))``, mode by mode (no matching).

    Per item: the Huber of each mode's offsets, averaged over modes and valid steps.

    Args:
        delta_xy: ``[B, K, T, 2]`` offsets predicted for the clean inputs, metres.
        delta_perturbed_back_xy: ``[B, K, T, 2]`` offsets predicted for ``Z(inputs)`` and
            mapped back with :func:`unperturb_offsets`, metres.
        valid: ``[B, T]`` bool steps to include, or None (all).
        stop_grad_clean: Detach ``delta_xy`` so that only the perturbed branch learns.
        beta: Huber transition point, metres.
        reduction: See :mod:`teachers.losses.wta`.

    Returns:
        Scalar loss (``[B]`` for ``reduction="none"``).
    """
    check_shape("delta_xy [B, K, T, 2]", delta_xy, (None, None, None, 2))
    check_shape("delta_perturbed_back_xy [B, K, T, 2]", delta_perturbed_back_xy,
                tuple(delta_xy.shape))
    batch_size, _, num_steps, _ = delta_xy.shape
    if valid is None:
        valid = torch.ones(batch_size, num_steps, dtype=torch.bool, device=delta_xy.device)
    check_shape("valid [B, T]", valid, (batch_size, num_steps))
    clean = delta_xy.detach() if stop_grad_clean else delta_xy
    per_step = huber_xy(clean, delta_perturbed_back_xy, beta).mean(dim=1)  # [B, T]
    step_weight = valid.to(per_step.dtype)
    count = step_weight.sum(-1)
    item_loss = (per_step * step_weight).sum(-1) / count.clamp(min=1.0)
    return reduce_items(item_loss, count > 0, None, reduction)
