"""Configuration of the MISC forecaster: backbone choice, sizes and the Table 3 head switches."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from typing import Any

from teachers.config import OMIT_AT_DEFAULT, build_dataclass, dataclass_to_dict
from teachers.errors import ConfigError
from teachers.models.scorer import ScorerKind

__all__ = ["BackboneKind", "ModelConfig", "MotionInput"]

# A dense BEV grid larger than this per side would dominate CPU time and memory.
_MAX_GRID_CELLS_PER_SIDE = 256


class BackboneKind(enum.StrEnum):
    """Feature extractor of the forecaster.

    Attributes:
        TPCN: Point-cloud backbone (point branch + BEV voxel branch, multi-interval history).
        VECTORNET: Polyline subgraphs followed by global self-attention over polylines.
        MLP: The focal history as one flat vector through an MLP, beside max-pooled MLP codes
            of the other agents and of the lane points (:mod:`teachers.models.mlp`).
    """

    TPCN = "tpcn"
    VECTORNET = "vectornet"
    MLP = "mlp"


class MotionInput(enum.StrEnum):
    """What the backbones read of an agent's motion between consecutive history steps.

    Attributes:
        DISPLACEMENT: The step's displacement divided by ``position_scale_m`` (0.05 at 5 m/s
            and 10 Hz with the 10 m default): what the backbones read before the option.
        VELOCITY: The step's velocity, displacement / dt with dt = 1 / the batch's
            ``sample_rate_hz``, in m/s divided by ``speed_scale_mps`` (1.0 at 10 m/s with the
            default), so the same motion reads the same at any sample rate.
    """

    DISPLACEMENT = "displacement"
    VELOCITY = "velocity"


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`teachers.models.misc.MISCModel`; validated on construction.

    The defaults give a model of about 0.3M parameters that trains on a laptop CPU.

    Attributes:
        backbone: Which feature extractor produces the focal agent feature ``phi``.
        hidden_dim: C, channels of point, polyline and agent features.
        num_modes: K, trajectories predicted per focal agent.
        history_steps: M, observed steps per agent in a window (must match the batch).
        future_steps: T, predicted steps per trajectory.
        lane_points: P, points per lane segment (must match the batch).
        use_goal: Two-stage decoding (goal prediction, then goal-conditioned trajectory
            completion). False: regress the K trajectories directly from ``phi``.
        use_refinement: Refine the stage-1 trajectories with a residual block that also
            predicts the mode scores. False: the stage-1 modes are scored instead.
        scorer: How the goal/refinement modes are scored (the goal-free baseline scores with
            one linear layer on ``phi``): ``joint`` (default) attends over the scene and every
            candidate trajectory; ``linear`` is one shared linear layer per mode feature (the
            paper's ``Cls``; it scored at chance on NGSIM, see docs/RESULTS.md).
        scorer_layers: Self-attention blocks of the joint scorer.
        mode_prior: Add a learned bias per mode slot to the scores. The goal head's slots
            keep their roles across scenes (one is usually the central prediction), and how
            often each slot is the best one is a prior the equivariant scorer cannot express.
        kinematic_prior_m: Add ``-w * |end_k - cv_end| / kinematic_prior_m`` to each mode's
            logit, where ``cv_end`` is where the focal agent ends after T steps at the
            velocity of its last observed step (constant velocity) and ``w`` a learned weight
            that starts at 1 (:func:`~teachers.models.scorer.kinematic_prior_logits`): the
            scorer learns a residual over a prior that needs no fitting and so carries over to
            unseen recordings. Metres; 0 (default) leaves the scores as they are.
        num_heads: Attention heads; must divide ``hidden_dim``.
        tpcn_blocks: Dual-representation (point + voxel) blocks of the TPCN backbone.
        voxel_size_m: Side of one BEV cell of the TPCN voxel branch, metres.
        grid_extent_m: Half side of the square BEV grid, centred on the focal agent's last
            observed position, metres; points outside only take part in the point branch.
        grid_channels: Channels of the BEV grid (points are projected down to these).
        temporal_strides: Intervals, in steps, of the multi-interval temporal learning: the
            history is also seen subsampled at each stride, ending at the last step.
        vectornet_subgraph_layers: Node MLP + max-pool layers of each polyline subgraph.
        vectornet_global_layers: Self-attention layers over all polylines.
        position_scale_m: Input positions are divided by, and regressed positions multiplied
            by, this length so activations stay of order one.
        motion_input: Per-step motion of the agent nodes (VectorNet) and points and
            multi-interval displacements (TPCN): ``displacement`` (default) or ``velocity``
            (needs ``sample_rate_hz`` in the batch); see :class:`MotionInput`.
        speed_scale_mps: Velocities (``motion_input: velocity``, ``focal_velocity_input``)
            are divided by this speed, so that urban to highway speeds (0-30 m/s) read 0-3.
        focal_velocity_input: Add a linear embedding of the focal agent's velocity at its
            last observed step (m/s over ``speed_scale_mps``; needs ``sample_rate_hz`` in the
            batch) to ``phi``, so every head reads it directly, not only through the
            backbone's pooling. The embedding starts at zero.
        goal_anchored_completion: The completion's trajectory ends on its goal by
            construction: ``tau^k[t] = s_t G^k + r^k[t] - s_t r^k[T-1]`` with ``s_t = (t+1)/T``
            and ``r^k = MLP(concat(phi, G^k))``, a straight path to the goal plus a residual
            that is zero at the end. False (default): the trajectory is the MLP's output alone
            and need not pass near its goal; the goal and trajectory losses pick their winners
            apart, and on NGSIM val a model could score lateral goals 10 m off its heading
            while every trajectory kept within 0.1 m of it (docs/RESULTS.md).
        constant_velocity_offsets: Every stage-1 output is an offset from the constant-
            velocity path of the focal agent (the per-step displacement of its last observed
            step held for T steps, :func:`~teachers.models.scorer.constant_velocity_path`):
            the goal head predicts ``cv_end + g``, the direct regression (the goal-free
            baseline) and a free completion ``cv_path + tau``; an anchored completion already
            ends on the shifted goal. A zero network output is the constant-velocity
            forecast, which the field's K=1 baseline is. False (default): outputs are
            offsets from the last observed position.
        constant_velocity_steps: n, the number of last observed displacements whose mean is
            the constant-velocity path's step (``constant_velocity_offsets`` only; 1, the
            default: the last step's alone, as the field's baseline). A longer mean moves less
            with one new noisy sample; the kinematic prior and the velocity inputs keep the
            last step's.
        dropout: Dropout probability in MLPs and attention (0 keeps training deterministic
            given the seed and is the paper-independent default).
    """

    backbone: BackboneKind = BackboneKind.TPCN
    hidden_dim: int = 64
    num_modes: int = 6
    history_steps: int = 20
    future_steps: int = 30
    lane_points: int = 10
    use_goal: bool = True
    use_refinement: bool = True
    scorer: ScorerKind = ScorerKind.JOINT
    scorer_layers: int = 1
    mode_prior: bool = False
    kinematic_prior_m: float = 0.0
    num_heads: int = 4
    tpcn_blocks: int = 2
    voxel_size_m: float = 2.0
    grid_extent_m: float = 32.0
    grid_channels: int = 16
    temporal_strides: tuple[int, ...] = (1, 2, 4)
    vectornet_subgraph_layers: int = 2
    vectornet_global_layers: int = 1
    position_scale_m: float = 10.0
    dropout: float = 0.0
    # Added after the NGSIM study's runs: left out of to_dict() at their defaults (which do
    # what the code did before them), so those runs' config hashes stay what they were.
    motion_input: MotionInput = field(default=MotionInput.DISPLACEMENT, metadata=OMIT_AT_DEFAULT)
    speed_scale_mps: float = field(default=10.0, metadata=OMIT_AT_DEFAULT)
    focal_velocity_input: bool = field(default=False, metadata=OMIT_AT_DEFAULT)
    goal_anchored_completion: bool = field(default=False, metadata=OMIT_AT_DEFAULT)
    constant_velocity_offsets: bool = field(default=False, metadata=OMIT_AT_DEFAULT)
    constant_velocity_steps: int = field(default=1, metadata=OMIT_AT_DEFAULT)

    def __post_init__(self) -> None:
        self.validate()

    @property
    def needs_sample_rate(self) -> bool:
        """Whether the model reads ``sample_rate_hz`` of the batch (velocity inputs)."""
        return self.motion_input is MotionInput.VELOCITY or self.focal_velocity_input

    @property
    def grid_cells(self) -> int:
        """Cells per side of the TPCN BEV grid."""
        return math.ceil(2 * self.grid_extent_m / self.voxel_size_m - 1e-9)

    def validate(self) -> None:
        """Check types and ranges of every field.

        Raises:
            ConfigError: A field has a wrong type or an out-of-range value; the message names
                the field, the value and the accepted range.
        """
        self._check_types()
        checks: list[tuple[str, bool, str]] = [
            ("hidden_dim", self.hidden_dim >= 8, ">= 8"),
            ("num_modes", self.num_modes >= 1, ">= 1"),
            ("history_steps", self.history_steps >= 2, ">= 2"),
            ("future_steps", self.future_steps >= 1, ">= 1"),
            ("lane_points", self.lane_points >= 2, ">= 2"),
            ("num_heads", self.num_heads >= 1, ">= 1"),
            ("scorer_layers", self.scorer_layers >= 1, ">= 1"),
            ("kinematic_prior_m", math.isfinite(self.kinematic_prior_m)
             and self.kinematic_prior_m >= 0, "finite and >= 0 (0: off)"),
            ("num_heads", self.hidden_dim % max(self.num_heads, 1) == 0,
             f"a divisor of hidden_dim={self.hidden_dim}"),
            ("tpcn_blocks", self.tpcn_blocks >= 1, ">= 1"),
            ("voxel_size_m", self.voxel_size_m > 0, "> 0"),
            ("grid_extent_m", self.grid_extent_m >= self.voxel_size_m,
             f">= voxel_size_m={self.voxel_size_m}"),
            ("grid_extent_m", self.voxel_size_m <= 0 or self.grid_cells <= _MAX_GRID_CELLS_PER_SIDE,
             f"at most {_MAX_GRID_CELLS_PER_SIDE // 2} voxels (<= "
             f"{_MAX_GRID_CELLS_PER_SIDE // 2 * self.voxel_size_m} m at this voxel size)"),
            ("grid_channels", self.grid_channels >= 1, ">= 1"),
            ("temporal_strides", len(self.temporal_strides) >= 1, "non-empty"),
            ("temporal_strides", all(1 <= s < self.history_steps for s in self.temporal_strides),
             f"each in [1, history_steps={self.history_steps})"),
            ("temporal_strides", len(set(self.temporal_strides)) == len(self.temporal_strides),
             "without duplicates"),
            ("vectornet_subgraph_layers", self.vectornet_subgraph_layers >= 1, ">= 1"),
            ("vectornet_global_layers", self.vectornet_global_layers >= 1, ">= 1"),
            ("position_scale_m", self.position_scale_m > 0, "> 0"),
            ("speed_scale_mps", math.isfinite(self.speed_scale_mps) and self.speed_scale_mps > 0,
             "finite and > 0"),
            ("dropout", 0.0 <= self.dropout < 1.0, "in [0, 1)"),
            ("constant_velocity_steps", 1 <= self.constant_velocity_steps < self.history_steps,
             f"in [1, history_steps={self.history_steps})"),
            ("constant_velocity_steps",
             self.constant_velocity_offsets or self.constant_velocity_steps == 1,
             "1 unless constant_velocity_offsets=true (it sets that path's step)"),
            ("goal_anchored_completion", self.use_goal or not self.goal_anchored_completion,
             "false when use_goal=false (there is no goal to anchor on)"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ConfigError(
                    f"ModelConfig.{name}={getattr(self, name)!r} is out of range: expected "
                    f"{expected}"
                )

    def _check_types(self) -> None:
        """Reject values of the wrong type (bool for int, str for an Enum, list for tuple)."""
        if not isinstance(self.backbone, BackboneKind):
            raise ConfigError(f"ModelConfig.backbone={self.backbone!r}: expected a BackboneKind "
                              f"(one of {[b.value for b in BackboneKind]})")
        if not isinstance(self.scorer, ScorerKind):
            raise ConfigError(f"ModelConfig.scorer={self.scorer!r}: expected a ScorerKind "
                              f"(one of {[s.value for s in ScorerKind]})")
        if not isinstance(self.motion_input, MotionInput):
            raise ConfigError(f"ModelConfig.motion_input={self.motion_input!r}: expected a "
                              f"MotionInput (one of {[m.value for m in MotionInput]})")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type == "int" and (isinstance(value, bool) or not isinstance(value, int)):
                raise ConfigError(f"ModelConfig.{f.name}={value!r}: expected an integer")
            if f.type == "float" and (isinstance(value, bool)
                                      or not isinstance(value, int | float)):
                raise ConfigError(f"ModelConfig.{f.name}={value!r}: expected a number")
            if f.type == "bool" and not isinstance(value, bool):
                raise ConfigError(f"ModelConfig.{f.name}={value!r}: expected true/false")
        strides = self.temporal_strides
        if not isinstance(strides, tuple) or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in strides
        ):
            raise ConfigError(f"ModelConfig.temporal_strides={strides!r}: expected a tuple of "
                              "integers")

    @staticmethod
    def from_dict(values: dict[str, Any]) -> ModelConfig:
        """Build from plain data (YAML/JSON), missing keys taking their defaults.

        Args:
            values: Field name to value; ``backbone`` as its string value, ``temporal_strides``
                as a list.

        Returns:
            The validated config.

        Raises:
            ConfigError: An unknown key (named in the message), a wrong type or an
                out-of-range value.
        """
        return build_dataclass(ModelConfig, values)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML-serialisable data; ``from_dict(to_dict())`` gives an equal config."""
        out: dict[str, Any] = dataclass_to_dict(self)
        return out
