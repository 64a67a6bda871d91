"""Hand-worked tables for the report's pure computations (scores, calibration, spread...)."""

from __future__ import annotations

import numpy as np
import pytest

from teachers.cluster.kmeans import weighted_inertia
from teachers.errors import MetricInputError
from teachers.metrics.displacement import summarize
from teachers.metrics.names import BRIER_MIN_FDE_6, MIN_FDE_1, MIN_FDE_6
from teachers.metrics.scoring import best_mode, top_k_modes
from teachers.report import breakdown, calibration, spread
from teachers.report.inputs import ModelOutputs
from teachers.report.page import score

# Two scenarios, two modes, both 0.75 / 0.25: scenario A's likely mode is right (FDE 1 vs 3),
# scenario B's unlikely one is (FDE 4 vs 2).
FDE_AB = np.array([[1.0, 3.0], [4.0, 2.0]])
PROBS_AB = np.array([[0.75, 0.25], [0.75, 0.25]])


def test_reliability_table_of_two_scenarios_by_hand() -> None:
    best = best_mode(FDE_AB, top_k_modes(PROBS_AB, 2))
    assert best.tolist() == [0, 1]
    table = calibration.reliability_table(PROBS_AB, best, num_bins=2)
    # bin [0, 0.5): the two 0.25 modes, one of them best; bin [0.5, 1]: the two 0.75 modes.
    assert table["lower"].tolist() == [0.0, 0.5] and table["upper"].tolist() == [0.5, 1.0]
    assert table["count"].tolist() == [2, 2]
    assert table["mean_prob"].tolist() == [0.25, 0.75]
    assert table["hit_rate"].tolist() == [0.5, 0.5]
    assert calibration.expected_calibration_error(table) == pytest.approx(0.25)


def test_reliability_empty_bins_are_nan_and_p1_goes_to_the_last_bin() -> None:
    probs = np.array([[1.0, 0.0]])
    table = calibration.reliability_table(probs, np.array([0]), num_bins=4)
    assert table["count"].tolist() == [1, 0, 0, 1]
    assert np.isnan(table["mean_prob"][1]) and table["hit_rate"][3] == 1.0
    assert calibration.expected_calibration_error(table) == 0.0


def test_report_scores_agree_with_the_metric() -> None:
    """page.score picks modes with the kernel: its numbers are the evaluation's."""
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(40, 6, 5, 2)) * 3
    gt = rng.normal(size=(40, 5, 2)) * 3
    probs = rng.dirichlet(np.ones(6), size=40)
    probs[:10] = 1 / 6  # uniform scores: every probability tied
    model = ModelOutputs("m", "member", pred, probs, np.ones(probs.shape, bool))
    scored = score(model, gt, np.ones(40, bool))
    ref = summarize(pred, gt, probs, top_ks=(1, 6))
    assert scored.min_fde_1_m.mean() == ref[MIN_FDE_1]
    assert scored.min_fde_6_m.mean() == ref[MIN_FDE_6]
    assert (scored.min_fde_6_m + scored.brier_penalty_6).mean() == ref[BRIER_MIN_FDE_6]
    assert scored.num_top_6.tolist() == [6] * 40


def test_report_scores_by_hand_with_a_padded_slot() -> None:
    # scenario A: the likely mode is right (FDE 1 vs 3); B: the unlikely one is (FDE 4 vs 2);
    # a third, padded slot ends on the ground truth and is never picked
    pred = np.zeros((2, 3, 1, 2))
    pred[:, :, 0, 0] = [[1.0, 3.0, 0.0], [4.0, 2.0, 0.0]]
    probs = np.array([[0.75, 0.25, 0.0], [0.75, 0.25, 0.0]])
    valid = np.array([[True, True, False]] * 2)
    scored = score(ModelOutputs("t", "teachers", pred, probs, valid), np.zeros((2, 1, 2)),
                   np.ones(2, bool))
    assert scored.best.tolist() == [0, 1]
    assert scored.min_fde_1_m.tolist() == [1.0, 4.0]
    assert scored.min_fde_6_m.tolist() == [1.0, 2.0]
    assert scored.best_prob.tolist() == [0.75, 0.25]
    assert scored.brier_penalty_6.tolist() == [0.25 ** 2, 0.75 ** 2]
    assert scored.num_top_6.tolist() == [2, 2]


def test_shape_errors_are_named() -> None:
    with pytest.raises(MetricInputError, match="mode_valid"):
        calibration.reliability_table(PROBS_AB, np.array([0, 1]), 2, np.ones((2, 3), bool))
    with pytest.raises(MetricInputError, match="num_bins"):
        calibration.reliability_table(PROBS_AB, np.array([0, 1]), num_bins=0)


def test_manoeuvres_split_lane_changes_off_straight_windows() -> None:
    labels = breakdown.manoeuvres(["straight", "straight", "left", None, "straight"],
                                  np.array([0.5, 2.0, 5.0, 0.0, 3.0]),
                                  np.array([0.0, 0.05, 1.2, 0.0, 0.5]))
    # the last: 3 m to the side but a 29 degree heading change, a bend, not a lane change
    assert labels == ["straight", "lane change", "left", None, "straight"]


def test_speed_bins_and_group_means() -> None:
    assert breakdown.speed_bins(np.array([0.0, 1.99, 2.0, 7.5, 15.0, 30.0])) == [
        "0-2 m/s", "0-2 m/s", "2-5 m/s", "5-10 m/s", ">= 15 m/s", ">= 15 m/s"]
    assert breakdown.group_means(np.array([1.0, 2.0, 3.0, 4.0]), ["a", "b", "a", None],
                                 ["b", "a", "c"]) == [("b", 1, 2.0), ("a", 2, 2.0)]


def _ends(*points: tuple[float, float]) -> np.ndarray:
    """``[1, len(points), 1, 2]`` one-step trajectories ending at ``points``."""
    return np.array(points, np.float64)[None, :, None, :]


@pytest.mark.parametrize(("ends", "conf", "mask", "expected"), [
    (((0, 0), (2, 0)), (0.5, 0.5), (True, True), 1.0),
    (((0, 0), (2, 0)), (0.75, 0.25), (True, True), np.sqrt(0.75)),
    (((3, 4), (0, 0)), (1.0, 0.0), (True, False), 0.0),
], ids=["even", "weighted", "single"])
def test_target_spread_by_hand(ends: tuple[tuple[float, float], ...], conf: tuple[float, ...],
                               mask: tuple[bool, ...], expected: float) -> None:
    got = spread.target_spread_m(_ends(*ends), np.array([conf]), np.array([mask]))
    assert got.tolist() == pytest.approx([expected])


def test_kmeans_inertia_by_hand_and_against_the_cluster_stage() -> None:
    members, weights = _ends((0, 0), (4, 0)), np.array([[0.5, 0.5]])
    centroids = _ends((1, 0), (4, 0))
    assert spread.kmeans_inertia_m2(members, weights, centroids,
                                    np.array([[True, True]])).tolist() == [0.5]
    assert spread.kmeans_inertia_m2(members, weights, centroids,
                                    np.array([[True, False]])).tolist() == [5.0]
    rng = np.random.default_rng(1)
    x, c = rng.normal(size=(7, 12, 4, 2)), rng.normal(size=(7, 3, 4, 2))
    w, m = rng.random((7, 12)), rng.random((7, 3)) < 0.7
    m[:, 0] = True
    np.testing.assert_allclose(spread.kmeans_inertia_m2(x, w, c, m),
                               weighted_inertia(x, w, c, m))


def test_within_radius_by_hand() -> None:
    gt = np.zeros((3, 1, 2))
    cand = np.concatenate([_ends((1.5, 0), (9, 9)), _ends((2.5, 0), (9, 9)),
                           _ends((0, 0), (2.0, 0))])
    valid = np.array([[True, True], [True, True], [False, True]])
    assert spread.within_radius(cand, valid, gt).tolist() == [True, False, True]
