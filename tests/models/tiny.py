"""The tiny model both model test files build: sizes, backbones and a seeded MISCModel."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from teachers.models.config import BackboneKind, ModelConfig
from teachers.models.misc import MISCModel

#: Batch, agents, lanes, history steps, future steps, lane points, modes.
B, A, L, M, T, P, K = 4, 5, 6, 8, 6, 5, 3
BACKBONES = [pytest.param(b, id=b.value) for b in BackboneKind]


def tiny_config(**overrides: Any) -> ModelConfig:
    """A ModelConfig sized for tests (hidden 32, K modes), with ``overrides`` applied."""
    values: dict[str, Any] = dict(hidden_dim=32, num_modes=K, history_steps=M, future_steps=T,
                                  lane_points=P, num_heads=2, grid_extent_m=16.0,
                                  voxel_size_m=2.0, grid_channels=16, temporal_strides=(1, 2, 4))
    values.update(overrides)
    return ModelConfig(**values)


def tiny_model(seed: int = 0, **overrides: Any) -> MISCModel:
    """The tiny config's model, its weights drawn from ``seed``."""
    torch.manual_seed(seed)
    return MISCModel(tiny_config(**overrides))
