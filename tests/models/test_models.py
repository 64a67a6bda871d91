"""Tests of the MISC forecaster: shapes, masking, equivariance, caching, training, config."""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import Any

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import Tensor

from teachers.errors import ConfigError
from teachers.models.config import BackboneKind, ModelConfig
from teachers.models.layers import fill_invalid_steps, masked_max, masked_mean, masked_sum
from teachers.models.misc import MISCModel
from teachers.models.testing import make_synthetic_batch
from tests.models.tiny import BACKBONES, A, B, K, L, M, P, T, tiny_config, tiny_model

XY_KEYS = ("goals_xy", "traj_stage1_xy", "traj_xy", "hist_xy", "anchor_xy")
INVARIANT_KEYS = ("delta_xy", "scores", "phi")
TENSOR_KEYS = XY_KEYS + INVARIANT_KEYS


def tiny_batch(seed: int = 0, batch_size: int = B) -> dict[str, Tensor]:
    return make_synthetic_batch(batch_size, A, L, M, T, P, seed=seed)


def assert_outputs_close(got: dict[str, Any], want: dict[str, Any], atol: float) -> None:
    for key in TENSOR_KEYS:
        torch.testing.assert_close(got[key], want[key], atol=atol, rtol=0, msg=key)


# ----------------------------------------------------------------------------- shapes

HEAD_CASES = [
    pytest.param(backbone, use_goal, use_ref,
                 id=f"{backbone.value}-{'goal' if use_goal else 'direct'}-"
                    f"{'ref' if use_ref else 'noref'}")
    for backbone, use_goal, use_ref in itertools.product(BackboneKind, (True, False),
                                                         (True, False))
]


@pytest.mark.parametrize(("backbone", "use_goal", "use_refinement"), HEAD_CASES)
def test_output_shapes_and_every_parameter_trains(backbone: BackboneKind, use_goal: bool,
                                                  use_refinement: bool) -> None:
    model = tiny_model(backbone=backbone, use_goal=use_goal, use_refinement=use_refinement)
    batch = tiny_batch()
    for window in ("ref", "shift"):
        out = model(batch, window=window)
        expected = {"goals_xy": (B, K, 2), "traj_stage1_xy": (B, K, T, 2),
                    "delta_xy": (B, K, T, 2), "traj_xy": (B, K, T, 2), "scores": (B, K),
                    "phi": (B, 32), "hist_xy": (B, M, 2), "anchor_xy": (B, 2)}
        assert {k: tuple(out[k].shape) for k in expected} == expected
        assert all(torch.isfinite(out[k]).all() for k in TENSOR_KEYS)
        torch.testing.assert_close(out["traj_xy"], out["traj_stage1_xy"] + out["delta_xy"])
        if not use_goal:
            assert torch.equal(out["goals_xy"], out["traj_stage1_xy"][:, :, -1])
        if not use_refinement:
            assert torch.equal(out["delta_xy"], torch.zeros_like(out["delta_xy"]))
    # Every parameter must receive a gradient (DDP without find_unused_parameters).
    loss = out["traj_xy"].square().mean() + out["traj_stage1_xy"].square().mean() \
        + out["scores"].square().mean() + out["goals_xy"].square().mean()
    loss.backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None]
    assert missing == []


def test_default_config_is_small() -> None:
    for backbone in BackboneKind:
        model = MISCModel(ModelConfig(backbone=backbone))
        assert sum(p.numel() for p in model.parameters()) < 1_000_000


def test_anchor_is_last_valid_focal_position() -> None:
    batch = tiny_batch()
    out = tiny_model()(batch)
    assert torch.equal(out["anchor_xy"], batch["agent_xy_m"][:, 0, -1])
    assert torch.equal(out["hist_xy"], batch["agent_xy_m"][:, 0])


# ----------------------------------------------------------------------------- layers

FILL_CASES = [
    pytest.param([True] * 4, [1, 2, 3, 4], [1, 2, 3, 4], id="all-valid"),
    pytest.param([False, True, False, True], [9, 1, 9, 3], [1, 1, 1, 3], id="gaps"),
    pytest.param([True, True, False, False], [1, 2, 9, 9], [1, 2, 2, 2], id="trailing-gap"),
    pytest.param([False] * 4, [9, 9, 9, 9], [0, 0, 0, 0], id="none-valid"),
]


@pytest.mark.parametrize(("valid", "x", "want"), FILL_CASES)
def test_fill_invalid_steps(valid: list[bool], x: list[float], want: list[float]) -> None:
    xy = torch.tensor(x, dtype=torch.float32)[:, None].expand(4, 2)
    filled = fill_invalid_steps(xy[None], torch.tensor(valid)[None])[0]
    assert filled[:, 0].tolist() == want and filled[:, 1].tolist() == want


def test_masked_pooling_ignores_invalid_and_gives_zero_for_empty() -> None:
    values = torch.tensor([[[1.0], [5.0], [float("nan")]], [[2.0], [3.0], [4.0]]])
    mask = torch.tensor([[True, True, False], [False, False, False]])
    assert masked_max(values, mask).tolist() == [[5.0], [0.0]]
    assert masked_sum(values, mask).tolist() == [[6.0], [0.0]]
    assert masked_mean(values, mask).tolist() == [[3.0], [0.0]]


# ----------------------------------------------------------------------------- masking

@pytest.mark.parametrize("backbone", BACKBONES)
def test_padding_and_invalid_steps_are_ignored(backbone: BackboneKind) -> None:
    model = tiny_model(backbone=backbone)
    batch = tiny_batch()
    assert (~batch["agent_valid"]).any() and (~batch["lane_valid"]).any()
    noisy = dict(batch)
    gen = torch.Generator().manual_seed(1)
    for xy_key, valid_key in (("agent_xy_m", "agent_valid"), ("shift_agent_xy_m",
                                                               "shift_agent_valid"),
                              ("lane_xy_m", "lane_valid")):
        garbage = 1e3 * torch.randn(batch[xy_key].shape, generator=gen)
        garbage[..., 0, 0] = float("nan")
        noisy[xy_key] = torch.where(batch[valid_key].unsqueeze(-1), batch[xy_key], garbage)
    padded_agent = ~batch["agent_valid"].any(-1)
    noisy["agent_type"] = torch.where(padded_agent, 7, batch["agent_type"])
    padded_lane = ~batch["lane_valid"].any(-1)
    noisy["lane_is_intersection"] = torch.where(padded_lane, True, batch["lane_is_intersection"])
    for window in ("ref", "shift"):
        assert_outputs_close(model(noisy, window=window), model(batch, window=window),
                             atol=1e-6)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_points_far_outside_the_grid_are_handled(backbone: BackboneKind) -> None:
    batch = tiny_batch()
    batch["lane_xy_m"] = batch["lane_xy_m"] + 500.0
    batch["agent_xy_m"][:, 1:] = batch["agent_xy_m"][:, 1:] - 300.0
    out = tiny_model(backbone=backbone)(batch)
    assert all(torch.isfinite(out[k]).all() for k in TENSOR_KEYS)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_batch_items_are_independent(backbone: BackboneKind) -> None:
    model = tiny_model(backbone=backbone)
    batch = tiny_batch()
    other = tiny_batch(seed=5)
    mixed = {k: torch.cat([batch[k][:1], other[k][1:]]) for k in batch}
    got, want = model(mixed), model(batch)
    for key in TENSOR_KEYS:
        torch.testing.assert_close(got[key][:1], want[key][:1], atol=1e-6, rtol=0)


# ----------------------------------------------------------------------------- equivariance

def translate(batch: dict[str, Tensor], offset_m: Tensor) -> dict[str, Tensor]:
    out = dict(batch)
    for key in ("agent_xy_m", "shift_agent_xy_m", "lane_xy_m", "future_xy_m"):
        out[key] = batch[key] + offset_m
    return out


def on_lattice(batch: dict[str, Tensor], quantum_m: float = 1 / 64) -> dict[str, Tensor]:
    """Positions rounded to a binary lattice, so ``xy + d - (anchor + d)`` is exact."""
    out = dict(batch)
    for key in ("agent_xy_m", "shift_agent_xy_m", "lane_xy_m"):
        out[key] = torch.round(batch[key] / quantum_m) * quantum_m
    return out


def assert_translated(got: dict[str, Any], want: dict[str, Any], offset_m: Tensor,
                      atol: float) -> None:
    for key in XY_KEYS:
        torch.testing.assert_close(got[key] - offset_m, want[key], atol=atol, rtol=0, msg=key)
    for key in INVARIANT_KEYS:
        torch.testing.assert_close(got[key], want[key], atol=atol, rtol=0, msg=key)


@pytest.mark.parametrize("window", ["ref", "shift"])
def test_vectornet_is_translation_equivariant_for_any_offset(window: str) -> None:
    model = tiny_model(backbone=BackboneKind.VECTORNET)
    batch = tiny_batch()
    offset = torch.tensor([13.7, -5.21])
    got = model(translate(batch, offset), window=window)
    assert_translated(got, model(batch, window=window), offset, atol=2e-3)


@pytest.mark.parametrize("window", ["ref", "shift"])
def test_mlp_is_translation_equivariant_for_any_offset(window: str) -> None:
    model = tiny_model(backbone=BackboneKind.MLP)
    batch = tiny_batch()
    offset = torch.tensor([-41.3, 8.06])
    got = model(translate(batch, offset), window=window)
    assert_translated(got, model(batch, window=window), offset, atol=2e-3)


def test_mlp_reads_neighbours_and_works_without_them() -> None:
    # The example MLP ignores the other agents; this backbone pools them: moving one
    # neighbour changes phi, and a batch holding the focal agent alone still runs.
    model = tiny_model(backbone=BackboneKind.MLP)
    batch = tiny_batch()
    moved = dict(batch)
    moved["agent_xy_m"] = batch["agent_xy_m"].clone()
    moved["agent_xy_m"][:, 1] += torch.tensor([0.0, 3.0])
    with torch.no_grad():
        assert not torch.allclose(model(moved)["phi"], model(batch)["phi"])
        alone = {k: (v[:, :1] if k in ("agent_xy_m", "agent_valid", "agent_type",
                                       "shift_agent_xy_m", "shift_agent_valid") else v)
                 for k, v in batch.items()}
        out = model(alone)
    assert torch.isfinite(out["traj_xy"]).all()


@pytest.mark.parametrize("window", ["ref", "shift"])
def test_tpcn_is_translation_equivariant_when_voxels_do_not_flip(window: str) -> None:
    # The grid is centred on the anchor, so only float rounding of xy - anchor can move a
    # point across a voxel boundary; on a binary lattice that subtraction is exact and the
    # agent feature is bitwise identical.
    model = tiny_model(backbone=BackboneKind.TPCN)
    batch = on_lattice(tiny_batch())
    offset = torch.tensor([12.5, -7.25])
    got, want = model(translate(batch, offset), window=window), model(batch, window=window)
    assert torch.equal(got["phi"], want["phi"])
    assert_translated(got, want, offset, atol=1e-3)


# ----------------------------------------------------------------------------- map cache

@pytest.mark.parametrize("backbone", BACKBONES)
def test_map_cache_reuse_equals_recomputation(backbone: BackboneKind) -> None:
    model = tiny_model(backbone=backbone)
    batch = tiny_batch()
    ref = model(batch, window="ref")
    cached = model(batch, window="shift", map_cache=ref["map_cache"])
    fresh = model(batch, window="shift")
    for key in TENSOR_KEYS:
        assert torch.equal(cached[key], fresh[key]), key
    # The shared encoding receives gradient from both windows.
    (ref["traj_xy"].sum() + cached["traj_xy"].sum()).backward()


def test_map_cache_from_another_backbone_or_batch_is_rejected() -> None:
    batch = tiny_batch()
    tpcn, vectornet = tiny_model(), tiny_model(backbone=BackboneKind.VECTORNET)
    with pytest.raises(ValueError, match="backbone"):
        vectornet(batch, map_cache=tpcn(batch)["map_cache"])
    small = tiny_batch(batch_size=2)
    with pytest.raises(ValueError, match="batch items"):
        tpcn(batch, map_cache=tpcn.encode_map(small))


# ----------------------------------------------------------------------------- refinement

@pytest.mark.parametrize("backbone", BACKBONES)
def test_refine_equals_forward_refinement(backbone: BackboneKind) -> None:
    model = tiny_model(backbone=backbone)
    # Train one step so the zero-initialised Reg layer produces non-zero offsets.
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    out = model(tiny_batch())
    (out["traj_xy"].sum() + out["scores"].sum()).backward()
    optimizer.step()
    out = model(tiny_batch())
    delta, scores = model.refine(out["phi"], out["traj_stage1_xy"], out["hist_xy"])
    assert out["delta_xy"].abs().max() > 0
    assert torch.equal(delta, out["delta_xy"]) and torch.equal(scores, out["scores"])


def test_refine_without_refinement_stage_raises() -> None:
    model = tiny_model(use_refinement=False)
    out = model(tiny_batch())
    with pytest.raises(ConfigError, match="use_refinement"):
        model.refine(out["phi"], out["traj_stage1_xy"], out["hist_xy"])


@functools.cache
def refine_case() -> tuple[MISCModel, tuple[Tensor, Tensor, Tensor]]:
    """A model with random (not zero-initialised) Reg weights and one batch's inputs."""
    model = tiny_model(seed=3)
    with torch.no_grad():
        for param in model.parameters():
            param.add_(0.1 * torch.randn_like(param))
        out = model(tiny_batch())
    return model, (out["phi"], out["traj_stage1_xy"], out["hist_xy"])


@settings(max_examples=25, deadline=None)
@given(st.floats(-200, 200), st.floats(-200, 200))
def test_refine_is_translation_invariant(dx_m: float, dy_m: float) -> None:
    model, (phi, traj, hist) = refine_case()
    offset = torch.tensor([dx_m, dy_m], dtype=torch.float32)
    with torch.no_grad():
        delta, scores = model.refine(phi, traj, hist)
        moved_delta, moved_scores = model.refine(phi, traj + offset, hist + offset)
    torch.testing.assert_close(moved_delta, delta, atol=2e-3, rtol=0)
    torch.testing.assert_close(moved_scores, scores, atol=1e-3, rtol=0)


# ----------------------------------------------------------------------------- training

def wta_loss(out: dict[str, Any], future_xy: Tensor) -> Tensor:
    """Winner-takes-all on ADE: Huber of the winner (both stages) + cross-entropy of scores."""
    ade = (out["traj_xy"] - future_xy[:, None]).norm(dim=-1).mean(-1)  # [B, K]
    best = ade.detach().argmin(dim=-1)
    rows = torch.arange(len(best))
    reg = F.smooth_l1_loss(out["traj_xy"][rows, best], future_xy)
    reg1 = F.smooth_l1_loss(out["traj_stage1_xy"][rows, best], future_xy)
    return reg + reg1 + F.cross_entropy(out["scores"], best)


def fit_one_batch(model: MISCModel, batch: dict[str, Tensor], steps: int = 100) -> list[float]:
    """The WTA loss of each of ``steps`` Adam steps (lr 3e-3) on the same batch."""
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(steps):
        optimizer.zero_grad()
        loss = wta_loss(dict(model(batch)), batch["future_xy_m"])
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return losses


@pytest.mark.parametrize("backbone", BACKBONES)
def test_tiny_model_overfits_one_batch(backbone: BackboneKind) -> None:
    model = tiny_model(backbone=backbone)
    losses = fit_one_batch(model, make_synthetic_batch(8, A, L, M, T, P, seed=2))
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


@pytest.mark.parametrize("backbone", BACKBONES)
def test_same_seed_gives_same_outputs_and_gradients(backbone: BackboneKind) -> None:
    runs = []
    for _ in range(2):
        model = tiny_model(seed=7, backbone=backbone)
        out = model(tiny_batch())
        wta_loss(dict(out), tiny_batch()["future_xy_m"]).backward()
        runs.append((out, [p.grad for p in model.parameters() if p.grad is not None]))
    (out_a, grads_a), (out_b, grads_b) = runs
    assert all(torch.equal(out_a[k], out_b[k]) for k in TENSOR_KEYS)
    assert len(grads_a) == len(list(model.parameters()))
    assert all(torch.equal(ga, gb) for ga, gb in zip(grads_a, grads_b, strict=True))


def test_predict_gives_probabilities_and_restores_mode() -> None:
    model = tiny_model()
    model.train()
    traj, probs = model.predict(tiny_batch())
    assert model.training and not traj.requires_grad
    assert traj.shape == (B, K, T, 2)
    torch.testing.assert_close(probs.sum(-1), torch.ones(B))


# ----------------------------------------------------------------------------- batch checks

def test_batch_that_disagrees_with_the_config_is_rejected() -> None:
    model = tiny_model()
    with pytest.raises(ConfigError, match="history_steps"):
        model(make_synthetic_batch(2, A, L, M + 1, T, P, seed=0))
    with pytest.raises(ConfigError, match="lane_points"):
        model(make_synthetic_batch(2, A, L, M, T, P + 1, seed=0))
    with pytest.raises(ValueError, match="window"):
        model(tiny_batch(), window="future")
    batch = tiny_batch()
    del batch["shift_agent_valid"]
    with pytest.raises(ValueError, match="shift_agent_valid"):
        model(batch, window="shift")


def test_synthetic_batch_is_seeded_and_well_formed() -> None:
    a, b = tiny_batch(seed=3), tiny_batch(seed=3)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert a["agent_valid"][:, 0].all() and a["shift_agent_valid"][:, 0].all()
    torch.testing.assert_close(a["agent_xy_m"][:, 0, -1], torch.zeros(B, 2), atol=1e-5, rtol=0)
    # The shifted window is the reference window moved by one step, in the same frame.
    torch.testing.assert_close(a["shift_agent_xy_m"][:, 0, :-1], a["agent_xy_m"][:, 0, 1:])
    torch.testing.assert_close(a["shift_agent_xy_m"][:, 0, -1], a["future_xy_m"][:, 0])


# ----------------------------------------------------------------------------- config

def test_config_round_trips_through_plain_data() -> None:
    config = tiny_config(backbone=BackboneKind.VECTORNET, use_goal=False)
    data = config.to_dict()
    assert data["backbone"] == "vectornet" and data["temporal_strides"] == [1, 2, 4]
    assert ModelConfig.from_dict(data) == config
    assert ModelConfig.from_dict({}) == ModelConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.hidden_dim = 8  # type: ignore[misc]


BAD_CONFIGS = [
    pytest.param({"hiden_dim": 64}, "hiden_dim", id="unknown-key"),
    pytest.param({"backbone": "resnet"}, "backbone", id="unknown-backbone"),
    pytest.param({"hidden_dim": 4}, "hidden_dim", id="hidden-too-small"),
    pytest.param({"hidden_dim": 66, "num_heads": 4}, "num_heads", id="heads-not-divisor"),
    pytest.param({"hidden_dim": True}, "hidden_dim", id="bool-for-int"),
    pytest.param({"hidden_dim": 64.0}, "hidden_dim", id="float-for-int"),
    pytest.param({"use_goal": 1}, "use_goal", id="int-for-bool"),
    pytest.param({"num_modes": 0}, "num_modes", id="no-modes"),
    pytest.param({"history_steps": 1}, "history_steps", id="history-too-short"),
    pytest.param({"future_steps": 0}, "future_steps", id="no-future"),
    pytest.param({"lane_points": 1}, "lane_points", id="lane-one-point"),
    pytest.param({"voxel_size_m": 0.0}, "voxel_size_m", id="zero-voxel"),
    pytest.param({"grid_extent_m": 1.0}, "grid_extent_m", id="grid-smaller-than-voxel"),
    pytest.param({"grid_extent_m": 1000.0}, "grid_extent_m", id="grid-too-large"),
    pytest.param({"temporal_strides": []}, "temporal_strides", id="no-strides"),
    pytest.param({"temporal_strides": [0, 2]}, "temporal_strides", id="zero-stride"),
    pytest.param({"temporal_strides": [1, 1]}, "temporal_strides", id="duplicate-stride"),
    pytest.param({"temporal_strides": [1, 20]}, "temporal_strides", id="stride-beyond-history"),
    pytest.param({"temporal_strides": 2}, "temporal_strides", id="stride-not-a-list"),
    pytest.param({"dropout": 1.0}, "dropout", id="dropout-one"),
    pytest.param({"position_scale_m": -1.0}, "position_scale_m", id="negative-scale"),
    pytest.param({"tpcn_blocks": 0}, "tpcn_blocks", id="no-blocks"),
]


@pytest.mark.parametrize(("values", "named"), BAD_CONFIGS)
def test_config_rejects_bad_values(values: dict[str, Any], named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        ModelConfig.from_dict(values)


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(ConfigError, match="backbone"):
        ModelConfig(backbone="tpcn")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="temporal_strides"):
        ModelConfig(temporal_strides=[1, 2])  # type: ignore[arg-type]
