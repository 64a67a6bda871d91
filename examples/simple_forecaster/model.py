"""A deliberately simple forecaster: two MLPs and a linear head, no attention, no refinement.

The focal history (positions, velocities, validity; ``M`` steps in the focal frame) goes
through one MLP; each of the ``P`` nearest lane-centerline points (position and direction)
through a shared point MLP, max-pooled over the valid points; the two codes are concatenated
and an MLP head emits ``K`` trajectories ``[B, K, T, 2]`` (metres, focal frame) and their
scores ``[B, K]`` (logits). It is not MISC: one stage, no goals, no consistency terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from teachers.models.scorer import constant_velocity_path as package_cv_path

POSITION_SCALE_M = 10.0
"""Inputs and outputs are in units of 10 m (and 10 m/s): values of order 1 for the MLPs."""


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the forecaster.

    Attributes:
        history_steps: M.
        future_steps: T.
        num_modes: K.
        lane_points: P.
        hidden_dim: Width of every hidden layer.
        cv_offsets: The head's trajectories are offsets from the constant-velocity path (the
            displacement of the last observed step held for T steps), so that a zero output
            is the constant-velocity forecast. False: offsets from the origin.
    """

    history_steps: int = 20
    future_steps: int = 30
    num_modes: int = 6
    lane_points: int = 48
    hidden_dim: int = 128
    cv_offsets: bool = False


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers += [nn.LayerNorm(b), nn.ReLU()]
    return nn.Sequential(*layers)


class SimpleForecaster(nn.Module):
    """History MLP + pooled lane-point MLP -> ``K`` trajectories and scores."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden_dim
        self.history = _mlp([cfg.history_steps * 5, h, h, h])
        self.lane_point = _mlp([4, h // 2, h])
        self.head = _mlp([2 * h, 2 * h, cfg.num_modes * (cfg.future_steps * 2 + 1)])

    def forward(self, hist_xy_m: Tensor, hist_vel_mps: Tensor, hist_valid: Tensor,
                lane_xy_m: Tensor, lane_dir: Tensor, lane_valid: Tensor
                ) -> tuple[Tensor, Tensor]:
        """Forecast the focal agent.

        Args:
            hist_xy_m: ``[B, M, 2]`` focal history, metres, focal frame.
            hist_vel_mps: ``[B, M, 2]`` velocities, m/s, focal frame.
            hist_valid: ``[B, M]`` bool.
            lane_xy_m: ``[B, P, 2]`` lane points, metres, focal frame.
            lane_dir: ``[B, P, 2]`` unit lane directions.
            lane_valid: ``[B, P]`` bool.

        Returns:
            ``(pred_xy [B, K, T, 2] metres, scores [B, K] logits)``.
        """
        b = hist_xy_m.shape[0]
        valid = hist_valid.to(hist_xy_m.dtype)[..., None]
        history = torch.cat([hist_xy_m / POSITION_SCALE_M * valid,
                             hist_vel_mps / POSITION_SCALE_M * valid, valid], dim=-1)
        h_code = self.history(history.reshape(b, -1))
        points = self.lane_point(torch.cat([lane_xy_m / POSITION_SCALE_M, lane_dir], dim=-1))
        points = points.masked_fill(~lane_valid[..., None], -1e4)
        l_code = points.amax(dim=1) * lane_valid.any(dim=1, keepdim=True).to(points.dtype)
        out = self.head(torch.cat([h_code, l_code], dim=-1))
        k, t = self.cfg.num_modes, self.cfg.future_steps
        pred_xy = out[:, : k * t * 2].reshape(b, k, t, 2) * POSITION_SCALE_M
        if self.cfg.cv_offsets:
            pred_xy = pred_xy + constant_velocity_path(hist_xy_m, hist_valid, t)[:, None]
        return pred_xy, out[:, k * t * 2:]


def constant_velocity_path(hist_xy_m: Tensor, hist_valid: Tensor, steps: int) -> Tensor:
    """``[B, T, 2]``: ``(t + 1) * (h[-1] - h[-2])``, metres; zero unless both steps are observed.

    Args:
        hist_xy_m: ``[B, M, 2]`` focal history, metres, focal frame (M >= 2).
        hist_valid: ``[B, M]`` bool.
        steps: T.
    """
    both = (hist_valid[:, -1] & hist_valid[:, -2]).to(hist_xy_m.dtype)[:, None, None]
    return package_cv_path(hist_xy_m, steps) * both
