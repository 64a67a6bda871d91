"""Configuration of the cluster stage (light: the CLI reads its defaults without numba)."""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass
from typing import Any

from teachers.errors import ConfigError

#: Endpoint distance below which a trajectory is suppressed (MTR's ensembling uses 2.5 m).
DEFAULT_NMS_THRESHOLD_M = 2.5


class Method(enum.Enum):
    """How an ensemble's trajectories become targets."""

    KMEANS = "kmeans"
    NMS = "nms"


class NmsFill(enum.Enum):
    """What NMS does with the target slots its groups leave empty (fewer than ``J`` groups).

    Attributes:
        HEAVIEST: Fill them with the heaviest candidates left, one per distinct endpoint (NMS
            at threshold 0 over the suppressed candidates, as MTR's ``batch_nms`` returns its
            next-best modes); each takes its own weight out of the group that suppressed it,
            so every candidate's weight counts once. Fewer than ``J`` only where fewer than
            ``J`` distinct endpoints have weight.
        NONE: Leave them empty (masked): a scenario gets as many targets as groups formed.
    """

    HEAVIEST = "heaviest"
    NONE = "none"


class Weighting(enum.Enum):
    """What a member's trajectory weighs in the clustering (and so in the confidences).

    Attributes:
        SCORES: Its score over the members present (the paper's; a scenario's weights sum to 1).
        UNIFORM: ``1 / K_n`` over the members present, whatever the scores: each target's
            confidence is then the share of trajectories it gathers.
    """

    SCORES = "scores"
    UNIFORM = "uniform"


@dataclass(frozen=True)
class ClusterConfig:
    """Configuration of the cluster stage.

    Attributes:
        num_targets: ``J``, targets per scenario (at most).
        method: kmeans (weighted k-means, the paper's) or nms (MTR's endpoint NMS).
        seed: Seed of the k-means seeding draws.
        restarts: k-means restarts per scenario (sklearn's ``n_init``).
        max_iter: k-means Lloyd iterations at most.
        tol: k-means convergence threshold (relative inertia decrease).
        nms_threshold_m: NMS suppression radius around an endpoint, metres.
        nms_fill: How NMS fills the target slots its groups leave empty (:class:`NmsFill`).
        chunk_size: Scenarios clustered at once: memory grows linearly with it; the targets
            do not depend on it (it still keys the set, conservatively).
        allow_missing_members: Cluster the members present where some are missing (logged)
            instead of failing.
        weighting: What each member trajectory weighs (:class:`Weighting`): its score
            (default) or an equal share of its member's modes.
    """

    num_targets: int = 6
    method: Method = Method.KMEANS
    seed: int = 0
    restarts: int = 10
    max_iter: int = 100
    tol: float = 1e-4
    nms_threshold_m: float = DEFAULT_NMS_THRESHOLD_M
    nms_fill: NmsFill = NmsFill.HEAVIEST
    chunk_size: int = 4096
    allow_missing_members: bool = False
    weighting: Weighting = Weighting.SCORES

    def __post_init__(self) -> None:
        for name in ("num_targets", "restarts", "max_iter", "chunk_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}={getattr(self, name)}: expected at least 1")
        if not self.tol >= 0 or not self.nms_threshold_m >= 0:
            raise ConfigError(f"tol={self.tol}, nms_threshold_m={self.nms_threshold_m}: "
                              "expected values >= 0")
        if not isinstance(self.method, Method):
            raise ConfigError(f"method={self.method!r}: expected one of "
                              f"{[m.value for m in Method]}")
        if not isinstance(self.nms_fill, NmsFill):
            raise ConfigError(f"nms_fill={self.nms_fill!r}: expected one of "
                              f"{[f.value for f in NmsFill]}")
        if not isinstance(self.weighting, Weighting):
            raise ConfigError(f"weighting={self.weighting!r}: expected one of "
                              f"{[w.value for w in Weighting]}")

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON-serialisable values (enums by name).

        The default weighting is left out, so target sets made before the field existed keep
        their key (their weights were the scores); so is ``nms_fill`` for k-means, which does
        not read it (an NMS set keeps it: sets made before it existed did not fill, so they
        are made again).
        """
        out = {**asdict(self), "method": self.method.value, "weighting": self.weighting.value,
               "nms_fill": self.nms_fill.value}
        if self.weighting is Weighting.SCORES:
            del out["weighting"]
        if self.method is not Method.NMS:
            del out["nms_fill"]
        return out
