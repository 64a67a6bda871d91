"""Batched weighted k-means: hand-worked tables, laws, and sklearn (NMS: test_aggregate.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sklearn.cluster import KMeans

from teachers.cluster.kmeans import ClusterResult, weighted_inertia, weighted_kmeans
from teachers.errors import ConfigError, InvalidValueError

T = 3  # steps of the hand-made trajectories


def _traj(*endpoints_x: float) -> np.ndarray:
    """``[1, P, T, 2]`` straight trajectories from the origin along x to each endpoint."""
    frac = np.arange(1, T + 1, dtype=np.float32) / T
    xy = np.zeros((1, len(endpoints_x), T, 2), np.float32)
    xy[0, :, :, 0] = np.asarray(endpoints_x, np.float32)[:, None] * frac
    return xy


def _w(*weights: float) -> np.ndarray:
    return np.asarray([weights], np.float64)


def _ensemble(rng: np.random.Generator, scenarios: int, members: int = 5, modes: int = 6,
              steps: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """A few maneuvers per scenario (speed, acceleration, yaw rate) plus member noise."""
    dt = 0.1
    v0 = rng.uniform(2.0, 15.0, (scenarios, 1, 1))
    maneuvers = 4
    acc = rng.normal(0.0, 1.2, (scenarios, maneuvers))
    yaw = rng.normal(0.0, 0.3, (scenarios, maneuvers))
    pick = rng.integers(0, rng.integers(1, maneuvers + 1, (scenarios, 1, 1)) + 1,
                        (scenarios, members, modes)).clip(max=maneuvers - 1)
    flat = pick.reshape(scenarios, -1)
    a = np.take_along_axis(acc, flat, 1).reshape(pick.shape) + rng.normal(0, 0.3, pick.shape)
    om = np.take_along_axis(yaw, flat, 1).reshape(pick.shape) + rng.normal(0, 0.03, pick.shape)
    t = np.arange(1, steps + 1) * dt
    speed = np.maximum(v0[..., None] + rng.normal(0, 0.3, pick.shape)[..., None]
                       + a[..., None] * t, 0)
    heading = om[..., None] * t
    xy = np.stack([np.cumsum(speed * np.cos(heading) * dt, -1),
                   np.cumsum(speed * np.sin(heading) * dt, -1)], -1)
    xy += rng.normal(0, 0.05, xy.shape)
    logits = rng.normal(0, 1.0, (scenarios, members, modes))
    probs = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    return (xy.reshape(scenarios, members * modes, steps, 2).astype(np.float32),
            (probs / members).reshape(scenarios, -1))


# (trajectories [1, P, T, 2], weights [1, P], J, expected endpoint x per target (by
#  confidence), expected confidences)
CASES = [
    pytest.param(_traj(10, 11, 12, 100, 101), _w(0.2, 0.2, 0.2, 0.2, 0.2), 2,
                 [11.0, 100.5], [0.6, 0.4], id="two-separated-groups"),
    pytest.param(_traj(10, 20), _w(0.75, 0.25), 1, [12.5], [1.0], id="weights-shift-centroid"),
    pytest.param(_traj(10, 20), _w(0.25, 0.75), 1, [17.5], [1.0], id="weights-shift-other-way"),
    pytest.param(_traj(5, 5, 9, 9, 30), _w(0.1, 0.1, 0.2, 0.25, 0.35), 6,
                 [9.0, 30.0, 5.0], [0.45, 0.35, 0.2], id="J-above-distinct-points"),
    pytest.param(_traj(1, 50, 80), _w(1.0, 0.0, 0.0), 3, [1.0], [1.0],
                 id="all-weight-on-one-point"),
    pytest.param(_traj(3, 3, 3), _w(0.5, 0.3, 0.2), 2, [3.0], [1.0], id="one-distinct-point"),
]


@pytest.mark.parametrize("traj, weights, j, end_x, conf", CASES)
def test_hand_worked(traj: np.ndarray, weights: np.ndarray, j: int, end_x: list[float],
                     conf: list[float]) -> None:
    res = weighted_kmeans(traj, weights, j, seed=0)
    m = len(end_x)
    assert res.mask[0].tolist() == [True] * m + [False] * (j - m)
    np.testing.assert_allclose(res.centroids_xy_m[0, :m, -1, 0], end_x, rtol=1e-5)
    np.testing.assert_allclose(res.centroids_xy_m[0, :m, :, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(res.conf[0, :m], conf, rtol=1e-5)
    assert (res.conf[0, m:] == 0).all() and (res.centroids_xy_m[0, m:] == 0).all()
    np.testing.assert_allclose(res.inertia_m2, weighted_inertia(
        traj, weights, res.centroids_xy_m, res.mask), rtol=1e-5, atol=1e-9)


def test_labels_name_targets_and_absent_points() -> None:
    traj = _traj(10, 100, 11, 500)
    res = weighted_kmeans(traj, _w(0.3, 0.4, 0.3, 0.0), 2)
    assert res.labels.tolist() == [[0, 1, 0, -1]]  # {10, 11} has 0.6, {100} 0.4


def test_zero_weight_scenario_gets_no_target() -> None:
    traj = np.concatenate([_traj(1, 2), _traj(3, 4)])
    res = weighted_kmeans(traj, np.array([[0.5, 0.5], [0.0, 0.0]]), 2)
    assert res.mask[1].tolist() == [False, False] and (res.conf[1] == 0).all()
    assert res.mask[0].tolist() == [True, True]


BAD_INPUTS = [
    pytest.param(np.full((1, 2, T, 2), np.nan, np.float32), _w(0.5, 0.5), 1,
                 InvalidValueError, id="nan-trajectory"),
    pytest.param(_traj(1, 2), _w(0.5, -0.1), 1, InvalidValueError, id="negative-weight"),
    pytest.param(_traj(1, 2), _w(0.5, np.inf), 1, InvalidValueError, id="inf-weight"),
    pytest.param(_traj(1, 2), _w(1.0), 1, InvalidValueError, id="weights-shape"),
    pytest.param(np.zeros((2, T, 2), np.float32), _w(1.0, 1.0), 1, InvalidValueError,
                 id="trajectory-rank"),
    pytest.param(_traj(1, 2), _w(0.5, 0.5), 0, ConfigError, id="J-zero"),
]


@pytest.mark.parametrize("traj, weights, j, error", BAD_INPUTS)
def test_bad_inputs_raise(traj: np.ndarray, weights: np.ndarray, j: int,
                          error: type[Exception]) -> None:
    with pytest.raises(error):
        weighted_kmeans(traj, weights, j)


@pytest.mark.parametrize("kwargs", [{"restarts": 0}, {"max_iter": 0}, {"tol": -1.0}],
                         ids=["restarts", "max_iter", "tol"])
def test_bad_parameters_raise(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        weighted_kmeans(_traj(1, 2), _w(0.5, 0.5), 1, **kwargs)  # type: ignore[arg-type]


_points = st.integers(2, 9).flatmap(lambda p: st.tuples(
    hnp.arrays(np.float32, (2, p, 2, 2), elements=st.floats(-50, 50, width=32)),
    hnp.arrays(np.float64, (2, p), elements=st.floats(0, 1)),
    st.integers(1, 4), st.randoms(use_true_random=False)))


def _check_invariants(traj: np.ndarray, weights: np.ndarray, j: int,
                      res: ClusterResult) -> None:
    for s in range(len(traj)):
        pos = weights[s] > 1e-30 * weights[s].sum()  # smaller relative weights count as 0
        if not pos.any():
            assert not res.mask[s].any()
            continue
        flat = traj[s][pos].reshape(int(pos.sum()), -1).astype(np.float64)
        exact = len(np.unique(flat, axis=0))
        # Trajectories closer than ~1e-12 of their scale count as one (documented resolution).
        d2 = ((flat[:, None] - flat[None]) ** 2).sum(-1)
        near = d2 <= 1e-20 * (1 + (flat ** 2).sum(1).max())
        loose = len({tuple(np.flatnonzero(row)) for row in near})
        assert min(j, loose) <= res.mask[s].sum() <= min(j, exact)
        np.testing.assert_allclose(res.conf[s].sum(), 1.0, rtol=1e-5)
        assert (np.diff(res.conf[s]) <= 1e-7).all()
        kept = res.centroids_xy_m[s][res.mask[s]]
        low, high = traj[s][pos].min(axis=0), traj[s][pos].max(axis=0)
        slack = 1e-4 * (1 + np.abs(traj[s]).max())
        assert (kept >= low - slack).all() and (kept <= high + slack).all()


@settings(max_examples=40, deadline=None)
@given(_points)
def test_laws_permutation_sums_and_hull(case: tuple) -> None:
    traj, weights, j, rnd = case
    res = weighted_kmeans(traj, weights, j, seed=3)
    _check_invariants(traj, weights, j, res)
    perm = list(range(traj.shape[1]))
    rnd.shuffle(perm)
    again = weighted_kmeans(traj[:, perm], weights[:, perm], j, seed=3)
    np.testing.assert_array_equal(again.centroids_xy_m, res.centroids_xy_m)
    np.testing.assert_array_equal(again.conf, res.conf)
    np.testing.assert_array_equal(again.mask, res.mask)
    np.testing.assert_array_equal(again.labels, res.labels[:, perm])


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 7), st.integers(3, 10), st.integers(1, 4), st.integers(1, 6),
       st.integers(0, 2**16))
def test_scenarios_do_not_depend_on_their_batch(scenarios: int, points: int, j: int,
                                                cut: int, seed: int) -> None:
    """A scenario's targets are the same alone, in any batch, at any place, any batch size."""
    rng = np.random.default_rng(seed)
    traj = rng.normal(0, 15, (scenarios, points, 4, 2)).astype(np.float32)
    weights = rng.uniform(0, 1, (scenarios, points))
    whole = weighted_kmeans(traj, weights, j, seed=5)
    cut = min(cut, scenarios - 1)
    parts = [weighted_kmeans(traj[s], weights[s], j, seed=5, batch_size=2)
             for s in (slice(cut, None), slice(0, cut))]
    flipped = weighted_kmeans(traj[::-1].copy(), weights[::-1].copy(), j, seed=5)
    for name in ("centroids_xy_m", "conf", "mask", "labels"):
        joined = np.concatenate([getattr(parts[1], name), getattr(parts[0], name)])
        np.testing.assert_array_equal(getattr(whole, name), joined, name)
        np.testing.assert_array_equal(getattr(whole, name), getattr(flipped, name)[::-1], name)


def test_deterministic_by_seed() -> None:
    traj, weights = _ensemble(np.random.default_rng(7), 64)
    first = weighted_kmeans(traj, weights, 6, seed=11)
    again = weighted_kmeans(traj.copy(), weights.copy(), 6, seed=11)
    for name in ("centroids_xy_m", "conf", "mask", "inertia_m2", "labels"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))


def test_inertia_not_worse_than_sklearn() -> None:
    """Mean ratio ours / sklearn KMeans(n_init=10) over ~200 scenarios is at most 1.00."""
    traj, weights = _ensemble(np.random.default_rng(2024), 200)
    res = weighted_kmeans(traj, weights, 6, seed=0)
    ours = weighted_inertia(traj, weights, res.centroids_xy_m, res.mask)
    theirs = np.empty(len(traj))
    for s in range(len(traj)):
        km = KMeans(n_clusters=6, n_init=10, random_state=s).fit(
            traj[s].reshape(len(traj[s]), -1).astype(np.float64), sample_weight=weights[s])
        theirs[s] = weighted_inertia(traj[s:s + 1], weights[s:s + 1],
                                     km.cluster_centers_.reshape(1, 6, -1, 2))[0]
    ratio = ours / theirs
    assert ratio.mean() <= 1.0, f"mean inertia ratio {ratio.mean():.4f}"
    assert np.median(ratio) <= 1.0 + 1e-6
