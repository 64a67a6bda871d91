"""MLP backbone: the focal history read as one flat vector, neighbours and lane points pooled.

The plain MLP of examples/simple_forecaster beat every VectorNet/TPCN row of the NGSIM study at
K=6. What it does differently is read the focal agent's whole history as one vector (every
step's position, motion and validity side by side), so extrapolating the motion is one linear
map away, where a polyline subgraph max-pools the steps through a few channels. This backbone
gives the MISC heads (goal, completion, refinement, scorer) and every consistency constraint
that reading, plus what the example leaves out: the other agents.

Three branches, each relative to the focal agent's last valid position (the anchor), so
``phi`` does not change when every input is translated:

- **focal**: ``[M, 5]`` (xy over ``position_scale_m``, motion since the previous step as in
  :func:`~teachers.models.layers.motion_features`, validity) flattened to ``5 M`` -> MLP;
- **neighbours**: the same flat vector for every other agent -> a shared MLP, plus an
  embedding of its type, max-pooled over the agents with any valid step (0 without any);
- **lanes**: every valid lane point (xy relative to the anchor, unit travel direction,
  intersection flag) -> a shared point MLP, max-pooled over all points of all lanes.

``phi`` is a layer-normed MLP of the three codes side by side. The map cache holds only the
anchor-free parts of the lane points (direction and flag), so the shifted window, whose
anchor differs, reuses it.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teachers.data.formats.scenario import OBJECT_TYPES
from teachers.models.config import ModelConfig
from teachers.models.layers import (
    MLP,
    Backbone,
    MapCache,
    agent_step_motion,
    lane_directions,
    masked_max,
    zero_invalid,
)

__all__ = ["MLPBackbone"]

# Per history step: xy (2), motion since the previous step (2), validity (1).
_STEP_DIM = 5
# Per lane point: xy relative to the anchor (2), direction (2), intersection flag (1).
_POINT_DIM = 5


class MLPBackbone(Backbone):
    """Flat-history MLPs for the focal agent and its neighbours, a pooled lane-point MLP.

    Args:
        config: Model configuration; ``hidden_dim`` is C, ``history_steps`` is M.
    """

    name = "mlp"

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        dim = self.read_units(config)
        flat = _STEP_DIM * config.history_steps
        self.focal = MLP(flat, dim, dim, num_layers=3, dropout=config.dropout)
        self.neighbour = MLP(flat, dim, dim, num_layers=2, dropout=config.dropout)
        self.type_embed = nn.Embedding(len(OBJECT_TYPES), dim)
        self.lane_point = MLP(_POINT_DIM, dim, dim, num_layers=2, dropout=config.dropout)
        self.fuse = MLP(3 * dim, dim, dim, num_layers=2, dropout=config.dropout)
        self.out_norm = nn.LayerNorm(dim)

    def encode_map(self, lane_xy_m: Tensor, lane_valid: Tensor,
                   lane_is_intersection: Tensor) -> MapCache:
        """Keep the anchor-free point features (see :meth:`Backbone.encode_map`).

        Returns:
            A cache whose ``lane_feat`` is ``[B, L, P, 3]``: unit direction and the
            intersection flag of each point.
        """
        flag = lane_is_intersection.unsqueeze(-1).expand_as(lane_valid).to(lane_xy_m.dtype)
        feat = torch.cat([lane_directions(lane_xy_m, lane_valid), flag.unsqueeze(-1)], dim=-1)
        return MapCache(backbone=self.name, lane_feat=feat,
                        lane_xy_m=zero_invalid(lane_xy_m, lane_valid), lane_valid=lane_valid)

    def history_vectors(self, agent_xy_m: Tensor, agent_valid: Tensor,
                        sample_rate_hz: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Every agent's history as one flat vector, and the anchor it is relative to.

        Args:
            agent_xy_m: ``[B, A, M, 2]`` histories, metres.
            agent_valid: ``[B, A, M]`` validity.
            sample_rate_hz: ``[B]`` steps per second (needed when :attr:`reads_velocity`).

        Returns:
            ``flat [B, A, 5 M]`` (per step: xy relative to the anchor over
            ``position_scale_m``, the motion since the previous step, 0 at the first step and
            where either step is invalid, and validity; 0 at invalid steps) and
            ``anchor [B, 2]``.
        """
        b, a, m, _ = agent_xy_m.shape
        rate = self.velocity_rate(sample_rate_hz, b)
        xy, motion, anchor = agent_step_motion(agent_xy_m, agent_valid, self.position_scale_m,
                                               self.speed_scale_mps, rate)
        steps = torch.cat([xy, motion, agent_valid.unsqueeze(-1).to(agent_xy_m.dtype)], dim=-1)
        return steps.reshape(b, a, m * _STEP_DIM), anchor

    def encode(self, agent_xy_m: Tensor, agent_valid: Tensor, agent_type: Tensor,
               map_cache: MapCache, sample_rate_hz: Tensor | None = None) -> Tensor:
        """Focal agent feature ``phi [B, C]`` (see :meth:`Backbone.encode`)."""
        b = agent_xy_m.shape[0]
        self.check_cache(map_cache, b)
        flat, anchor = self.history_vectors(agent_xy_m, agent_valid, sample_rate_hz)
        focal = self.focal(flat[:, 0])

        others_ok = agent_valid[:, 1:].any(dim=-1)                       # [B, A-1]
        if others_ok.shape[1]:
            safe_type = torch.where(others_ok, agent_type[:, 1:],
                                    torch.zeros_like(agent_type[:, 1:]))
            codes = self.neighbour(flat[:, 1:]) + self.type_embed(safe_type)
            neighbours = masked_max(codes, others_ok)
        else:
            neighbours = focal.new_zeros(b, self.out_dim)

        lane_valid = map_cache.lane_valid                                # [B, L, P]
        rel = zero_invalid(map_cache.lane_xy_m - anchor[:, None, None, :], lane_valid)
        points = torch.cat([rel / self.position_scale_m, map_cache.lane_feat], dim=-1)
        codes = self.lane_point(points).flatten(1, 2)                   # [B, L P, C]
        lanes = masked_max(codes, lane_valid.flatten(1, 2))

        out: Tensor = self.out_norm(self.fuse(torch.cat([focal, neighbours, lanes], dim=-1)))
        return out
