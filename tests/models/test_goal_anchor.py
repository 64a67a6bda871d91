"""The goal-anchored completion: the stage-1 trajectory ends on its goal by construction."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.errors import ConfigError
from teachers.models.config import BackboneKind, ModelConfig
from teachers.models.heads import goal_anchored_path
from teachers.models.testing import make_synthetic_batch
from tests.models.test_models import fit_one_batch
from tests.models.tiny import BACKBONES, A, L, M, P, T, tiny_model

# residual [T=2 steps of (x, y)], goal (x, y) -> path, worked by hand with s_t = (t+1)/2:
# path[t] = s_t * goal + r[t] - s_t * r[1]
PATH_CASES = [
    pytest.param([[0, 0], [0, 0]], [4, 2], [[2, 1], [4, 2]], id="no-residual-straight-line"),
    pytest.param([[1, 1], [1, 1]], [0, 0], [[0.5, 0.5], [0, 0]], id="constant-residual-pinned"),
    pytest.param([[3, -1], [2, 4]], [10, 0], [[7, -3], [10, 0]], id="mixed"),
]


@pytest.mark.parametrize(("residual", "goal", "want"), PATH_CASES)
def test_goal_anchored_path_by_hand(residual: list[list[float]], goal: list[float],
                                    want: list[list[float]]) -> None:
    got = goal_anchored_path(torch.tensor(residual, dtype=torch.float64)[None, None],
                             torch.tensor(goal, dtype=torch.float64)[None, None])
    torch.testing.assert_close(got[0, 0], torch.tensor(want, dtype=torch.float64))


@settings(max_examples=30, deadline=None)
@given(steps=st.integers(1, 12), seed=st.integers(0, 10_000))
def test_goal_anchored_path_ends_on_the_goal(steps: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    residual = torch.randn(2, 3, steps, 2, generator=g, dtype=torch.float64) * 50
    goals = torch.randn(2, 3, 2, generator=g, dtype=torch.float64) * 50
    path = goal_anchored_path(residual, goals)
    torch.testing.assert_close(path[:, :, -1], goals)
    # A residual that is already zero at the end passes through unchanged, plus the line.
    pinned = residual - residual[:, :, -1:]
    line = torch.arange(1, steps + 1, dtype=torch.float64)[:, None] / steps * goals[:, :, None]
    torch.testing.assert_close(goal_anchored_path(pinned, goals), line + pinned)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_anchored_model_stage1_ends_on_its_goals(backbone: BackboneKind) -> None:
    batch = make_synthetic_batch(4, A, L, M, T, P, seed=1)
    out = tiny_model(backbone=backbone, goal_anchored_completion=True)(batch)
    torch.testing.assert_close(out["traj_stage1_xy"][:, :, -1], out["goals_xy"],
                               atol=1e-4, rtol=0)
    free = tiny_model(backbone=backbone)(batch)
    gap = (free["traj_stage1_xy"][:, :, -1] - free["goals_xy"]).norm(dim=-1)
    assert gap.mean() > 1e-2  # without the option nothing ties the two together


def test_anchored_model_trains_and_gives_goals_the_trajectory_gradient() -> None:
    model = tiny_model(backbone=BackboneKind.MLP, goal_anchored_completion=True)
    batch = make_synthetic_batch(8, A, L, M, T, P, seed=2)
    out = model(batch)
    out["traj_stage1_xy"].sum().backward()
    assert model.goal_head is not None
    grads = [p.grad for p in model.goal_head.parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in grads)
    model.zero_grad()
    losses = fit_one_batch(model, batch)
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


def test_option_is_left_out_of_the_config_at_its_default() -> None:
    assert "goal_anchored_completion" not in ModelConfig().to_dict()
    assert ModelConfig(goal_anchored_completion=True).to_dict()["goal_anchored_completion"]
    assert ModelConfig.from_dict({"goal_anchored_completion": True}).goal_anchored_completion


def test_option_needs_a_goal_stage() -> None:
    with pytest.raises(ConfigError, match="goal_anchored_completion"):
        ModelConfig(use_goal=False, goal_anchored_completion=True)
