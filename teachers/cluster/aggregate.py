"""Endpoint NMS with score-aware weighting: the other way to aggregate an ensemble's modes.

:func:`endpoint_nms` is the greedy non-maximum suppression MTR uses to merge its ensembles,
with the confidences of "NMS with score-aware weighting": sort all ``P = N*K`` candidate
trajectories of a scenario by weight (each mode's score over the members present, so the
weights already carry the member weighting of the cluster stage), take the heaviest, suppress
every remaining candidate whose endpoint lies within ``threshold_m`` of its endpoint
(Euclidean, inclusive, one radius for every speed: the prediction shards carry no current
speed to scale it by as WOMD's miss thresholds are), repeat until ``J`` targets are taken or
nothing is left. A target is the taken trajectory itself, not an average of its group (so it
is one a member actually predicted); its confidence is the summed weight of its group (itself
plus what it suppressed), normalised over the targets taken. Candidates left over once ``J``
targets are taken count in no confidence (the ``J`` groups share the confidence mass).

Fewer than ``J`` groups (an ensemble that agrees: every candidate within the radius of a few
taken ones) leaves slots empty; ``fill`` says what then happens (:class:`NmsFill`):
``heaviest`` (default) fills them with the heaviest candidates left whose endpoint differs from
every target's (NMS at threshold 0 over the suppressed candidates), each taking its own weight
(and that of exact endpoint copies) out of the group that had suppressed it; ``none`` leaves
them masked. A scenario with fewer than ``J`` distinct positive-weight endpoints gets one
target per distinct endpoint with ``heaviest`` (as many as groups formed with ``none``).

Ties in weight go to the first candidate in input order, so the result is invariant to the
order of the candidates up to such ties. ``threshold_m = 0`` keeps the ``J`` heaviest distinct
endpoints, each with its own weight (plus its exact copies'), renormalised.

Same inputs and :class:`~teachers.cluster.kmeans.ClusterResult` as
:func:`~teachers.cluster.kmeans.weighted_kmeans`; its ``inertia_m2`` is the k-means objective
of the taken trajectories (``sum_i w_i min_j |x_i - c_j|^2`` over every positive-weight
trajectory), so the two can be compared on one scale.
"""

from __future__ import annotations

import numpy as np
import torch

from teachers.cluster.config import DEFAULT_NMS_THRESHOLD_M, NmsFill
from teachers.cluster.kmeans import ClusterResult, check_cluster_inputs, ordered_result
from teachers.errors import ConfigError

__all__ = ["DEFAULT_NMS_THRESHOLD_M", "NmsFill", "endpoint_nms"]


def endpoint_nms(traj_xy_m: np.ndarray, weights: np.ndarray, num_targets: int, *,
                 threshold_m: float = DEFAULT_NMS_THRESHOLD_M,
                 fill: NmsFill = NmsFill.HEAVIEST) -> ClusterResult:
    """Greedy endpoint NMS of every scenario's trajectories, all scenarios at once.

    Args:
        traj_xy_m: ``[S, P, T, 2]`` candidate trajectories, metres (``P = N*K``).
        weights: ``[S, P]`` weights >= 0 (member-weighted scores); 0 marks an absent
            candidate, never taken.
        num_targets: ``J``, targets at most.
        threshold_m: Suppression radius around a taken trajectory's endpoint, metres
            (inclusive).
        fill: What fills the slots left empty when fewer than ``J`` groups form.

    Returns:
        Targets by decreasing confidence; fewer than ``J`` (the rest masked) where fewer
        groups (and fill candidates) exist. ``labels`` give each candidate's target slot
        (the group it was suppressed into, or the fill target it moved to), -1 for weight 0
        or left over.

    Raises:
        ConfigError: ``num_targets`` below 1 or a negative ``threshold_m``.
        InvalidValueError: Bad shapes, NaN/inf, or negative weights.
    """
    s, p, t = check_cluster_inputs(traj_xy_m, weights, num_targets)
    if not threshold_m >= 0:
        raise ConfigError(f"threshold_m={threshold_m}: expected a distance >= 0")
    if not isinstance(fill, NmsFill):
        raise ConfigError(f"fill={fill!r}: expected one of {[f.value for f in NmsFill]}")
    with torch.inference_mode():
        x = torch.from_numpy(np.ascontiguousarray(traj_xy_m, np.float32).reshape(s, p, -1))
        w = torch.from_numpy(np.ascontiguousarray(weights, np.float64))
        end = x[:, :, -2:].double()
        left = w > 0
        rows = torch.arange(s)
        picked = torch.zeros(s, num_targets, dtype=torch.long)
        alive = torch.zeros(s, num_targets, dtype=torch.bool)
        group_weight = torch.zeros(s, num_targets, dtype=torch.float64)
        labels = torch.full((s, p), -1, dtype=torch.long)
        for j in range(num_targets):
            if p == 0 or not bool(left.any()):
                break
            # The heaviest trajectory left (ties: the first), then its endpoint group.
            top = torch.where(left, w, -1.0).argmax(dim=1)
            has = left.any(dim=1)
            near = (end - end[rows, top][:, None, :]).square().sum(dim=2) <= threshold_m ** 2
            group = left & near & has[:, None]
            picked[:, j], alive[:, j] = top, has
            group_weight[:, j] = (w * group).sum(dim=1)
            labels[group] = j
            left &= ~group
        if fill is NmsFill.HEAVIEST and p and not bool(alive.all()):
            _fill_heaviest(end, w, picked, alive, group_weight, labels)
        centroids = x.gather(1, picked[..., None].expand(-1, -1, x.shape[2])).double()
        d2 = torch.cdist(x.double(), centroids).square().masked_fill_(~alive[:, None, :],
                                                                       torch.inf)
        nearest = d2.min(dim=2).values
        inertia = (w * torch.where(torch.isfinite(nearest), nearest, 0.0)).sum(dim=1)
        return ordered_result(centroids, group_weight, alive, labels, inertia, t)


def _fill_heaviest(end: torch.Tensor, w: torch.Tensor, picked: torch.Tensor,
                   alive: torch.Tensor, group_weight: torch.Tensor, labels: torch.Tensor
                   ) -> None:
    """Fill the empty slots in place: NMS at threshold 0 over the suppressed candidates.

    Args:
        end: ``[S, P, 2]`` float64 endpoints, metres.
        w: ``[S, P]`` weights.
        picked: ``[S, J]`` taken candidate per slot (updated).
        alive: ``[S, J]`` slots holding a target; the first ones of a scenario (updated).
        group_weight: ``[S, J]`` summed weight per slot (updated: weight moves from the group
            that suppressed a fill candidate to the fill target).
        labels: ``[S, P]`` slot of each candidate (updated).
    """
    s, j_all = alive.shape
    rows = torch.arange(s)
    # Candidates whose endpoint differs from every taken target's: the fill pool.
    taken_end = end[rows[:, None], picked]  # [S, J, 2]
    same = (end[:, :, None, :] == taken_end[:, None, :, :]).all(dim=3) & alive[:, None, :]
    free = (w > 0) & ~same.any(dim=2)
    for j in range(j_all):
        need = ~alive[:, j] & free.any(dim=1)
        if not bool(need.any()):
            continue
        top = torch.where(free, w, -1.0).argmax(dim=1)
        group = free & (end == end[rows, top][:, None, :]).all(dim=2) & need[:, None]
        moved = w * group
        # Every pool candidate was suppressed into a group (pass 1 ran out of candidates
        # wherever a slot is empty), so its label is a slot; that group gives its weight up.
        group_weight.scatter_add_(1, labels.clamp_min(0), -moved)
        picked[:, j] = torch.where(need, top, picked[:, j])
        alive[:, j] |= need
        group_weight[:, j] += moved.sum(dim=1)
        labels[group] = j
        free &= ~group
