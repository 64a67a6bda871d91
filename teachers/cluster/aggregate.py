"""Other ways to aggregate an ensemble's trajectories into targets, to compare with k-means.

:func:`endpoint_nms` is the greedy non-maximum suppression MTR uses to merge its ensembles:
sort all ``P`` trajectories of a scenario by weight, take the heaviest, suppress every
remaining trajectory whose endpoint lies within ``threshold_m`` of its endpoint, repeat until
``J`` targets are taken or nothing is left. A target is the taken trajectory itself (not an
average); its confidence is the summed weight of its group (itself plus what it suppressed),
normalised over the targets taken. Trajectories left over once ``J`` targets are taken count
in no confidence (the ``J`` groups share the confidence mass between them).

Same inputs and :class:`~teachers.cluster.kmeans.ClusterResult` as
:func:`~teachers.cluster.kmeans.weighted_kmeans`; its ``inertia_m2`` is the k-means objective
of the taken trajectories (``sum_i w_i min_j |x_i - c_j|^2`` over every positive-weight
trajectory), so the two can be compared on one scale.
"""

from __future__ import annotations

import numpy as np
import torch

from teachers.cluster.config import DEFAULT_NMS_THRESHOLD_M
from teachers.cluster.kmeans import ClusterResult, check_cluster_inputs, ordered_result
from teachers.errors import ConfigError

__all__ = ["DEFAULT_NMS_THRESHOLD_M", "endpoint_nms"]


def endpoint_nms(traj_xy_m: np.ndarray, weights: np.ndarray, num_targets: int, *,
                 threshold_m: float = DEFAULT_NMS_THRESHOLD_M) -> ClusterResult:
    """Greedy endpoint NMS of every scenario's trajectories, all scenarios at once.

    Args:
        traj_xy_m: ``[S, P, T, 2]`` trajectories, metres.
        weights: ``[S, P]`` weights >= 0; 0 marks an absent point, never taken.
        num_targets: ``J``, targets at most.
        threshold_m: Suppression radius around a taken trajectory's endpoint, metres
            (inclusive).

    Returns:
        Targets by decreasing confidence; fewer than ``J`` (the rest masked) where fewer
        groups form. ``labels`` give each point's group, -1 for weight 0 or left over.

    Raises:
        ConfigError: ``num_targets`` below 1 or a negative ``threshold_m``.
        InvalidValueError: Bad shapes, NaN/inf, or negative weights.
    """
    s, p, t = check_cluster_inputs(traj_xy_m, weights, num_targets)
    if not threshold_m >= 0:
        raise ConfigError(f"threshold_m={threshold_m}: expected a distance >= 0")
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
        centroids = x.gather(1, picked[..., None].expand(-1, -1, x.shape[2])).double()
        d2 = torch.cdist(x.double(), centroids).square().masked_fill_(~alive[:, None, :],
                                                                       torch.inf)
        nearest = d2.min(dim=2).values
        inertia = (w * torch.where(torch.isfinite(nearest), nearest, 0.0)).sum(dim=1)
        return ordered_result(centroids, group_weight, alive, labels, inertia, t)
