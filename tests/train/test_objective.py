"""MISCObjective end to end on fixed model outputs, against a NumPy re-derivation of the
paper's loss (section Learning) written without the package's loss functions."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from teachers.models.config import ModelConfig
from teachers.train.config import ClsLoss, LossConfig
from teachers.train.objective import MISCObjective

B, K, T, J = 2, 3, 4, 2


class _FixedModel(nn.Module):
    """Stands in for MISCModel: returns the given outputs for the reference window."""

    def __init__(self, outputs: dict[str, torch.Tensor]) -> None:
        super().__init__()
        self.config = ModelConfig(num_modes=K, future_steps=T, use_goal=True,
                                  use_refinement=True)
        self.outputs = outputs

    def forward(self, batch: Any, window: str = "ref", map_cache: Any = None) -> Any:
        assert window == "ref"
        return dict(self.outputs, map_cache=None)


def _huber(d: np.ndarray) -> np.ndarray:
    """Smooth L1 with beta 1, summed over the last (x, y) axis."""
    a = np.abs(d)
    return np.where(a < 1.0, 0.5 * a * a, a - 0.5).sum(-1)


def _reference(out: dict[str, np.ndarray], gt: np.ndarray, t_xy: np.ndarray,
               t_conf: np.ndarray, temperature_m: float) -> dict[str, float]:
    """``L = L_reg + L_goal + L_cls`` summed over the ground truth (c=1) and J teachers."""
    reg = goal = cls = 0.0
    for b in range(B):
        targets = [(gt[b], 1.0)] + [(t_xy[b, j], float(t_conf[b, j])) for j in range(J)]
        logits = out["scores"][b]
        log_p = logits - np.log(np.exp(logits - logits.max()).sum()) - logits.max()
        for target, conf in targets:
            for traj in (out["traj_stage1_xy"][b], out["traj_xy"][b]):
                fde = np.linalg.norm(traj[:, -1] - target[-1], axis=-1)
                winner = int(np.argmin(fde))
                reg += conf * _huber(traj[winner] - target).mean()
            fde_final = np.linalg.norm(out["traj_xy"][b][:, -1] - target[-1], axis=-1)
            q = np.exp(-fde_final / temperature_m)
            q /= q.sum()
            cls += conf * -(q * log_p).sum()
            goal_dist = np.linalg.norm(out["goals_xy"][b] - target[-1], axis=-1)
            goal += conf * _huber(out["goals_xy"][b][int(np.argmin(goal_dist))] - target[-1])
    return {"reg": reg / B, "goal": goal / B, "cls": cls / B}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_objective_with_teachers_matches_the_numpy_derivation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    stage1 = rng.normal(0, 3, (B, K, T, 2))
    out_np = {
        "traj_stage1_xy": stage1,
        "traj_xy": stage1 + rng.normal(0, 0.5, (B, K, T, 2)),
        "goals_xy": stage1[:, :, -1] + rng.normal(0, 0.5, (B, K, 2)),
        "scores": rng.normal(0, 1, (B, K)),
    }
    gt = rng.normal(0, 3, (B, T, 2))
    t_xy = rng.normal(0, 3, (B, J, T, 2))
    t_conf = rng.uniform(0.1, 0.9, (B, J))
    out = {k: torch.tensor(v, dtype=torch.float64) for k, v in out_np.items()}
    batch = {"future_xy_m": torch.tensor(gt), "future_valid": torch.ones(B, T, dtype=torch.bool),
             "teacher_xy_m": torch.tensor(t_xy), "teacher_conf": torch.tensor(t_conf),
             "teacher_mask": torch.ones(B, J, dtype=torch.bool)}
    loss = LossConfig(teacher=True, teacher_cls=True, cls_loss=ClsLoss.CROSS_ENTROPY,
                      cls_temperature_m=1.5, reg_weight=1.0, goal_weight=0.5, cls_weight=2.0)
    terms = MISCObjective(_FixedModel(out), loss, shift_steps=1)(batch)  # type: ignore[arg-type]
    want = _reference(out_np, gt, t_xy, t_conf, 1.5)
    for key in ("reg", "goal", "cls"):
        assert float(terms[key]) == pytest.approx(want[key], rel=1e-9), key
    total = want["reg"] + 0.5 * want["goal"] + 2.0 * want["cls"]
    assert float(terms["total"]) == pytest.approx(total, rel=1e-9)


def test_hand_worked_single_item() -> None:
    """One item, K=2, T=1, one teacher at confidence 0.5; every number by hand.

    Modes end at (0, 0) and (4, 0); ground truth at (1, 0), teacher at (4, 1). Stage 1 and
    the refinement agree (delta 0), goals are the end points, scores are equal.

    * reg: gt winner mode 0, Huber(1, 0) = 0.5, twice (two stages) = 1.0; teacher winner
      mode 1, Huber(0, 1) = 0.5, twice, times 0.5 = 0.5; total 1.5.
    * goal: 0.5 (gt) + 0.5 * 0.5 (teacher) = 0.75.
    * cls (T = 1 m): gt FDEs (1, 3) -> q = (e^-1, e^-3) / sum; teacher FDEs (sqrt 17, 1);
      p = (1/2, 1/2) so CE = log 2 for any q: log 2 * (1 + 0.5).
    """
    traj = torch.tensor([[[[0.0, 0.0]], [[4.0, 0.0]]]], dtype=torch.float64)
    out = {"traj_stage1_xy": traj, "traj_xy": traj.clone(), "goals_xy": traj[:, :, -1].clone(),
           "scores": torch.zeros(1, 2, dtype=torch.float64)}
    batch = {"future_xy_m": torch.tensor([[[1.0, 0.0]]], dtype=torch.float64),
             "future_valid": torch.ones(1, 1, dtype=torch.bool),
             "teacher_xy_m": torch.tensor([[[[4.0, 1.0]]]], dtype=torch.float64),
             "teacher_conf": torch.tensor([[0.5]], dtype=torch.float64),
             "teacher_mask": torch.ones(1, 1, dtype=torch.bool)}
    model = _FixedModel(out)
    model.config = ModelConfig(num_modes=2, future_steps=1, history_steps=2,
                               temporal_strides=(1,))
    terms = MISCObjective(model, LossConfig(teacher=True), shift_steps=1)(batch)  # type: ignore[arg-type]
    assert float(terms["reg"]) == pytest.approx(1.5)
    assert float(terms["goal"]) == pytest.approx(0.75)
    assert float(terms["cls"]) == pytest.approx(1.5 * np.log(2))
    assert float(terms["total"]) == pytest.approx(1.5 + 0.75 + 1.5 * np.log(2))


@pytest.mark.parametrize(("assignment", "reg", "goal"), [
    # both teachers pull mode 0 (at the origin): 0.5 * Huber(1, 0) + 0.5 * Huber(0, 1) per
    # stage = 0.5, twice = 1.0; ground truth at the origin adds 0; goal 0.5 * 0.5 * 2 = 0.5
    ("wta", 1.0, 0.5),
    # one-to-one: teacher (1, 0) on mode 1 at (4, 0) and teacher (0, 1) on mode 0 cost
    # 3 + 1 = 4 m, the other way 1 + sqrt 17 = 5.12 m; so 0.5 * Huber(3, 0) + 0.5 * Huber(0, 1)
    # = 0.5 * 2.5 + 0.5 * 0.5 = 1.5 per stage, twice 3.0; goal as one stage, 1.5
    ("hungarian", 3.0, 1.5),
])
def test_teacher_assignment_in_the_objective_hand_worked(assignment: str, reg: float,
                                                         goal: float) -> None:
    """One item, K=2, T=1: modes end at (0, 0) and (4, 0), ground truth at (0, 0), two
    teachers at (1, 0) and (0, 1), each at confidence 0.5, both nearest mode 0."""
    from teachers.train.config import TeacherAssignment

    traj = torch.tensor([[[[0.0, 0.0]], [[4.0, 0.0]]]], dtype=torch.float64)
    out = {"traj_stage1_xy": traj, "traj_xy": traj.clone(), "goals_xy": traj[:, :, -1].clone(),
           "scores": torch.zeros(1, 2, dtype=torch.float64)}
    batch = {"future_xy_m": torch.tensor([[[0.0, 0.0]]], dtype=torch.float64),
             "future_valid": torch.ones(1, 1, dtype=torch.bool),
             "teacher_xy_m": torch.tensor([[[[1.0, 0.0]], [[0.0, 1.0]]]], dtype=torch.float64),
             "teacher_conf": torch.tensor([[0.5, 0.5]], dtype=torch.float64),
             "teacher_mask": torch.ones(1, 2, dtype=torch.bool)}
    model = _FixedModel(out)
    model.config = ModelConfig(num_modes=2, future_steps=1, history_steps=2,
                               temporal_strides=(1,))
    loss = LossConfig(teacher=True, teacher_assignment=TeacherAssignment(assignment))
    terms = MISCObjective(model, loss, shift_steps=1)(batch)  # type: ignore[arg-type]
    assert float(terms["reg"]) == pytest.approx(reg)
    assert float(terms["goal"]) == pytest.approx(goal)


class _TwoWindowModel(nn.Module):
    """Stands in for MISCModel on both windows: each window's trajectories are a parameter."""

    def __init__(self, ref_xy: torch.Tensor, shift_xy: torch.Tensor) -> None:
        super().__init__()
        self.config = ModelConfig(num_modes=ref_xy.shape[1], future_steps=ref_xy.shape[2],
                                  use_goal=False, use_refinement=True)
        self.ref_xy = nn.Parameter(ref_xy)
        self.shift_xy = nn.Parameter(shift_xy)

    def forward(self, batch: Any, window: str = "ref", map_cache: Any = None) -> Any:
        traj = (self.ref_xy if window == "ref" else self.shift_xy) * 1.0  # an op, as a net has
        return {"traj_stage1_xy": traj, "traj_xy": traj, "goals_xy": traj[:, :, -1],
                "scores": torch.zeros(traj.shape[:2], dtype=traj.dtype), "map_cache": None}


def _two_windows(seed: int) -> tuple[_TwoWindowModel, dict[str, torch.Tensor]]:
    gen = torch.Generator().manual_seed(seed)
    ref = torch.randn(B, K, T, 2, generator=gen, dtype=torch.float64)
    shift = torch.randn(B, K, T, 2, generator=gen, dtype=torch.float64)
    batch = {"future_xy_m": torch.randn(B, T, 2, generator=gen, dtype=torch.float64),
             "future_valid": torch.ones(B, T, dtype=torch.bool),
             "shift_agent_valid": torch.ones(B, 1, 5, dtype=torch.bool)}
    return _TwoWindowModel(ref, shift), batch


def test_winner_matching_in_the_objective_is_the_wta_winner_of_the_ground_truth() -> None:
    from teachers.losses.consistency import temporal_consistency_loss
    from teachers.losses.wta import select_winner
    from teachers.train.config import Matching

    model, batch = _two_windows(0)
    batch["future_valid"][1] = False  # no ground truth: no winner, no consistency term
    loss = LossConfig(temporal=True, matching=Matching.WINNER)
    terms = MISCObjective(model, loss, shift_steps=1)(batch)  # type: ignore[arg-type]
    winner = select_winner(model.ref_xy[:1], batch["future_xy_m"][:1],
                           batch["future_valid"][:1])
    want = temporal_consistency_loss(model.ref_xy[:1], model.shift_xy[:1], 1, "winner",
                                     winner=winner)
    assert terms["temporal"].item() == pytest.approx(want.item(), rel=1e-12)
    grad = torch.autograd.grad(terms["temporal"], model.ref_xy)[0].abs().sum(dim=(2, 3))
    assert grad[0, winner[0]] > 0
    assert float(grad.sum() - grad[0, winner[0]]) == 0.0  # other modes, other item: none


@pytest.mark.parametrize(("stop_grad", "shifted_learns"), [(True, False), (False, True)],
                         ids=["current-window-learns", "both-windows-learn"])
@pytest.mark.parametrize("matching", ["bidirectional", "winner"])
def test_temporal_stop_grad_decides_which_window_learns(stop_grad: bool, shifted_learns: bool,
                                                        matching: str) -> None:
    from teachers.train.config import Matching

    model, batch = _two_windows(1)
    loss = LossConfig(temporal=True, temporal_stop_grad=stop_grad, matching=Matching(matching))
    terms = MISCObjective(model, loss, shift_steps=1)(batch)  # type: ignore[arg-type]
    grad_ref, grad_shift = torch.autograd.grad(terms["temporal"], (model.ref_xy, model.shift_xy),
                                               allow_unused=True)
    assert grad_ref is not None and grad_ref.abs().sum() > 0  # the current window always learns
    assert (grad_shift is not None and bool(grad_shift.abs().sum() > 0)) is shifted_learns


@pytest.mark.parametrize("beta_m", [1.0, 0.1])
def test_temporal_beta_reaches_the_consistency_loss(beta_m: float) -> None:
    from teachers.losses.consistency import temporal_consistency_loss
    from teachers.train.config import Matching

    model, batch = _two_windows(3)
    loss = LossConfig(temporal=True, matching=Matching.HUNGARIAN, temporal_beta_m=beta_m)
    terms = MISCObjective(model, loss, shift_steps=1)(batch)  # type: ignore[arg-type]
    want = temporal_consistency_loss(model.ref_xy, model.shift_xy, 1, "hungarian",
                                     stop_grad_shifted=True, beta=beta_m)
    other = temporal_consistency_loss(model.ref_xy, model.shift_xy, 1, "hungarian",
                                      stop_grad_shifted=True, beta=1.1 - beta_m)
    assert terms["temporal"].item() == pytest.approx(want.item(), rel=1e-12)
    assert terms["temporal"].item() != pytest.approx(other.item(), rel=1e-6)


@pytest.mark.parametrize("scale", [0.0, 0.25, 1.0])
def test_temporal_scale_multiplies_the_temporal_weight_in_the_total(scale: float) -> None:
    from teachers.train.config import Matching

    model, batch = _two_windows(3)
    loss = LossConfig(temporal=True, matching=Matching.HUNGARIAN, temporal_weight=2.0)
    terms = MISCObjective(model, loss, shift_steps=1)(batch,  # type: ignore[arg-type]
                                                     temporal_scale=scale)
    rest = sum(v for k, v in terms.items() if k not in ("total", "temporal"))
    assert terms["temporal"].item() > 0
    assert terms["total"].item() == pytest.approx(
        (rest + 2.0 * scale * terms["temporal"]).item(), rel=1e-6)
