"""The MISC forecaster: backbone -> goal prediction -> trajectory completion -> refinement.

Batch (all xy in metres in the focal agent's frame of the reference window)::

    agent_xy_m            [B, A, M, 2] float32  history, index 0 = focal agent
    agent_valid           [B, A, M]    bool
    agent_type            [B, A]       int64    index into schema.OBJECT_TYPES
    shift_agent_xy_m      [B, A, M, 2] float32  window shifted by s steps, same frame
    shift_agent_valid     [B, A, M]    bool
    lane_xy_m             [B, L, P, 2] float32  lane points in travel order
    lane_valid            [B, L, P]    bool
    lane_is_intersection  [B, L]       bool
    sample_rate_hz        [B]          float32  steps per second; read only by velocity inputs
                                                (``motion_input: velocity``,
                                                ``focal_velocity_input``)

Predictions are made relative to the focal agent's last valid position of the window (the
anchor, ``agent_xy_m[:, 0, -1]`` when valid) and returned in frame coordinates.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from typing import TypedDict

import torch
from torch import Tensor, nn

from teachers.errors import ConfigError
from teachers.models.config import BackboneKind, ModelConfig
from teachers.models.heads import CompletionHead, DirectRegressionHead, GoalHead, RefinementHead
from teachers.models.layers import Backbone, MapCache, fill_invalid_steps, motion_features
from teachers.models.mlp import MLPBackbone
from teachers.models.scorer import constant_velocity_path, kinematic_prior_logits
from teachers.models.tpcn import TPCNBackbone
from teachers.models.vectornet import VectorNetBackbone

__all__ = ["MISCModel", "MISCOutput", "Window", "build_backbone"]


class Window(enum.StrEnum):
    """Which history window of a batch the model reads.

    Attributes:
        REF: ``agent_xy_m`` / ``agent_valid``, the reference window.
        SHIFT: ``shift_agent_xy_m`` / ``shift_agent_valid``, the window shifted by s steps.
    """

    REF = "ref"
    SHIFT = "shift"


_WINDOW_KEYS: dict[Window, tuple[str, str]] = {
    Window.REF: ("agent_xy_m", "agent_valid"),
    Window.SHIFT: ("shift_agent_xy_m", "shift_agent_valid"),
}
_MAP_KEYS = ("lane_xy_m", "lane_valid", "lane_is_intersection")


class MISCOutput(TypedDict):
    """What :meth:`MISCModel.forward` returns; xy in frame coordinates, metres.

    Attributes:
        goals_xy: ``[B, K, 2]`` goals (trajectory endpoints when ``use_goal`` is False).
        traj_stage1_xy: ``[B, K, T, 2]`` stage-1 (completed) trajectories.
        delta_xy: ``[B, K, T, 2]`` refinement offsets (0 when ``use_refinement`` is False).
        traj_xy: ``[B, K, T, 2]`` final trajectories, ``traj_stage1_xy + delta_xy``.
        scores: ``[B, K]`` mode logits (probabilities = softmax over K).
        phi: ``[B, C]`` focal agent feature.
        hist_xy: ``[B, M, 2]`` focal history fed to the refinement, invalid steps filled with
            the nearest earlier valid step (leading ones with the first valid step).
        anchor_xy: ``[B, 2]`` the focal agent's last valid position, ``hist_xy[:, -1]``.
        map_cache: Lane encoding, to pass back for the other window of the same batch.
    """

    goals_xy: Tensor
    traj_stage1_xy: Tensor
    delta_xy: Tensor
    traj_xy: Tensor
    scores: Tensor
    phi: Tensor
    hist_xy: Tensor
    anchor_xy: Tensor
    map_cache: MapCache


def build_backbone(config: ModelConfig) -> Backbone:
    """The backbone named by ``config.backbone``."""
    if config.backbone is BackboneKind.TPCN:
        return TPCNBackbone(config)
    if config.backbone is BackboneKind.MLP:
        return MLPBackbone(config)
    return VectorNetBackbone(config)


class MISCModel(nn.Module):
    """Two-stage multi-modal forecaster of the focal agent (MISC, Sec. 3.1).

    Args:
        config: Architecture; see :class:`ModelConfig`.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        dim, scale, drop = config.hidden_dim, config.position_scale_m, config.dropout
        self.backbone = build_backbone(config)
        # Only the heads of the chosen variant exist, so every parameter gets a gradient
        # (DistributedDataParallel needs no find_unused_parameters).
        stage1_scores = not config.use_refinement
        self.goal_head: GoalHead | None = None
        self.completion: CompletionHead | None = None
        self.direct: DirectRegressionHead | None = None
        if config.use_goal:
            self.goal_head = GoalHead(dim, config.num_modes, scale, drop)
            self.completion = CompletionHead(dim, config.future_steps, scale, stage1_scores, drop,
                                             config.scorer, config.num_heads,
                                             config.scorer_layers,
                                             config.goal_anchored_completion)
        else:
            self.direct = DirectRegressionHead(dim, config.num_modes, config.future_steps, scale,
                                               stage1_scores, drop)
        self.refinement: RefinementHead | None = None
        if config.use_refinement:
            self.refinement = RefinementHead(dim, config.history_steps, config.future_steps,
                                             scale, drop, config.scorer, config.num_heads,
                                             config.scorer_layers)
        self.mode_bias: nn.Parameter | None = None
        if config.mode_prior:
            self.mode_bias = nn.Parameter(torch.zeros(config.num_modes))
        self.kinematic_weight: nn.Parameter | None = None
        if config.kinematic_prior_m > 0:
            self.kinematic_weight = nn.Parameter(torch.ones(()))
        self.focal_velocity: nn.Linear | None = None
        if config.focal_velocity_input:
            # Zero at first, as the refinement's Reg: the untrained option is the model without
            # it, and phi (layer-normed) is not swamped by a random velocity term.
            self.focal_velocity = nn.Linear(2, dim)
            nn.init.zeros_(self.focal_velocity.weight)
            nn.init.zeros_(self.focal_velocity.bias)

    def encode_map(self, batch: Mapping[str, Tensor]) -> MapCache:
        """Encode the batch's lanes once, for both windows.

        Args:
            batch: Holds ``lane_xy_m [B, L, P, 2]``, ``lane_valid [B, L, P]`` and
                ``lane_is_intersection [B, L]``.

        Returns:
            The map cache.
        """
        self._check_map(batch)
        return self.backbone.encode_map(batch["lane_xy_m"], batch["lane_valid"],
                                        batch["lane_is_intersection"])

    def forward(self, batch: Mapping[str, Tensor], window: Window | str = Window.REF,
                map_cache: MapCache | None = None) -> MISCOutput:
        """Predict K trajectories and scores of the focal agent for one window.

        Args:
            batch: The batch (see the module docstring); only the chosen window's agent
                tensors, ``agent_type`` and (without ``map_cache``) the lanes are read.
            window: ``"ref"`` or ``"shift"``.
            map_cache: ``out["map_cache"]`` of the other window of the same batch, to skip
                re-encoding the lanes; None encodes them.

        Returns:
            See :class:`MISCOutput`.

        Raises:
            ConfigError: The batch's M or P differs from the config's.
            ValueError: Unknown window, missing keys or inconsistent shapes.
        """
        xy_key, valid_key = _WINDOW_KEYS[_parse_window(window)]
        agent_xy, agent_valid = self._check_agents(batch, xy_key, valid_key)
        rate = self._sample_rate(batch, agent_xy.shape[0])
        if map_cache is None:
            map_cache = self.encode_map(batch)
        phi = self.backbone.encode(agent_xy, agent_valid, batch["agent_type"], map_cache, rate)
        hist_xy = fill_invalid_steps(agent_xy[:, 0], agent_valid[:, 0])
        anchor = hist_xy[:, -1]
        if self.focal_velocity is not None:
            assert rate is not None
            # The last observed step's velocity (as the kinematic prior reads it), m/s.
            velocity = motion_features(hist_xy[:, -1] - hist_xy[:, -2],
                                       self.config.position_scale_m,
                                       self.config.speed_scale_mps, rate)
            phi = phi + self.focal_velocity(velocity)

        goals_rel: Tensor
        stage1_scores: Tensor | None
        # [B, 1, T, 2] offsets of the constant-velocity path; None: outputs from the anchor.
        cv_path = (constant_velocity_path(hist_xy, self.config.future_steps,
                                          self.config.constant_velocity_steps,
                                          agent_valid[:, 0])[:, None]
                   if self.config.constant_velocity_offsets else None)
        if self.completion is not None and self.goal_head is not None:
            goals_rel = self.goal_head(phi)
            if cv_path is not None:
                goals_rel = goals_rel + cv_path[:, :, -1]
            traj_rel, stage1_scores = self.completion(phi, goals_rel)
            if cv_path is not None and not self.config.goal_anchored_completion:
                traj_rel = traj_rel + cv_path  # an anchored one already ends on the goal
        elif self.direct is not None:
            traj_rel, stage1_scores = self.direct(phi)
            if cv_path is not None:
                traj_rel = traj_rel + cv_path
            goals_rel = traj_rel[:, :, -1]
        else:  # pragma: no cover - __init__ always builds one stage-1 head
            raise AssertionError("no stage-1 head")
        stage1 = traj_rel + anchor[:, None, None, :]

        if self.refinement is not None:
            # Stage-1 trajectories are fixed anchors for the refinement (as in Cascade R-CNN);
            # stage 1 still learns from its own loss and through final = stage1 + delta.
            delta, scores = self.refinement(phi, stage1.detach(), hist_xy)
        else:
            assert stage1_scores is not None
            delta, scores = torch.zeros_like(stage1), stage1_scores
        scores = self._priors(scores, stage1 + delta, hist_xy)
        return MISCOutput(
            goals_xy=goals_rel + anchor[:, None, :],
            traj_stage1_xy=stage1,
            delta_xy=delta,
            traj_xy=stage1 + delta,
            scores=scores,
            phi=phi,
            hist_xy=hist_xy,
            anchor_xy=anchor,
            map_cache=map_cache,
        )

    def refine(self, phi: Tensor, traj_xy: Tensor, hist_xy: Tensor) -> tuple[Tensor, Tensor]:
        """Run the refinement stage alone, e.g. on flipped or noised inputs.

        Args:
            phi: ``[B, C]`` focal agent feature (``out["phi"]``).
            traj_xy: ``[B, K, T, 2]`` anchor trajectories, frame coordinates.
            hist_xy: ``[B, M, 2]`` focal history (``out["hist_xy"]``, or its transform); the
                last step is taken as the anchor.

        Returns:
            ``delta_xy [B, K, T, 2]`` and ``scores [B, K]``, exactly what :meth:`forward`
            computes for the same inputs.

        Raises:
            ConfigError: The model was built with ``use_refinement=False``.
        """
        if self.refinement is None:
            raise ConfigError("MISCModel.refine needs ModelConfig.use_refinement=True; the "
                              "spatial consistency acts on the refinement stage")
        delta, scores = self.refinement(phi, traj_xy, hist_xy)
        return delta, self._priors(scores, traj_xy + delta, hist_xy)

    def _priors(self, scores: Tensor, traj_xy: Tensor, hist_xy: Tensor) -> Tensor:
        """``scores [B, K]`` plus the configured priors: per-slot bias, kinematic prior."""
        if self.mode_bias is not None:
            scores = scores + self.mode_bias
        if self.kinematic_weight is not None:
            scores = scores + self.kinematic_weight * kinematic_prior_logits(
                traj_xy, hist_xy, self.config.kinematic_prior_m)
        return scores

    def predict(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Reference-window predictions in eval mode without gradients.

        Args:
            batch: The batch.

        Returns:
            ``traj_xy [B, K, T, 2]`` in frame coordinates and ``probs [B, K]`` (softmax of the
            scores). The module's train/eval mode is restored afterwards.
        """
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                out = self(batch)
        finally:
            self.train(was_training)
        return out["traj_xy"], out["scores"].softmax(dim=-1)

    def _check_agents(self, batch: Mapping[str, Tensor], xy_key: str,
                      valid_key: str) -> tuple[Tensor, Tensor]:
        """The window's agent tensors, after checking keys and shapes."""
        _require(batch, (xy_key, valid_key, "agent_type"))
        xy, valid, types = batch[xy_key], batch[valid_key], batch["agent_type"]
        if xy.dim() != 4 or xy.shape[-1] != 2:
            raise ValueError(f"{xy_key}: expected shape [B, A, M, 2], got {tuple(xy.shape)}")
        if xy.shape[2] != self.config.history_steps:
            raise ConfigError(f"{xy_key} has M={xy.shape[2]} history steps but "
                              f"ModelConfig.history_steps={self.config.history_steps}")
        if tuple(valid.shape) != tuple(xy.shape[:3]) or tuple(types.shape) != tuple(xy.shape[:2]):
            raise ValueError(f"{valid_key} {tuple(valid.shape)} and agent_type "
                             f"{tuple(types.shape)} do not match {xy_key} {tuple(xy.shape)}")
        return xy, valid

    def _sample_rate(self, batch: Mapping[str, Tensor], batch_size: int) -> Tensor | None:
        """The batch's ``sample_rate_hz [B]`` when the config reads velocities, else None.

        Its values are not looked at here (that would synchronise a GPU every step): the data
        layer (:func:`~teachers.data.view.features.scenario_features`) refuses a scenario
        whose rate is not finite and positive.

        Raises:
            ValueError: Velocity inputs and a batch without a ``[B]`` ``sample_rate_hz``.
        """
        if not self.config.needs_sample_rate:
            return None
        _require(batch, ("sample_rate_hz",))
        rate = batch["sample_rate_hz"]
        if tuple(rate.shape) != (batch_size,):
            raise ValueError(f"sample_rate_hz: expected shape [{batch_size}] (one rate per "
                             f"batch item), got {tuple(rate.shape)}")
        return rate

    def _check_map(self, batch: Mapping[str, Tensor]) -> None:
        """Check the lane tensors' keys and shapes."""
        _require(batch, _MAP_KEYS)
        xy, valid, inter = (batch[k] for k in _MAP_KEYS)
        if xy.dim() != 4 or xy.shape[-1] != 2:
            raise ValueError(f"lane_xy_m: expected shape [B, L, P, 2], got {tuple(xy.shape)}")
        if xy.shape[2] != self.config.lane_points:
            raise ConfigError(f"lane_xy_m has P={xy.shape[2]} points per lane but "
                              f"ModelConfig.lane_points={self.config.lane_points}")
        if tuple(valid.shape) != tuple(xy.shape[:3]) or tuple(inter.shape) != tuple(xy.shape[:2]):
            raise ValueError(f"lane_valid {tuple(valid.shape)} and lane_is_intersection "
                             f"{tuple(inter.shape)} do not match lane_xy_m {tuple(xy.shape)}")


def _parse_window(window: Window | str) -> Window:
    """``window`` as a :class:`Window`, or a ValueError listing the choices."""
    try:
        return Window(window)
    except ValueError as err:
        raise ValueError(f"window={window!r}: expected one of {[w.value for w in Window]}") \
            from err


def _require(batch: Mapping[str, Tensor], keys: tuple[str, ...]) -> None:
    """Raise a ValueError naming the keys ``batch`` lacks."""
    missing = [k for k in keys if k not in batch]
    if missing:
        raise ValueError(f"batch lacks {missing}; it has {sorted(batch)}")
