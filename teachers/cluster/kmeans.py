"""Batched weighted k-means over trajectories: many scenarios per call.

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
4. Lloyd iterations of a scenario's ``R`` restarts in lockstep; a restart stops once an
   iteration lowers its inertia by at most ``tol`` (relative), once it is 10 % worse than
   its scenario's best restart, or after ``max_iter``.
5. Per scenario the restart of lowest inertia is polished in float64: in the projection,
   Lloyd steps plus Hartigan single-point moves where Lloyd is at a fixed point (they lower
   the inertia further) until neither applies; then Lloyd steps in all ``D`` dimensions until
   the assignment is stable there. Centroids, confidences and inertia come from that final
   assignment, in float64.

Steps 1, 2 and the packaging are batched tensor operations; steps 3 to 5 are per-scenario
loops compiled with numba (:mod:`teachers.cluster.kernels`): the restarts make them the
bulk of the work, and as tensor operations over many small matrices they were bound by
memory traffic and per-operation overhead (on the benchmark workload the compiled loops
made the whole call 1.85x faster, at the same inertia).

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
  and every scenario gets the same random draws. The compiled loops are serial and run
  without fast-math, so their float operations have a fixed order; the torch thread count
  changes the order of the batched reductions only, which has not changed a result in our
  checks (1 vs 2 threads).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from teachers.cluster.kernels import polish, seed_and_lloyd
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


def _trials(num_clusters: int) -> int:
    """Candidates per greedy k-means++ step (sklearn's ``2 + ln J``)."""
    return 2 + int(math.log(num_clusters))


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
        draws = torch.rand(restarts, 1 + (j - 1) * _trials(j), generator=gen).double().numpy()
        parts = [_kmeans_batch(x[a:a + batch_size], given[a:a + batch_size], j, restarts,
                               max_iter, tol, draws) for a in range(0, s, batch_size)]
    if len(parts) == 1:
        return parts[0]
    return ClusterResult(**{f.name: np.concatenate([getattr(r, f.name) for r in parts])
                            for f in fields(ClusterResult)})


def _kmeans_batch(x: Tensor, given: Tensor, j: int, restarts: int, max_iter: int, tol: float,
                  draws: np.ndarray) -> ClusterResult:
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
    best_c = np.zeros((s, j, y.shape[2]), np.float32)
    best_a = np.zeros((s, j), np.bool_)
    seed_and_lloyd(y.transpose(1, 2).contiguous().numpy(), w.numpy(), draws, j, _trials(j),
                   max_iter, tol, _PRUNE_MARGIN, best_c, best_a)
    c_best, a_best = torch.from_numpy(best_c), torch.from_numpy(best_a)
    score = torch.baddbmm((c_best * c_best).sum(dim=2)[:, None, :], y,
                          c_best.transpose(1, 2), alpha=-2.0)
    labels = score.masked_fill_(~a_best[:, None, :], math.inf).argmin(dim=2)
    # Polish in float64 where it is cheap (projected), then settle in all D dimensions.
    sq64 = x64.square().sum(dim=2)
    eps = _POLISH_EPS * (w64 * sq64).sum(dim=1) + 1e-20
    # Exact float64 differences: a point is on its centroid up to float64 round-off.
    on_point = 1e-24 * (1 + sq64.amax(dim=1))
    labels_np, alive_np = labels.numpy().copy(), a_best.numpy().copy()
    w_np, eps_np, on_np = w64.numpy(), eps.numpy(), on_point.numpy()
    weight_np = np.zeros((s, j))
    polish(y.double().transpose(1, 2).contiguous().numpy(), w_np, labels_np, alive_np, eps_np,
           on_np, max_iter, True, np.zeros((s, j, y.shape[2])), weight_np)
    sums_np = np.zeros((s, j, d))
    polish(x64.transpose(1, 2).contiguous().numpy(), w_np, labels_np, alive_np, eps_np, on_np,
           max_iter, False, sums_np, weight_np)
    labels, a_best = torch.from_numpy(labels_np), torch.from_numpy(alive_np)
    sums, weight = torch.from_numpy(sums_np), torch.from_numpy(weight_np)
    c_final = sums / weight.clamp_min(1e-300)[:, :, None]
    # sum_i w_i |x_i - c|^2 = sum_i w_i |x_i|^2 - W |c|^2 per cluster (float64, centred).
    spread = (w64 * sq64).sum(dim=1) - (weight * c_final.square().sum(dim=2)).sum(dim=1)
    inertia64 = spread.clamp_(min=0) * scale[:, 0]
    # Copies follow their first copy; labels back to the caller's order; absent get -1.
    labels = torch.where(given > 0, labels.gather(1, leader), -1)
    labels = torch.empty_like(labels).scatter_(1, order, labels)
    return ordered_result(c_final + mean, weight, a_best, labels, inertia64, t)
