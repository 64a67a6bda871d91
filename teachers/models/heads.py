"""Decoding heads of MISC: goal prediction, trajectory completion, refinement (Table 3 switches).

All positions are metres. Stage-1 heads predict relative to the focal agent's last valid
position (the anchor); :class:`RefinementHead` takes and returns frame coordinates and
subtracts the anchor itself (the last step of the history it is given), so every head is
translation-equivariant.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from teachers.models.layers import MLP
from teachers.models.scorer import JointModeScorer, ScorerKind

__all__ = ["CompletionHead", "DirectRegressionHead", "GoalHead", "RefinementHead",
           "goal_anchored_path"]


def _mode_scorers(kind: ScorerKind, mode_dim: int, phi_dim: int, future_steps: int,
                  num_heads: int, scorer_layers: int,
                  dropout: float) -> tuple[nn.Linear | None, JointModeScorer | None]:
    """``(cls, scorer)`` of a head: the linear ``Cls`` or the joint scorer, the other None.

    The linear layer keeps its attribute name ``cls``, so checkpoints of either kind load.
    """
    if kind is ScorerKind.JOINT:
        return None, JointModeScorer(mode_dim, phi_dim, future_steps, num_heads, scorer_layers,
                                     dropout)
    return nn.Linear(mode_dim, 1), None


def _score(cls: nn.Linear | None, scorer: JointModeScorer | None, hidden: Tensor,
           traj_units: Tensor, phi: Tensor) -> Tensor:
    """Logits ``[B, K]`` from whichever of ``cls`` / ``scorer`` a head has."""
    if cls is not None:
        out: Tensor = cls(hidden).squeeze(-1)
        return out
    assert scorer is not None
    joint: Tensor = scorer(hidden, traj_units, phi)
    return joint


def _hidden_stack(in_dim: int, dim: int, dropout: float) -> nn.Sequential:
    """Two ``Linear -> LayerNorm -> ReLU`` layers: the stage-1 feature of a mode."""
    layers: list[nn.Module] = []
    for i in range(2):
        layers += [nn.Linear(in_dim if i == 0 else dim, dim), nn.LayerNorm(dim),
                   nn.ReLU(inplace=True)]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


class GoalHead(nn.Module):
    """``G = MLP(phi)``: K goal positions of the focal agent.

    Args:
        in_dim: C, channels of ``phi``.
        num_modes: K.
        position_scale_m: The MLP regresses goals in units of this length.
        dropout: Dropout probability.
    """

    def __init__(self, in_dim: int, num_modes: int, position_scale_m: float,
                 dropout: float = 0.0) -> None:
        super().__init__()
        self.num_modes = num_modes
        self.position_scale_m = position_scale_m
        self.mlp = MLP(in_dim, in_dim, num_modes * 2, num_layers=3, dropout=dropout)

    def forward(self, phi: Tensor) -> Tensor:
        """Goals ``[B, K, 2]`` relative to the anchor, metres, from ``phi [B, C]``."""
        goals: Tensor = self.mlp(phi).view(-1, self.num_modes, 2) * self.position_scale_m
        return goals


class CompletionHead(nn.Module):
    """``tau_reg^k = MLP(concat(phi, G^k))``: a full trajectory per goal.

    Args:
        in_dim: C, channels of ``phi``.
        future_steps: T.
        position_scale_m: Goals are divided by, trajectories regressed in units of, this length.
        with_scores: Also score the modes (used when there is no refinement stage to score
            them), with the scorer named by ``scorer``.
        dropout: Dropout probability.
        scorer: ``linear`` (a linear layer on each mode's hidden feature) or ``joint`` (see
            :class:`~teachers.models.scorer.JointModeScorer`).
        num_heads: Attention heads of the joint scorer.
        scorer_layers: Self-attention blocks of the joint scorer.
    """

    def __init__(self, in_dim: int, future_steps: int, position_scale_m: float,
                 with_scores: bool, dropout: float = 0.0,
                 scorer: ScorerKind = ScorerKind.LINEAR, num_heads: int = 4,
                 scorer_layers: int = 1, goal_anchored: bool = False) -> None:
        super().__init__()
        self.future_steps = future_steps
        self.position_scale_m = position_scale_m
        self.goal_anchored = goal_anchored
        self.body = _hidden_stack(in_dim + 2, in_dim, dropout)
        self.reg = nn.Linear(in_dim, future_steps * 2)
        self.cls, self.scorer = _mode_scorers(scorer, in_dim, in_dim, future_steps, num_heads,
                                              scorer_layers, dropout) \
            if with_scores else (None, None)

    def forward(self, phi: Tensor, goals_rel_m: Tensor) -> tuple[Tensor, Tensor | None]:
        """Complete one trajectory per goal.

        Args:
            phi: ``[B, C]`` focal agent feature.
            goals_rel_m: ``[B, K, 2]`` goals relative to the anchor.

        Returns:
            ``traj_rel_m [B, K, T, 2]`` relative to the anchor, and ``scores [B, K]`` logits
            (None unless ``with_scores``).
        """
        b, k, _ = goals_rel_m.shape
        x = torch.cat([phi.unsqueeze(1).expand(b, k, phi.shape[-1]),
                       goals_rel_m / self.position_scale_m], dim=-1)
        hidden = self.body(x)
        traj_units = self.reg(hidden).view(b, k, self.future_steps, 2)
        if self.goal_anchored:
            traj_units = goal_anchored_path(traj_units, goals_rel_m / self.position_scale_m)
        scores = None if self.cls is None and self.scorer is None else \
            _score(self.cls, self.scorer, hidden, traj_units, phi)
        return traj_units * self.position_scale_m, scores


def goal_anchored_path(residual: Tensor, goals: Tensor) -> Tensor:
    """A path that ends on its goal: the straight line to it plus a residual pinned at the end.

    Args:
        residual: ``[B, K, T, 2]`` free offsets ``r`` (any length unit).
        goals: ``[B, K, 2]`` goals relative to the anchor, same unit.

    Returns:
        ``[B, K, T, 2]``: ``s_t G + r[t] - s_t r[T-1]`` with ``s_t = (t+1)/T``, so step ``T-1``
        is exactly ``G`` and the path starts near the anchor (``s_0 = 1/T``).
    """
    steps = residual.shape[-2]
    s = torch.arange(1, steps + 1, device=residual.device, dtype=residual.dtype) / steps
    s = s[:, None]  # [T, 1]
    return s * goals[:, :, None, :] + residual - s * residual[:, :, -1:, :]


class DirectRegressionHead(nn.Module):
    """Goal-free baseline: ``MLP(phi) -> K * T * 2`` trajectories at once.

    Args:
        in_dim: C, channels of ``phi``.
        num_modes: K.
        future_steps: T.
        position_scale_m: Trajectories are regressed in units of this length.
        with_scores: Also score the modes with a linear layer on the hidden feature.
        dropout: Dropout probability.
    """

    def __init__(self, in_dim: int, num_modes: int, future_steps: int, position_scale_m: float,
                 with_scores: bool, dropout: float = 0.0) -> None:
        super().__init__()
        self.num_modes = num_modes
        self.future_steps = future_steps
        self.position_scale_m = position_scale_m
        self.body = _hidden_stack(in_dim, 2 * in_dim, dropout)
        self.reg = nn.Linear(2 * in_dim, num_modes * future_steps * 2)
        self.cls = nn.Linear(2 * in_dim, num_modes) if with_scores else None

    def forward(self, phi: Tensor) -> tuple[Tensor, Tensor | None]:
        """Trajectories ``[B, K, T, 2]`` relative to the anchor and ``scores [B, K]`` (or None)."""
        hidden = self.body(phi)
        traj = self.reg(hidden).view(-1, self.num_modes, self.future_steps, 2)
        scores = None if self.cls is None else self.cls(hidden)
        return traj * self.position_scale_m, scores


class RefinementHead(nn.Module):
    """Residual block on (trajectory, history, ``phi``) -> offsets (``Reg``) and scores (``Cls``).

    The ``Reg`` layer starts at zero, so an untrained refinement is the identity.

    Args:
        in_dim: C, channels of ``phi``.
        history_steps: M.
        future_steps: T.
        position_scale_m: Positions are divided by, offsets regressed in units of, this length.
        dropout: Dropout probability.
        scorer: ``linear`` (the paper's ``Cls``: a linear layer on each mode's residual
            feature) or ``joint`` (:class:`~teachers.models.scorer.JointModeScorer` on the
            residual features and the refined trajectories).
        num_heads: Attention heads of the joint scorer.
        scorer_layers: Self-attention blocks of the joint scorer.
    """

    def __init__(self, in_dim: int, history_steps: int, future_steps: int,
                 position_scale_m: float, dropout: float = 0.0,
                 scorer: ScorerKind = ScorerKind.LINEAR, num_heads: int = 4,
                 scorer_layers: int = 1) -> None:
        super().__init__()
        dim = 2 * in_dim
        self.history_steps = history_steps
        self.future_steps = future_steps
        self.position_scale_m = position_scale_m
        self.inp = nn.Sequential(nn.Linear(2 * future_steps + 2 * history_steps + in_dim, dim),
                                 nn.LayerNorm(dim), nn.ReLU(inplace=True))
        self.residual = nn.Sequential(nn.Linear(dim, dim), nn.LayerNorm(dim),
                                      nn.ReLU(inplace=True), nn.Dropout(dropout),
                                      nn.Linear(dim, dim), nn.LayerNorm(dim))
        self.reg = nn.Linear(dim, 2 * future_steps)
        nn.init.zeros_(self.reg.weight)
        nn.init.zeros_(self.reg.bias)
        self.cls, self.scorer = _mode_scorers(scorer, dim, in_dim, future_steps, num_heads,
                                              scorer_layers, dropout)

    def forward(self, phi: Tensor, traj_xy_m: Tensor, hist_xy_m: Tensor) -> tuple[Tensor, Tensor]:
        """Offsets and scores of K anchor trajectories.

        Args:
            phi: ``[B, C]`` focal agent feature.
            traj_xy_m: ``[B, K, T, 2]`` anchor trajectories (stage-1 output, possibly
                perturbed), frame coordinates.
            hist_xy_m: ``[B, M, 2]`` focal history with no invalid steps, frame coordinates;
                its last step is the anchor.

        Returns:
            ``delta_xy_m [B, K, T, 2]`` offsets to add to ``traj_xy_m`` and ``scores [B, K]``
            logits.
        """
        b, k = traj_xy_m.shape[:2]
        anchor = hist_xy_m[:, -1]
        traj = (traj_xy_m - anchor[:, None, None, :]).reshape(b, k, -1) / self.position_scale_m
        hist = (hist_xy_m - anchor[:, None, :]).reshape(b, 1, -1) / self.position_scale_m
        x = torch.cat([traj, hist.expand(b, k, hist.shape[-1]),
                       phi.unsqueeze(1).expand(b, k, phi.shape[-1])], dim=-1)
        hidden = self.inp(x)
        hidden = torch.relu(hidden + self.residual(hidden))
        delta_units = self.reg(hidden).view(b, k, self.future_steps, 2)
        scores = _score(self.cls, self.scorer, hidden,
                        traj.view(b, k, self.future_steps, 2) + delta_units, phi)
        return delta_units * self.position_scale_m, scores
