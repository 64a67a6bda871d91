"""Compiled per-scenario loops of the batched k-means: greedy k-means++ seeding and Lloyd.

:mod:`teachers.cluster.kmeans` owns the algorithm; this module owns its two hot loops, the
only parts whose cost grows with the number of restarts. Written for numba (nopython, serial,
no fastmath, so every float operation runs in a fixed order and results are bit-reproducible);
compiled on first use (about 20 s) and cached on disk: next to this file, in numba's
per-user cache where the package directory is read-only, or in ``NUMBA_CACHE_DIR``.
``python -P -m teachers.cluster.kernels`` compiles them ahead (the Dockerfile does; ``-P`` keeps a
source checkout in the working directory off ``sys.path``, so the installed package is compiled).

Layout: the points of one scenario are ``y [d, P]`` (dimension-major), so the innermost loops
run over the ``P`` points with unit stride and vectorise. Distances are squared Euclidean,
computed from differences in float32; sums (potentials, inertias, cluster sums) in float64.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["polish", "seed_and_lloyd", "warm_up"]


@numba.njit(cache=True, nogil=True)
def _search(cdf: np.ndarray, uniform: float) -> int:  # pragma: no cover
    """Inverse CDF: the first index whose running sum ``cdf [P]`` exceeds ``u * cdf[-1]``."""
    target = uniform * cdf[cdf.shape[0] - 1]
    for i in range(cdf.shape[0]):
        if cdf[i] > target:
            return i
    return cdf.shape[0] - 1


@numba.njit(cache=True, nogil=True)
def _argmax(values: np.ndarray) -> int:  # pragma: no cover
    """Index of the first largest of ``values [P]``."""
    best = 0
    for i in range(1, values.shape[0]):
        if values[i] > values[best]:
            best = i
    return best


@numba.njit(cache=True, nogil=True)
def _sq_dist(y: np.ndarray, center: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """``out [P]`` = squared distances of the points ``y [d, P]`` to ``center [d]``."""
    out[:] = 0.0
    for k in range(y.shape[0]):
        v = center[k]
        for i in range(y.shape[1]):
            diff = y[k, i] - v
            out[i] += diff * diff


@numba.njit(cache=True, nogil=True)
def _pairwise(y: np.ndarray, out: np.ndarray, point: np.ndarray) -> None:  # pragma: no cover
    """``out [P, P]`` = squared distances between the points ``y [d, P]`` (0 on the diagonal).

    ``point [d]`` is scratch space.
    """
    for c in range(y.shape[1]):
        point[:] = y[:, c]
        _sq_dist(y, point, out[c])
        out[c, c] = 0.0


@numba.njit(cache=True, nogil=True)
def _seed(y: np.ndarray, w: np.ndarray, draws: np.ndarray, trials: int,
          centers: np.ndarray, alive: np.ndarray, pair: np.ndarray, closest: np.ndarray,
          cdf: np.ndarray, cdf_w: np.ndarray, point: np.ndarray) -> None:  # pragma: no cover
    """Greedy k-means++ seeding of every restart of one scenario (see ``seed_and_lloyd``)."""
    restarts, num_clusters, d = centers.shape
    p = y.shape[1]
    _pairwise(y, pair, point)
    total = 0.0
    for i in range(p):
        total += w[i]
        cdf_w[i] = total
    for r in range(restarts):
        first = _search(cdf_w, draws[r, 0])
        alive[r, 0] = total > 0
        for k in range(d):
            centers[r, 0, k] = y[k, first]
        closest[:] = pair[first]
        for j in range(1, num_clusters):
            acc = 0.0
            for i in range(p):
                acc += w[i] * closest[i]
                cdf[i] = acc
            alive[r, j] = acc > 0
            best_potential = np.inf
            best = -1
            for t in range(trials):
                cand = _search(cdf, draws[r, 1 + (j - 1) * trials + t])
                row = pair[cand]
                potential = 0.0
                for i in range(p):
                    potential += w[i] * min(row[i], closest[i])
                if best < 0 or potential < best_potential:
                    best_potential, best = potential, cand
            for k in range(d):
                centers[r, j, k] = y[k, best]
            row = pair[best]
            for i in range(p):
                closest[i] = min(row[i], closest[i])


@numba.njit(cache=True, nogil=True)
def _assign(y: np.ndarray, w: np.ndarray, centers: np.ndarray, alive: np.ndarray,
            acc: np.ndarray, low: np.ndarray, label: np.ndarray,
            tied: np.ndarray) -> float:  # pragma: no cover
    """Nearest alive centroid of each point; returns the inertia (inf without centroids).

    ``low [P]`` gets each point's squared distance to its nearest centroid, ``label [P]`` the
    first such centroid and ``tied [P]`` whether another one is at the same distance.
    """
    num_clusters, d = centers.shape
    p = y.shape[1]
    low[:] = np.inf
    label[:] = -1
    tied[:] = False
    for j in range(num_clusters):
        if not alive[j]:
            continue
        _sq_dist(y, centers[j], acc)
        for i in range(p):
            a = acc[i]
            nearer = a < low[i]
            tied[i] = (tied[i] or a == low[i]) and not nearer
            label[i] = j if nearer else label[i]
            low[i] = a if nearer else low[i]
    inertia = 0.0
    for i in range(p):
        if w[i] > 0:
            inertia += w[i] * low[i]
    return inertia


@numba.njit(cache=True, nogil=True)
def _members(y: np.ndarray, centers: np.ndarray, alive: np.ndarray, i: int, low: float,
             out: np.ndarray) -> int:  # pragma: no cover
    """Mark in ``out [J]`` every alive centroid at distance ``low`` of point ``i``; count."""
    count = 0
    for j in range(centers.shape[0]):
        out[j] = False
        if not alive[j]:
            continue
        acc = np.float32(0.0)
        for k in range(centers.shape[1]):
            diff = y[k, i] - centers[j, k]
            acc += diff * diff
        if acc == low:
            out[j] = True
            count += 1
    return count


@numba.njit(cache=True, nogil=True)
def _update(y: np.ndarray, w: np.ndarray, centers: np.ndarray, alive: np.ndarray,
            low: np.ndarray, label: np.ndarray, tied: np.ndarray, sums: np.ndarray,
            weight: np.ndarray, free: np.ndarray, member: np.ndarray) -> None:  # pragma: no cover
    """One Lloyd update of one restart's ``centers [J, d]`` from the assignment.

    A point tied between clusters counts in each with an equal share of its weight. An alive
    cluster left without weight takes the positive-weight point farthest from its centroid
    (sklearn's rule), or dies when no point is off its centroid.
    """
    num_clusters, d = centers.shape
    p = y.shape[1]
    sums[:] = 0.0
    weight[:] = 0.0
    for i in range(p):
        if w[i] <= 0:
            free[i] = -1.0
            continue
        free[i] = low[i]
        if not tied[i]:
            j = label[i]
            weight[j] += w[i]
            for k in range(d):
                sums[j, k] += w[i] * y[k, i]
            continue
        share = w[i] / _members(y, centers, alive, i, low[i], member)
        for j in range(num_clusters):
            if member[j]:
                weight[j] += share
                for k in range(d):
                    sums[j, k] += share * y[k, i]
    for j in range(num_clusters):
        if not alive[j] or weight[j] > 0:
            continue
        far = _argmax(free)
        if free[far] <= 0:
            alive[j] = False
            continue
        if tied[far]:
            share = w[far] / _members(y, centers, alive, far, low[far], member)
        else:
            member[:] = False
            member[label[far]] = True
            share = w[far]
        for m in range(num_clusters):
            if member[m]:
                weight[m] -= share
                for k in range(d):
                    sums[m, k] -= share * y[k, far]
        weight[j] = w[far]
        for k in range(d):
            sums[j, k] = w[far] * y[k, far]
        free[far] = -1.0
    for j in range(num_clusters):
        if alive[j] and weight[j] > 0:
            for k in range(d):
                centers[j, k] = sums[j, k] / weight[j]


@numba.njit(cache=True, nogil=True)
def seed_and_lloyd(y: np.ndarray, w: np.ndarray, draws: np.ndarray, num_clusters: int,
                   trials: int, max_iter: int, tol: float, prune_margin: float,
                   best_centers: np.ndarray, best_alive: np.ndarray) -> None:  # pragma: no cover
    """Seeding and Lloyd iterations of every restart of every scenario; keeps the best.

    Per scenario and restart ``r``: greedy k-means++ seeding (first centre drawn with
    probability ``w``, then ``trials`` candidates drawn with probability ``w * D^2``, the one
    lowering the potential most kept; the uniforms are ``draws[r]``, the same for every
    scenario), then Lloyd iterations. The restarts of a scenario advance in lockstep; a
    restart stops once an iteration lowers its inertia by at most ``tol`` (relative), once,
    from the first update on, its inertia exceeds the scenario's best current inertia by more
    than ``prune_margin`` (relative), or after ``max_iter`` updates. Its result is the
    centroids whose inertia was measured last; the restart of lowest inertia wins (the first
    on ties).

    Args:
        y: ``[S, d, P]`` float32 points, dimension-major.
        w: ``[S, P]`` float32 weights (0 = absent point).
        draws: ``[R, 1 + (J - 1) * trials]`` float64 uniforms in [0, 1).
        num_clusters: ``J``.
        trials: Candidates per seeding step.
        max_iter: Lloyd updates at most.
        tol: Relative inertia decrease below which a restart has converged.
        prune_margin: Relative excess over the best restart beyond which a restart stops.
        best_centers: ``[S, J, d]`` float32 output, the winning restart's centroids.
        best_alive: ``[S, J]`` bool output, its clusters that exist.
    """
    s_count, d, p = y.shape
    restarts = draws.shape[0]
    centers = np.zeros((restarts, num_clusters, d), np.float32)
    alive = np.zeros((restarts, num_clusters), np.bool_)
    out_centers = np.zeros((restarts, num_clusters, d), np.float32)
    out_alive = np.zeros((restarts, num_clusters), np.bool_)
    out_inertia = np.zeros(restarts)
    inertia = np.zeros(restarts)
    prev = np.zeros(restarts)
    done = np.zeros(restarts, np.bool_)
    low = np.zeros((restarts, p), np.float32)
    label = np.zeros((restarts, p), np.int64)
    tied = np.zeros((restarts, p), np.bool_)
    acc = np.zeros(p, np.float32)
    member = np.zeros(num_clusters, np.bool_)
    pair = np.zeros((p, p), np.float32)
    closest = np.zeros(p, np.float32)
    cdf = np.zeros(p)
    cdf_w = np.zeros(p)
    point = np.zeros(d, np.float32)
    sums = np.zeros((num_clusters, d))
    weight = np.zeros(num_clusters)
    free = np.zeros(p, np.float32)
    for s in range(s_count):
        ys, ws = y[s], w[s]
        _seed(ys, ws, draws, trials, centers, alive, pair, closest, cdf, cdf_w, point)
        prev[:] = np.inf
        done[:] = False
        for it in range(max_iter + 1):
            for r in range(restarts):
                if not done[r]:
                    inertia[r] = _assign(ys, ws, centers[r], alive[r], acc, low[r], label[r],
                                         tied[r])
            best = np.inf
            for r in range(restarts):
                value = out_inertia[r] if done[r] else inertia[r]
                best = min(best, value)
            remaining = 0
            for r in range(restarts):
                if done[r]:
                    continue
                value = inertia[r]
                stop = (not np.isfinite(value) or prev[r] - value <= tol * value
                        or it == max_iter
                        or (it > 0 and restarts > 1 and value > best * (1 + prune_margin)))
                if stop:
                    done[r] = True
                    out_centers[r] = centers[r]
                    out_alive[r] = alive[r]
                    out_inertia[r] = value
                else:
                    remaining += 1
            if remaining == 0:
                break
            for r in range(restarts):
                if not done[r]:
                    _update(ys, ws, centers[r], alive[r], low[r], label[r], tied[r], sums,
                            weight, free, member)
                    prev[r] = inertia[r]
        pick = 0
        for r in range(1, restarts):
            if out_inertia[r] < out_inertia[pick]:
                pick = r
        best_centers[s] = out_centers[pick]
        best_alive[s] = out_alive[pick]


@numba.njit(cache=True, nogil=True)
def _cluster_sums(x: np.ndarray, w: np.ndarray, labels: np.ndarray, sums: np.ndarray,
                  weight: np.ndarray) -> None:  # pragma: no cover
    """``sums [J, D]`` and ``weight [J]`` of the positive-weight points of each cluster."""
    sums[:] = 0.0
    weight[:] = 0.0
    for i in range(x.shape[1]):
        if w[i] > 0:
            j = labels[i]
            weight[j] += w[i]
            for k in range(x.shape[0]):
                sums[j, k] += w[i] * x[k, i]


@numba.njit(cache=True, nogil=True)
def _polish_one(x: np.ndarray, w: np.ndarray, labels: np.ndarray, alive: np.ndarray,
                eps: float, on_point: float, max_iter: int, hartigan: bool,
                sums: np.ndarray, weight: np.ndarray, d2: np.ndarray,
                centers: np.ndarray, off: np.ndarray) -> None:  # pragma: no cover
    """:func:`polish` of one scenario: ``x [D, P]``, ``labels [P]`` and ``alive [J]`` updated."""
    dim, p = x.shape
    num_clusters = alive.shape[0]
    final = False
    for _ in range(max_iter):
        _cluster_sums(x, w, labels, sums, weight)
        total = 0.0
        for j in range(num_clusters):
            alive[j] = alive[j] and weight[j] > 0
            total += weight[j]
            d2[j, :] = np.inf
            if not alive[j]:
                continue
            for k in range(dim):
                centers[j, k] = sums[j, k] / weight[j]
            _sq_dist(x, centers[j], d2[j])
        # Lloyd: every point with a strictly nearer centroid moves.
        moved = False
        for i in range(p):
            if w[i] <= 0:
                continue
            own = d2[labels[i], i]
            near = labels[i]
            for j in range(num_clusters):
                if d2[j, i] < d2[near, i]:
                    near = j
            if d2[near, i] < own - eps:
                labels[i] = near
                moved = True
        if moved:
            continue
        if hartigan:
            # The single move lowering the inertia most, if it lowers it by more than eps.
            best, best_i, best_j = np.inf, -1, -1
            for i in range(p):
                a = labels[i]
                own_w = weight[a]
                if w[i] <= 0 or own_w - w[i] <= 1e-12 * own_w:
                    continue
                leave = w[i] * own_w / max(own_w - w[i], 1e-300) * d2[a, i]
                for j in range(num_clusters):
                    if j == a or not alive[j]:
                        continue
                    gain = w[i] * weight[j] / (weight[j] + w[i]) * d2[j, i] - leave
                    if gain < best:
                        best, best_i, best_j = gain, i, j
            if best_i >= 0 and best < -eps * total:
                labels[best_i] = best_j
                continue
        # A dead slot takes the point farthest from its centroid, if one is off it.
        revived = False
        for i in range(p):
            off[i] = -1.0
            if w[i] > 0:
                dist = d2[labels[i], i]
                off[i] = dist if dist > on_point else -1.0
        for j in range(num_clusters):
            if alive[j]:
                continue
            far = _argmax(off)
            if off[far] <= 0:
                break
            labels[far] = j
            alive[j] = True
            off[far] = -1.0
            revived = True
        if revived:
            continue
        final = True
        break
    if not final:
        _cluster_sums(x, w, labels, sums, weight)
        for j in range(num_clusters):
            alive[j] = alive[j] and weight[j] > 0


@numba.njit(cache=True, nogil=True)
def polish(x: np.ndarray, w: np.ndarray, labels: np.ndarray, alive: np.ndarray,
           eps: np.ndarray, on_point: np.ndarray, max_iter: int, hartigan: bool,
           sums: np.ndarray, weight: np.ndarray) -> None:  # pragma: no cover
    """Lloyd and Hartigan steps on one solution per scenario, until neither helps.

    Each step either moves every point that has a strictly nearer centroid (by more than
    ``eps``; Lloyd), or, at a Lloyd fixed point, makes the single-point move that lowers the
    inertia most (Hartigan: moving point ``i`` of weight ``v`` from cluster ``a`` to ``b``
    changes it by ``v W_b / (W_b + v) |x_i - c_b|^2 - v W_a / (W_a - v) |x_i - c_a|^2``,
    which can be negative at a Lloyd fixed point; made when below ``-eps * W``), or fills a
    dead slot with the point farthest from its centroid. Float64 throughout.

    Args:
        x: ``[S, D, P]`` float64 points, dimension-major, metres.
        w: ``[S, P]`` float64 weights.
        labels: ``[S, P]`` int64 clusters (weight-0 points: any valid slot); updated.
        alive: ``[S, J]`` bool; updated.
        eps: ``[S]`` round-off allowance, m^2: smaller changes do not count.
        on_point: ``[S]`` squared distance, m^2, up to which a point sits on its centroid
            (a dead slot is filled only with a point farther off its centroid).
        max_iter: Steps at most.
        hartigan: Whether to make Hartigan moves (else Lloyd steps and revivals only).
        sums: ``[S, J, D]`` float64 output, the final clusters' weighted sums.
        weight: ``[S, J]`` float64 output, their weights.
    """
    s_count, dim, p = x.shape
    num_clusters = alive.shape[1]
    d2 = np.zeros((num_clusters, p))
    centers = np.zeros((num_clusters, dim))
    off = np.zeros(p)
    for s in range(s_count):
        _polish_one(x[s], w[s], labels[s], alive[s], eps[s], on_point[s], max_iter,
                    hartigan, sums[s], weight[s], d2, centers, off)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel once, on a tiny problem."""
    y = np.zeros((1, 2, 3), np.float32)
    w = np.ones((1, 3), np.float32)
    seed_and_lloyd(y, w, np.zeros((1, 2)), 2, 1, 2, 1e-4, 0.1, np.zeros((1, 2, 2), np.float32),
                   np.zeros((1, 2), np.bool_))
    polish(y.astype(np.float64), w.astype(np.float64), np.zeros((1, 3), np.int64),
           np.ones((1, 2), np.bool_), np.zeros(1), np.zeros(1), 2, True, np.zeros((1, 2, 2)),
           np.zeros((1, 2)))


if __name__ == "__main__":
    warm_up()
