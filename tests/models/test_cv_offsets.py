"""Outputs as offsets from the constant-velocity path (``model.constant_velocity_offsets``)."""

from __future__ import annotations

import pytest
import torch

from teachers.errors import ConfigError
from teachers.models.config import BackboneKind, ModelConfig
from teachers.models.scorer import constant_velocity_path, kinematic_prior_logits
from teachers.models.testing import make_synthetic_batch
from tests.models.test_models import fit_one_batch
from tests.models.tiny import A, L, M, P, T, tiny_model

# history (last two steps matter) and T -> the path, worked by hand: (t + 1) * (h[-1] - h[-2])
PATH_CASES = [
    pytest.param([[5, 5], [0, 0], [1, 2]], 3, [[1, 2], [2, 4], [3, 6]], id="moving"),
    pytest.param([[0, 0], [4, 4], [4, 4]], 2, [[0, 0], [0, 0]], id="stopped-at-the-end"),
    pytest.param([[0, 0], [-0.5, 0.25]], 1, [[-0.5, 0.25]], id="one-step"),
]


@pytest.mark.parametrize(("hist", "steps", "want"), PATH_CASES)
def test_constant_velocity_path_by_hand(hist: list[list[float]], steps: int,
                                        want: list[list[float]]) -> None:
    got = constant_velocity_path(torch.tensor(hist, dtype=torch.float64)[None], steps)
    torch.testing.assert_close(got[0], torch.tensor(want, dtype=torch.float64))


def test_constant_velocity_path_names_a_bad_shape() -> None:
    with pytest.raises(ValueError, match=r"hist_xy.*\[B, M >= 2, 2\]"):
        constant_velocity_path(torch.zeros(2, 1, 2), 3)


def test_kinematic_prior_is_zero_on_the_constant_velocity_end() -> None:
    hist = torch.tensor([[[0.0, 0.0], [1.0, 0.5]]])
    cv = hist[:, -1][:, None, None] + constant_velocity_path(hist, 4)[:, None]  # [1, 1, 4, 2]
    logits = kinematic_prior_logits(torch.cat([cv, cv + 3.0], dim=1), hist, scale_m=2.0)
    torch.testing.assert_close(logits, torch.tensor([[0.0, -(18.0 ** 0.5) / 2.0]]))


def _pair(**overrides: object) -> tuple[dict, dict]:
    """The same weights' outputs with and without the option (it adds no parameters)."""
    batch = make_synthetic_batch(4, A, L, M, T, P, seed=3)
    plain = tiny_model(seed=5, backbone=BackboneKind.MLP, **overrides)
    offset = tiny_model(seed=5, backbone=BackboneKind.MLP, constant_velocity_offsets=True,
                        **overrides)
    assert [p.shape for p in plain.parameters()] == [p.shape for p in offset.parameters()]
    offset.load_state_dict(plain.state_dict())
    return dict(plain(batch)), dict(offset(batch))


def test_direct_regression_adds_the_constant_velocity_path() -> None:
    plain, offset = _pair(use_goal=False, use_refinement=False)
    cv = constant_velocity_path(plain["hist_xy"], T)[:, None]
    torch.testing.assert_close(offset["traj_stage1_xy"], plain["traj_stage1_xy"] + cv)
    torch.testing.assert_close(offset["goals_xy"], plain["goals_xy"] + cv[:, :, -1])
    # The stage-1 scores read phi alone, which the option does not touch (no prior here).
    torch.testing.assert_close(offset["scores"], plain["scores"])


@pytest.mark.parametrize("anchored", [False, True])
def test_goals_are_offsets_from_the_constant_velocity_end(anchored: bool) -> None:
    plain, offset = _pair(goal_anchored_completion=anchored)
    cv_end = constant_velocity_path(plain["hist_xy"], T)[:, -1]
    torch.testing.assert_close(offset["goals_xy"], plain["goals_xy"] + cv_end[:, None])
    if anchored:  # the completion still ends on its (shifted) goal
        torch.testing.assert_close(offset["traj_stage1_xy"][:, :, -1], offset["goals_xy"],
                                   atol=1e-4, rtol=0)


def test_offsets_model_trains() -> None:
    model = tiny_model(backbone=BackboneKind.MLP, constant_velocity_offsets=True,
                       goal_anchored_completion=True)
    losses = fit_one_batch(model, make_synthetic_batch(8, A, L, M, T, P, seed=2))
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


def test_option_is_left_out_of_the_config_at_its_default() -> None:
    assert "constant_velocity_offsets" not in ModelConfig().to_dict()
    assert ModelConfig(constant_velocity_offsets=True).to_dict()["constant_velocity_offsets"]
    assert ModelConfig.from_dict({"constant_velocity_offsets": True}).constant_velocity_offsets


# history, n, T, observed steps (None: all) -> the path, by hand: (t + 1) * (h[-1] - h[-1-n]) / n
MEAN_PATH_CASES = [
    pytest.param([[0, 0], [1, 0], [3, 0]], 2, 2, None, [[1.5, 0], [3, 0]], id="mean-of-two"),
    pytest.param([[9, 9], [0, 0], [2, 1], [4, 2], [6, 3]], 3, 1, None, [[2, 1]],
                 id="steady-three"),
    # first seen 1 step before the last: the filled leading steps would add zero moves
    pytest.param([[1, 0], [1, 0], [1, 0], [3, 0]], 3, 1, [False, False, True, True], [[2, 0]],
                 id="short-track-uses-what-it-has"),
    pytest.param([[1, 0], [1, 0], [1, 0], [3, 0]], 3, 1, None, [[2 / 3, 0]],
                 id="no-valid-mask-counts-every-step"),
    pytest.param([[5, 5], [5, 5], [5, 5], [5, 5]], 3, 2, [False, False, False, True],
                 [[0, 0], [0, 0]], id="one-observed-step-stands-still"),
]


@pytest.mark.parametrize(("hist", "n", "steps", "valid", "want"), MEAN_PATH_CASES)
def test_mean_displacement_path_by_hand(hist: list[list[float]], n: int, steps: int,
                                        valid: list[bool] | None,
                                        want: list[list[float]]) -> None:
    mask = None if valid is None else torch.tensor(valid)[None]
    got = constant_velocity_path(torch.tensor(hist, dtype=torch.float64)[None], steps, n, mask)
    torch.testing.assert_close(got[0], torch.tensor(want, dtype=torch.float64))


def test_one_step_mean_is_the_last_displacement_whatever_the_mask() -> None:
    hist = torch.randn(3, 6, 2, generator=torch.Generator().manual_seed(0))
    valid = torch.tensor([[True] * 6, [False] * 4 + [True] * 2, [False] * 5 + [True]])
    torch.testing.assert_close(constant_velocity_path(hist, 4, 1, valid),
                               constant_velocity_path(hist, 4))


@pytest.mark.parametrize("n", [0, 3])
def test_mean_path_names_a_bad_step_count(n: int) -> None:
    with pytest.raises(ValueError, match=r"velocity_steps: expected 1 <= n <= M - 1 = 2"):
        constant_velocity_path(torch.zeros(1, 3, 2), 2, n)


def test_model_offsets_use_the_mean_displacement() -> None:
    batch = make_synthetic_batch(4, A, L, M, T, P, seed=3)
    models = [tiny_model(seed=5, backbone=BackboneKind.MLP, goal_anchored_completion=True,
                         **extra)
              for extra in ({}, {"constant_velocity_offsets": True},
                            {"constant_velocity_offsets": True, "constant_velocity_steps": 3})]
    for model in models[1:]:
        model.load_state_dict(models[0].state_dict())
    plain, last, mean3 = (dict(model(batch)) for model in models)
    cv3 = constant_velocity_path(plain["hist_xy"], T, 3, batch["agent_valid"][:, 0])
    torch.testing.assert_close(mean3["goals_xy"], plain["goals_xy"] + cv3[:, None, -1])
    assert not torch.allclose(mean3["goals_xy"], last["goals_xy"])


def test_step_count_is_checked_and_left_out_at_its_default() -> None:
    assert "constant_velocity_steps" not in ModelConfig(constant_velocity_offsets=True).to_dict()
    cfg = ModelConfig(constant_velocity_offsets=True, constant_velocity_steps=5)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match=r"constant_velocity_steps.*history_steps=20"):
        ModelConfig(constant_velocity_offsets=True, constant_velocity_steps=20)
    with pytest.raises(ConfigError, match=r"constant_velocity_steps.*constant_velocity_offsets"):
        ModelConfig(constant_velocity_steps=2)
