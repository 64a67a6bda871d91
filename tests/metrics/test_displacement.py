from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from teachers.errors import MetricInputError
from teachers.metrics.displacement import (
    ade,
    brier_min_fde,
    fde,
    min_ade_fde,
    miss_rate,
    reported_metrics,
    summarize,
)
from teachers.metrics.names import (
    BRIER_MIN_FDE_6,
    MIN_ADE_1,
    MIN_ADE_6,
    MIN_FDE_1,
    MIN_FDE_6,
    MR_1,
    MR_6,
)

T = 4
STEPS = np.arange(1, T + 1, dtype=np.float64)[:, None]  # [T, 1]


def _traj(step_xy: tuple[float, float], start: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """[T, 2] straight line start + t * step, t = 1..T."""
    return np.asarray(start) + STEPS * np.asarray(step_xy)


# (pred [K, T, 2], gt [T, 2], expected ade [K], expected fde [K])
ADE_FDE_CASES = [
    (np.zeros((1, T, 2)), np.zeros((T, 2)), [0.0], [0.0]),
    (np.ones((1, T, 2)), np.zeros((T, 2)), [math.sqrt(2)], [math.sqrt(2)]),
    (_traj((1, 0))[None], np.zeros((T, 2)), [2.5], [4.0]),
    (_traj((1, 1))[None], np.zeros((T, 2)), [2.5 * math.sqrt(2)], [4 * math.sqrt(2)]),
    (np.stack([_traj((1, 0)), _traj((0, 1))]), _traj((1, 0)), [0.0, 2.5 * math.sqrt(2)],
     [0.0, 4 * math.sqrt(2)]),
]


@pytest.mark.parametrize(
    ("pred", "gt", "exp_ade", "exp_fde"),
    ADE_FDE_CASES,
    ids=["stationary-exact", "stationary-offset", "straight", "diagonal", "two-modes"],
)
def test_ade_fde_hand_values(pred, gt, exp_ade, exp_fde) -> None:
    assert ade(pred[None], gt[None])[0].tolist() == pytest.approx(exp_ade)
    assert fde(pred[None], gt[None])[0].tolist() == pytest.approx(exp_fde)


def test_ade_masks_invalid_steps() -> None:
    pred = _traj((1, 0))[None, None]
    valid = np.array([[True, True, False, False]])
    assert ade(pred, np.zeros((1, T, 2)), valid)[0, 0] == pytest.approx(1.5)


# Three modes ending 1 m, 3 m and 0.5 m from the goal (FDE), with ADEs 0.25, 0.75, 2.0.
GT = np.zeros((T, 2))
MODES = np.stack(
    [
        _traj((0.25, 0)),  # ade 0.625, fde 1.0
        _traj((0.75, 0)),  # ade 1.875, fde 3.0
        np.array([[4.0, 0], [4, 0], [4, 0], [0.5, 0]]),  # ade 3.125, fde 0.5
    ]
)

# (probs, top_k, ade_of_best_fde, expected min_ade, expected min_fde)
MIN_CASES = [
    ([0.2, 0.5, 0.3], 1, True, 1.875, 3.0),  # K=1 scores the most probable mode
    ([0.2, 0.3, 0.5], 1, True, 3.125, 0.5),
    ([0.2, 0.5, 0.3], 2, True, 3.125, 0.5),  # top-2 = modes 1, 2
    ([0.5, 0.3, 0.2], 2, True, 0.625, 1.0),  # top-2 = modes 0, 1
    ([0.5, 0.3, 0.2], 3, True, 3.125, 0.5),  # ADE of the min-FDE mode
    ([0.5, 0.3, 0.2], 3, False, 0.625, 0.5),  # independent minimum
    (None, 1, True, 0.625, 1.0),  # no probs: given order
    ([1 / 3, 1 / 3, 1 / 3], 1, True, 0.625, 1.0),  # probability tie: first mode
]


@pytest.mark.parametrize(
    ("probs", "top_k", "ade_of_best", "exp_ade", "exp_fde"),
    MIN_CASES,
    ids=["k1-most-probable", "k1-other", "k2-top", "k2-first-two", "k3-ade-of-best-fde",
         "k3-independent", "no-probs-order", "prob-tie-first"],
)
def test_min_ade_fde_table(probs, top_k, ade_of_best, exp_ade, exp_fde) -> None:
    p = None if probs is None else np.array([probs])
    min_ade, min_fde = min_ade_fde(MODES[None], GT[None], p, top_k, ade_of_best_fde=ade_of_best)
    assert min_ade.tolist() == pytest.approx([exp_ade])
    assert min_fde.tolist() == pytest.approx([exp_fde])


def test_fde_tie_goes_to_the_more_probable_mode() -> None:
    # both modes end at (1, 0); mode 1 is more probable and has the larger ADE
    pred = np.stack([_traj((0.25, 0)), np.array([[3.0, 0], [3, 0], [3, 0], [1, 0]])])[None]
    min_ade, _ = min_ade_fde(pred, GT[None], np.array([[0.4, 0.6]]), 2)
    assert min_ade[0] == pytest.approx(2.5)
    brier = brier_min_fde(pred, GT[None], np.array([[0.4, 0.6]]), 2)
    assert brier[0] == pytest.approx(1.0 + 0.4**2)


@pytest.mark.parametrize(
    ("threshold", "top_k", "expected"),
    [(2.0, 3, 0.0), (0.4, 3, 1.0), (0.5, 3, 0.0), (2.0, 1, 1.0)],
    ids=["hit", "miss", "exactly-threshold-is-hit", "k1-miss"],
)
def test_miss_rate_table(threshold, top_k, expected) -> None:
    probs = np.array([[0.2, 0.5, 0.3]])
    assert miss_rate(MODES[None], GT[None], probs, top_k, threshold) == expected


def test_miss_rate_fraction_over_scenarios() -> None:
    pred = np.stack([MODES, MODES + 10.0])
    rate = miss_rate(pred, np.zeros((2, T, 2)), None, 3)
    assert rate == 0.5


# (probs, top_k, expected brier): FDEs are [1.0, 3.0, 0.5]
BRIER_CASES = [
    ([0.2, 0.3, 0.5], 3, 0.5 + 0.5**2),
    ([0.5, 0.3, 0.2], 3, 0.5 + 0.8**2),
    ([0.5, 0.3, 0.2], 2, 1.0 + (1 - 0.5 / 0.8) ** 2),  # renormalised over the top 2
    ([0.2, 0.5, 0.3], 1, 3.0 + 0.0),  # top-1 renormalises to probability 1
]


@pytest.mark.parametrize(
    ("probs", "top_k", "expected"),
    BRIER_CASES,
    ids=["best-is-most-probable", "best-is-least-probable", "renormalised-top2", "top1"],
)
def test_brier_min_fde_hand_values(probs, top_k, expected) -> None:
    brier = brier_min_fde(MODES[None], GT[None], np.array([probs]), top_k)
    assert brier.tolist() == pytest.approx([expected])


BAD_CALLS = [
    (lambda: ade(np.zeros((2, 3, T, 2)), np.zeros((1, T, 2))), "gt_xy"),
    (lambda: ade(np.zeros((2, 3, T)), np.zeros((2, T, 2))), "pred_xy"),
    (lambda: fde(np.full((1, 3, T, 2), np.nan), np.zeros((1, T, 2))), "NaN"),
    (lambda: fde(np.zeros((1, 3, T, 2)), np.full((1, T, 2), np.inf)), "gt_xy"),
    (lambda: min_ade_fde(MODES[None], GT[None], np.array([[0.2, 0.2, 0.2]])), "sum to 1"),
    (lambda: min_ade_fde(MODES[None], GT[None], np.array([[1.2, -0.2, 0.0]])), ">= 0"),
    (lambda: min_ade_fde(MODES[None], GT[None], np.array([[0.5, 0.5]])), "probs"),
    (lambda: min_ade_fde(MODES[None], GT[None], np.array([[np.nan, 0.5, 0.5]])), "NaN"),
    (lambda: min_ade_fde(MODES[None], GT[None], None, 4), "top_k"),
    (lambda: min_ade_fde(MODES[None], GT[None], None, 0), "top_k"),
    (lambda: brier_min_fde(MODES[None], GT[None], None), "probs"),  # type: ignore[arg-type]
    (lambda: fde(MODES[None], GT[None], np.array([[True, True, True, False]])), "final step"),
    (lambda: ade(MODES[None], GT[None], np.zeros((1, T), dtype=bool)), "no valid step"),
    (lambda: ade(MODES[None], GT[None], np.ones((1, T))), "dtype bool"),
    (lambda: miss_rate(MODES[None], GT[None], None, 3, -1.0), "miss_threshold_m"),
]
BAD_IDS = [
    "gt-scenarios", "pred-rank", "pred-nan", "gt-inf", "probs-sum", "probs-negative",
    "probs-shape", "probs-nan", "top-k-too-large", "top-k-zero", "brier-needs-probs",
    "fde-masked-final", "ade-no-valid-step", "mask-dtype", "negative-threshold",
]


@pytest.mark.parametrize(("call", "match"), BAD_CALLS, ids=BAD_IDS)
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(MetricInputError, match=match):
        call()


def test_reported_metrics_are_floats_at_the_reported_k() -> None:
    pred = np.stack([np.concatenate([MODES, MODES + 100]), np.concatenate([MODES, MODES]) + 5])
    probs = np.full((2, 6), 1 / 6, np.float32)
    gt, valid = np.zeros((2, T, 2), np.float32), np.ones((2, T), bool)
    out = reported_metrics(pred.astype(np.float32), gt, probs, valid)
    assert out == {k: float(v) for k, v in summarize(pred, gt, probs, valid).items()}
    assert all(type(v) is float for v in out.values())
    assert (out["num_scenarios"], out["num_excluded"]) == (2.0, 0.0)
    assert set(reported_metrics(MODES[None], GT[None], np.full((1, 3), 1 / 3),
                                np.ones((1, T), bool))) == {
        MIN_ADE_1, MIN_FDE_1, MR_1, "num_scenarios", "num_excluded"}


def test_summarize_keys_and_values() -> None:
    pred = np.stack([np.concatenate([MODES, MODES + 100]), np.concatenate([MODES, MODES]) + 5])
    probs = np.array([[0.1, 0.2, 0.3, 0.2, 0.1, 0.1], [0.1, 0.2, 0.3, 0.2, 0.1, 0.1]])
    gt = np.zeros((2, T, 2))
    out = summarize(pred, gt, probs)
    assert set(out) == {MIN_ADE_1, MIN_FDE_1, MR_1, MIN_ADE_6, MIN_FDE_6, MR_6,
                        BRIER_MIN_FDE_6, "num_scenarios", "num_excluded"}
    min_ade6, min_fde6 = min_ade_fde(pred, gt, probs, 6)
    assert out["min_fde_6"] == pytest.approx(min_fde6.mean())
    assert out["min_ade_6"] == pytest.approx(min_ade6.mean())
    assert out["min_fde_1"] == pytest.approx(fde(pred, gt)[:, 2].mean())  # mode 2 most probable
    assert out["brier_min_fde_6"] == pytest.approx(brier_min_fde(pred, gt, probs).mean())
    assert out["mr_6"] == pytest.approx(miss_rate(pred, gt, probs, 6))
    assert (out["num_scenarios"], out["num_excluded"]) == (2, 0)


def test_summarize_excludes_scenarios_with_masked_final_step() -> None:
    pred = np.stack([MODES, MODES + 50.0])
    probs = np.array([[0.2, 0.5, 0.3], [0.2, 0.5, 0.3]])
    gt = np.zeros((2, T, 2))
    valid = np.ones((2, T), dtype=bool)
    valid[1, -1] = False
    out = summarize(pred, gt, probs, valid, top_ks=(1, 3))
    alone = summarize(pred[:1], gt[:1], probs[:1], top_ks=(1, 3))
    assert out == {**alone, "num_scenarios": 1, "num_excluded": 1}
    valid[0, -1] = False
    with pytest.raises(MetricInputError, match="valid final step"):
        summarize(pred, gt, probs, valid, top_ks=(1, 3))


def test_summarize_intermediate_mask_only_changes_ade() -> None:
    pred, gt = MODES[None], GT[None]
    valid = np.array([[False, True, True, True]])
    masked = summarize(pred, gt, None, valid, top_ks=(3,))
    plain = summarize(pred, gt, None, top_ks=(3,))
    assert masked["min_fde_3"] == plain["min_fde_3"]
    assert masked["min_ade_3"] == pytest.approx(np.mean([4.0, 4.0, 0.5]))


def test_summarize_needs_k_modes() -> None:
    with pytest.raises(MetricInputError, match="top_k"):
        summarize(MODES[None], GT[None], None)  # K = 3 < 6


# --- properties ----------------------------------------------------------------------------

coords = st.floats(-100, 100, allow_nan=False, width=64)


@st.composite
def scenes(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    num = draw(st.integers(1, 3))
    modes = draw(st.integers(1, 6))
    pred = draw(arrays("float64", (num, modes, 3, 2), elements=coords))
    gt = draw(arrays("float64", (num, 3, 2), elements=coords))
    weights = draw(arrays("float64", (num, modes), elements=st.floats(0.01, 1.0)))
    return pred, gt, weights / weights.sum(axis=1, keepdims=True)


@settings(max_examples=60, deadline=None)
@given(scene=scenes(), seed=st.integers(0, 2**32 - 1))
def test_mode_permutation_leaves_min_metrics_unchanged(scene, seed) -> None:
    pred, gt, probs = scene
    modes = pred.shape[1]
    perm = np.random.default_rng(seed).permutation(modes)
    # all modes: selection does not depend on probability ties
    for ade_of_best in (True, False):
        a = min_ade_fde(pred, gt, probs, modes, ade_of_best_fde=ade_of_best)
        b = min_ade_fde(pred[:, perm], gt, probs[:, perm], modes, ade_of_best_fde=ade_of_best)
        np.testing.assert_allclose(a[1], b[1])
        if not ade_of_best:
            np.testing.assert_allclose(a[0], b[0])
    # top-1 with distinct probabilities selects the same mode
    if (np.diff(np.sort(probs, axis=1), axis=1) > 1e-12).all():
        k1 = min_ade_fde(pred, gt, probs, 1)
        k1_perm = min_ade_fde(pred[:, perm], gt, probs[:, perm], 1)
        np.testing.assert_allclose(k1, k1_perm)


@settings(max_examples=60, deadline=None)
@given(scene=scenes(), top_k=st.integers(1, 6))
def test_brier_is_at_least_min_fde(scene, top_k) -> None:
    pred, gt, probs = scene
    top_k = min(top_k, pred.shape[1])
    _, min_fde = min_ade_fde(pred, gt, probs, top_k)
    brier = brier_min_fde(pred, gt, probs, top_k)
    assert (brier >= min_fde).all()
    assert (brier <= min_fde + 1.0).all()


def test_near_intersection_hand_worked() -> None:
    from teachers.metrics.subsets import near_intersection

    # scenario 0: junction lane at x=10, path reaches x=6 -> 4 m away: in at radius 5
    # scenario 1: the near lane is no junction, the junction lane is 20 m away: out
    # scenario 2: junction lane points are padding only: out
    lane_xy = np.zeros((3, 2, 2, 2))
    lane_xy[:, 0] = [[10.0, 0.0], [12.0, 0.0]]
    lane_xy[:, 1] = [[0.0, 1.0], [5.0, 1.0]]
    lane_valid = np.ones((3, 2, 2), bool)
    lane_valid[2, 0] = False
    inter = np.array([[True, False], [False, False], [True, False]])
    inter[1, 0] = False
    lane_xy[1, 1] = [[26.0, 0.0], [30.0, 0.0]]
    inter[1, 1] = True
    path = np.array([[[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]]] * 3)
    valid = np.ones((3, 3), bool)
    got = near_intersection(lane_xy, lane_valid, inter, path, valid, radius_m=5.0)
    assert got.tolist() == [True, False, False]
    assert near_intersection(lane_xy, lane_valid, inter, path, valid, 3.9).tolist() == \
        [False, False, False]
    valid[0, 2] = False  # the path point that came close is not observed
    assert not near_intersection(lane_xy, lane_valid, inter, path, valid, 5.0)[0]
    with pytest.raises(ValueError, match="radius_m"):
        near_intersection(lane_xy, lane_valid, inter, path, valid, 0.0)


def test_per_window_errors_average_to_the_reported_means() -> None:
    from teachers.metrics.displacement import per_window_errors, summarize

    rng = np.random.default_rng(0)
    pred = rng.normal(size=(20, 6, 30, 2))
    gt = rng.normal(size=(20, 30, 2))
    probs = rng.dirichlet(np.ones(6), 20)
    windows = per_window_errors(pred, gt, probs)
    means = summarize(pred, gt, probs)
    assert set(windows) == {"min_fde_1", "min_fde_6", "brier_min_fde_6"}
    for key, values in windows.items():
        assert values.shape == (20,) and float(values.mean()) == pytest.approx(means[key])
    # K < 6: minFDE1 only
    assert set(per_window_errors(pred[:, :1], gt, np.ones((20, 1)))) == {"min_fde_1"}
