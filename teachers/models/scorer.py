"""Mode scoring: which of the K candidate trajectories is the right one.

Two scorers, chosen by :attr:`teachers.models.config.ModelConfig.scorer`:

* ``"linear"``: one shared ``Linear(D, 1)`` on each mode's own hidden feature (built by the
  heads themselves, as before this module existed, so older checkpoints still load). Each
  mode is scored alone; the softmax over modes is the only place where the modes meet.
* :class:`JointModeScorer` (``"joint"``, the default): every mode becomes a token built from its
  hidden feature and its (gradient-free) trajectory; the K mode tokens and one scene token
  (``phi``) pass through self-attention blocks, so each mode's score is computed with a view of
  the scene and of every other candidate (a mode that duplicates a better one can give its
  mass away), then one linear layer gives the logit.

Both return raw logits ``[B, K]``; probabilities are their softmax over K. Trajectories enter
relative to the anchor (the focal agent's last observed position), divided by
``position_scale_m``, and detached: the classification loss trains the scorer and the trunk
(``phi`` and the mode features), never moves the trajectories.
"""

from __future__ import annotations

import enum

import torch
from torch import Tensor, nn

__all__ = ["JointModeScorer", "ScorerKind", "kinematic_prior_logits"]


class ScorerKind(enum.StrEnum):
    """How mode scores are computed.

    Attributes:
        LINEAR: A shared linear layer on each mode's hidden feature, modes scored alone.
        JOINT: Self-attention over the K mode tokens and the scene token, then a linear layer.
    """

    LINEAR = "linear"
    JOINT = "joint"


class _Block(nn.Module):
    """Pre-norm transformer block over tokens ``[B, S, C]``: self-attention, then an MLP."""

    def __init__(self, dim: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, num_heads, dropout=dropout, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(inplace=True),
                                 nn.Dropout(dropout), nn.Linear(2 * dim, dim))

    def forward(self, tokens: Tensor) -> Tensor:
        x = self.norm1(tokens)
        tokens = tokens + self.attn(x, x, x, need_weights=False)[0]
        out: Tensor = tokens + self.mlp(self.norm2(tokens))
        return out


class JointModeScorer(nn.Module):
    """Scores the K modes jointly: attention of every mode over the scene and the other modes.

    Tokens: ``mode_k = W_f hidden_k + MLP(traj_k) + W_p phi`` for k = 1..K, and a scene token
    ``W_s phi``. ``num_layers`` pre-norm self-attention blocks mix all K + 1 tokens; the logit
    of mode k is ``Linear(LayerNorm(mode_k))``.

    Args:
        mode_dim: D, channels of a mode's hidden feature.
        phi_dim: C, channels of the scene feature ``phi``.
        future_steps: T, steps per trajectory.
        num_heads: Attention heads; must divide ``phi_dim``.
        num_layers: Self-attention blocks.
        dropout: Dropout probability in the blocks.
    """

    def __init__(self, mode_dim: int, phi_dim: int, future_steps: int, num_heads: int,
                 num_layers: int = 1, dropout: float = 0.0) -> None:
        super().__init__()
        dim = phi_dim
        self.feat = nn.Linear(mode_dim, dim)
        self.traj = nn.Sequential(nn.Linear(2 * future_steps, dim), nn.LayerNorm(dim),
                                  nn.ReLU(inplace=True), nn.Linear(dim, dim))
        self.phi_mode = nn.Linear(phi_dim, dim)
        self.phi_scene = nn.Linear(phi_dim, dim)
        self.blocks = nn.ModuleList(_Block(dim, num_heads, dropout) for _ in range(num_layers))
        self.norm = nn.LayerNorm(dim)
        self.cls = nn.Linear(dim, 1)

    def forward(self, mode_feat: Tensor, traj_rel: Tensor, phi: Tensor) -> Tensor:
        """Logits of the K modes.

        Args:
            mode_feat: ``[B, K, D]`` hidden feature of each mode.
            traj_rel: ``[B, K, T, 2]`` candidate trajectories relative to the anchor, in units
                of ``position_scale_m`` (detached here).
            phi: ``[B, C]`` scene feature of the focal agent.

        Returns:
            ``[B, K]`` logits.
        """
        b, k = traj_rel.shape[:2]
        modes = (self.feat(mode_feat) + self.traj(traj_rel.detach().reshape(b, k, -1))
                 + self.phi_mode(phi).unsqueeze(1))
        tokens = torch.cat([self.phi_scene(phi).unsqueeze(1), modes], dim=1)
        for block in self.blocks:
            tokens = block(tokens)
        scores: Tensor = self.cls(self.norm(tokens[:, 1:])).squeeze(-1)
        return scores


def constant_velocity_path(hist_xy: Tensor, steps: int, velocity_steps: int = 1,
                           valid: Tensor | None = None) -> Tensor:
    """Where the focal agent goes at its mean per-step displacement over the last observed steps.

    Args:
        hist_xy: ``[B, M, 2]`` focal history (M >= 2, invalid steps filled, as
            :func:`~teachers.models.layers.fill_invalid_steps` fills them), frame coordinates.
        steps: T, future steps.
        velocity_steps: n, the number of last displacements averaged (1: the last step's
            alone), ``1 <= n <= M - 1``.
        valid: ``[B, M]`` which steps were observed; an agent first seen fewer than n steps
            before the last averages over the displacements it has (at least one). None:
            every step counts as observed.

    Returns:
        ``[B, T, 2]`` offsets from the last observed position, ``(t + 1) * (h[-1] - h[-1-n]) / n``
        for ``t = 0 .. T-1``, in the history's unit.
    """
    if hist_xy.dim() != 3 or hist_xy.shape[1] < 2 or hist_xy.shape[-1] != 2:
        raise ValueError(f"hist_xy: expected shape [B, M >= 2, 2], got {tuple(hist_xy.shape)}")
    num_steps = hist_xy.shape[1]
    if not 1 <= velocity_steps <= num_steps - 1:
        raise ValueError(f"velocity_steps: expected 1 <= n <= M - 1 = {num_steps - 1}, "
                         f"got {velocity_steps}")
    if valid is not None and tuple(valid.shape) != tuple(hist_xy.shape[:2]):
        raise ValueError(f"valid: expected shape {tuple(hist_xy.shape[:2])}, "
                         f"got {tuple(valid.shape)}")
    if velocity_steps == 1:
        step = hist_xy[:, -1] - hist_xy[:, -2]
    else:
        n = torch.full(hist_xy.shape[:1], velocity_steps, device=hist_xy.device,
                       dtype=torch.long)
        if valid is not None:
            # steps between the first observed one and the last; a filled leading step
            # would add a zero displacement to the mean
            first = torch.argmax(valid.to(torch.int8), dim=1)
            n = torch.clamp(torch.minimum(n, num_steps - 1 - first), min=1)
        start = hist_xy.gather(1, (num_steps - 1 - n)[:, None, None].expand(-1, 1, 2))[:, 0]
        step = (hist_xy[:, -1] - start) / n[:, None].to(hist_xy.dtype)
    t = torch.arange(1, steps + 1, device=hist_xy.device, dtype=hist_xy.dtype)
    return t[None, :, None] * step[:, None, :]


def kinematic_prior_logits(traj_xy_m: Tensor, hist_xy_m: Tensor, scale_m: float) -> Tensor:
    """Logits of a constant-velocity prior over the modes: ``-|end_k - cv_end| / scale_m``.

    ``cv_end = hist[-1] + T * (hist[-1] - hist[-2])``: where the focal agent ends after the
    T predicted steps at the velocity of its last observed step. A mode that ends near it gets
    a higher logit. The trajectories are detached: the prior ranks modes, it never moves them.

    Args:
        traj_xy_m: ``[B, K, T, 2]`` candidate trajectories, frame coordinates, metres.
        hist_xy_m: ``[B, M, 2]`` focal history (M >= 2, no invalid steps), same frame.
        scale_m: Distance that lowers a logit by 1, metres (> 0).

    Returns:
        ``[B, K]`` logits (<= 0).
    """
    cv_end = hist_xy_m[:, -1] + constant_velocity_path(hist_xy_m, traj_xy_m.shape[2])[:, -1]
    dist = torch.linalg.vector_norm(traj_xy_m.detach()[:, :, -1] - cv_end.detach()[:, None],
                                    dim=-1)
    return -dist / scale_m
