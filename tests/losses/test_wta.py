from __future__ import annotations

import math

import pytest
import torch

from teachers.errors import LossInputError
from teachers.losses.wta import (
    final_displacement,
    goal_loss,
    huber_xy,
    select_winner,
    softmin_classification_loss,
    softmin_targets,
    wta_regression_loss,
)


def _line(start: tuple[float, float], step: tuple[float, float], num_steps: int) -> torch.Tensor:
    """[T, 2] straight line start + (t+1) * step."""
    t = torch.arange(1, num_steps + 1, dtype=torch.float64)[:, None]
    return torch.tensor(start, dtype=torch.float64) + t * torch.tensor(step, dtype=torch.float64)


def _modes(*lines: torch.Tensor) -> torch.Tensor:
    """[1, K, T, 2] from K [T, 2] lines."""
    return torch.stack(lines)[None]


ALL3 = torch.ones(1, 3, dtype=torch.bool)

# (pred [1, K, T, 2], target [1, T, 2], valid [1, T], by, expected winner)
WINNER_CASES = [
    (
        _modes(torch.zeros(3, 2) + 5, torch.zeros(3, 2), torch.zeros(3, 2) - 1),
        torch.zeros(1, 3, 2, dtype=torch.float64),
        ALL3,
        "fde",
        1,
    ),
    (
        _modes(_line((0, 0), (1, 0), 3), _line((0, 0), (2, 0), 3)),
        _line((0, 0), (2, 0), 3)[None],
        ALL3,
        "fde",
        1,
    ),
    (
        _modes(_line((0, 0), (1, 1), 3), _line((0, 0), (1, -1), 3), _line((0, 0), (-1, 1), 3)),
        _line((0, 0), (-1.1, 0.9), 3)[None],
        ALL3,
        "ade",
        2,
    ),
    (  # identical modes: the first wins
        _modes(_line((0, 0), (1, 0), 3), _line((0, 0), (1, 0), 3)),
        _line((0, 0), (1, 0), 3)[None],
        ALL3,
        "fde",
        0,
    ),
    (  # mode 0 ends on the target but strays before; ADE and FDE disagree
        _modes(
            torch.tensor([[9.0, 0], [9, 0], [3, 0]], dtype=torch.float64),
            torch.tensor([[1.0, 0], [2, 0], [3.5, 0]], dtype=torch.float64),
        ),
        _line((0, 0), (1, 0), 3)[None],
        ALL3,
        "fde",
        0,
    ),
    (
        _modes(
            torch.tensor([[9.0, 0], [9, 0], [3, 0]], dtype=torch.float64),
            torch.tensor([[1.0, 0], [2, 0], [3.5, 0]], dtype=torch.float64),
        ),
        _line((0, 0), (1, 0), 3)[None],
        ALL3,
        "ade",
        1,
    ),
    (  # final step masked: FDE is taken at the last valid step (t = 1)
        _modes(
            torch.tensor([[1.0, 0], [2, 0], [30, 0]], dtype=torch.float64),
            torch.tensor([[1.0, 0], [5, 0], [3, 0]], dtype=torch.float64),
        ),
        _line((0, 0), (1, 0), 3)[None],
        torch.tensor([[True, True, False]]),
        "fde",
        0,
    ),
]


@pytest.mark.parametrize(
    ("pred", "target", "valid", "by", "expected"),
    WINNER_CASES,
    ids=["stationary", "straight", "diagonal-ade", "tie-first", "fde-vs-ade-fde",
         "fde-vs-ade-ade", "masked-final"],
)
def test_select_winner(pred, target, valid, by, expected) -> None:
    assert select_winner(pred, target, valid, by).tolist() == [expected]


def test_select_winner_carries_no_gradient() -> None:
    pred = torch.randn(2, 3, 4, 2, requires_grad=True)
    winner = select_winner(pred, torch.zeros(2, 4, 2), torch.ones(2, 4, dtype=torch.bool))
    assert winner.dtype == torch.long
    assert not winner.requires_grad


def test_final_displacement_zero_without_valid_steps() -> None:
    pred = torch.ones(1, 2, 3, 2)
    dist = final_displacement(pred, torch.zeros(1, 3, 2), torch.zeros(1, 3, dtype=torch.bool))
    assert dist.tolist() == [[0.0, 0.0]]


@pytest.mark.parametrize(
    ("offset", "expected"),
    [(0.5, 0.125), (3.0, 2.5), (0.0, 0.0)],
    ids=["quadratic", "linear", "exact"],
)
def test_huber_xy_hand_values(offset: float, expected: float) -> None:
    value = huber_xy(torch.tensor([offset, 0.0]), torch.zeros(2))
    assert value.item() == pytest.approx(expected)


# mode 0 is offset by `offset` along x at every step, mode 1 is far away
@pytest.mark.parametrize(
    ("offset", "expected"),
    [(0.5, 0.125), (3.0, 2.5), (0.0, 0.0)],
    ids=["quadratic", "linear", "exact"],
)
def test_wta_regression_hand_values(offset: float, expected: float) -> None:
    target = _line((0, 0), (1, 0), 4)
    pred = _modes(target + torch.tensor([offset, 0.0], dtype=torch.float64), target + 50)
    loss = wta_regression_loss(pred, target[None], torch.ones(1, 4, dtype=torch.bool))
    assert loss.item() == pytest.approx(expected)


def test_wta_regression_masks_invalid_steps_and_trains_only_winner() -> None:
    target = torch.zeros(1, 3, 2)
    winner = torch.tensor([[0.5, 0.0], [0.5, 0.0], [100.0, 0.0]])
    pred = torch.stack([winner, torch.full((3, 2), 200.0)])[None].requires_grad_(True)
    valid = torch.tensor([[True, True, False]])
    loss = wta_regression_loss(pred, target, valid, by="ade")
    assert loss.item() == pytest.approx(0.125)
    loss.backward()
    assert pred.grad is not None
    assert torch.all(pred.grad[0, 1] == 0)  # loser untouched
    assert torch.all(pred.grad[0, 0, 2] == 0)  # masked step untouched
    assert torch.all(pred.grad[0, 0, :2, 0] > 0)


@pytest.mark.parametrize(
    ("weight", "expected"),
    [(None, (0.125 + 2.5) / 2), ([1.0, 0.0], 0.125 / 2), ([0.5, 2.0], (0.0625 + 5.0) / 2)],
    ids=["none", "zero-weight-counts-in-denominator", "weighted"],
)
def test_wta_regression_weight_reduction(weight, expected) -> None:
    target = torch.zeros(2, 2, 2)
    pred = torch.zeros(2, 1, 2, 2)
    pred[0, 0, :, 0] = 0.5
    pred[1, 0, :, 0] = 3.0
    w = None if weight is None else torch.tensor(weight)
    loss = wta_regression_loss(pred, target, torch.ones(2, 2, dtype=torch.bool), w)
    assert loss.item() == pytest.approx(expected)


def test_wta_regression_item_without_valid_steps_is_not_counted() -> None:
    pred = torch.zeros(2, 1, 2, 2)
    pred[0, 0, :, 0] = 0.5
    valid = torch.tensor([[True, True], [False, False]])
    loss = wta_regression_loss(pred, torch.zeros(2, 2, 2), valid)
    assert loss.item() == pytest.approx(0.125)
    per_item = wta_regression_loss(pred, torch.zeros(2, 2, 2), valid, reduction="none")
    assert per_item.tolist() == pytest.approx([0.125, 0.0])


def test_goal_loss_trains_nearest_goal() -> None:
    goals = torch.tensor([[[0.5, 0.0], [5.0, 5.0]], [[9.0, 9.0], [3.0, 0.0]]], requires_grad=True)
    target = torch.zeros(2, 2)
    loss = goal_loss(goals, target, torch.tensor([True, True]))
    assert loss.item() == pytest.approx((0.125 + 2.5) / 2)
    loss.backward()
    assert goals.grad is not None
    assert goals.grad[0, 1].abs().sum() == 0 and goals.grad[1, 0].abs().sum() == 0
    masked = goal_loss(goals, target, torch.tensor([True, False]))
    assert masked.item() == pytest.approx(0.125)


def test_softmin_targets_hand_values() -> None:
    # FDEs 0 and ln 3 -> softmin = [3/4, 1/4]
    pred = torch.zeros(1, 2, 2, 2, dtype=torch.float64)
    pred[0, 1, -1, 0] = math.log(3.0)
    target = softmin_targets(pred, torch.zeros(1, 2, 2, dtype=torch.float64),
                             torch.ones(1, 2, dtype=torch.bool))
    assert target.tolist()[0] == pytest.approx([0.75, 0.25])


@pytest.mark.parametrize(
    ("scores", "expected"),
    [([0.0, 0.0], 0.5 * 0.25**2), ([math.log(3.0), 0.0], 0.0)],
    ids=["uniform-scores", "scores-match-target"],
)
def test_softmin_classification_hand_values(scores, expected) -> None:
    pred = torch.zeros(1, 2, 2, 2, dtype=torch.float64)
    pred[0, 1, -1, 0] = math.log(3.0)
    logits = torch.tensor([scores], dtype=torch.float64, requires_grad=True)
    loss = softmin_classification_loss(
        logits, pred, torch.zeros(1, 2, 2, dtype=torch.float64), torch.ones(1, 2, dtype=torch.bool)
    )
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    assert logits.grad is not None


# Target q = softmin([0, log 3]) = [0.75, 0.25]; cross-entropy -sum q log p, gradient p - q.
@pytest.mark.parametrize(
    ("scores", "expected", "grad"),
    [([0.0, 0.0], math.log(2.0), [-0.25, 0.25]),
     ([math.log(3.0), 0.0], -(0.75 * math.log(0.75) + 0.25 * math.log(0.25)), [0.0, 0.0])],
    ids=["uniform-scores", "scores-match-target"],
)
def test_softmin_cross_entropy_hand_values(scores, expected, grad) -> None:
    pred = torch.zeros(1, 2, 2, 2, dtype=torch.float64)
    pred[0, 1, -1, 0] = math.log(3.0)
    logits = torch.tensor([scores], dtype=torch.float64, requires_grad=True)
    loss = softmin_classification_loss(
        logits, pred, torch.zeros(1, 2, 2, dtype=torch.float64),
        torch.ones(1, 2, dtype=torch.bool), form="cross_entropy",
    )
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    assert logits.grad is not None
    assert logits.grad[0].tolist() == pytest.approx(grad, abs=1e-12)


def test_softmin_classification_no_gradient_to_trajectories() -> None:
    pred = torch.randn(2, 3, 4, 2, requires_grad=True)
    loss = softmin_classification_loss(
        torch.randn(2, 3), pred, torch.zeros(2, 4, 2), torch.ones(2, 4, dtype=torch.bool)
    )
    assert not loss.requires_grad


BAD_CALLS = [
    (lambda: select_winner(torch.zeros(1, 2, 3), torch.zeros(1, 3, 2),
                           torch.ones(1, 3, dtype=torch.bool)), "pred_xy"),
    (lambda: select_winner(torch.zeros(1, 2, 3, 2), torch.zeros(1, 4, 2),
                           torch.ones(1, 3, dtype=torch.bool)), "target_xy"),
    (lambda: select_winner(torch.zeros(1, 2, 3, 2), torch.zeros(1, 3, 2),
                           torch.ones(1, 3)), "dtype"),
    (lambda: select_winner(torch.zeros(1, 2, 3, 2), torch.zeros(1, 3, 2),
                           torch.ones(1, 3, dtype=torch.bool), "xde"), "by"),  # type: ignore[arg-type]
    (lambda: softmin_targets(torch.zeros(1, 2, 3, 2), torch.zeros(1, 3, 2),
                             torch.ones(1, 3, dtype=torch.bool), 0.0), "temperature"),
    (lambda: softmin_classification_loss(torch.zeros(1, 3), torch.zeros(1, 2, 3, 2),
                                         torch.zeros(1, 3, 2),
                                         torch.ones(1, 3, dtype=torch.bool)), "scores"),
    (lambda: softmin_classification_loss(torch.zeros(1, 2), torch.zeros(1, 2, 3, 2),
                                         torch.zeros(1, 3, 2), torch.ones(1, 3, dtype=torch.bool),
                                         form="ce"), "form"),  # type: ignore[arg-type]
    (lambda: wta_regression_loss(torch.zeros(1, 2, 3, 2), torch.zeros(1, 3, 2),
                                 torch.ones(1, 3, dtype=torch.bool), torch.ones(2)), "weight"),
    (lambda: wta_regression_loss(torch.zeros(1, 2, 3, 2), torch.zeros(1, 3, 2),
                                 torch.ones(1, 3, dtype=torch.bool),
                                 reduction="avg"), "reduction"),  # type: ignore[arg-type]
]


@pytest.mark.parametrize(
    ("call", "match"),
    BAD_CALLS,
    ids=["pred-rank", "target-steps", "valid-dtype", "unknown-by", "temperature-zero",
         "scores-shape", "unknown-cls-form", "weight-shape", "unknown-reduction"],
)
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(LossInputError, match=match):
        call()
