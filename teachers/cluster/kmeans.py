"""Batched weighted k-means over trajectories: many scenarios per tensor operation.

Shapes: ``S`` scenarios, ``P`` trajectories per scenario (``N`` members x ``K`` modes,
flattened), ``T`` future steps, ``J`` clusters, ``R`` restarts. A trajectory is one point in
``D = T * 2`` dimensions (x0, y0, x1, y1, ...), metres; the distance between two trajectories
is the squared Euclidean distance of those vectors (the sum over steps of the squared
displacement, m^2), exactly what ``sklearn.cluster.KMeans`` minimises on the flattened arrays.

The objective of a scenario is the weighted inertia ``sum_i w_i min_j |x_i - c_j|^2`` (m^2,
with the weights as given; the cluster stage passes weights that sum to 1). The algorithm,
batched over all scenarios and restarts:

1. Points are put in a canonical order (by a fixed projection, then by weight) and exact
   duplicates merged, so the result does not depend on the order of the points, and a
   scenario gets at most as many targets as it has distinct positive-weight trajectories.
2. The centred points are projected on a fixed basis of smooth trajectories (the 3 lowest
   DCT time frequencies per axis: 6 dimensions instead of ``D``; trajectories are smooth, so
   they keep nearly all of the spread); seeding and Lloyd run there, in float32.
3. Greedy k-means++ seeding as sklearn's (``2 + ln J`` candidates per step drawn with
   probability ``w * D^2``, the one lowering the potential most kept), ``R`` restarts; the
   uniforms come from one ``torch.Generator`` seeded by ``seed`` and are the same for every
   scenario.
4. Lloyd iterations of all ``S x R`` (scenario, restart) items at once (two batched matmuls
   per iteration); an item stops once an iteration lowers its inertia by at most ``tol``
   (relative), once it is 10 % worse than its scenario's best restart, or after
   ``max_iter``; stopped items leave the batch.
5. Per scenario the restart of lowest inertia is polished in float64: in the projection,
   Lloyd steps plus Hartigan single-point moves where Lloyd is at a fixed point (they lower
   the inertia further) until neither applies; then Lloyd steps in all ``D`` dimensions until
   the assignment is stable there. Centroids, confidences and inertia come from that final
   assignment, in float64.

Decisions:

* Weight 0 marks an absent point (a member that did not predict the scenario): it neither
  seeds nor pulls a centroid; its label is -1.
* A cluster that empties during Lloyd is moved to the positive-weight point farthest from its
  centroid (as sklearn does); where no such point is left it is dropped.
* ``J`` larger than the number ``m`` of distinct positive-weight trajectories: only ``m``
  targets are returned (each one of those trajectories, inertia 0) and the other ``J - m``
  slots are masked out (``mask`` False, confidence 0, centroid 0). A scenario whose weights
  are all 0 gets no target at all.
* Weights are relative per scenario: a weight at most ``1e-30`` of its scenario's total counts
  as 0, and trajectories closer than about ``1e-12`` of their scale (float64 round-off of a
  centroid) count as one.
* Targets are sorted by decreasing confidence (ties: in seeding order); masked slots come
  last.
* Deterministic: equal inputs, parameters and ``seed`` give bit-equal outputs, and a
  scenario's targets depend on its own trajectories and weights only (not on the other
  scenarios of the call, their number or order, or ``batch_size``): the projection is fixed
  and every scenario gets the same random draws. The torch thread count changes float
  reduction order only, which has not changed a result in our checks (1 vs 2 threads).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from teachers.errors import ConfigError, InvalidValueError

__all__ = [
    "ClusterResult",
    "check_cluster_inputs",
    "ordered_result",
    "weighted_inertia",
    "weighted_kmeans",
]

#: Seed of the fixed direction that orders the points canonically (not the clustering seed).
_ORDER_SEED = 0x7EAC
#: Time frequencies per axis kept by the projection for seeding and Lloyd.
_FREQUENCIES = 3
#: A batch is compacted once fewer than this share of its items still changes.
_COMPACT_BELOW = 0.8
#: A restart whose inertia exceeds its scenario's best restart's by this share stops.
_PRUNE_MARGIN = 0.1
#: Weights at most this share of their scenario's total weight count as 0 (absent).
_MIN_WEIGHT = 1e-30
#: Round-off allowance of the float64 polish, relative to the scenario's variance (m^2).
_POLISH_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class ClusterResult:
    """``J`` weighted target trajectories per scenario, by decreasing confidence.

    Attributes:
        centroids_xy_m: ``[S, J, T, 2]`` float32 target trajectories, metres, in the frame of
            the input trajectories; 0 where ``mask`` is False.
        conf: ``[S, J]`` float32 confidence = the cluster's share of the scenario's weight;
            sums to 1 over a scenario's targets (0 where masked; all 0 for a scenario whose
            weights are all 0).
        mask: ``[S, J]`` bool, whether slot j holds a target; True slots come first.
        inertia_m2: ``[S]`` float64 weighted inertia ``sum_i w_i |x_i - c_label(i)|^2``, m^2.
        labels: ``[S, P]`` int64 target slot of each input point, -1 where its weight is 0.
    """

    centroids_xy_m: np.ndarray
    conf: np.ndarray
    mask: np.ndarray
    inertia_m2: np.ndarray
    labels: np.ndarray

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes, dtypes and the confidence/mask invariants.

        Raises:
            InvalidValueError: A field has another shape or dtype, a NaN, or confidences that
                do not sum to 1 over the targets of a scenario with targets.
        """
        s, j = self.conf.shape
        if self.centroids_xy_m.shape[:2] != (s, j) or self.centroids_xy_m.shape[-1] != 2:
            raise InvalidValueError(f"centroids_xy_m has shape {self.centroids_xy_m.shape}, "
                                    f"expected [{s}, {j}, T, 2]")
        if self.mask.shape != (s, j) or self.mask.dtype != np.bool_:
            raise InvalidValueError(f"mask has shape {self.mask.shape} and dtype "
                                    f"{self.mask.dtype}, expected [{s}, {j}] bool")
        if self.inertia_m2.shape != (s,) or self.labels.shape[0] != s:
            raise InvalidValueError(f"inertia_m2 {self.inertia_m2.shape} / labels "
                                    f"{self.labels.shape}: expected [{s}] and [{s}, P]")
        if not (np.isfinite(self.centroids_xy_m).all() and np.isfinite(self.conf).all()):
            raise InvalidValueError("centroids or confidences hold NaN or inf")
        sums = self.conf.sum(axis=1)
        has = self.mask.any(axis=1)
        if np.any(np.abs(sums[has] - 1.0) > 1e-4):
            bad = int(np.flatnonzero(has & (np.abs(sums - 1.0) > 1e-4))[0])
            raise InvalidValueError(f"confidences of scenario {bad} sum to {sums[bad]:.6f}, "
                                    "expected 1")
        if self.mask.shape[1] > 1 and np.any(~self.mask[:, :-1] & self.mask[:, 1:]):
            raise InvalidValueError("mask has a gap: targets must fill the first slots")


def check_cluster_inputs(traj_xy_m: np.ndarray, weights: np.ndarray,
                         num_clusters: int) -> tuple[int, int, int]:
    """Validate the inputs shared by every aggregation.

    Args:
        traj_xy_m: ``[S, P, T, 2]`` trajectories, metres.
        weights: ``[S, P]`` non-negative weights (0 = absent point).
        num_clusters: ``J``, at least 1.

    Returns:
        ``(S, P, T)``.

    Raises:
        ConfigError: ``num_clusters`` below 1.
        InvalidValueError: Other shapes, or a NaN/inf trajectory or weight, or a negative
            weight.
    """
    if num_clusters < 1:
        raise ConfigError(f"J={num_clusters}: expected at least one cluster")
    if traj_xy_m.ndim != 4 or traj_xy_m.shape[-1] != 2:
        raise InvalidValueError(f"traj_xy_m has shape {traj_xy_m.shape}, expected [S, P, T, 2]")
    s, p, t, _ = traj_xy_m.shape
    if weights.shape != (s, p):
        raise InvalidValueError(f"weights has shape {weights.shape}, expected [{s}, {p}]")
    if not np.isfinite(traj_xy_m).all():
        bad = int(np.flatnonzero(~np.isfinite(traj_xy_m).all(axis=(1, 2, 3)))[0])
        raise InvalidValueError(f"scenario {bad}: a trajectory holds NaN or inf")
    if not np.isfinite(weights).all() or (weights < 0).any():
        bad = int(np.flatnonzero(~(np.isfinite(weights) & (weights >= 0)).all(axis=1))[0])
        row = weights[bad]
        raise InvalidValueError(f"scenario {bad}: weights must be finite and >= 0, got "
                                f"{row[~(np.isfinite(row) & (row >= 0))][:3]}")
    return s, p, t


def weighted_inertia(traj_xy_m: np.ndarray, weights: np.ndarray, centroids_xy_m: np.ndarray,
                     mask: np.ndarray | None = None) -> np.ndarray:
    """The k-means objective of given centroids, in float64.

    Args:
        traj_xy_m: ``[S, P, T, 2]`` trajectories, metres.
        weights: ``[S, P]`` non-negative weights.
        centroids_xy_m: ``[S, J, T, 2]`` centroids, metres.
        mask: ``[S, J]`` bool, centroids to use (all where None).

    Returns:
        ``[S]`` float64 ``sum_i w_i min_j |x_i - c_j|^2``, m^2 (0 for a scenario without
        centroids).
    """
    s, p = weights.shape
    x = torch.from_numpy(np.ascontiguousarray(traj_xy_m, np.float64).reshape(s, p, -1))
    c = torch.from_numpy(np.ascontiguousarray(centroids_xy_m, np.float64).reshape(
        s, centroids_xy_m.shape[1], -1))
    d2 = torch.cdist(x, c).square()
    if mask is not None:
        d2 = d2.masked_fill(~torch.from_numpy(np.asarray(mask, bool))[:, None, :], math.inf)
    nearest = d2.min(dim=2).values if c.shape[1] else torch.zeros(s, p, dtype=torch.float64)
    nearest = torch.where(torch.isfinite(nearest), nearest, torch.zeros_like(nearest))
    return (torch.from_numpy(np.asarray(weights, np.float64)) * nearest).sum(dim=1).numpy()


def ordered_result(centroids: Tensor, cluster_weight: Tensor, alive: Tensor, labels: Tensor,
                   inertia_m2: Tensor, steps: int) -> ClusterResult:
    """Sort clusters by decreasing weight and package them as a :class:`ClusterResult`.

    Args:
        centroids: ``[S, J, D]`` centroids, metres.
        cluster_weight: ``[S, J]`` summed weight of each cluster's points.
        alive: ``[S, J]`` bool, clusters that exist (positive weight).
        labels: ``[S, P]`` int64 cluster of each point, -1 for none.
        inertia_m2: ``[S]`` inertia.
        steps: ``T``, to shape the centroids ``[S, J, T, 2]``.

    Returns:
        The result, masked slots last, confidences normalised per scenario.
    """
    s, j = cluster_weight.shape
    alive = alive & (cluster_weight > 0)
    key = torch.where(alive, cluster_weight.double(), torch.full_like(cluster_weight.double(), -1))
    order = torch.sort(key, dim=1, descending=True, stable=True).indices
    rank = torch.empty_like(order).scatter_(1, order, torch.arange(j).expand(s, j).contiguous())
    mask = alive.gather(1, order)
    weight = torch.where(mask, cluster_weight.gather(1, order).double(), 0.0)
    total = weight.sum(dim=1, keepdim=True)
    conf = torch.where(total > 0, weight / total.clamp_min(1e-300), 0.0)
    xy = torch.where(mask[..., None], centroids.gather(
        1, order[..., None].expand(-1, -1, centroids.shape[2])).double(), 0.0)
    mapped = torch.where(labels >= 0, rank.gather(1, labels.clamp_min(0)), -1)
    return ClusterResult(
        centroids_xy_m=xy.reshape(s, j, steps, 2).numpy().astype(np.float32),
        conf=conf.numpy().astype(np.float32), mask=mask.numpy(),
        inertia_m2=inertia_m2.double().numpy(), labels=mapped.numpy())


def _canonical_order(x: Tensor, w: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """A canonical point order and the weights with exact duplicates merged.

    Args:
        x: ``[S, P, D]`` points.
        w: ``[S, P]`` weights, float64.

    Returns:
        ``order [S, P]``: positive weights first, then by a fixed projection of the point,
        then by weight (identical points get identical keys, so they end up adjacent); and
        ``merged [S, P]`` float64 weights in that order, each run of identical
        positive-weight points carrying its summed weight on its first point, 0 on the others;
        and ``leader [S, P]``, the position (in that order) of each point's first copy.
    """
    gen = torch.Generator().manual_seed(_ORDER_SEED)
    direction = torch.randn(x.shape[2], 1, generator=gen, dtype=x.dtype)
    # Elementwise, not a matmul: identical rows must give bit-identical keys.
    key = torch.where(w > 0, (x * direction[:, 0]).sum(dim=2).double(), math.inf)
    by_weight = torch.sort(w, dim=1, descending=True, stable=True).indices
    by_key = torch.sort(key.gather(1, by_weight), dim=1, stable=True).indices
    order = by_weight.gather(1, by_key)
    # Equal keys of neighbours flag candidate duplicates; only those are compared in full.
    sorted_key = key.gather(1, order)
    cand = torch.nonzero((sorted_key[:, 1:] == sorted_key[:, :-1]) & torch.isfinite(
        sorted_key[:, 1:]))
    w_sorted = w.gather(1, order)
    position = torch.arange(w.shape[1]).expand_as(w)
    if not len(cand):
        return order, w_sorted, position
    row, pos = cand[:, 0], cand[:, 1]
    same_pairs = (x[row, order[row, pos + 1]] == x[row, order[row, pos]]).all(dim=1)
    same = torch.zeros_like(w, dtype=torch.bool)
    same[row[same_pairs], pos[same_pairs] + 1] = True
    group = torch.cumsum((~same).long(), dim=1) - 1
    total = torch.zeros_like(w).scatter_add_(1, group, w_sorted)
    leader = torch.cummax(torch.where(same, 0, position), dim=1).values
    return order, torch.where(same, torch.zeros_like(w), total.gather(1, group)), leader


def _smooth_basis(steps: int, frequencies: int) -> Tensor:
    """``[2T, 2F]`` float64 orthonormal basis: the ``F`` lowest DCT-II frequencies per axis.

    Laid out for flattened trajectories (x0, y0, x1, y1, ...): column ``2f`` is frequency
    ``f`` of x, column ``2f + 1`` of y.
    """
    t = torch.arange(steps, dtype=torch.float64)
    f = torch.arange(frequencies, dtype=torch.float64)
    cos = torch.cos(math.pi * (t[:, None] + 0.5) * f[None, :] / steps)
    cos *= torch.where(f == 0, math.sqrt(1 / steps), math.sqrt(2 / steps))
    basis = torch.zeros(steps, 2, frequencies, 2, dtype=torch.float64)
    basis[:, 0, :, 0], basis[:, 1, :, 1] = cos, cos
    return basis.reshape(2 * steps, 2 * frequencies)


def _project(x: Tensor) -> Tensor:
    """Centred float64 points ``[S, P, D]`` on the lowest time frequencies, float32.

    A fixed basis (not fitted to the data), so a scenario's projection depends on its own
    trajectories only. Trajectories are smooth: the 6 lowest frequencies per axis keep about
    99.9 % of the spread of the benchmark ensembles (the batch's top principal axes would
    need 4 axes for the same); the polish in all ``D`` dimensions corrects what the
    projection changes.
    """
    steps = x.shape[2] // 2
    return (x @ _smooth_basis(steps, min(_FREQUENCIES, steps))).float()


def _sample(prob: Tensor, uniform: Tensor) -> tuple[Tensor, Tensor]:
    """Indices ``[..., L]`` drawn with probability ``prob [..., P]``, and ``prob``'s sums.

    Inverse CDF: the first index whose cumulative sum exceeds ``uniform * total`` (it has
    positive probability, but where rounding pushes the target past the total).
    """
    cdf = torch.cumsum(prob, dim=-1)
    total = cdf[..., -1:]
    index = torch.searchsorted(cdf, (uniform * total).contiguous(), right=True)
    return index.clamp_(max=prob.shape[-1] - 1), total[..., 0]


def _trials(num_clusters: int) -> int:
    """Candidates per greedy k-means++ step (sklearn's ``2 + ln J``)."""
    return 2 + int(math.log(num_clusters))


def _seed_centers(y: Tensor, w: Tensor, num_clusters: int, draws: Tensor
                  ) -> tuple[Tensor, Tensor]:
    """Greedy k-means++ seeding (``w * D^2`` draws) for every (scenario, restart).

    Args:
        y: ``[S, P, d]`` points.
        w: ``[S, P]`` weights.
        num_clusters: ``J``.
        draws: ``[R, 1 + (J - 1) * L]`` uniforms in [0, 1), the same for every scenario
            (``L`` candidates per step), so that a scenario's seeding depends on its own
            points only, not on its place in the batch.

    Returns:
        ``centers [S, R, J]`` point indices and ``alive [S, R, J]`` (False once every
        positive-weight point is a center already).
    """
    s, p, d = y.shape
    restarts = draws.shape[0]
    trials = _trials(num_clusters)
    sq = (y * y).sum(dim=2)
    # [y^T; 1; |y|^2]: one bmm with [-2 c, |c|^2, 1] gives squared distances directly.
    y_aug = torch.cat([y.transpose(1, 2), torch.ones(s, 1, p, dtype=y.dtype), sq[:, None, :]],
                      dim=1)

    def dist_to(index: Tensor) -> Tensor:
        # [S, M] point indices -> [S, M, P] squared distances, exactly 0 to the point itself.
        c = y_aug.gather(2, index[:, None, :].expand(-1, d + 2, -1)).transpose(1, 2)
        c = torch.cat([c[:, :, :d] * -2.0, c[:, :, d + 1:], c[:, :, d:d + 1]], dim=2)
        out = torch.bmm(c, y_aug)
        return out.clamp_(min=0).scatter_(2, index[..., None], 0.0)

    centers = torch.zeros(s, restarts, num_clusters, dtype=torch.long)
    alive = torch.zeros(s, restarts, num_clusters, dtype=torch.bool)
    wr = w[:, None, :].expand(s, restarts, p)
    first, total = _sample(wr, draws[None, :, :1].expand(s, restarts, 1))
    centers[:, :, 0], alive[:, :, 0] = first[..., 0], total > 0
    closest = dist_to(first[..., 0])
    for j in range(1, num_clusters):
        step = draws[None, :, 1 + (j - 1) * trials:1 + j * trials]
        cand, total = _sample(wr * closest, step.expand(s, restarts, trials))
        alive[:, :, j] = total > 0
        merged = dist_to(cand.view(s, -1)).view(s, restarts, trials, p)
        torch.minimum(merged, closest[:, :, None, :], out=merged)
        potential = torch.bmm(merged.view(s, -1, p), w[:, :, None]).view(s, restarts, trials)
        best = potential.argmin(dim=2, keepdim=True)
        centers[:, :, j] = cand.gather(2, best)[..., 0]
        if j + 1 < num_clusters:
            closest = merged.gather(2, best[..., None].expand(s, restarts, 1, p))[:, :, 0]
    return centers, alive


def _relocate_empty(yw: Tensor, stats: Tensor, alive: Tensor, dist: Tensor,
                    onehot: Tensor) -> None:
    """Move every emptied alive cluster onto the farthest positive-weight point, in place.

    Args:
        yw: ``[B, P, d + 1]`` weighted points and, last, weights.
        stats: ``[B, J, d + 1]`` weighted cluster sums and, last, weights (updated).
        alive: ``[B, J]`` bool (updated: False where no point is left to take).
        dist: ``[B, P]`` squared distance of each point to its centroid.
        onehot: ``[B, J, P]`` assignment of each point (updated).
    """
    empty = alive & (stats[:, :, -1] <= 0)
    if not bool(empty.any()):
        return
    # Emptied clusters are rare: handle the few (item, cluster) pairs one at a time.
    free = dist.masked_fill(yw[:, :, -1] <= 0, -1.0)
    for row, slot in torch.nonzero(empty).tolist():
        far = int(free[row].argmax())
        if float(free[row, far]) <= 0:
            alive[row, slot] = False
            continue
        stats[row] -= onehot[row, :, far, None] * yw[row, far]
        stats[row, slot] = yw[row, far]
        onehot[row, :, far] = 0.0
        onehot[row, slot, far] = 1.0
        free[row, far] = -1.0


def _lloyd(y: Tensor, w: Tensor, centers: Tensor, alive: Tensor, max_iter: int, tol: float,
           restarts: int) -> tuple[Tensor, Tensor]:
    """Lloyd iterations of ``B = S * R`` independent problems (one per scenario and restart).

    The minimum over clusters is ``J - 1`` elementwise minima of ``[B, P]`` slices and the
    assignment a comparison against it (a point tied between clusters splits its weight).
    An item is done once an iteration lowers its inertia by at most ``tol`` (relative), or,
    from the first update on, once its inertia exceeds the best of its scenario's restarts by
    more than ``_PRUNE_MARGIN`` (such a restart practically never wins: on the benchmark
    workload the pruning changes the mean inertia by 0.04 % and saves a third of the
    iterations); done items leave the batch in groups (fewer copies).

    Args:
        y: ``[S, P, d]`` points (shared by a scenario's restarts).
        w: ``[S, P]`` weights.
        centers: ``[B, J, d]`` initial centroids.
        alive: ``[B, J]`` bool (updated in place).
        max_iter: Iterations at most.
        tol: Relative inertia decrease below which an item has converged.
        restarts: Consecutive items per scenario (item ``s * R + r``).

    Returns:
        ``centers [B, J, d]`` and ``inertia [B]`` of those centroids.
    """
    s, p, d = y.shape
    b = len(centers)
    num_clusters = alive.shape[1]
    out_centers = centers.clone()
    out_inertia = torch.zeros(b, dtype=y.dtype)
    index = torch.arange(b)
    items = index // restarts
    yw = torch.cat([y * w[:, :, None], w[:, :, None]], dim=2).index_select(0, items)
    # [y^T; 1], so that one bmm with [-2 c, |c|^2] gives |c|^2 - 2 c.y (no bias copy).
    yt = torch.cat([y.transpose(1, 2), torch.ones(s, 1, p, dtype=y.dtype)], dim=1
                   ).index_select(0, items)
    sq = (y * y).sum(dim=2).index_select(0, items)
    w_total = w.sum(dim=1).index_select(0, items)
    al = alive.clone()
    prev = torch.full((b,), math.inf, dtype=y.dtype)
    done = torch.zeros(b, dtype=torch.bool)
    for it in range(max_iter + 1):
        n = len(index)
        norm = (centers * centers).sum(dim=2, keepdim=True).masked_fill_(~al[..., None],
                                                                         math.inf)
        score = torch.bmm(torch.cat([centers * -2.0, norm], dim=2), yt)
        low = torch.minimum(score[:, 0], score[:, 1]) if num_clusters > 1 else score[:, 0]
        for j in range(2, num_clusters):
            torch.minimum(low, score[:, j], out=low)
        dist = (low + sq).clamp_(min=0)
        inertia = torch.bmm(dist[:, None, :], yw[:, :, d:])[:, 0, 0]
        # Items without any centroid (all weights 0) have a NaN inertia: done too.
        done |= (prev - inertia <= tol * inertia) | ~torch.isfinite(inertia)
        if it and restarts > 1:
            group = index // restarts
            best = torch.full((b // restarts,), math.inf, dtype=y.dtype).scatter_reduce_(
                0, group, inertia, "amin")
            done |= inertia > best[group] * (1 + _PRUNE_MARGIN)
        if it == max_iter:
            done[:] = True
        n_done = int(done.sum())
        if n_done == n:
            out_centers[index], out_inertia[index], alive[index] = centers, inertia, al
            break
        # One-hot assignment in place: 1 where a centroid attains the minimum.
        onehot = torch.le(score, low[:, None, :], out=score)
        stats = torch.bmm(onehot, yw)
        tied = torch.nonzero(stats[:, :, -1].sum(dim=1) > w_total * (1 + 1e-5))[:, 0]
        if len(tied):
            # A point at equal distance from two centroids counts half in each.
            share = onehot[tied] / onehot[tied].sum(dim=1, keepdim=True).clamp_min(1)
            onehot[tied], stats[tied] = share, torch.bmm(share, yw[tied])
        _relocate_empty(yw, stats, al, dist, onehot)
        weight = stats[:, :, -1:]
        new = torch.where(al[:, :, None] & (weight > 0),
                          stats[:, :, :-1] / weight.clamp_min(1e-30), centers)
        if n_done >= (1 - _COMPACT_BELOW) * n:
            # Done items keep the centroids their inertia belongs to; the rest go on alone.
            fin, keep = torch.nonzero(done)[:, 0], torch.nonzero(~done)[:, 0]
            out_centers[index[fin]], out_inertia[index[fin]] = centers[fin], inertia[fin]
            alive[index[fin]] = al[fin]
            index, yw, yt, sq, w_total = (t.index_select(0, keep)
                                          for t in (index, yw, yt, sq, w_total))
            new, al, inertia, done = (t.index_select(0, keep) for t in (new, al, inertia, done))
        centers, prev = new, inertia
    return out_centers, out_inertia


def _cluster_sums(x: Tensor, w: Tensor, labels: Tensor, num_clusters: int
                  ) -> tuple[Tensor, Tensor]:
    """Weighted sums ``[S, J, D]`` and weights ``[S, J]`` of the clusters of ``labels``."""
    onehot = torch.zeros(labels.shape[0], num_clusters, labels.shape[1], dtype=x.dtype)
    onehot.scatter_(1, labels[:, None, :], w[:, None, :])
    return torch.bmm(onehot, x), onehot.sum(dim=2)


def _revive(x: Tensor, w: Tensor, labels: Tensor, alive: Tensor, centers: Tensor,
            eps: Tensor, rows: Tensor) -> Tensor:
    """Give each dead slot of ``rows`` the point farthest from its centroid, if one is off it.

    Args:
        x: ``[S, P, D]`` points.
        w: ``[S, P]`` weights.
        labels: ``[S, P]`` clusters (updated).
        alive: ``[S, J]`` bool (updated).
        centers: ``[S, J, D]`` centroids of ``labels``.
        eps: ``[S]`` squared distance (m^2) up to which a point sits on its centroid.
        rows: ``[S]`` bool, the scenarios to consider.

    Returns:
        ``[S]`` bool, the scenarios changed.
    """
    changed = torch.zeros(len(w), dtype=torch.bool)
    todo = torch.nonzero(rows & (~alive).any(dim=1) & (w > 0).any(dim=1))[:, 0]
    if not len(todo):
        return changed
    # Exact differences: a point alone in its cluster is at distance ~0, not ~1e-13.
    own = centers[todo].gather(1, labels[todo][..., None].expand(-1, -1, x.shape[2]))
    off = (x[todo] - own).square().sum(dim=2)
    off = off.masked_fill_((w[todo] <= 0) | (off <= eps[todo, None]), -1.0)
    dead = ~alive[todo]
    for _ in range(alive.shape[1]):
        far = off.max(dim=1)
        take = dead.any(dim=1) & (far.values > 0)
        if not bool(take.any()):
            break
        sel = torch.nonzero(take)[:, 0]
        slot = dead[sel].float().argmax(dim=1)
        labels[todo[sel], far.indices[sel]] = slot
        alive[todo[sel], slot] = True
        dead[sel, slot] = False
        off[sel, far.indices[sel]] = -1.0
        changed[todo[sel]] = True
    return changed


def _polish(x: Tensor, w: Tensor, labels: Tensor, alive: Tensor, eps: Tensor,
            on_point: Tensor, max_iter: int, hartigan_moves: bool = True
            ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Lloyd and Hartigan steps on one solution per scenario, until neither helps.

    Each step either reassigns the points that have a strictly nearer centroid (Lloyd), or,
    at a Lloyd fixed point, makes the single-point move that lowers the inertia most
    (Hartigan: moving point ``i`` of weight ``v`` from cluster ``a`` to ``b`` changes it by
    ``v W_b / (W_b + v) |x_i - c_b|^2 - v W_a / (W_a - v) |x_i - c_a|^2``, which can be
    negative at a Lloyd fixed point), or fills a dead slot with the farthest point.

    Args:
        x: ``[S, P, D]`` centred points, metres.
        w: ``[S, P]`` weights.
        labels: ``[S, P]`` initial clusters (weight-0 points: any).
        alive: ``[S, J]`` bool.
        eps: ``[S]`` round-off allowance, m^2: smaller changes do not count.
        on_point: ``[S]`` squared distance, m^2, up to which a point sits on its centroid
            (a dead slot is filled only with a point farther off its centroid).
        max_iter: Steps at most.
        hartigan_moves: Whether to make Hartigan moves (else Lloyd steps and revivals only).

    Returns:
        The final ``labels [S, P]``, ``alive [S, J]``, and the clusters' weighted sums
        ``[S, J, D]`` and weights ``[S, J]``.
    """
    labels, alive = labels.clone(), alive.clone()
    num_clusters = alive.shape[1]
    out_sums = torch.zeros(len(w), num_clusters, x.shape[2], dtype=x.dtype)
    out_weight = torch.zeros(len(w), num_clusters, dtype=x.dtype)
    index = torch.arange(len(w))
    dim = x.shape[2]
    # [x, 1, |x|^2]: one bmm gives cluster sums with their weights, and one with
    # [-2 c, |c|^2, 1] the squared distances (no bias tensors).
    xs = torch.cat([x, torch.ones_like(x[..., :1]), x.square().sum(dim=2, keepdim=True)], dim=2)
    ws, ls, al, ep, op = w, labels.clone(), alive.clone(), eps, on_point
    for _ in range(max_iter):
        n = len(index)
        onehot = torch.zeros(n, num_clusters, xs.shape[1], dtype=x.dtype)
        stats = torch.bmm(onehot.scatter_(1, ls[:, None, :], ws[:, None, :]), xs)
        sums, weight = stats[:, :, :dim], stats[:, :, dim]
        al &= weight > 0
        centers = sums / weight.clamp_min(1e-300)[:, :, None]
        c_aug = torch.cat([centers * -2.0, centers.square().sum(dim=2, keepdim=True),
                           torch.ones_like(weight[..., None])], dim=2)
        d2 = torch.bmm(xs, c_aug.transpose(1, 2)).clamp_(min=0)
        d2.masked_fill_(~al[:, None, :], math.inf)
        own_d = d2.gather(2, ls[..., None])[..., 0]
        near = d2.min(dim=2)
        step = (near.values < own_d - ep[:, None]) & (ws > 0)
        lloyd = step.any(dim=1)
        new = torch.where(step, near.indices, ls)
        hartigan = torch.zeros_like(lloyd)
        if hartigan_moves:
            own_w = weight.gather(1, ls)
            alone = own_w - ws <= 1e-12 * own_w
            leave = ws * own_w / (own_w - ws).clamp_min(1e-300) * own_d
            gain = ws[:, :, None] * weight[:, None, :] / (weight[:, None, :] + ws[:, :, None])
            gain.mul_(d2).sub_(leave[:, :, None])
            gain.masked_fill_((alone | (ws <= 0))[:, :, None], math.inf)
            gain.scatter_(2, ls[..., None], math.inf)
            best = gain.view(n, -1).min(dim=1)
            hartigan = ~lloyd & (best.values < -ep * weight.sum(dim=1))
            rows = torch.nonzero(hartigan)[:, 0]
            new[rows, best.indices[rows] // num_clusters] = best.indices[rows] % num_clusters
        revived = _revive(xs[:, :, :dim], ws, new, al, centers, op, ~lloyd & ~hartigan)
        ls = new
        changed = lloyd | hartigan | revived
        n_changed = int(changed.sum())
        if n_changed < _COMPACT_BELOW * n:
            # Unchanged rows are final, with the sums just computed from their labels.
            labels[index], alive[index] = ls, al
            final = index[~changed]
            out_sums[final], out_weight[final] = sums[~changed], weight[~changed]
            if not n_changed:
                break
            keep = torch.nonzero(changed)[:, 0]
            index, xs, ws, ls, al, ep, op = (t.index_select(0, keep)
                                             for t in (index, xs, ws, ls, al, ep, op))
    else:
        labels[index] = ls
        out_sums[index], out_weight[index] = _cluster_sums(xs[:, :, :dim], ws, ls,
                                                           num_clusters)
        alive[index] = al & (out_weight[index] > 0)
    return labels, alive, out_sums, out_weight


def weighted_kmeans(traj_xy_m: np.ndarray, weights: np.ndarray, num_clusters: int, *,
                    restarts: int = 10, max_iter: int = 100, tol: float = 1e-4,
                    seed: int = 0, batch_size: int = 256) -> ClusterResult:
    """Weighted k-means of every scenario's trajectories, scenarios batched.

    Args:
        traj_xy_m: ``[S, P, T, 2]`` trajectories, metres (any common frame per scenario).
        weights: ``[S, P]`` weights >= 0; 0 marks an absent point. Relative per scenario
            (a weight at most ``1e-30`` of its scenario's total counts as 0); the inertia is
            in the weights as given.
        num_clusters: ``J``.
        restarts: Seedings per scenario (sklearn's ``n_init``); the lowest inertia wins.
        max_iter: Lloyd iterations at most (and polish steps at most).
        tol: A restart has converged once an iteration lowers its inertia by at most this
            share.
        seed: Seed of the seeding draws.
        batch_size: Scenarios per internal batch: a speed knob (small batches stay in the
            CPU caches); results do not depend on it.

    Returns:
        Targets by decreasing confidence, see :class:`ClusterResult`.

    Raises:
        ConfigError: ``num_clusters``, ``restarts``, ``max_iter`` or ``batch_size`` below 1,
            or ``tol`` < 0.
        InvalidValueError: Bad shapes, NaN/inf, or negative weights.
    """
    s, p, t = check_cluster_inputs(traj_xy_m, weights, num_clusters)
    if restarts < 1 or max_iter < 1 or batch_size < 1 or not tol >= 0:
        raise ConfigError(f"restarts={restarts}, max_iter={max_iter}, tol={tol}, "
                          f"batch_size={batch_size}: expected restarts, max_iter and "
                          "batch_size >= 1 and tol >= 0")
    j = num_clusters
    with torch.inference_mode():
        if s == 0 or p == 0:
            return ordered_result(torch.zeros(s, j, 2 * t), torch.zeros(s, j),
                                  torch.zeros(s, j, dtype=torch.bool),
                                  torch.full((s, p), -1, dtype=torch.long),
                                  torch.zeros(s, dtype=torch.float64), t)
        x = torch.from_numpy(np.ascontiguousarray(traj_xy_m, np.float32).reshape(s, p, -1))
        given = torch.from_numpy(np.ascontiguousarray(weights, np.float64))
        gen = torch.Generator().manual_seed(seed)
        draws = torch.rand(restarts, 1 + (j - 1) * _trials(j), generator=gen)
        parts = [_kmeans_batch(x[a:a + batch_size], given[a:a + batch_size], j, restarts,
                               max_iter, tol, draws) for a in range(0, s, batch_size)]
    if len(parts) == 1:
        return parts[0]
    return ClusterResult(**{f.name: np.concatenate([getattr(r, f.name) for r in parts])
                            for f in fields(ClusterResult)})


def _kmeans_batch(x: Tensor, given: Tensor, j: int, restarts: int, max_iter: int, tol: float,
                  draws: Tensor) -> ClusterResult:
    """:func:`weighted_kmeans` of one batch: ``x [S, P, D]`` float32, ``given [S, P]``."""
    s, p, d = x.shape
    t = d // 2
    # Weights are relative; one below 1e-30 of its scenario's total counts as absent.
    given = given.masked_fill(given <= _MIN_WEIGHT * given.sum(dim=1, keepdim=True), 0.0)
    order, merged, leader = _canonical_order(x, given)
    # Scaled to sum 1 (tiny weights would underflow float32).
    scale = merged.sum(dim=1, keepdim=True)
    w64 = torch.where(scale > 0, merged / scale.clamp_min(1e-300), 0.0)
    x = x.gather(1, order[..., None].expand_as(x))
    given = given.gather(1, order)
    w = w64.float()
    # Centre each scenario in float64 (float32 would merge points an ulp of the mean apart).
    x64 = x.double()
    mean = torch.bmm(w64[:, None, :], x64)
    x64 -= mean
    y = _project(x64)
    seeds, alive = _seed_centers(y, w, j, draws)
    # Every (scenario, restart) pair is one item of the Lloyd batch: item s * R + r.
    alive = alive.view(s * restarts, j)
    centers = y.gather(1, seeds.view(s, restarts * j, 1).expand(-1, -1, y.shape[2]))
    centers, inertia = _lloyd(y, w, centers.view(s * restarts, j, -1), alive, max_iter, tol,
                              restarts)
    pick = torch.arange(s) * restarts + inertia.view(s, restarts).argmin(dim=1)
    c_best, a_best = centers[pick], alive[pick]
    score = torch.baddbmm((c_best * c_best).sum(dim=2)[:, None, :], y,
                          c_best.transpose(1, 2), alpha=-2.0)
    labels = score.masked_fill_(~a_best[:, None, :], math.inf).argmin(dim=2)
    # Polish in float64 where it is cheap (projected), then settle in all D dimensions.
    sq64 = x64.square().sum(dim=2)
    eps = _POLISH_EPS * (w64 * sq64).sum(dim=1) + 1e-20
    # Exact float64 differences: a point is on its centroid up to float64 round-off.
    on_point = 1e-24 * (1 + sq64.amax(dim=1))
    labels, a_best, _, _ = _polish(y.double(), w64, labels, a_best, eps, on_point, max_iter)
    labels, a_best, sums, weight = _polish(x64, w64, labels, a_best, eps, on_point, max_iter,
                                           hartigan_moves=False)
    c_final = sums / weight.clamp_min(1e-300)[:, :, None]
    # sum_i w_i |x_i - c|^2 = sum_i w_i |x_i|^2 - W |c|^2 per cluster (float64, centred).
    spread = (w64 * sq64).sum(dim=1) - (weight * c_final.square().sum(dim=2)).sum(dim=1)
    inertia64 = spread.clamp_(min=0) * scale[:, 0]
    # Copies follow their first copy; labels back to the caller's order; absent get -1.
    labels = torch.where(given > 0, labels.gather(1, leader), -1)
    labels = torch.empty_like(labels).scatter_(1, order, labels)
    return ordered_result(c_final + mean, weight, a_best, labels, inertia64, t)
