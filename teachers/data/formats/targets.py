"""Teacher-target types: J weighted trajectories per scenario, as the trainer reads them.

:class:`TeacherTargets` holds up to J targets for each of S scenarios in each scenario's focal
agent frame, validated when constructed (finite trajectories, confidences in [0, 1] that sum to
1 within :data:`CONF_SUM_ATOL`). Their Parquet form, teacher-target shards, and the readers
that align them with a dataset are :mod:`teachers.data.formats.targets_arrow`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teachers.errors import PredictionShardError

#: Tolerance on the sum of a scenario's target confidences.
CONF_SUM_ATOL = 1e-3


@dataclass(frozen=True, eq=False)
class TeacherTargets:
    """Up to ``J`` weighted teacher targets for each of ``S`` scenarios, validated when made.

    The same three arrays are the trainer's batch keys (``teacher_xy_m``, ``teacher_conf``,
    ``teacher_mask``) and the teacher-target loss's arguments.

    Attributes:
        scenario_ids: ``S`` scenario ids.
        teacher_xy_m: ``[S, J, T, 2]`` float32, focal agent frame, metres (finite where
            ``teacher_mask``; 0 elsewhere by convention).
        teacher_conf: ``[S, J]`` float32 in ``[0, 1]``; a scenario's present targets sum to 1.
        teacher_mask: ``[S, J]`` bool, which target slots exist.
        origin_xy_m: ``[S, 2]`` float64 focal frame origins in the source (world) frame, or
            None where unknown (targets of version 1, or made without frames).
        rotation_rad: ``[S]`` float64 focal frame rotations, or None with ``origin_xy_m``.

    Raises:
        PredictionShardError: From :meth:`validate`.
    """

    scenario_ids: list[str]
    teacher_xy_m: np.ndarray
    teacher_conf: np.ndarray
    teacher_mask: np.ndarray
    origin_xy_m: np.ndarray | None = None
    rotation_rad: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_targets(self) -> int:
        """``J``, the number of target slots."""
        return int(self.teacher_xy_m.shape[1])

    def validate(self) -> None:
        """Check shapes, finiteness and confidences; messages name the scenario and target.

        Raises:
            PredictionShardError: Shapes that disagree, NaN/inf trajectories of present
                targets, confidences outside [0, 1], or those of a scenario with targets not
                summing to 1, or a frame given only in part.
        """
        s = len(self.scenario_ids)
        xy = self.teacher_xy_m
        if xy.ndim != 4 or xy.shape[0] != s or xy.shape[-1] != 2:
            raise PredictionShardError(f"teacher_xy_m has shape {xy.shape}, expected "
                                       f"[S={s}, J, T, 2]")
        shape = (s, xy.shape[1])
        for name, arr in (("teacher_conf", self.teacher_conf),
                          ("teacher_mask", self.teacher_mask)):
            if arr.shape != shape:
                raise PredictionShardError(f"{name} has shape {arr.shape}, expected "
                                           f"{list(shape)}")
        if (self.origin_xy_m is None) != (self.rotation_rad is None):
            raise PredictionShardError("origin_xy_m and rotation_rad must be given together")
        if self.origin_xy_m is not None and self.rotation_rad is not None and (
                self.origin_xy_m.shape != (s, 2) or self.rotation_rad.shape != (s,)):
            raise PredictionShardError(f"origin_xy_m {self.origin_xy_m.shape} / rotation_rad "
                                       f"{self.rotation_rad.shape}, expected [{s}, 2] / [{s}]")
        mask = self.teacher_mask.astype(bool)
        bad = mask & ~np.isfinite(xy).all(axis=(2, 3))
        if bad.any():
            i, j = (int(v[0]) for v in np.nonzero(bad))
            raise PredictionShardError(f"scenario {self.scenario_ids[i]} target {j}: "
                                       "trajectory holds NaN or inf")
        conf = self.teacher_conf
        bad = mask & ~((conf >= 0.0) & (conf <= 1.0))
        if bad.any():
            i, j = (int(v[0]) for v in np.nonzero(bad))
            raise PredictionShardError(f"scenario {self.scenario_ids[i]} target {j}: "
                                       f"confidence {conf[i, j]} outside [0, 1]")
        sums = np.where(mask, conf, 0.0).sum(axis=1)
        off = mask.any(axis=1) & (np.abs(sums - 1.0) > CONF_SUM_ATOL)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise PredictionShardError(f"confidences of scenario {self.scenario_ids[i]} sum to "
                                       f"{sums[i]:.4f}, expected 1")

