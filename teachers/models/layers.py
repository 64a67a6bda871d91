"""Layers shared by the backbones and heads, and the :class:`Backbone` interface.

Conventions: ``B`` batch items, ``A`` agents (index 0 is the focal agent), ``M`` history steps,
``L`` lane segments, ``P`` points per lane, ``C`` channels. Masks are bool, True = valid.
Every masked operation ignores the *values* at invalid positions, whatever they are (NaN
included), so padding can never leak into valid outputs.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from teachers.models.config import ModelConfig, MotionInput

__all__ = [
    "MLP",
    "AttentionBlock",
    "Backbone",
    "MapCache",
    "MaskedAttention",
    "fill_invalid_steps",
    "focal_anchor_xy",
    "lane_directions",
    "masked_max",
    "masked_mean",
    "masked_sum",
    "motion_features",
    "zero_invalid",
]


def zero_invalid(values: Tensor, mask: Tensor) -> Tensor:
    """Replace the values at invalid positions by zeros (NaN-safe, unlike multiplying).

    Args:
        values: ``[..., C]`` or ``[...]`` values.
        mask: ``[...]`` bool, True where ``values`` is valid.

    Returns:
        ``values`` with every invalid entry set to 0.
    """
    if values.dim() == mask.dim() + 1:
        mask = mask.unsqueeze(-1)
    return torch.where(mask, values, torch.zeros((), dtype=values.dtype, device=values.device))


def masked_sum(values: Tensor, mask: Tensor) -> Tensor:
    """Sum of the valid entries of ``values [..., E, C]`` over the ``E`` axis.

    Args:
        values: ``[..., E, C]`` features.
        mask: ``[..., E]`` bool validity.

    Returns:
        ``[..., C]`` sums; 0 where nothing is valid.
    """
    return zero_invalid(values, mask).sum(dim=-2)


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of the valid entries of ``values [..., E, C]`` over ``E``: ``[..., C]``, 0 if none."""
    count = mask.sum(dim=-1, keepdim=True).clamp(min=1).to(values.dtype)
    return masked_sum(values, mask) / count


def masked_max(values: Tensor, mask: Tensor) -> Tensor:
    """Max of the valid entries of ``values [..., E, C]`` over the ``E`` axis.

    Args:
        values: ``[..., E, C]`` features.
        mask: ``[..., E]`` bool validity.

    Returns:
        ``[..., C]`` maxima; 0 where nothing is valid.
    """
    mask_c = mask.unsqueeze(-1)
    lowest = torch.full((), torch.finfo(values.dtype).min, dtype=values.dtype,
                        device=values.device)
    pooled = torch.where(mask_c, values, lowest).amax(dim=-2)
    return torch.where(mask_c.any(dim=-2), pooled, torch.zeros_like(pooled))


class MLP(nn.Module):
    """``Linear -> [LayerNorm] -> ReLU -> [Dropout]`` repeated, then a final ``Linear``.

    Args:
        in_dim: Input channels.
        hidden_dim: Channels of the hidden layers.
        out_dim: Output channels.
        num_layers: Linear layers in total (>= 1; 1 is a plain linear layer).
        norm: Whether hidden layers are layer-normalised.
        dropout: Dropout probability after each hidden activation.
    """

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, num_layers: int = 2,
                 norm: bool = True, dropout: float = 0.0) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        dim = in_dim
        for _ in range(num_layers - 1):
            layers.append(nn.Linear(dim, hidden_dim))
            if norm:
                layers.append(nn.LayerNorm(hidden_dim))
            layers.append(nn.ReLU(inplace=True))
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
            dim = hidden_dim
        layers.append(nn.Linear(dim, out_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        """Apply the MLP to the last axis: ``[..., in_dim] -> [..., out_dim]``."""
        out: Tensor = self.net(x)
        return out


class MaskedAttention(nn.Module):
    """Multi-head scaled dot-product attention with a key validity mask.

    Written out (rather than :class:`torch.nn.MultiheadAttention`) so that a query with no
    valid key gets a finite output instead of NaN, and the masking is explicit.

    Args:
        dim: C, channels of queries, keys and values.
        num_heads: Heads; must divide ``dim``.
        dropout: Dropout on the attention weights.
    """

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"num_heads={num_heads} does not divide dim={dim}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.q_proj = nn.Linear(dim, dim)
        self.kv_proj = nn.Linear(dim, 2 * dim)
        self.out_proj = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, query: Tensor, context: Tensor, context_mask: Tensor) -> Tensor:
        """Attend from each query to the valid context entries.

        Args:
            query: ``[B, Q, C]`` queries.
            context: ``[B, E, C]`` keys/values.
            context_mask: ``[B, E]`` bool, True for keys that may be attended to.

        Returns:
            ``[B, Q, C]`` attended values (a query with no valid key gets a uniform average of
            the zeroed context, i.e. a finite, input-independent value).
        """
        b, q_len, c = query.shape
        n = context.shape[1]
        context = zero_invalid(context, context_mask)
        q = self.q_proj(query).view(b, q_len, self.num_heads, self.head_dim).transpose(1, 2)
        k, v = self.kv_proj(context).view(b, n, 2, self.num_heads, self.head_dim).unbind(2)
        k, v = k.transpose(1, 2), v.transpose(1, 2)
        logits = (q @ k.transpose(-1, -2)) * self.head_dim**-0.5  # [B, H, Q, E]
        lowest = torch.finfo(logits.dtype).min
        logits = logits.masked_fill(~context_mask[:, None, None, :], lowest)
        weights = self.dropout(logits.softmax(dim=-1))
        out = (weights @ v).transpose(1, 2).reshape(b, q_len, c)
        result: Tensor = self.out_proj(out)
        return result


class AttentionBlock(nn.Module):
    """Pre-norm transformer block: ``x + Attn(LN(x), ctx)`` then ``x + FFN(LN(x))``.

    Self-attention when ``context`` is the query set itself, cross-attention otherwise.

    Args:
        dim: C, channels.
        num_heads: Attention heads.
        dropout: Dropout probability.
    """

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_ctx = nn.LayerNorm(dim)
        self.attn = MaskedAttention(dim, num_heads, dropout)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = MLP(dim, 2 * dim, dim, num_layers=2, norm=False, dropout=dropout)

    def forward(self, query: Tensor, context: Tensor, context_mask: Tensor) -> Tensor:
        """Update ``query [B, Q, C]`` from ``context [B, E, C]`` (valid where ``context_mask``)."""
        x = query + self.attn(self.norm_q(query), self.norm_ctx(context), context_mask)
        out: Tensor = x + self.ffn(self.norm_ffn(x))
        return out


def fill_invalid_steps(xy_m: Tensor, valid: Tensor) -> Tensor:
    """Fill invalid steps of histories with the nearest earlier valid step.

    Leading invalid steps take the first valid step; a history with no valid step is all 0.

    Args:
        xy_m: ``[..., M, 2]`` positions, arbitrary at invalid steps.
        valid: ``[..., M]`` bool validity.

    Returns:
        ``[..., M, 2]`` positions, equal to ``xy_m`` at valid steps.
    """
    m = xy_m.shape[-2]
    steps = torch.arange(m, device=xy_m.device).expand_as(valid)
    last_seen = torch.where(valid, steps, -1).cummax(dim=-1).values
    first_valid = torch.where(valid, steps, m).amin(dim=-1, keepdim=True).clamp(max=m - 1)
    source = torch.where(last_seen >= 0, last_seen, first_valid)
    filled = torch.gather(zero_invalid(xy_m, valid), -2,
                          source.unsqueeze(-1).expand(*source.shape, 2))
    return filled


def motion_features(disp_m: Tensor, position_scale_m: float, speed_scale_mps: float,
                    velocity_rate_hz: Tensor | None, interval_steps: int = 1) -> Tensor:
    """What a backbone reads of the motion between two history steps, in its input units.

    Args:
        disp_m: ``[B, ..., 2]`` displacements over ``interval_steps`` steps, metres (0 where
            unknown).
        position_scale_m: Unit of a displacement input (``motion_input: displacement``).
        speed_scale_mps: Unit of a velocity input (``motion_input: velocity``).
        velocity_rate_hz: ``[B]`` sample rate of each batch item, to read velocities; None
            reads displacements.
        interval_steps: Steps each displacement spans (a multi-interval stride).

    Returns:
        ``[B, ..., 2]``: ``disp_m / position_scale_m`` when ``velocity_rate_hz`` is None, else
        the velocity ``disp_m / (interval_steps * dt)`` with ``dt = 1 / velocity_rate_hz``,
        in m/s divided by ``speed_scale_mps``.
    """
    if velocity_rate_hz is None:
        return disp_m / position_scale_m
    per_m = velocity_rate_hz.to(disp_m.dtype) / (interval_steps * speed_scale_mps)
    return disp_m * per_m.view(-1, *([1] * (disp_m.dim() - 1)))


def agent_step_motion(agent_xy_m: Tensor, agent_valid: Tensor, position_scale_m: float,
                      speed_scale_mps: float, velocity_rate_hz: Tensor | None
                      ) -> tuple[Tensor, Tensor, Tensor]:
    """Per-step inputs of every agent history, relative to the focal agent's anchor.

    Args:
        agent_xy_m: ``[B, A, M, 2]`` histories, metres (index 0 = focal agent).
        agent_valid: ``[B, A, M]`` validity.
        position_scale_m: Unit of positions (and of displacement inputs).
        speed_scale_mps: Unit of velocity inputs.
        velocity_rate_hz: ``[B]`` sample rates to read velocities at; None reads
            displacements (:func:`motion_features`).

    Returns:
        ``xy [B, A, M, 2]`` relative to the anchor over ``position_scale_m`` (0 where
        invalid), ``motion [B, A, M, 2]`` since the previous step (:func:`motion_features`; 0
        at the first step and where either step is invalid) and ``anchor [B, 2]``
        (:func:`focal_anchor_xy`).
    """
    anchor = focal_anchor_xy(agent_xy_m, agent_valid)
    rel = zero_invalid(agent_xy_m - anchor[:, None, None, :], agent_valid)
    step = rel[:, :, 1:] - rel[:, :, :-1]
    step_ok = agent_valid[:, :, 1:] & agent_valid[:, :, :-1]
    disp = torch.cat([torch.zeros_like(step[:, :, :1]), zero_invalid(step, step_ok)], dim=2)
    return (rel / position_scale_m,
            motion_features(disp, position_scale_m, speed_scale_mps, velocity_rate_hz), anchor)


def focal_anchor_xy(agent_xy_m: Tensor, agent_valid: Tensor) -> Tensor:
    """Focal agent's last valid position, the origin predictions are made relative to.

    Args:
        agent_xy_m: ``[B, A, M, 2]`` histories (index 0 is the focal agent).
        agent_valid: ``[B, A, M]`` validity.

    Returns:
        ``[B, 2]`` position in metres (``agent_xy_m[:, 0, -1]`` when that step is valid).
    """
    return fill_invalid_steps(agent_xy_m[:, 0], agent_valid[:, 0])[:, -1]


def lane_directions(lane_xy_m: Tensor, lane_valid: Tensor) -> Tensor:
    """Unit travel direction at each lane point (forward difference; backward at the end).

    Args:
        lane_xy_m: ``[B, L, P, 2]`` lane points, travel order.
        lane_valid: ``[B, L, P]`` validity.

    Returns:
        ``[B, L, P, 2]`` unit vectors; 0 where a point has no valid neighbour.
    """
    xy = zero_invalid(lane_xy_m, lane_valid)
    step = xy[..., 1:, :] - xy[..., :-1, :]
    step_ok = lane_valid[..., 1:] & lane_valid[..., :-1]
    step = zero_invalid(step, step_ok)
    forward = torch.cat([step, torch.zeros_like(step[..., :1, :])], dim=-2)
    forward_ok = torch.cat([step_ok, torch.zeros_like(step_ok[..., :1])], dim=-1)
    backward = torch.cat([torch.zeros_like(step[..., :1, :]), step], dim=-2)
    direction = torch.where(forward_ok.unsqueeze(-1), forward, backward)
    norm = direction.norm(dim=-1, keepdim=True)
    return torch.where(norm > 1e-6, direction / norm.clamp(min=1e-6), torch.zeros_like(direction))


@dataclass(frozen=True)
class MapCache:
    """Lane encoding of a batch that does not depend on the agents' window.

    Holds autograd history: reuse it within one forward/backward pass (the reference and the
    shifted window of the same batch), never across optimizer steps.

    Attributes:
        backbone: Name of the backbone that made it; another backbone rejects it.
        lane_feat: Anchor-free lane features: ``[B, L, P, C]`` per point (tpcn) or
            ``[B, L, C]`` per lane (vectornet).
        lane_xy_m: ``[B, L, P, 2]`` lane points, zero at invalid points.
        lane_valid: ``[B, L, P]`` point validity.
    """

    backbone: str
    lane_feat: Tensor
    lane_xy_m: Tensor
    lane_valid: Tensor

    @property
    def batch_size(self) -> int:
        """B, batch items encoded."""
        return int(self.lane_xy_m.shape[0])


class Backbone(nn.Module, abc.ABC):
    """Feature extractor: agent histories + lanes -> focal agent feature ``phi [B, C]``.

    All positions are consumed relative to the focal agent's last valid position
    (:func:`focal_anchor_xy`), so ``phi`` does not change when every input is translated.
    The map is encoded once (:meth:`encode_map`) and the cache reused for the reference and
    the shifted window (:meth:`encode`).

    Attributes:
        name: Backbone name stored in the :class:`MapCache` it makes.
        out_dim: C, channels of ``phi``.
        reads_velocity: Whether :meth:`encode` reads per-step velocities (and so needs the
            batch's ``sample_rate_hz``) instead of displacements.
    """

    name: str = ""
    out_dim: int
    reads_velocity: bool = False

    @abc.abstractmethod
    def encode_map(self, lane_xy_m: Tensor, lane_valid: Tensor,
                   lane_is_intersection: Tensor) -> MapCache:
        """Encode the lanes, independent of any agent window.

        Args:
            lane_xy_m: ``[B, L, P, 2]`` lane points in metres, travel order.
            lane_valid: ``[B, L, P]`` point validity (padding lanes all False).
            lane_is_intersection: ``[B, L]`` bool.

        Returns:
            The map cache for :meth:`encode`.
        """

    @abc.abstractmethod
    def encode(self, agent_xy_m: Tensor, agent_valid: Tensor, agent_type: Tensor,
               map_cache: MapCache, sample_rate_hz: Tensor | None = None) -> Tensor:
        """Encode one window of agent histories against the cached map.

        Args:
            agent_xy_m: ``[B, A, M, 2]`` histories in metres (index 0 = focal agent).
            agent_valid: ``[B, A, M]`` per-step validity (padding agents all False).
            agent_type: ``[B, A]`` int64 index into ``schema.OBJECT_TYPES``.
            map_cache: Output of :meth:`encode_map` on the same batch.
            sample_rate_hz: ``[B]`` steps per second of each item; read only by a backbone
                that :attr:`reads_velocity` (which needs it).

        Returns:
            ``[B, C]`` focal agent feature ``phi``.
        """

    def read_units(self, config: ModelConfig) -> int:
        """Set :attr:`out_dim`, the input units and :attr:`reads_velocity` from ``config``.

        Returns:
            C, ``config.hidden_dim`` (the backbone's width and :attr:`out_dim`).
        """
        self.out_dim = config.hidden_dim
        self.position_scale_m = config.position_scale_m
        self.speed_scale_mps = config.speed_scale_mps
        self.reads_velocity = config.motion_input is MotionInput.VELOCITY
        return config.hidden_dim

    def velocity_rate(self, sample_rate_hz: Tensor | None, batch_size: int) -> Tensor | None:
        """The ``[B]`` rate to read velocities at; None for a backbone that reads displacements.

        Raises:
            ValueError: The backbone reads velocities and ``sample_rate_hz`` is missing or not
                ``[B]``.
        """
        if not self.reads_velocity:
            return None
        if sample_rate_hz is None or tuple(sample_rate_hz.shape) != (batch_size,):
            got = None if sample_rate_hz is None else tuple(sample_rate_hz.shape)
            raise ValueError(f"backbone {self.name!r} reads velocities (motion_input: "
                             f"velocity): needs sample_rate_hz of shape [{batch_size}], got "
                             f"{got}")
        return sample_rate_hz

    def check_cache(self, map_cache: MapCache, batch_size: int) -> None:
        """Reject a cache made by another backbone or for another batch size.

        Raises:
            ValueError: The cache does not belong to this backbone or batch.
        """
        if map_cache.backbone != self.name:
            raise ValueError(f"map_cache was made by backbone {map_cache.backbone!r}, "
                             f"this is {self.name!r}")
        if map_cache.batch_size != batch_size:
            raise ValueError(f"map_cache holds {map_cache.batch_size} batch items, "
                             f"the agents {batch_size}")

    def forward(self, agent_xy_m: Tensor, agent_valid: Tensor, agent_type: Tensor,
                lane_xy_m: Tensor, lane_valid: Tensor, lane_is_intersection: Tensor,
                sample_rate_hz: Tensor | None = None) -> Tensor:
        """:meth:`encode` against a freshly computed :meth:`encode_map`; returns ``[B, C]``."""
        cache = self.encode_map(lane_xy_m, lane_valid, lane_is_intersection)
        return self.encode(agent_xy_m, agent_valid, agent_type, cache, sample_rate_hz)
