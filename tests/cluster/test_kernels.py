"""The compiled k-means loops on hand-worked one-dimensional cases."""

import numpy as np
import pytest

from teachers.cluster.kernels import polish, seed_and_lloyd


def _polish_1d(points: list[float], weights: list[float], labels: list[int],
               alive: list[bool], hartigan: bool = True
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(points, np.float64)[None, None, :]
    w = np.asarray([weights], np.float64)
    lab = np.asarray([labels], np.int64)
    al = np.asarray([alive], np.bool_)
    sums = np.zeros((1, len(alive), 1))
    weight = np.zeros((1, len(alive)))
    polish(x, w, lab, al, np.full(1, 1e-12), np.full(1, 1e-20), 50, hartigan, sums, weight)
    return lab[0], al[0], sums[0, :, 0], weight[0]


@pytest.mark.parametrize(("points", "labels", "alive", "hartigan", "want_labels", "want_sums"), [
    # Already optimal: nothing moves; sums are the clusters' weighted sums.
    pytest.param([0.0, 1.0, 10.0, 11.0], [0, 0, 1, 1], [True, True], True, [0, 0, 1, 1],
                 [0.25, 5.25], id="stable"),
    # Lloyd: point 2 is nearer centroid 1 (10.5) than its own (0.67): it moves, then stable.
    pytest.param([0.0, 1.0, 9.0, 10.0], [0, 0, 0, 1], [True, True], True, [0, 0, 1, 1],
                 [0.25, 4.75], id="lloyd-step"),
    # {0, 2 | 3}: 2 is 1 m from both centroids (1 and 3), a Lloyd fixed point. Moving it
    # changes the inertia by 1/2 * 1 - 2/1 * 1 = -1.5 (Hartigan): {0 | 2, 3}, inertia 0.5.
    pytest.param([0.0, 2.0, 3.0], [0, 0, 1], [True, True], True, [0, 1, 1], [0.0, 5 / 3],
                 id="hartigan-move"),
    pytest.param([0.0, 2.0, 3.0], [0, 0, 1], [True, True], False, [0, 0, 1], [2 / 3, 1.0],
                 id="no-hartigan-stays"),
    # A dead slot takes the point farthest from its centroid (first of equals: point 0).
    pytest.param([0.0, 10.0], [0, 0], [True, False], True, [1, 0], [5.0, 0.0], id="revive"),
])
def test_polish_hand_worked(points: list[float], labels: list[int], alive: list[bool],
                            hartigan: bool, want_labels: list[int],
                            want_sums: list[float]) -> None:
    weights = [1.0 / len(points)] * len(points)
    lab, al, sums, weight = _polish_1d(points, weights, labels, alive, hartigan)
    assert lab.tolist() == want_labels
    assert al.all()
    np.testing.assert_allclose(sums, want_sums, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(weight, np.bincount(lab, minlength=len(alive)) / len(points))


def test_polish_ignores_absent_points() -> None:
    # The weight-0 point at 100 neither pulls a centroid nor gets revived into the dead slot.
    lab, al, sums, weight = _polish_1d([0.0, 1.0, 100.0], [0.5, 0.5, 0.0], [0, 0, 0],
                                       [True, False])
    assert lab[:2].tolist() in ([1, 0], [0, 1]) and al.all()
    np.testing.assert_allclose(sorted(sums), [0.0, 0.5])
    np.testing.assert_allclose(weight, [0.5, 0.5])


@pytest.mark.parametrize(("points", "j", "want"), [
    pytest.param([0.0, 0.2, 10.0, 10.2], 2, [0.1, 10.1], id="two-groups"),
    pytest.param([0.0, 0.2, 10.0, 10.2, 50.0], 3, [0.1, 10.1, 50.0], id="three-groups"),
    # One distinct point only: a second cluster cannot be seeded (potential 0): dead.
    pytest.param([4.0], 2, [4.0], id="one-point"),
])
def test_seed_and_lloyd_finds_the_groups(points: list[float], j: int, want: list[float]) -> None:
    p = len(points)
    y = np.asarray(points, np.float32)[None, None, :]
    w = np.full((1, p), 1.0 / p, np.float32)
    draws = np.random.default_rng(0).random((4, 1 + (j - 1) * 3))
    centers = np.zeros((1, j, 1), np.float32)
    alive = np.zeros((1, j), np.bool_)
    seed_and_lloyd(y, w, draws, j, 3, 100, 1e-4, 0.1, centers, alive)
    assert alive.sum() == len(want)
    np.testing.assert_allclose(sorted(centers[0, alive[0], 0]), want, rtol=1e-6)


def test_seed_and_lloyd_all_absent() -> None:
    centers = np.zeros((1, 2, 1), np.float32)
    alive = np.ones((1, 2), np.bool_)
    seed_and_lloyd(np.zeros((1, 1, 3), np.float32), np.zeros((1, 3), np.float32),
                   np.full((2, 4), 0.5), 2, 3, 10, 1e-4, 0.1, centers, alive)
    assert not alive.any()
