"""Endpoint NMS with score-aware weighting: hand-worked tables and laws."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.cluster.aggregate import NmsFill, endpoint_nms
from teachers.cluster.kmeans import weighted_inertia, weighted_kmeans
from teachers.errors import ConfigError
from tests.cluster.test_kmeans import _ensemble, _traj, _w

HEAVIEST, NONE = NmsFill.HEAVIEST, NmsFill.NONE

# (trajectories [1, P, T, 2], weights [1, P], J, fill, expected taken endpoint x by confidence,
#  confidences, labels); threshold 2.5 m. Worked out by hand in the ids' order of steps.
NMS_CASES = [
    # take x=3 (0.4): suppresses 4 and 3.5 -> 0.8; take 10 -> 0.2; no candidate left.
    pytest.param(_traj(3, 4, 10, 3.5), _w(0.4, 0.3, 0.2, 0.1), 3, NONE, [3.0, 10.0],
                 [0.8, 0.2], [0, 0, 1, 0], id="suppress-within-radius"),
    # ... slot 3 then takes the heaviest suppressed mode (x=4, 0.3) out of x=3's group.
    pytest.param(_traj(3, 4, 10, 3.5), _w(0.4, 0.3, 0.2, 0.1), 3, HEAVIEST, [3.0, 4.0, 10.0],
                 [0.5, 0.3, 0.2], [0, 1, 2, 0], id="fill-takes-heaviest-suppressed"),
    pytest.param(_traj(0, 2.5, 2.6), _w(0.5, 0.3, 0.2), 3, NONE, [0.0, 2.6], [0.8, 0.2],
                 [0, 0, 1], id="radius-inclusive"),
    pytest.param(_traj(0, 2.5, 2.6), _w(0.5, 0.3, 0.2), 3, HEAVIEST, [0.0, 2.5, 2.6],
                 [0.5, 0.3, 0.2], [0, 1, 2], id="radius-inclusive-filled"),
    pytest.param(_traj(0, 10, 20), _w(0.5, 0.3, 0.2), 2, HEAVIEST, [0.0, 10.0], [0.625, 0.375],
                 [0, 1, -1], id="J-caps-groups-renormalised"),
    pytest.param(_traj(0, 10), _w(0.0, 1.0), 2, HEAVIEST, [10.0], [1.0], [-1, 0],
                 id="zero-weight-never-taken-nor-filled"),
    pytest.param(_traj(0, 1, 20), _w(0.1, 0.1, 0.8), 2, HEAVIEST, [20.0, 0.0], [0.8, 0.2],
                 [1, 1, 0], id="heaviest-first-ties-first-index"),
    # x=0 (0.4) suppresses all; fill: x=1.5 (0.35), then x=1 with its exact copy (0.2 + 0.05).
    pytest.param(_traj(0, 1, 1, 1.5), _w(0.4, 0.2, 0.05, 0.35), 3, HEAVIEST, [0.0, 1.5, 1.0],
                 [0.4, 0.35, 0.25], [0, 2, 2, 1], id="fill-one-per-distinct-endpoint"),
    pytest.param(_traj(0, 1, 1, 1.5), _w(0.4, 0.2, 0.05, 0.35), 3, NONE, [0.0], [1.0],
                 [0, 0, 0, 0], id="no-fill-one-group"),
    pytest.param(_traj(3, 3, 3), _w(0.5, 0.3, 0.2), 2, HEAVIEST, [3.0], [1.0], [0, 0, 0],
                 id="one-distinct-endpoint-one-target"),
]


@pytest.mark.parametrize("traj, weights, j, fill, end_x, conf, labels", NMS_CASES)
def test_endpoint_nms(traj: np.ndarray, weights: np.ndarray, j: int, fill: NmsFill,
                      end_x: list[float], conf: list[float], labels: list[int]) -> None:
    res = endpoint_nms(traj, weights, j, threshold_m=2.5, fill=fill)
    m = len(end_x)
    assert res.mask[0].tolist() == [True] * m + [False] * (j - m)
    np.testing.assert_allclose(res.centroids_xy_m[0, :m, -1, 0], end_x)
    np.testing.assert_allclose(res.conf[0, :m], conf, rtol=1e-6)
    assert res.labels[0].tolist() == labels
    np.testing.assert_allclose(res.inertia_m2, weighted_inertia(
        traj, weights, res.centroids_xy_m, res.mask), rtol=1e-9)


def test_threshold_zero_keeps_the_heaviest_distinct_endpoints() -> None:
    res = endpoint_nms(_traj(3, 4, 10), _w(0.2, 0.5, 0.3), 2, threshold_m=0.0)
    np.testing.assert_allclose(res.centroids_xy_m[0, :, -1, 0], [4.0, 10.0])
    np.testing.assert_allclose(res.conf[0], [0.625, 0.375], rtol=1e-6)
    assert res.labels[0].tolist() == [-1, 0, 1]


@pytest.mark.parametrize("kwargs, error", [({"threshold_m": -1.0}, ConfigError),
                                            ({"fill": "heaviest"}, ConfigError)],
                         ids=["negative-threshold", "fill-not-an-enum"])
def test_bad_parameters_raise(kwargs: dict[str, object], error: type[Exception]) -> None:
    with pytest.raises(error):
        endpoint_nms(_traj(1, 2), _w(0.5, 0.5), 1, **kwargs)  # type: ignore[arg-type]


@st.composite
def _candidates(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, int, float]:
    """``[S, P, 2, 2]`` candidates on a coarse grid (shared endpoints happen), distinct weights
    (no ties), a J and a threshold."""
    s = draw(st.integers(1, 3))
    p = draw(st.integers(1, 12))
    ends = np.asarray(draw(st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4)),
                                    min_size=s * p, max_size=s * p)), np.float32)
    traj = np.zeros((s, p, 2, 2), np.float32)
    traj[:, :, 1] = ends.reshape(s, p, 2)
    traj[:, :, 0] = traj[:, :, 1] / 2
    ranks = np.stack([np.asarray(draw(st.permutations(range(p))), np.float64)
                      for _ in range(s)])
    zero = np.asarray(draw(st.lists(st.booleans(), min_size=s * p, max_size=s * p))).reshape(s, p)
    weights = np.where(zero & (ranks > 0), 0.0, ranks + 1.0)
    return traj, weights, draw(st.integers(1, 6)), draw(st.sampled_from([0.0, 1.0, 2.5, 10.0]))


def _distinct_ends(traj: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``[S]`` distinct endpoints of positive weight per scenario."""
    return np.array([len({tuple(e) for e in traj[i, weights[i] > 0, -1]})
                     for i in range(len(traj))])


@settings(max_examples=60, deadline=None)
@given(_candidates(), st.sampled_from(list(NmsFill)))
def test_laws(case: tuple[np.ndarray, np.ndarray, int, float], fill: NmsFill) -> None:
    traj, weights, j, threshold_m = case
    res = endpoint_nms(traj, weights, j, threshold_m=threshold_m, fill=fill)
    # Confidences sum to 1 over the targets; every scenario has one (a positive weight).
    assert res.mask[:, 0].all()
    np.testing.assert_allclose(res.conf.sum(axis=1), 1.0, atol=1e-6)
    # Filled: J targets wherever J distinct endpoints have weight, each a distinct endpoint.
    if fill is HEAVIEST:
        assert (res.mask.sum(axis=1) == np.minimum(j, _distinct_ends(traj, weights))).all()
    for i in range(len(traj)):
        kept = res.centroids_xy_m[i, res.mask[i], -1]
        assert len({tuple(e) for e in kept}) == len(kept)
    # The labels account for every confidence: a slot's share is its candidates' weight.
    total = np.where(res.labels >= 0, weights, 0).sum(axis=1)
    for slot in range(j):
        share = np.where(res.labels == slot, weights, 0).sum(axis=1) / total
        np.testing.assert_allclose(res.conf[:, slot], share, atol=1e-6)
    # Invariant to the order of the candidates (no weight ties here).
    perm = np.random.default_rng(j).permutation(traj.shape[1])
    again = endpoint_nms(traj[:, perm], weights[:, perm], j, threshold_m=threshold_m, fill=fill)
    np.testing.assert_array_equal(again.centroids_xy_m, res.centroids_xy_m)
    np.testing.assert_allclose(again.conf, res.conf, atol=1e-7)
    np.testing.assert_array_equal(again.labels, res.labels[:, perm])


@settings(max_examples=40, deadline=None)
@given(_candidates())
def test_threshold_zero_is_the_top_j_by_weight(case: tuple[np.ndarray, np.ndarray, int, float]
                                               ) -> None:
    traj, weights, j, _ = case
    # Endpoints made distinct: threshold 0 then suppresses nothing.
    traj = traj + np.arange(traj.shape[1], dtype=np.float32)[None, :, None, None] * 100
    res = endpoint_nms(traj, weights, j, threshold_m=0.0)
    for i in range(len(traj)):
        top = np.argsort(-weights[i], kind="stable")[:j]
        top = top[weights[i, top] > 0]
        np.testing.assert_array_equal(res.centroids_xy_m[i, :len(top)], traj[i, top])
        np.testing.assert_allclose(res.conf[i, :len(top)],
                                   weights[i, top] / weights[i, top].sum(), rtol=1e-6)


def test_fill_keeps_the_groups_of_no_fill() -> None:
    traj, weights = _ensemble(np.random.default_rng(7), 32)
    filled = endpoint_nms(traj, weights, 6)
    groups = endpoint_nms(traj, weights, 6, fill=NONE)
    assert filled.mask.all() and not groups.mask.all()  # this ensemble leaves slots empty
    for i in range(len(traj)):
        ends = {tuple(e) for e in filled.centroids_xy_m[i, :, -1]}
        assert {tuple(e) for e in groups.centroids_xy_m[i, groups.mask[i], -1]} <= ends


def test_endpoint_nms_is_worse_or_equal_to_kmeans_on_average() -> None:
    traj, weights = _ensemble(np.random.default_rng(5), 64)
    km = weighted_kmeans(traj, weights, 6)
    nms = endpoint_nms(traj, weights, 6)
    assert np.isclose(nms.conf[nms.mask.any(axis=1)].sum(axis=1), 1, atol=1e-5).all()
    assert km.inertia_m2.mean() <= nms.inertia_m2.mean()


def test_deterministic() -> None:
    traj, weights = _ensemble(np.random.default_rng(3), 16)
    first, again = endpoint_nms(traj, weights, 6), endpoint_nms(traj.copy(), weights.copy(), 6)
    for name in ("centroids_xy_m", "conf", "mask", "inertia_m2", "labels"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
