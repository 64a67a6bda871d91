"""TPCN-style point-cloud backbone (Ye et al. 2021), the feature extractor of MISC.

Every history waypoint and every lane point is a point. Points are embedded, then
``tpcn_blocks`` dual-representation blocks exchange features between

* a point branch: a shared per-point MLP, multi-interval temporal learning for agent points
  (each agent's history is also seen subsampled at ``temporal_strides``, pooled per agent and
  broadcast back to its points) and a polyline max-pool for lane points, and
* a voxel branch: point features are projected, mean-scattered to the cells of a dense BEV
  grid centred on the focal agent, convolved, and gathered back to the points.

The agent instance feature is the sum of the focal agent's point features (the paper's
"gather all corresponding pointwise agent features and then sum"), followed by one attention
step from the focal agent to the pooled agents and lanes.

Motion: agent points and the multi-interval features also read the motion over each step or
interval, its displacement over ``position_scale_m`` or (``motion_input: velocity``) its
velocity in m/s over ``speed_scale_mps`` (:func:`~teachers.models.layers.motion_features`).

Translation: every position enters relative to the focal agent's last valid position and the
grid is centred there, so ``phi`` is unchanged when all inputs move together -- exactly, as
long as float rounding of ``xy - anchor`` does not carry a point across a voxel boundary.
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
    focal_anchor_xy,
    lane_directions,
    masked_max,
    masked_sum,
    motion_features,
    zero_invalid,
)

__all__ = ["BevGrid", "DualRepresentationBlock", "MultiIntervalTemporal", "TPCNBackbone"]

# Agent point inputs: xy (2), motion since the previous step (2), time (1), focal flag (1).
_AGENT_POINT_DIM = 6
# Lane point inputs (anchor-free, cached): direction (2), intersection flag (1), index (1).
_LANE_POINT_DIM = 4


class BevGrid:
    """Dense square BEV grid of ``cells x cells`` voxels centred on the focal anchor.

    Args:
        voxel_size_m: Side of a cell, metres.
        extent_m: Half side of the grid, metres.
        cells: Cells per side (``ceil(2 * extent_m / voxel_size_m)``).
    """

    def __init__(self, voxel_size_m: float, extent_m: float, cells: int) -> None:
        self.voxel_size_m = voxel_size_m
        self.extent_m = extent_m
        self.cells = cells

    def cell_index(self, rel_xy_m: Tensor, valid: Tensor) -> Tensor:
        """Flat cell of each point over the whole batch; a dummy cell for the rest.

        Args:
            rel_xy_m: ``[B, P, 2]`` point positions relative to the anchor, metres.
            valid: ``[B, P]`` point validity.

        Returns:
            ``[B, P]`` int64 in ``[0, B * cells**2]``; ``B * cells**2`` (the dummy cell) for
            invalid points and points outside the grid.
        """
        b = rel_xy_m.shape[0]
        ij = torch.floor((rel_xy_m + self.extent_m) / self.voxel_size_m)
        inside = valid & ((ij >= 0) & (ij < self.cells)).all(dim=-1)
        ij = torch.where(inside.unsqueeze(-1), ij, torch.zeros_like(ij)).long()
        item = torch.arange(b, device=rel_xy_m.device).unsqueeze(-1)
        flat = (item * self.cells + ij[..., 1]) * self.cells + ij[..., 0]
        return torch.where(inside, flat, torch.full_like(flat, b * self.cells**2))

    def scatter_mean(self, point_feat: Tensor, cell: Tensor) -> Tensor:
        """Average point features per cell.

        Args:
            point_feat: ``[B, P, G]`` point features (finite everywhere).
            cell: ``[B, P]`` output of :meth:`cell_index`.

        Returns:
            ``[B, G, cells, cells]`` grid (rows = y, columns = x); empty cells are 0.
        """
        b, _, g = point_feat.shape
        num_cells = b * self.cells**2 + 1
        flat_cell = cell.reshape(-1)
        # index_add_ is deterministic on CPU, and on CUDA under use_deterministic_algorithms.
        total = point_feat.new_zeros(num_cells, g).index_add_(0, flat_cell,
                                                              point_feat.reshape(-1, g))
        count = point_feat.new_zeros(num_cells).index_add_(
            0, flat_cell, point_feat.new_ones(flat_cell.shape[0]))
        mean = total[:-1] / count[:-1].clamp(min=1).unsqueeze(-1)
        return mean.view(b, self.cells, self.cells, g).permute(0, 3, 1, 2)

    def gather(self, grid: Tensor, cell: Tensor) -> Tensor:
        """Read each point's cell feature back; 0 for points in the dummy cell.

        Args:
            grid: ``[B, G, cells, cells]`` grid features.
            cell: ``[B, P]`` output of :meth:`cell_index`.

        Returns:
            ``[B, P, G]`` point features.
        """
        b, g = grid.shape[:2]
        flat = grid.permute(0, 2, 3, 1).reshape(b * self.cells**2, g)
        flat = torch.cat([flat, flat.new_zeros(1, g)], dim=0)
        return flat.index_select(0, cell.reshape(-1)).view(b, -1, g)


class MultiIntervalTemporal(nn.Module):
    """Per-agent temporal features from the history subsampled at several strides.

    For stride ``s`` the steps ``M-1, M-1-s, M-1-2s, ...`` are kept; each kept point's feature
    is concatenated with its motion over the interval (displacement, or velocity over the
    ``s`` steps: :func:`motion_features`), passed through an MLP and max-pooled over the kept
    valid steps. The per-stride agent features are merged by a linear layer.

    Args:
        dim: C, point feature channels.
        strides: Subsampling strides in steps.
        position_scale_m: Length displacements are divided by.
        dropout: Dropout probability in the MLPs.
        speed_scale_mps: Speed velocities are divided by (when given a sample rate).
    """

    def __init__(self, dim: int, strides: tuple[int, ...], position_scale_m: float,
                 dropout: float = 0.0, speed_scale_mps: float = 10.0) -> None:
        super().__init__()
        self.strides = strides
        self.position_scale_m = position_scale_m
        self.speed_scale_mps = speed_scale_mps
        self.interval_mlps = nn.ModuleList(
            MLP(dim + 2, dim, dim, num_layers=2, dropout=dropout) for _ in strides
        )
        self.merge = nn.Linear(len(strides) * dim, dim)

    def forward(self, point_feat: Tensor, rel_xy_m: Tensor, valid: Tensor,
                velocity_rate_hz: Tensor | None = None) -> Tensor:
        """Agent temporal features.

        Args:
            point_feat: ``[B, A, M, C]`` agent point features.
            rel_xy_m: ``[B, A, M, 2]`` positions relative to the anchor (0 where invalid).
            valid: ``[B, A, M]`` step validity.
            velocity_rate_hz: ``[B]`` sample rates to read velocities at; None reads
                displacements.

        Returns:
            ``[B, A, C]`` one feature per agent (a constant for agents with no valid step,
            which every consumer masks).
        """
        m = point_feat.shape[2]
        pooled = []
        for stride, mlp in zip(self.strides, self.interval_mlps, strict=True):
            steps = slice((m - 1) % stride, None, stride)  # ends at the last step M-1
            feat, xy, ok = point_feat[:, :, steps], rel_xy_m[:, :, steps], valid[:, :, steps]
            disp = xy[:, :, 1:] - xy[:, :, :-1]
            disp_ok = ok[:, :, 1:] & ok[:, :, :-1]
            disp = torch.cat([torch.zeros_like(disp[:, :, :1]), zero_invalid(disp, disp_ok)],
                             dim=2)
            motion = motion_features(disp, self.position_scale_m, self.speed_scale_mps,
                                     velocity_rate_hz, stride)
            out = mlp(torch.cat([feat, motion], dim=-1))
            pooled.append(masked_max(out, ok))
        merged: Tensor = self.merge(torch.cat(pooled, dim=-1))
        return merged


class DualRepresentationBlock(nn.Module):
    """One point-branch + voxel-branch exchange over all agent and lane points.

    Points are kept in one tensor ``[B, P, C]``, the ``A*M`` agent points (agent-major) then
    the ``L*P`` lane points. Features at invalid points are finite but meaningless: every
    consumer masks them (pooling, attention) or routes them to the grid's dummy cell.

    Args:
        config: Model configuration (hidden_dim, grid, strides, dropout).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        dim, grid_dim = config.hidden_dim, config.grid_channels
        self.point_mlp = MLP(dim, dim, dim, num_layers=2, dropout=config.dropout)
        self.temporal = MultiIntervalTemporal(dim, config.temporal_strides,
                                              config.position_scale_m, config.dropout,
                                              config.speed_scale_mps)
        self.lane_pool = nn.Linear(dim, dim)
        self.to_grid = nn.Linear(dim, grid_dim)
        self.grid_conv = nn.Sequential(
            nn.Conv2d(grid_dim, grid_dim, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            # Dilated: a 7x7-cell receptive field per block at the cost of two 3x3 convs.
            nn.Conv2d(grid_dim, grid_dim, kernel_size=3, padding=2, dilation=2),
            nn.ReLU(inplace=True),
        )
        self.from_grid = nn.Linear(grid_dim, dim)

    def forward(self, points: Tensor, agent_rel_xy_m: Tensor, agent_valid: Tensor,
                lane_valid: Tensor, instance_of_point: Tensor, grid: BevGrid,
                cell: Tensor, velocity_rate_hz: Tensor | None = None) -> Tensor:
        """Update the point features.

        Args:
            points: ``[B, A*M + L*P, C]`` agent then lane point features.
            agent_rel_xy_m: ``[B, A, M, 2]`` agent points relative to the anchor.
            agent_valid: ``[B, A, M]``.
            lane_valid: ``[B, L, P]``.
            instance_of_point: ``[A*M + L*P]`` int64, the agent (``0..A-1``) or lane
                (``A..A+L-1``) each point belongs to.
            grid: The BEV grid.
            cell: ``[B, A*M + L*P]`` grid cells of the points (:meth:`BevGrid.cell_index`).
            velocity_rate_hz: ``[B]`` sample rates the temporal features read velocities
                at; None: displacements.

        Returns:
            ``[B, A*M + L*P, C]`` updated point features.
        """
        b, a, m = agent_valid.shape
        num_lanes, p = lane_valid.shape[1:]
        c = points.shape[-1]
        # Point branch: shared MLP over every point, then per-instance context broadcast back
        # (multi-interval temporal features for agents, a polyline max-pool for lanes).
        points = points + self.point_mlp(points)
        agent_feat = points[:, : a * m].view(b, a, m, c)
        lane_feat = points[:, a * m:].view(b, num_lanes, p, c)
        instance_ctx = torch.cat([self.temporal(agent_feat, agent_rel_xy_m, agent_valid,
                                                velocity_rate_hz),
                                  self.lane_pool(masked_max(lane_feat, lane_valid))], dim=1)
        points = points + instance_ctx.index_select(1, instance_of_point)
        # Voxel branch: points -> BEV cells -> 2D conv -> back to the points.
        grid_feat = grid.scatter_mean(self.to_grid(points), cell)
        out: Tensor = points + self.from_grid(grid.gather(self.grid_conv(grid_feat), cell))
        return out


class TPCNBackbone(Backbone):
    """Point-cloud backbone: history waypoints and lane points through dual-representation blocks.

    Args:
        config: Model configuration.
    """

    name = "tpcn"

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        dim = self.read_units(config)
        self.grid = BevGrid(config.voxel_size_m, config.grid_extent_m, config.grid_cells)
        self.agent_embed = MLP(_AGENT_POINT_DIM, dim, dim, num_layers=2)
        self.type_embed = nn.Embedding(len(OBJECT_TYPES), dim)
        self.lane_embed = MLP(_LANE_POINT_DIM, dim, dim, num_layers=2)
        self.lane_position = nn.Linear(2, dim, bias=False)
        self.blocks = nn.ModuleList(DualRepresentationBlock(config)
                                    for _ in range(config.tpcn_blocks))
        self.phi_norm = nn.LayerNorm(dim)
        self.instance_norm = nn.LayerNorm(dim)
        self.context = AttentionBlock(dim, config.num_heads, config.dropout)

    def encode_map(self, lane_xy_m: Tensor, lane_valid: Tensor,
                   lane_is_intersection: Tensor) -> MapCache:
        """Embed each lane point from anchor-free features (see :meth:`Backbone.encode_map`).

        Returns:
            A cache whose ``lane_feat`` is ``[B, L, P, C]``.
        """
        p = lane_xy_m.shape[2]
        index = torch.linspace(0.0, 1.0, p, device=lane_xy_m.device).expand_as(lane_valid)
        flag = lane_is_intersection.unsqueeze(-1).expand_as(lane_valid).to(lane_xy_m.dtype)
        local = torch.cat([lane_directions(lane_xy_m, lane_valid), flag.unsqueeze(-1),
                           index.unsqueeze(-1)], dim=-1)
        return MapCache(
            backbone=self.name,
            lane_feat=self.lane_embed(local),
            lane_xy_m=zero_invalid(lane_xy_m, lane_valid),
            lane_valid=lane_valid,
        )

    def agent_points(self, agent_rel_xy_m: Tensor, agent_valid: Tensor,
                     velocity_rate_hz: Tensor | None) -> Tensor:
        """Point inputs ``[B, A, M, 6]`` of the agent histories.

        Args:
            agent_rel_xy_m: ``[B, A, M, 2]`` positions relative to the anchor, 0 where invalid.
            agent_valid: ``[B, A, M]`` validity.
            velocity_rate_hz: ``[B]`` sample rates to read velocities at; None: displacements.

        Returns:
            xy over ``position_scale_m``, the motion since the previous step
            (:func:`motion_features`; 0 at the first step and where either step is invalid),
            time in [0, 1] and the focal flag.
        """
        b, a, m, _ = agent_rel_xy_m.shape
        device = agent_rel_xy_m.device
        scale = self.position_scale_m
        step_disp = agent_rel_xy_m[:, :, 1:] - agent_rel_xy_m[:, :, :-1]
        step_ok = agent_valid[:, :, 1:] & agent_valid[:, :, :-1]
        disp = torch.cat([torch.zeros_like(step_disp[:, :, :1]),
                          zero_invalid(step_disp, step_ok)], dim=2)
        time = torch.linspace(0.0, 1.0, m, device=device).expand(b, a, m)
        focal = (torch.arange(a, device=device) == 0).to(agent_rel_xy_m.dtype).expand(b, m, a)
        return torch.cat([agent_rel_xy_m / scale,
                          motion_features(disp, scale, self.speed_scale_mps, velocity_rate_hz),
                          time.unsqueeze(-1), focal.transpose(1, 2).unsqueeze(-1)], dim=-1)

    def encode(self, agent_xy_m: Tensor, agent_valid: Tensor, agent_type: Tensor,
               map_cache: MapCache, sample_rate_hz: Tensor | None = None) -> Tensor:
        """Focal agent feature ``phi [B, C]`` (see :meth:`Backbone.encode`)."""
        b, a, m, _ = agent_xy_m.shape
        self.check_cache(map_cache, b)
        rate = self.velocity_rate(sample_rate_hz, b)
        scale = self.position_scale_m
        device = agent_xy_m.device
        # Inputs are zeroed where invalid once here, so every later feature is finite.
        anchor = focal_anchor_xy(agent_xy_m, agent_valid)[:, None, None, :]
        agent_rel = zero_invalid(agent_xy_m - anchor, agent_valid)
        lane_valid = map_cache.lane_valid
        num_lanes, p = lane_valid.shape[1:]
        lane_rel = zero_invalid(map_cache.lane_xy_m - anchor, lane_valid)
        agent_in = self.agent_points(agent_rel, agent_valid, rate)
        agent_any = agent_valid.any(dim=-1)
        safe_type = torch.where(agent_any, agent_type, torch.zeros_like(agent_type))
        agent_feat = self.agent_embed(agent_in) + self.type_embed(safe_type).unsqueeze(2)
        lane_feat = map_cache.lane_feat + self.lane_position(lane_rel / scale)
        dim = agent_feat.shape[-1]
        points = torch.cat([agent_feat.view(b, a * m, dim),
                            lane_feat.reshape(b, num_lanes * p, dim)], dim=1)

        points_rel = torch.cat([agent_rel.view(b, -1, 2), lane_rel.view(b, -1, 2)], dim=1)
        points_ok = torch.cat([agent_valid.view(b, -1), lane_valid.view(b, -1)], dim=1)
        cell = self.grid.cell_index(points_rel, points_ok)
        instance_of_point = torch.cat([
            torch.arange(a, device=device).repeat_interleave(m),
            a + torch.arange(num_lanes, device=device).repeat_interleave(p),
        ])
        for block in self.blocks:
            points = block(points, agent_rel, agent_valid, lane_valid, instance_of_point,
                           self.grid, cell, rate)

        agent_feat = points[:, : a * m].view(b, a, m, dim)
        lane_feat = points[:, a * m:].view(b, num_lanes, p, dim)
        phi = self.phi_norm(masked_sum(agent_feat[:, 0], agent_valid[:, 0]))
        # The focal agent is among the keys, so a query always has a valid key.
        instances = torch.cat([masked_max(agent_feat, agent_valid),
                               masked_max(lane_feat, lane_valid)], dim=1)
        instances_ok = torch.cat([agent_any, lane_valid.any(dim=-1)], dim=1)
        phi_ctx: Tensor = self.context(phi.unsqueeze(1), self.instance_norm(instances),
                                       instances_ok)
        return phi_ctx.squeeze(1)
