"""Motion inputs of the backbones: displacement (the default, as before) or velocity in m/s."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, cast

import pytest
import torch
from torch import Tensor

from teachers.data.formats.shards import config_hash
from teachers.errors import ConfigError
from teachers.models.config import BackboneKind, ModelConfig, MotionInput
from teachers.models.layers import motion_features, zero_invalid
from teachers.models.misc import MISCModel
from teachers.models.testing import make_synthetic_batch
from teachers.models.tpcn import DualRepresentationBlock, TPCNBackbone
from teachers.models.vectornet import VectorNetBackbone
from teachers.train.config import load_train_config
from teachers.train.loop import train
from tests.models.tiny import BACKBONES, A, B, L, M, P, T, tiny_config, tiny_model

OUTPUT_KEYS = ("goals_xy", "traj_stage1_xy", "delta_xy", "traj_xy", "scores", "phi")


def with_rates(batch: dict[str, Tensor], rates_hz: list[float]) -> dict[str, Tensor]:
    return {**batch, "sample_rate_hz": torch.tensor(rates_hz, dtype=torch.float32)}


def assert_same_outputs(got: dict[str, Any], want: dict[str, Any]) -> None:
    for key in OUTPUT_KEYS:
        assert torch.equal(got[key], want[key]), key


# ----------------------------------------------------------------------------- the math

MOTION_CASES = [
    # disp_m, rate_hz (None: displacement), interval_steps, speed_scale_mps, want
    pytest.param((1.5, -0.2), None, 1, 10.0, (0.15, -0.02), id="displacement-over-10m"),
    pytest.param((1.5, -0.2), 10.0, 1, 10.0, (1.5, -0.2), id="15mps-at-10hz"),
    pytest.param((3.0, -0.4), 5.0, 1, 10.0, (1.5, -0.2), id="15mps-at-5hz"),
    pytest.param((3.0, -0.4), 10.0, 2, 10.0, (1.5, -0.2), id="15mps-over-2-steps-at-10hz"),
    pytest.param((6.0, -0.8), 5.0, 4, 10.0, (0.75, -0.1), id="7.5mps-over-4-steps-at-5hz"),
    pytest.param((1.5, -0.2), 10.0, 1, 5.0, (3.0, -0.4), id="15mps-over-5mps"),
    pytest.param((0.0, 0.0), 10.0, 1, 10.0, (0.0, 0.0), id="standing"),
]


@pytest.mark.parametrize(("disp", "rate", "interval", "speed_scale", "want"), MOTION_CASES)
def test_motion_features_hand_worked(disp: tuple[float, float], rate: float | None,
                                     interval: int, speed_scale: float,
                                     want: tuple[float, float]) -> None:
    disp_m = torch.tensor(disp).view(1, 1, 2)
    rate_hz = None if rate is None else torch.tensor([rate])
    got = motion_features(disp_m, 10.0, speed_scale, rate_hz, interval)
    torch.testing.assert_close(got, torch.tensor(want).view(1, 1, 2))


def test_motion_features_read_each_items_own_rate() -> None:
    disp_m = torch.tensor([[1.5, 0.0], [1.5, 0.0]]).view(2, 1, 1, 2)
    got = motion_features(disp_m, 10.0, 10.0, torch.tensor([10.0, 5.0]))
    torch.testing.assert_close(got.flatten(), torch.tensor([1.5, 0.0, 0.75, 0.0]))


# ----------------------------------------------------------------------------- backbone inputs

def known_track(rate_hz: float) -> tuple[Tensor, Tensor]:
    """One agent at (15, -2) m/s sampled at ``rate_hz`` for M steps, step 3 missing (a gap)."""
    t_s = torch.arange(M, dtype=torch.float32) / rate_hz
    xy = torch.stack([15.0 * t_s + 100.0, -2.0 * t_s - 40.0], dim=-1).view(1, 1, M, 2)
    valid = torch.ones(1, 1, M, dtype=torch.bool)
    valid[0, 0, 3] = False
    return xy, valid


#: Motion of the known track per step in units of 10 m/s: 0 at the first step and on both
#: sides of the gap (no step across it is read), 15 m/s elsewhere.
_MOVING = [False, True, True, False, False, True, True, True]


def expected_motion(per_step: tuple[float, float]) -> Tensor:
    moving = torch.tensor(_MOVING).view(M, 1)
    return torch.where(moving, torch.tensor(per_step), torch.zeros(2))


def backbone_motion(backbone: BackboneKind, motion: MotionInput, rate_hz: float) -> Tensor:
    """Columns 2:4 (the motion) of the agent inputs of the known track, ``[M, 2]``."""
    cfg = tiny_config(backbone=backbone, motion_input=motion)
    xy, valid = known_track(rate_hz)
    rate = torch.tensor([rate_hz])
    if backbone is BackboneKind.VECTORNET:
        nodes, _ = VectorNetBackbone(cfg).agent_nodes(xy, valid, rate)
    else:
        tpcn = TPCNBackbone(cfg)
        rel = zero_invalid(xy - xy[:, :1, -1:], valid)
        nodes = tpcn.agent_points(rel, valid, tpcn.velocity_rate(rate, 1))
    return nodes[0, 0, :, 2:4]


@pytest.mark.parametrize("backbone", BACKBONES)
@pytest.mark.parametrize(("motion", "rate_hz", "per_step"), [
    pytest.param(MotionInput.VELOCITY, 10.0, (1.5, -0.2), id="velocity-10hz"),
    pytest.param(MotionInput.VELOCITY, 5.0, (1.5, -0.2), id="velocity-5hz"),
    pytest.param(MotionInput.DISPLACEMENT, 10.0, (0.15, -0.02), id="displacement-10hz"),
    pytest.param(MotionInput.DISPLACEMENT, 5.0, (0.3, -0.04), id="displacement-5hz"),
])
def test_agent_inputs_of_a_known_track(backbone: BackboneKind, motion: MotionInput,
                                       rate_hz: float, per_step: tuple[float, float]) -> None:
    # velocity = displacement / dt / speed_scale_mps: the same 15 m/s reads 1.5 at either
    # rate; the displacement input halves when the rate doubles.
    got = backbone_motion(backbone, motion, rate_hz)
    torch.testing.assert_close(got, expected_motion(per_step))


def test_tpcn_reads_each_interval_as_a_velocity_over_its_span() -> None:
    # For stride s the kept steps are s apart: the velocity over s * dt is the track's own.
    torch.manual_seed(0)
    cfg = tiny_config(backbone=BackboneKind.TPCN, motion_input=MotionInput.VELOCITY)
    tpcn = TPCNBackbone(cfg)
    t_s = torch.arange(M, dtype=torch.float32) / 5.0
    rel = torch.stack([15.0 * t_s, -2.0 * t_s], dim=-1).view(1, 1, M, 2)
    rel = rel - rel[:, :, -1:]
    valid = torch.ones(1, 1, M, dtype=torch.bool)
    temporal = cast(DualRepresentationBlock, tpcn.blocks[0]).temporal
    seen: list[Tensor] = []
    hooks = [mlp.register_forward_pre_hook(lambda _, args: seen.append(args[0][..., -2:]))
             for mlp in temporal.interval_mlps]
    try:
        temporal(torch.zeros(1, 1, M, cfg.hidden_dim), rel, valid, torch.tensor([5.0]))
    finally:
        for hook in hooks:
            hook.remove()
    assert len(seen) == len(cfg.temporal_strides)
    for stride, motion in zip(cfg.temporal_strides, seen, strict=True):
        # the first kept step has no earlier one: 0; every later one 15 m/s over 10 m/s
        torch.testing.assert_close(motion[0, 0, 1:], torch.tensor([1.5, -0.2]).expand_as(
            motion[0, 0, 1:]), msg=f"stride {stride}")
        assert torch.equal(motion[0, 0, 0], torch.zeros(2))


# ----------------------------------------------------------------------------- the model

@pytest.mark.parametrize("backbone", [BackboneKind.TPCN, BackboneKind.VECTORNET])
def test_default_outputs_are_those_of_the_code_before_the_option(backbone: BackboneKind) -> None:
    # Values printed by the code of commit 2ef1749 (before motion_input existed) for this
    # seed and batch; the default must reproduce them (bitwise, checked once against that
    # commit on 468 output and gradient tensors, see the commit message).
    want = {
        BackboneKind.TPCN: ([-4.160665, -4.001408, -4.493038, -4.152205],
                            [0.008923, -0.013383, 0.03914, 0.03701]),
        BackboneKind.VECTORNET: ([-7.251015, -9.817023, -7.984753, -7.738333],
                                 [0.45477, 0.520125, 0.519603, 0.686865]),
    }[backbone]
    batch = make_synthetic_batch(B, A, L, M, T, P, seed=0)
    with torch.no_grad():
        out = tiny_model(backbone=backbone)(batch)
    torch.testing.assert_close(out["traj_xy"][:, 0, -1, 0], torch.tensor(want[0]),
                               atol=2e-6, rtol=0)
    torch.testing.assert_close(out["scores"][:, 0], torch.tensor(want[1]), atol=2e-6, rtol=0)


def test_ngsim_model_size_is_unchanged() -> None:
    # The NGSIM study's model (vectornet h32): 57,622 parameters, 13,680 in the backbone,
    # counted by the code before the option; velocity inputs add none, the focal velocity
    # embedding 2 * 32 + 32.
    def counts(**extra: Any) -> tuple[int, int]:
        model = MISCModel(ModelConfig(backbone=BackboneKind.VECTORNET, hidden_dim=32,
                                      kinematic_prior_m=2.0, **extra))
        return (sum(p.numel() for p in model.parameters()),
                sum(p.numel() for p in model.backbone.parameters()))

    assert counts() == (57_622, 13_680)
    assert counts(motion_input=MotionInput.VELOCITY) == (57_622, 13_680)
    assert counts(focal_velocity_input=True) == (57_622 + 96, 13_680)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_displacement_inputs_ignore_the_sample_rate(backbone: BackboneKind) -> None:
    model = tiny_model(backbone=backbone)
    batch = make_synthetic_batch(B, A, L, M, T, P, seed=1)
    without = {k: v for k, v in batch.items() if k != "sample_rate_hz"}
    with torch.no_grad():
        assert_same_outputs(model(with_rates(batch, [5.0, 2.0, 30.0, 10.0])), model(without))


@pytest.mark.parametrize("backbone", BACKBONES)
def test_velocity_outputs_depend_on_rate_over_speed_scale_only(backbone: BackboneKind) -> None:
    # Doubling both the rates and speed_scale_mps leaves every velocity input bitwise equal
    # (x * 2r / 2s == x * r / s in binary floats), so every output is the same.
    opts: dict[str, Any] = dict(backbone=backbone, motion_input=MotionInput.VELOCITY,
                                focal_velocity_input=True)
    model = tiny_model(**opts)
    assert model.focal_velocity is not None
    torch.nn.init.normal_(model.focal_velocity.weight)
    doubled = tiny_model(**opts, speed_scale_mps=20.0)
    doubled.load_state_dict(model.state_dict())
    batch = make_synthetic_batch(B, A, L, M, T, P, seed=2)
    with torch.no_grad():
        assert_same_outputs(doubled(with_rates(batch, [20.0, 10.0, 4.0, 60.0])),
                            model(with_rates(batch, [10.0, 5.0, 2.0, 30.0])))


@pytest.mark.parametrize("focal", [False, True], ids=["backbone", "backbone+focal"])
@pytest.mark.parametrize("backbone", BACKBONES)
def test_velocity_outputs_change_with_an_items_rate_and_only_its_own(
        backbone: BackboneKind, focal: bool) -> None:
    model = tiny_model(backbone=backbone, motion_input=MotionInput.VELOCITY,
                       focal_velocity_input=focal)
    if model.focal_velocity is not None:
        torch.nn.init.normal_(model.focal_velocity.weight)
    batch = make_synthetic_batch(B, A, L, M, T, P, seed=3)
    with torch.no_grad():
        base = model(with_rates(batch, [10.0] * B))
        moved = model(with_rates(batch, [5.0] + [10.0] * (B - 1)))
    assert not torch.allclose(moved["phi"][0], base["phi"][0], atol=1e-4)
    for key in OUTPUT_KEYS:
        torch.testing.assert_close(moved[key][1:], base[key][1:], atol=1e-5, rtol=0, msg=key)


def test_focal_velocity_input_alone_reads_the_rate_through_phi() -> None:
    # Displacement inputs in the backbone, the focal velocity added to phi: only phi's
    # embedding sees the rate. It starts at zero: the untrained option is the model without it.
    batch = make_synthetic_batch(B, A, L, M, T, P, seed=4)
    model = tiny_model(backbone=BackboneKind.VECTORNET, focal_velocity_input=True)
    without = tiny_model(backbone=BackboneKind.VECTORNET)
    assert model.focal_velocity is not None
    with torch.no_grad():
        assert torch.equal(model(with_rates(batch, [5.0] * B))["traj_xy"],
                           without(batch)["traj_xy"])
        torch.nn.init.normal_(model.focal_velocity.weight)
        slow, fast = model(with_rates(batch, [5.0] * B)), model(with_rates(batch, [10.0] * B))
        plain = model.backbone.encode(batch["agent_xy_m"], batch["agent_valid"],
                                      batch["agent_type"], model.encode_map(batch))
    velocity = (fast["hist_xy"][:, -1] - fast["hist_xy"][:, -2]) * 10.0 / 10.0
    torch.testing.assert_close(fast["phi"], plain + model.focal_velocity(velocity))
    assert not torch.allclose(slow["phi"], fast["phi"], atol=1e-4)


def test_vectornet_velocity_model_is_translation_equivariant() -> None:
    model = tiny_model(backbone=BackboneKind.VECTORNET, motion_input=MotionInput.VELOCITY,
                       focal_velocity_input=True)
    assert model.focal_velocity is not None
    torch.nn.init.normal_(model.focal_velocity.weight)
    batch = with_rates(make_synthetic_batch(B, A, L, M, T, P, seed=5), [10.0, 5.0, 10.0, 2.0])
    offset = torch.tensor([13.7, -5.21])
    moved = dict(batch)
    for key in ("agent_xy_m", "shift_agent_xy_m", "lane_xy_m"):
        moved[key] = batch[key] + offset
    with torch.no_grad():
        got, want = model(moved), model(batch)
    for key in ("goals_xy", "traj_stage1_xy", "traj_xy"):
        torch.testing.assert_close(got[key] - offset, want[key], atol=2e-3, rtol=0, msg=key)
    for key in ("delta_xy", "scores", "phi"):
        torch.testing.assert_close(got[key], want[key], atol=2e-3, rtol=0, msg=key)


@pytest.mark.parametrize(("opts", "rates", "match"), [
    pytest.param({"motion_input": MotionInput.VELOCITY}, None, "sample_rate_hz",
                 id="velocity-without-rate"),
    pytest.param({"focal_velocity_input": True}, None, "sample_rate_hz",
                 id="focal-without-rate"),
    pytest.param({"motion_input": MotionInput.VELOCITY}, [10.0, 10.0], r"shape \[4\]",
                 id="rate-of-another-batch"),
])
def test_velocity_inputs_need_one_rate_per_item(opts: dict[str, Any], rates: list[float] | None,
                                                match: str) -> None:
    batch = make_synthetic_batch(B, A, L, M, T, P, seed=0)
    batch = {k: v for k, v in batch.items() if k != "sample_rate_hz"}
    if rates is not None:
        batch = with_rates(batch, rates)
    with pytest.raises(ValueError, match=match):
        tiny_model(**opts)(batch)


# ----------------------------------------------------------------------------- config

def test_new_fields_leave_the_config_dict_and_hash_as_before() -> None:
    # config_hash of the NGSIM study's model config, as the code before the option made it
    # (commit 2ef1749): the study's finished runs are found by that hash.
    ngsim = ModelConfig(backbone=BackboneKind.VECTORNET, hidden_dim=32, kinematic_prior_m=2.0)
    assert config_hash(ngsim.to_dict()) == \
        "2343eaeec2c630856e31ef45123d16f1fdf0132a747182e13df7c39bbb65578b"
    explicit = ModelConfig.from_dict({**ngsim.to_dict(), "motion_input": "displacement",
                                      "speed_scale_mps": 10.0, "focal_velocity_input": False})
    assert explicit.to_dict() == ngsim.to_dict()


def test_new_fields_are_kept_when_set_and_round_trip() -> None:
    cfg = ModelConfig(motion_input=MotionInput.VELOCITY, speed_scale_mps=5.0,
                      focal_velocity_input=True)
    data = cfg.to_dict()
    assert (data["motion_input"], data["speed_scale_mps"], data["focal_velocity_input"]) == \
        ("velocity", 5.0, True)
    assert ModelConfig.from_dict(json.loads(json.dumps(data))) == cfg
    # speed_scale_mps at its default is left out even where motion_input is set
    assert "speed_scale_mps" not in ModelConfig(motion_input=MotionInput.VELOCITY).to_dict()


@pytest.mark.parametrize(("values", "named"), [
    pytest.param({"motion_input": "speed"}, "motion_input", id="unknown-motion"),
    pytest.param({"speed_scale_mps": 0.0}, "speed_scale_mps", id="zero-speed-scale"),
    pytest.param({"speed_scale_mps": float("inf")}, "speed_scale_mps", id="inf-speed-scale"),
    pytest.param({"focal_velocity_input": 1}, "focal_velocity_input", id="int-for-bool"),
])
def test_config_rejects_bad_motion_values(values: dict[str, Any], named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        ModelConfig.from_dict(values)


# ----------------------------------------------------------------------------- training

def test_tiny_velocity_model_trains_through_the_loop(tmp_path: Path) -> None:
    from tests.train.conftest import TINY, write_synthetic

    train_dir = write_synthetic(tmp_path / "train", 16, 0)
    val_dir = write_synthetic(tmp_path / "val", 8, 1)
    cfg = load_train_config(None, [*TINY, "optim.epochs=1", "model.backbone=vectornet",
                                   "model.motion_input=velocity",
                                   "model.focal_velocity_input=true", "loss.temporal=true",
                                   f"data.train={train_dir}", f"data.val={val_dir}"])
    result = train(cfg, tmp_path / "run")
    rows = list(csv.DictReader((result.run_dir / "metrics.csv").open()))
    assert len(rows) == 1 and 0 < float(rows[0]["val_min_fde_6"]) < 100
    recorded = json.loads((result.run_dir / "config.json").read_text())["model"]
    assert recorded["motion_input"] == "velocity" and recorded["focal_velocity_input"] is True
