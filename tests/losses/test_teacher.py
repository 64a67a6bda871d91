from __future__ import annotations

import pytest
import torch

from teachers.errors import LossInputError
from teachers.losses.teacher import assign_teachers, teacher_target_loss
from teachers.losses.wta import goal_loss, softmin_classification_loss, wta_regression_loss

B, K, T = 3, 4, 5


def _batch(seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    gt_valid = torch.ones(B, T, dtype=torch.bool)
    gt_valid[1, 3:] = False  # item 1 has a masked tail
    return {
        "pred_xy": torch.randn(B, K, T, 2, generator=gen, dtype=torch.float64) * 3,
        "scores": torch.randn(B, K, generator=gen, dtype=torch.float64),
        "gt_xy": torch.randn(B, T, 2, generator=gen, dtype=torch.float64) * 3,
        "gt_valid": gt_valid,
    }


def _no_teachers() -> dict[str, torch.Tensor]:
    return {
        "teacher_xy_m": torch.zeros(B, 0, T, 2, dtype=torch.float64),
        "teacher_conf": torch.zeros(B, 0, dtype=torch.float64),
        "teacher_mask": torch.zeros(B, 0, dtype=torch.bool),
    }


def test_zero_teachers_equals_plain_wta_losses() -> None:
    batch = _batch()
    goals = torch.randn(B, K, 2, dtype=torch.float64)
    out = teacher_target_loss(**batch, **_no_teachers(), goals_xy=goals, temperature_m=2.0)
    reg = wta_regression_loss(batch["pred_xy"], batch["gt_xy"], batch["gt_valid"])
    cls = softmin_classification_loss(
        batch["scores"], batch["pred_xy"], batch["gt_xy"], batch["gt_valid"], 2.0
    )
    goal = goal_loss(goals, batch["gt_xy"][:, -1], batch["gt_valid"][:, -1])
    assert set(out) == {"reg", "cls", "goal"}
    assert torch.allclose(out["reg"], reg)
    assert torch.allclose(out["cls"], cls)
    # the goal loss is averaged over the 3 items with a target, goal_loss over the 2 whose
    # final step is valid
    assert torch.allclose(out["goal"], goal * 2 / 3)


@pytest.mark.parametrize(
    ("conf", "mask"),
    [(0.0, True), (1.0, False), (0.7, False)],
    ids=["conf-zero", "masked-out", "masked-with-conf"],
)
def test_absent_teacher_contributes_nothing(conf: float, mask: bool) -> None:
    batch = _batch(1)
    far_teacher = torch.full((B, 1, T, 2), 80.0, dtype=torch.float64)
    teachers = {
        "teacher_xy_m": far_teacher,
        "teacher_conf": torch.full((B, 1), conf, dtype=torch.float64),
        "teacher_mask": torch.full((B, 1), mask),
    }
    with_teacher = teacher_target_loss(**batch, **teachers)
    without = teacher_target_loss(**batch, **_no_teachers())
    for key in ("reg", "cls"):
        assert torch.allclose(with_teacher[key], without[key])


def test_confidence_weighting_hand_values() -> None:
    # K = 1, T = 1: item loss is Huber(pred, target); GT off by 0.5 m, teacher off by 3 m
    pred = torch.zeros(1, 1, 1, 2, dtype=torch.float64, requires_grad=True)
    gt = torch.tensor([[[0.5, 0.0]]], dtype=torch.float64)
    teacher = torch.tensor([[[[3.0, 0.0]], [[0.0, 0.5]]]], dtype=torch.float64)
    out = teacher_target_loss(
        pred, torch.zeros(1, 1, dtype=torch.float64), gt, torch.ones(1, 1, dtype=torch.bool),
        teacher, torch.tensor([[0.4, 0.6]], dtype=torch.float64), torch.tensor([[True, True]]),
    )
    assert out["reg"].item() == pytest.approx(0.125 + 0.4 * 2.5 + 0.6 * 0.125)
    assert out["cls"].item() == pytest.approx(0.0)  # one mode: probability 1 = target
    out["reg"].backward()
    assert pred.grad is not None and pred.grad.abs().sum() > 0


def test_teacher_identical_to_ground_truth_scales_by_one_plus_conf() -> None:
    batch = _batch(2)
    batch["gt_valid"] = torch.ones(B, T, dtype=torch.bool)
    teachers = {
        "teacher_xy_m": batch["gt_xy"][:, None].clone(),
        "teacher_conf": torch.full((B, 1), 0.25, dtype=torch.float64),
        "teacher_mask": torch.ones(B, 1, dtype=torch.bool),
    }
    out = teacher_target_loss(**batch, **teachers)
    base = teacher_target_loss(**batch, **_no_teachers())
    for key in ("reg", "cls"):
        assert torch.allclose(out[key], 1.25 * base[key])


def test_teacher_supervises_item_without_ground_truth() -> None:
    pred = torch.zeros(2, 1, 2, 2, dtype=torch.float64)
    gt = torch.zeros(2, 2, 2, dtype=torch.float64)
    gt[0, :, 0] = 0.5
    gt_valid = torch.tensor([[True, True], [False, False]])
    teacher = torch.zeros(2, 1, 2, 2, dtype=torch.float64)
    teacher[1, 0, :, 0] = 0.5
    out = teacher_target_loss(
        pred, torch.zeros(2, 1, dtype=torch.float64), gt, gt_valid, teacher,
        torch.tensor([[0.0], [1.0]], dtype=torch.float64), torch.tensor([[False], [True]]),
    )
    assert out["reg"].item() == pytest.approx((0.125 + 0.125) / 2)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("teacher_conf", torch.tensor([[-0.1]] * B, dtype=torch.float64), "teacher_conf"),
        ("teacher_conf", torch.tensor([[float("nan")]] * B, dtype=torch.float64), "teacher_conf"),
        ("teacher_mask", torch.ones(B, 2, dtype=torch.bool), "teacher_mask"),
        ("teacher_xy_m", torch.zeros(B, 1, T + 1, 2, dtype=torch.float64), "teacher_xy_m"),
    ],
    ids=["negative-conf", "nan-conf", "mask-shape", "teacher-steps"],
)
def test_bad_teacher_inputs_raise(field, value, match) -> None:
    teachers = {
        "teacher_xy_m": torch.zeros(B, 1, T, 2, dtype=torch.float64),
        "teacher_conf": torch.full((B, 1), 0.5, dtype=torch.float64),
        "teacher_mask": torch.ones(B, 1, dtype=torch.bool),
    }
    teachers[field] = value
    with pytest.raises(LossInputError, match=match):
        teacher_target_loss(**_batch(), **teachers)


@pytest.mark.parametrize("form", ["huber", "cross_entropy"])
def test_teacher_cls_off_scores_against_ground_truth_only(form: str) -> None:
    batch = _batch(2)
    gen = torch.Generator().manual_seed(3)
    teachers = {
        "teacher_xy_m": torch.randn(B, 2, T, 2, generator=gen, dtype=torch.float64) * 3,
        "teacher_conf": torch.tensor([[0.6, 0.4]] * B, dtype=torch.float64),
        "teacher_mask": torch.ones(B, 2, dtype=torch.bool),
    }
    off = teacher_target_loss(**batch, **teachers, cls_form=form, teacher_cls=False)
    on = teacher_target_loss(**batch, **teachers, cls_form=form)
    gt_only = teacher_target_loss(**batch, **_no_teachers(), cls_form=form)
    assert torch.allclose(off["cls"], gt_only["cls"])
    assert torch.allclose(off["reg"], on["reg"])  # the teachers still act on the trajectories
    assert not torch.allclose(on["cls"], gt_only["cls"])


def _line(end_x: float, end_y: float, steps: int = 2) -> list[list[float]]:
    """A straight path from the origin to (end_x, end_y), ``steps`` waypoints."""
    return [[end_x * (t + 1) / steps, end_y * (t + 1) / steps] for t in range(steps)]


# (mode endpoints, teacher endpoints, present, expected mode of each teacher); the cost of
# teacher j on mode k is the distance of their endpoints (FDE), metres.
ASSIGN_CASES = [
    # teachers at x = 0 and x = 1, modes at x = 0.4 and x = 10: costs [[0.4, 10], [0.6, 9]];
    # (0->0, 1->1) = 9.4 beats (0->1, 1->0) = 10.6, though both teachers are nearest mode 0
    ([(0.4, 0.0), (10.0, 0.0)], [(0.0, 0.0), (1.0, 0.0)], [True, True], [0, 1]),
    # an absent teacher gets -1 and takes no mode from the present one
    ([(0.0, 0.0), (5.0, 0.0)], [(0.1, 0.0), (0.2, 0.0)], [False, True], [-1, 0]),
    # three teachers, two modes: the teacher of largest cost is left without a mode
    ([(0.0, 0.0), (5.0, 0.0)], [(0.0, 0.0), (50.0, 0.0), (5.0, 0.0)], [True, True, True],
     [0, -1, 1]),
]


@pytest.mark.parametrize(("modes", "teachers", "present", "expected"), ASSIGN_CASES)
def test_assign_teachers_hand_cases(modes, teachers, present, expected) -> None:
    pred = torch.tensor([[_line(*m) for m in modes]], dtype=torch.float64)
    teacher = torch.tensor([[_line(*t) for t in teachers]], dtype=torch.float64)
    got = assign_teachers(pred, teacher, torch.tensor([present]))
    assert got.tolist() == [expected]


@pytest.mark.parametrize("seed", range(5))
def test_assign_teachers_is_one_to_one_and_optimal(seed: int) -> None:
    """Property: distinct modes, and no permutation of K = 4 modes has a lower total FDE."""
    import itertools

    gen = torch.Generator().manual_seed(seed)
    pred = torch.randn(2, K, T, 2, generator=gen, dtype=torch.float64) * 4
    teacher = torch.randn(2, K, T, 2, generator=gen, dtype=torch.float64) * 4
    got = assign_teachers(pred, teacher, torch.ones(2, K, dtype=torch.bool))
    for item in range(2):
        modes = got[item].tolist()
        assert sorted(modes) == list(range(K))
        fde = torch.linalg.vector_norm(pred[item, None, :, -1] - teacher[item, :, None, -1],
                                       dim=-1)  # [J, K]
        best = min(sum(fde[j, p[j]].item() for j in range(K))
                   for p in itertools.permutations(range(K)))
        assert sum(fde[j, modes[j]].item() for j in range(K)) == pytest.approx(best)


def test_hungarian_assignment_pulls_the_assigned_mode_hand_values() -> None:
    # K = 2, T = 1; both teachers sit nearest mode 0. WTA: both pull mode 0; one-to-one:
    # teacher 0 (at the mode-0 point, cost 0) keeps mode 0, teacher 1 (0.5 m off mode 0,
    # 2.5 m off mode 1) gets mode 1: total 0 + 2.5 against 0.5 + 3.0.
    pred = torch.tensor([[[[0.0, 0.0]], [[3.0, 0.0]]]], dtype=torch.float64, requires_grad=True)
    gt = torch.tensor([[[0.0, 0.0]]], dtype=torch.float64)
    teacher = torch.tensor([[[[0.0, 0.0]], [[0.5, 0.0]]]], dtype=torch.float64)
    args = (pred, torch.zeros(1, 2, dtype=torch.float64), gt, torch.ones(1, 1, dtype=torch.bool),
            teacher, torch.tensor([[0.5, 0.5]], dtype=torch.float64), torch.tensor([[True, True]]))
    wta = teacher_target_loss(*args)
    one_to_one = teacher_target_loss(*args, assignment="hungarian")
    # WTA: GT 0, teacher 0 0, teacher 1 0.5 * Huber(0.5) = 0.5 * 0.125
    assert wta["reg"].item() == pytest.approx(0.0625)
    # one-to-one: teacher 1 on mode 1, 2.5 m off: 0.5 * (2.5 - 0.5) = 1.0
    assert one_to_one["reg"].item() == pytest.approx(1.0)
    one_to_one["reg"].backward()
    assert pred.grad is not None and pred.grad[0, 1].abs().sum() > 0


def test_hungarian_assignment_equals_wta_when_teachers_pick_distinct_modes() -> None:
    batch = _batch(3)
    # each teacher is its mode plus a small offset, so nearest = assigned
    teachers = {
        "teacher_xy_m": batch["pred_xy"].detach() + 0.01,
        "teacher_conf": torch.full((B, K), 1.0 / K, dtype=torch.float64),
        "teacher_mask": torch.ones(B, K, dtype=torch.bool),
    }
    goals = batch["pred_xy"][:, :, -1].detach().clone()
    wta = teacher_target_loss(**batch, **teachers, goals_xy=goals)
    hung = teacher_target_loss(**batch, **teachers, goals_xy=goals, assignment="hungarian")
    for key in ("reg", "cls", "goal"):
        assert torch.allclose(wta[key], hung[key])


def test_unknown_assignment_raises() -> None:
    with pytest.raises(LossInputError, match="assignment"):
        teacher_target_loss(**_batch(), **_no_teachers(), assignment="nearest")  # type: ignore[arg-type]


@pytest.mark.parametrize("form", ["cross_entropy", "huber"])
def test_conf_scores_adds_the_teachers_confidences_as_score_target(form: str) -> None:
    # K = 2, T = 1: modes at (0, 0) and (4, 0), each with a teacher on it (conf 0.25 and
    # 0.75), so the one-to-one assignment is the identity and q = (0.25, 0.75), of total
    # weight 1. Scores (0, log 3) give p = (0.25, 0.75): the cross-entropy is the entropy
    # -(0.25 log 0.25 + 0.75 log 0.75) = 0.5623, the Huber form 0 (p = q).
    import math

    pred = torch.tensor([[[[0.0, 0.0]], [[4.0, 0.0]]]], dtype=torch.float64)
    args = (pred, torch.tensor([[0.0, math.log(3.0)]], dtype=torch.float64),
            torch.tensor([[[0.0, 0.0]]], dtype=torch.float64), torch.ones(1, 1, dtype=torch.bool),
            pred.clone(), torch.tensor([[0.25, 0.75]], dtype=torch.float64),
            torch.tensor([[True, True]]))
    kwargs = {"cls_form": form, "teacher_cls": False, "assignment": "hungarian"}
    without = teacher_target_loss(*args, **kwargs)  # type: ignore[arg-type]
    with_conf = teacher_target_loss(*args, **kwargs, conf_scores=True)  # type: ignore[arg-type]
    expected = -(0.25 * math.log(0.25) + 0.75 * math.log(0.75)) if form == "cross_entropy" \
        else 0.0
    assert (with_conf["cls"] - without["cls"]).item() == pytest.approx(expected)
    assert with_conf["reg"].item() == pytest.approx(without["reg"].item())


def test_conf_scores_needs_the_one_to_one_assignment() -> None:
    with pytest.raises(LossInputError, match="hungarian"):
        teacher_target_loss(**_batch(), **_no_teachers(), conf_scores=True)
