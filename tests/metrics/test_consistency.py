from __future__ import annotations

import numpy as np
import pytest
import torch

from teachers.errors import MetricInputError
from teachers.losses.consistency import MATCHING_STRATEGIES, match_trajectories
from teachers.metrics.consistency import (
    inconsistency_curve_from_predictions,
    temporal_inconsistency,
    temporal_inconsistency_per_scenario,
)


def _straight(num_steps: int, speed_mps: float = 1.0, offset_y: float = 0.0) -> np.ndarray:
    """[T, 2] positions at 10 Hz along x, y = offset_y."""
    t = np.arange(1, num_steps + 1, dtype=np.float64)
    return np.stack([0.1 * speed_mps * t, np.full_like(t, offset_y)], axis=-1)


def _windows(orig_end_x: list[float], shift_end_x: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """T = 2, s = 1, x only: the overlap is original step 1 versus shifted step 0."""
    num_modes = len(orig_end_x)
    pred = np.zeros((1, num_modes, 2, 2))
    shift = np.zeros((1, num_modes, 2, 2))
    pred[0, :, 1, 0] = orig_end_x
    shift[0, :, 0, 0] = shift_end_x
    return pred, shift


def test_identical_shifted_predictions_are_consistent() -> None:
    full = np.stack([_straight(8, 10.0), _straight(8, 5.0, 2.0)])[None]  # [1, 2, 8, 2]
    for shift in (1, 2, 3):
        value = temporal_inconsistency(full[:, :, :5], full[:, :, shift : shift + 5], shift)
        assert value == pytest.approx(0.0)


def test_constant_lateral_offset_hand_value() -> None:
    full = _straight(8)[None, None]
    base = full[:, :, :6]
    shifted = full[:, :, 2:8] + np.array([0.0, 1.5])  # same motion, 1.5 m to the left
    assert temporal_inconsistency(base, shifted, 2) == pytest.approx(1.5)


# A = [0, 1, 10], B = [0.9, 1.2, 5]: pair distances per strategy (see the loss tests)
STRATEGY_CASES = [
    ("forward", np.mean([0.9, 0.1, 5.0])),
    ("backward", np.mean([0.1, 0.2, 4.0])),
    ("bidirectional", np.mean([0.9, 0.1, 5.0, 0.2, 4.0])),  # duplicate (1, 0) once
    ("hungarian", np.mean([0.9, 0.2, 5.0])),
]


@pytest.mark.parametrize(
    ("matching", "expected"), STRATEGY_CASES, ids=[c[0] for c in STRATEGY_CASES]
)
def test_matching_strategies_hand_values(matching, expected) -> None:
    pred, shift = _windows([0.0, 1.0, 10.0], [0.9, 1.2, 5.0])
    assert temporal_inconsistency(pred, shift, 1, matching) == pytest.approx(expected)


@pytest.mark.parametrize("matching", MATCHING_STRATEGIES)
def test_metric_uses_the_loss_matching(matching) -> None:
    rng = np.random.default_rng(0)
    pred_a = rng.normal(size=(3, 4, 6, 2))
    pred_b = rng.normal(size=(3, 4, 6, 2))
    pairs = match_trajectories(torch.from_numpy(pred_a), torch.from_numpy(pred_b), 2, matching)
    rows = np.arange(3)[:, None]
    a = pred_a[:, :, 2:][rows, pairs.idx_a.numpy()]
    b = pred_b[:, :, :4][rows, pairs.idx_b.numpy()]
    mask = pairs.pair_mask.numpy()
    dist = np.linalg.norm(a - b, axis=-1).mean(-1)
    expected = (dist * mask).sum(1) / mask.sum(1)
    got = temporal_inconsistency_per_scenario(pred_a, pred_b, 2, matching)
    np.testing.assert_allclose(got, expected)


def test_inconsistency_curve_grows_with_drift() -> None:
    # the shifted window's prediction drifts 0.3 m per step of shift
    full = _straight(9)[None, None]
    base = full[:, :, :6]
    preds = {s: full[:, :, s : s + 6] + np.array([0.0, 0.3 * s]) for s in (3, 1, 2)}
    curve = inconsistency_curve_from_predictions(preds, base)
    assert list(curve) == [1, 2, 3]
    assert [curve[s] for s in (1, 2, 3)] == pytest.approx([0.3, 0.6, 0.9])


BAD_CALLS = [
    (lambda: temporal_inconsistency(np.zeros((1, 2, 4, 2)), np.zeros((1, 3, 4, 2)), 1),
     "pred_b_xy"),
    (lambda: temporal_inconsistency(np.zeros((1, 2, 4)), np.zeros((1, 2, 4)), 1), "pred_a_xy"),
    (lambda: temporal_inconsistency(np.zeros((1, 2, 4, 2)), np.zeros((1, 2, 4, 2)), 4),
     "shift_steps"),
    (lambda: temporal_inconsistency(np.zeros((1, 2, 4, 2)), np.zeros((1, 2, 4, 2)), 1.5),
     "shift_steps"),  # type: ignore[arg-type]
    (lambda: temporal_inconsistency(np.full((1, 2, 4, 2), np.nan), np.zeros((1, 2, 4, 2)), 1),
     "NaN"),
    (lambda: temporal_inconsistency(np.zeros((1, 2, 4, 2)), np.zeros((1, 2, 4, 2)), 1,
                                    "greedy"), "matching"),  # type: ignore[arg-type]
    (lambda: temporal_inconsistency(np.zeros((1, 2, 4, 2)), np.zeros((1, 2, 4, 2)), 1,
                                    "forward", "iou"), "similarity"),  # type: ignore[arg-type]
    (lambda: inconsistency_curve_from_predictions({}, np.zeros((1, 2, 4, 2))), "at least one"),
    (lambda: inconsistency_curve_from_predictions({0: np.zeros((1, 2, 4, 2))},
                                                  np.zeros((1, 2, 4, 2))), ">= 1"),
]


@pytest.mark.parametrize(
    ("call", "match"),
    BAD_CALLS,
    ids=["mode-mismatch", "rank", "shift-too-large", "shift-float", "nan", "unknown-matching",
         "unknown-similarity", "empty-curve", "curve-shift-zero"],
)
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(MetricInputError, match=match):
        call()
