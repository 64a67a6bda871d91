"""Configuration of the MISC trainer: one frozen dataclass per concern.

Every loss term and head has a switch and a weight, so each row of the paper's Tables 3-5 is one
config file (see ``pipelines/ablations/``). Load with :func:`load_train_config`, which reads a
YAML/TOML file and applies ``key.sub=value`` overrides.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teachers.config import (
    OMIT_AT_DEFAULT,
    apply_overrides,
    build_dataclass,
    dataclass_to_dict,
    load_config_file,
)
from teachers.data.view.features import FeatureConfig
from teachers.errors import ConfigError
from teachers.metrics import names
from teachers.models.config import ModelConfig


class Matching(enum.Enum):
    """Trajectory matching strategy of the temporal consistency (paper Table 4).

    ``winner`` (not in the paper) pairs only the WTA winner of the ground truth with its
    nearest shifted mode, so the other modes get no consistency gradient; see
    :func:`teachers.losses.consistency.match_trajectories`.
    """

    FORWARD = "forward"
    BACKWARD = "backward"
    BIDIRECTIONAL = "bidirectional"
    HUNGARIAN = "hungarian"
    WINNER = "winner"


class Similarity(enum.Enum):
    """Similarity used to match trajectories of the two windows."""

    FDE = "fde"
    ADE = "ade"


class ClsLoss(enum.Enum):
    """Form of the soft-assignment classification loss on the mode scores."""

    HUBER = "huber"
    CROSS_ENTROPY = "cross_entropy"


class TeacherAssignment(enum.Enum):
    """Which mode a teacher target pulls, see :mod:`teachers.losses.teacher`.

    ``wta`` (the paper): its nearest mode, so several teachers may pull one mode;
    ``hungarian``: the teachers of a window are assigned one-to-one to the modes.
    """

    WTA = "wta"
    HUNGARIAN = "hungarian"


class SelectMetric(enum.Enum):
    """Validation metric (lower is better) whose best epoch becomes ``best.pt``.

    ``brier_min_fde_6`` (the default) is the official Argoverse ranking metric: minFDE6 plus
    ``(1 - p)^2`` of the best mode, so it rewards both the trajectories and the scores;
    ``min_fde_6`` alone never looks at the scores.
    """

    BRIER_MIN_FDE_6 = names.BRIER_MIN_FDE_6
    MIN_FDE_6 = names.MIN_FDE_6
    MIN_ADE_6 = names.MIN_ADE_6
    MR_6 = names.MR_6
    MIN_FDE_1 = names.MIN_FDE_1
    MIN_ADE_1 = names.MIN_ADE_1
    MR_1 = names.MR_1

    @property
    def top_k(self) -> int:
        """The K the metric needs (its suffix)."""
        return int(self.value.rsplit("_", 1)[1])


class Schedule(enum.Enum):
    """Learning-rate schedule over epochs."""

    CONSTANT = "constant"
    COSINE = "cosine"
    STEP = "step"


@dataclass(frozen=True)
class DataConfig:
    """Where the training data comes from.

    Attributes:
        train: Scenario shard set (directory) to train on.
        val: Scenario shard set for validation and best-checkpoint selection ("" for none).
        targets: Teacher-target shard set ("" for none); needed when ``loss.teacher`` is on.
        max_train_scenarios: Use only the first N training scenarios (0: all).
        max_val_scenarios: Use only the first N validation scenarios (0: all).
    """

    train: str = ""
    val: str = ""
    targets: str = ""
    max_train_scenarios: int = 0
    max_val_scenarios: int = 0

    def __post_init__(self) -> None:
        if self.max_train_scenarios < 0 or self.max_val_scenarios < 0:
            raise ConfigError("data.max_*_scenarios must be >= 0")


@dataclass(frozen=True)
class LossConfig:
    """Switches and weights of every loss term (paper section Learning).

    Attributes:
        reg_weight: Weight of the WTA Huber regression on stage-1 and refined trajectories.
        goal_weight: Weight of the WTA Huber loss on goals (used when the goal head is on).
        cls_weight: Weight of the softmin (soft-assignment) classification loss.
        cls_temperature_m: Temperature of the softmin over displacements, metres.
        cls_loss: ``cross_entropy`` (default: to the softmin targets; its gradient on the
            logits is ``p - q``) or ``huber`` (the paper's Huber between softmax probabilities
            and the same targets, whose gradient is too small to move the scores off uniform).
        temporal: Temporal consistency on the window shifted by ``features.shift_steps``.
        temporal_weight: Its weight.
        temporal_beta_m: Huber transition point of the temporal consistency, metres. Below it
            the loss is quadratic, so its pull on a pair falls with the pair's distance: at
            the default 1 m a 0.2 m inconsistency gets a fifth of the linear part's gradient.
            A small value makes it the mean L1 distance (``|dx| + |dy|``), linear like the
            inconsistency metric (the mean L2 distance of the paired waypoints).
        temporal_stop_grad: Treat the shifted window's prediction as the target (no gradient,
            forward only): the shifted window has seen s more frames, the closer view of the
            future, as the paper's discussion of it as a teacher suggests; it also saves the
            second backward pass (see ``bench/bench_train.py``). False: both windows learn.
            (The third direction, only the shifted window learning from the current one, is
            left out: the window that has seen less would be the target.)
        temporal_ramp_epochs: The temporal weight rises linearly from 0 to
            ``temporal_weight`` over the first R epochs (by the step's fractional epoch, as
            the learning rate's warm-up; :func:`consistency_ramp`), then stays; 0 (the
            default): the full weight from the first step. The consistency ramp-up of
            semi-supervised consistency training (Laine and Aila 2017): early in training the
            forecasts are far apart and the term would pull them together before they fit the
            data (on NGSIM, weight 4 without it ended its first epoch at a total loss of 18.2
            against 5.1 at weight 1). On NGSIM val the ramp removed that start but not the
            cost of weight 4 (docs/studies/tc-ramp.md).
        matching: Matching strategy of the temporal consistency; ``winner`` picks its mode
            as the WTA regression does (:func:`teachers.losses.wta.select_winner` by FDE
            to the ground truth, on the refined trajectories) and matches it by
            ``similarity``.
        similarity: Similarity of the matching.
        spatial: Spatial consistency in the refinement stage (flip + noise).
        spatial_weight: Its weight.
        spatial_noise_sigma_m: Standard deviation of the Gaussian noise of the perturbation.
        spatial_flip: Whether the perturbation mirrors the inputs (y -> -y).
        teacher: Teacher-Target Constraints (needs ``data.targets``).
        teacher_weight: Weight of the teacher terms (the ground truth always has weight 1).
        teacher_cls: The teachers enter the classification loss too (the paper's loop over
            all ``J + 1`` targets); False keeps them to regression and goals, so the scores
            learn from the ground truth alone.
        teacher_assignment: Which mode each teacher regresses: ``wta`` (its nearest, the
            paper) or ``hungarian`` (one-to-one over the window's teachers); the ground truth
            always takes its nearest.
        teacher_conf_scores: With ``teacher_assignment: hungarian``: the scores also learn the
            teachers' own confidences on the modes assigned to them (the ensemble's
            probabilities; :func:`teachers.losses.teacher.teacher_target_loss`,
            ``conf_scores``).
    """

    reg_weight: float = 1.0
    goal_weight: float = 1.0
    cls_weight: float = 1.0
    cls_temperature_m: float = 1.0
    cls_loss: ClsLoss = ClsLoss.CROSS_ENTROPY
    temporal: bool = False
    temporal_weight: float = 1.0
    temporal_beta_m: float = field(default=1.0, metadata=OMIT_AT_DEFAULT)
    temporal_stop_grad: bool = True
    temporal_ramp_epochs: float = field(default=0.0, metadata=OMIT_AT_DEFAULT)
    matching: Matching = Matching.BIDIRECTIONAL
    similarity: Similarity = Similarity.FDE
    spatial: bool = False
    spatial_weight: float = 1.0
    spatial_noise_sigma_m: float = 0.1
    spatial_flip: bool = True
    teacher: bool = False
    teacher_weight: float = 1.0
    teacher_cls: bool = True
    teacher_assignment: TeacherAssignment = field(default=TeacherAssignment.WTA,
                                                  metadata=OMIT_AT_DEFAULT)
    teacher_conf_scores: bool = field(default=False, metadata=OMIT_AT_DEFAULT)

    def __post_init__(self) -> None:
        for name in ("reg_weight", "goal_weight", "cls_weight", "temporal_weight",
                     "spatial_weight", "teacher_weight", "spatial_noise_sigma_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"loss.{name}={getattr(self, name)} must be >= 0")
        if self.cls_temperature_m <= 0:
            raise ConfigError(f"loss.cls_temperature_m={self.cls_temperature_m} must be > 0")
        if self.temporal_beta_m <= 0:
            raise ConfigError(f"loss.temporal_beta_m={self.temporal_beta_m} must be > 0")
        if not (math.isfinite(self.temporal_ramp_epochs) and self.temporal_ramp_epochs >= 0):
            raise ConfigError(f"loss.temporal_ramp_epochs={self.temporal_ramp_epochs}: expected "
                              "a finite number >= 0 (0: no ramp)")
        if self.teacher_conf_scores and self.teacher_assignment is not TeacherAssignment.HUNGARIAN:
            raise ConfigError("loss.teacher_conf_scores=true needs "
                              "loss.teacher_assignment=hungarian (one mode per teacher)")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW, schedule and clipping.

    Attributes:
        epochs: Passes over the training set.
        batch_size: Scenarios per optimiser step (per process under DDP).
        lr: Peak learning rate.
        weight_decay: AdamW weight decay.
        schedule: Learning-rate schedule over epochs.
        warmup_epochs: Linear warm-up epochs (fractional allowed).
        step_epochs: Epochs between decays of the step schedule.
        step_gamma: Decay factor of the step schedule.
        grad_clip_norm: Global gradient-norm clip (0: off).
    """

    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    schedule: Schedule = Schedule.COSINE
    warmup_epochs: float = 0.0
    step_epochs: int = 10
    step_gamma: float = 0.3
    grad_clip_norm: float = 5.0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError(f"optim.epochs={self.epochs}, optim.batch_size={self.batch_size}:"
                              " both must be >= 1")
        if not 0 < self.lr < 1:
            raise ConfigError(f"optim.lr={self.lr} must be in (0, 1)")
        if self.weight_decay < 0 or self.grad_clip_norm < 0 or self.warmup_epochs < 0:
            raise ConfigError("optim.weight_decay, grad_clip_norm and warmup_epochs must be >= 0")


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentation of the paper (flip p=0.5, scaling in [0.8, 1.25]).

    Attributes:
        enabled: Whether to augment.
        flip_prob: Probability of mirroring a scenario.
        scale_min: Lower bound of the global scale factor.
        scale_max: Upper bound of the global scale factor.
    """

    enabled: bool = True
    flip_prob: float = 0.5
    scale_min: float = 0.8
    scale_max: float = 1.25

    def __post_init__(self) -> None:
        if not 0 <= self.flip_prob <= 1 or not 0 < self.scale_min <= self.scale_max:
            raise ConfigError("augment: need 0 <= flip_prob <= 1 and 0 < scale_min <= scale_max")


def consistency_ramp(epoch_progress: float, ramp_epochs: float) -> float:
    """Multiplier of a consistency weight at a fractional epoch: ``min(1, e / R)``.

    Args:
        epoch_progress: e, epochs done (``epoch + step / steps_per_epoch``), >= 0.
        ramp_epochs: R (``LossConfig.temporal_ramp_epochs``); 0: 1 at every step.

    Returns:
        A factor in ``[0, 1]``.
    """
    if ramp_epochs <= 0:
        return 1.0
    return min(1.0, max(epoch_progress, 0.0) / ramp_epochs)


def first_selectable_epoch(select_from_fraction: float, epochs: int) -> int:
    """``floor(select_from_fraction * epochs)``: the first 0-based epoch ``best.pt`` may be.

    Args:
        select_from_fraction: In ``[0, 1)`` (``TrainConfig.select_from_fraction``).
        epochs: The schedule's length (``optim.epochs``).
    """
    return math.floor(select_from_fraction * epochs)


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run depends on.

    Attributes:
        seed: Seed of parameters, batch order and augmentation.
        device: "cpu", "cuda" or "cuda:N".
        num_threads: torch intra-op threads (0: torch's default).
        log_tensorboard: Also write TensorBoard event files to ``RUN/tensorboard/``, one
            scalar per metric per epoch (needs tensorboardX: ``teachers[tensorboard]``).
        select_metric: Validation metric whose lowest epoch is saved as ``best.pt`` (without a
            validation set: the training loss).
        select_from_fraction: ``best.pt`` is chosen among the epochs from
            ``floor(select_from_fraction * optim.epochs)`` (0-based) on, in ``[0, 1)``; 0 (the
            default): every epoch. 0.5 keeps an early dip of a noisy val curve from being
            kept: on NGSIM val, epochs chosen on one half of the vehicles and scored on the
            other, that beat every-epoch selection on brier-minFDE6 and minFDE6
            (``bench/checkpoint_selection.py``, README).
        amp: Mixed precision: the model's training forward passes under bfloat16 autocast,
            the losses, the optimiser and validation in float32 (no loss scaling needed). On
            CUDA, and on a CPU with native bfloat16 (AVX512-BF16 or AMX; refused on other
            CPUs). On the CPU it pays where the step is bound by memory traffic (the TPCN
            point backbone), not where it is bound by per-op overhead (a small VectorNet):
            ``bench/bench_train.py --backbone B`` prints the ratio.
        data: Inputs.
        features: Model-facing view of the scenarios.
        model: Architecture.
        loss: Loss switches and weights.
        optim: Optimiser.
        augment: Augmentation.
    """

    seed: int = 0
    device: str = "cpu"
    num_threads: int = 0
    log_tensorboard: bool = False
    select_metric: SelectMetric = SelectMetric.BRIER_MIN_FDE_6
    amp: bool = False
    data: DataConfig = field(default_factory=DataConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # Added after the NGSIM study's runs: left out of to_dict() at its default.
    select_from_fraction: float = field(default=0.0, metadata=OMIT_AT_DEFAULT)

    def __post_init__(self) -> None:
        if self.model.history_steps != self.features.history_steps or \
                self.model.future_steps != self.features.future_steps:
            raise ConfigError(f"model M/T ({self.model.history_steps}/{self.model.future_steps})"
                              f" differ from features M/T ({self.features.history_steps}/"
                              f"{self.features.future_steps})")
        if self.loss.temporal and self.features.shift_steps < 1:
            raise ConfigError("loss.temporal needs features.shift_steps >= 1")
        if self.loss.temporal and self.features.shift_steps >= self.features.future_steps:
            raise ConfigError("features.shift_steps must be < features.future_steps")
        if self.select_metric.top_k > self.model.num_modes:
            raise ConfigError(f"select_metric={self.select_metric.value} needs K >= "
                              f"{self.select_metric.top_k} modes, but model.num_modes="
                              f"{self.model.num_modes}")
        if not (isinstance(self.select_from_fraction, (int, float))
                and not isinstance(self.select_from_fraction, bool)
                and 0.0 <= self.select_from_fraction < 1.0):
            raise ConfigError(f"select_from_fraction={self.select_from_fraction!r}: expected a "
                              "number in [0, 1) (0: best.pt from every epoch)")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(f"device {self.device!r}: expected cpu, cuda or cuda:N")

    @property
    def first_selectable_epoch(self) -> int:
        """The first 0-based epoch ``best.pt`` may come from (see ``select_from_fraction``)."""
        return first_selectable_epoch(self.select_from_fraction, self.optim.epochs)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable)."""
        return dict(dataclass_to_dict(self))


def train_config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """Build a :class:`TrainConfig`, syncing model M/T from the features when only one is set."""
    values = dict(values)
    feats = dict(values.get("features", {}))
    model = dict(values.get("model", {}))
    for key in ("history_steps", "future_steps"):
        if key in feats and key not in model:
            model[key] = feats[key]
        elif key in model and key not in feats:
            feats[key] = model[key]
    values["features"], values["model"] = feats, model
    return build_dataclass(TrainConfig, values)


def load_train_config(path: Path | None, overrides: list[str],
                      fields: Mapping[str, Any] | None = None) -> TrainConfig:
    """Read a config file (or defaults) and apply overrides.

    Args:
        path: YAML/TOML config file, or None for the defaults.
        overrides: ``key.sub=value`` strings (``--set``).
        fields: ``key.sub -> value`` of typed options, applied last, as given.

    Raises:
        ConfigError: Unreadable file, malformed override or invalid config (naming the file).
    """
    values = load_config_file(path) if path else {}
    try:
        return train_config_from_dict(apply_overrides(values, overrides, fields))
    except ConfigError as err:
        if path is None:
            raise
        where = f"{path} (plus command-line overrides)" if overrides or fields else str(path)
        raise ConfigError(f"{where}: {err}") from err
