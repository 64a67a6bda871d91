"""VectorNet-style backbone (Gao et al. 2020): polyline subgraphs, then global attention.

Each agent history and each lane segment is a polyline. A subgraph encodes its nodes with
an MLP, max-pools over the polyline, concatenates the pooled feature to every node, repeats,
and max-pools once more into one polyline feature. Self-attention over all polylines follows;
``phi`` is the focal agent's polyline after it.

Motion: each agent node also reads the step's motion, its displacement over
``position_scale_m`` or (``motion_input: velocity``) its velocity in m/s over
``speed_scale_mps`` (:func:`~teachers.models.layers.motion_features`).

Translation: agent nodes are relative to the focal agent's last valid position; lane nodes
are relative to the lane's own mean point (so the map cache is anchor-free) and the lane
token gets an embedding of that mean point relative to the anchor. ``phi`` is therefore
unchanged, up to float rounding, when all inputs move together.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teachers.data.formats.scenario import OBJECT_TYPES
from teachers.models.config import ModelConfig
from teachers.models.layers import (
    MLP,
    AttentionBlock,
    Backbone,
    MapCache,
    agent_step_motion,
    lane_directions,
    masked_max,
    masked_mean,
    zero_invalid,
)

__all__ = ["PolylineSubgraph", "VectorNetBackbone"]

# Agent node inputs: xy (2), motion since the previous step (2), time (1).
_AGENT_NODE_DIM = 5
# Lane node inputs: xy relative to the lane's mean point (2), direction (2), intersection (1),
# index along the lane (1).
_LANE_NODE_DIM = 6


class PolylineSubgraph(nn.Module):
    """VectorNet subgraph: ``num_layers`` x (node MLP, max-pool, concat), then max-pool.

    Args:
        in_dim: Node input channels.
        dim: C, output channels (each layer's node encoding has C/2, its pooled copy C/2).
        num_layers: Subgraph layers.
    """

    def __init__(self, in_dim: int, dim: int, num_layers: int) -> None:
        super().__init__()
        half = dim // 2
        self.layers = nn.ModuleList(
            nn.Sequential(nn.Linear(in_dim if i == 0 else 2 * half, half), nn.LayerNorm(half),
                          nn.ReLU(inplace=True))
            for i in range(num_layers)
        )
        self.out = nn.Linear(2 * half, dim)

    def forward(self, nodes: Tensor, valid: Tensor) -> Tensor:
        """Encode polylines.

        Args:
            nodes: ``[..., E, F]`` node features (arbitrary where invalid).
            valid: ``[..., E]`` node validity.

        Returns:
            ``[..., C]`` polyline features; a polyline with no valid node gets a constant.
        """
        x = zero_invalid(nodes, valid)
        for layer in self.layers:
            encoded = zero_invalid(layer(x), valid)
            # encoded is >= 0 (ReLU) and 0 where invalid, so its plain max over E is the masked
            # max, gradient included: a max tied with invalid zeros is 0 and the ReLU stops it.
            pooled = encoded.amax(dim=-2, keepdim=True).expand_as(encoded)
            x = torch.cat([encoded, pooled], dim=-1)
        out: Tensor = self.out(masked_max(x, valid))
        return out


class VectorNetBackbone(Backbone):
    """Polyline subgraphs for agents and lanes, then global self-attention over polylines.

    Args:
        config: Model configuration.
    """

    name = "vectornet"

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        dim = self.read_units(config)
        self.agent_subgraph = PolylineSubgraph(_AGENT_NODE_DIM, dim,
                                               config.vectornet_subgraph_layers)
        self.lane_subgraph = PolylineSubgraph(_LANE_NODE_DIM, dim,
                                              config.vectornet_subgraph_layers)
        self.type_embed = nn.Embedding(len(OBJECT_TYPES), dim)
        self.focal_embed = nn.Parameter(torch.zeros(dim))
        self.lane_position = MLP(2, dim, dim, num_layers=2)
        self.global_layers = nn.ModuleList(
            AttentionBlock(dim, config.num_heads, config.dropout)
            for _ in range(config.vectornet_global_layers)
        )
        self.out_norm = nn.LayerNorm(dim)

    def encode_map(self, lane_xy_m: Tensor, lane_valid: Tensor,
                   lane_is_intersection: Tensor) -> MapCache:
        """Encode each lane polyline from anchor-free nodes (see :meth:`Backbone.encode_map`).

        Returns:
            A cache whose ``lane_feat`` is ``[B, L, C]``.
        """
        p = lane_xy_m.shape[2]
        xy = zero_invalid(lane_xy_m, lane_valid)
        centre = masked_mean(xy, lane_valid).unsqueeze(-2)
        index = torch.linspace(0.0, 1.0, p, device=lane_xy_m.device).expand_as(lane_valid)
        flag = lane_is_intersection.unsqueeze(-1).expand_as(lane_valid).to(lane_xy_m.dtype)
        nodes = torch.cat([(xy - centre) / self.position_scale_m,
                           lane_directions(lane_xy_m, lane_valid), flag.unsqueeze(-1),
                           index.unsqueeze(-1)], dim=-1)
        return MapCache(backbone=self.name, lane_feat=self.lane_subgraph(nodes, lane_valid),
                        lane_xy_m=xy, lane_valid=lane_valid)

    def agent_nodes(self, agent_xy_m: Tensor, agent_valid: Tensor,
                    sample_rate_hz: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Node inputs of the agent polylines and the anchor they are relative to.

        Args:
            agent_xy_m: ``[B, A, M, 2]`` histories, metres.
            agent_valid: ``[B, A, M]`` validity.
            sample_rate_hz: ``[B]`` steps per second (needed when :attr:`reads_velocity`).

        Returns:
            ``nodes [B, A, M, 5]``: xy relative to the anchor over ``position_scale_m``, the
            motion since the previous step (:func:`motion_features`; 0 at the first step and
            where either step is invalid) and time in [0, 1]; and ``anchor [B, 2]``.
        """
        b, a, m, _ = agent_xy_m.shape
        rate = self.velocity_rate(sample_rate_hz, b)
        xy, motion, anchor = agent_step_motion(agent_xy_m, agent_valid, self.position_scale_m,
                                               self.speed_scale_mps, rate)
        time = torch.linspace(0.0, 1.0, m, device=agent_xy_m.device).expand(b, a, m)
        nodes = torch.cat([xy, motion, time.unsqueeze(-1)], dim=-1)
        return nodes, anchor

    def encode(self, agent_xy_m: Tensor, agent_valid: Tensor, agent_type: Tensor,
               map_cache: MapCache, sample_rate_hz: Tensor | None = None) -> Tensor:
        """Focal agent feature ``phi [B, C]`` (see :meth:`Backbone.encode`)."""
        b, a, m, _ = agent_xy_m.shape
        self.check_cache(map_cache, b)
        scale = self.position_scale_m
        nodes, anchor = self.agent_nodes(agent_xy_m, agent_valid, sample_rate_hz)
        agent_ok = agent_valid.any(dim=-1)
        safe_type = torch.where(agent_ok, agent_type, torch.zeros_like(agent_type))
        agent_tok = self.agent_subgraph(nodes, agent_valid) + self.type_embed(safe_type)
        is_focal = torch.zeros(a, 1, device=agent_xy_m.device)
        is_focal[0] = 1.0
        agent_tok = agent_tok + is_focal * self.focal_embed

        lane_valid = map_cache.lane_valid
        lane_ok = lane_valid.any(dim=-1)
        centre = masked_mean(map_cache.lane_xy_m, lane_valid)
        lane_rel = zero_invalid(centre - anchor[:, None, :], lane_ok)
        lane_tok = map_cache.lane_feat + self.lane_position(lane_rel / scale)

        tokens = torch.cat([agent_tok, lane_tok], dim=1)
        tokens_ok = torch.cat([agent_ok, lane_ok], dim=1)
        tokens = zero_invalid(tokens, tokens_ok)
        for layer in self.global_layers[:-1]:
            tokens = zero_invalid(layer(tokens, tokens, tokens_ok), tokens_ok)
        # Only the focal polyline is read out, so the last layer updates just that query.
        focal_tok: Tensor = self.global_layers[-1](tokens[:, :1], tokens, tokens_ok)
        out: Tensor = self.out_norm(focal_tok.squeeze(1))
        return out
