"""Teacher-target shards: J weighted trajectories per scenario, as the trainer reads them.

Schema, version 1 (one Parquet row per scenario and target)::

    scenario_id    string
    target_index   int32                       0 .. J-1, by decreasing confidence
    confidence     float32                     in [0, 1], sums to 1 over a scenario's targets
    trajectory_xy  fixed_size_list<float32>    T*2 values (x0, y0, x1, y1, ...), metres, in the
                                               focal agent frame of the scenario's reference
                                               window (teachers.data.features), the frame the
                                               model predicts in, so no transform is needed

The key-value metadata holds ``teachers.targets_version`` and ``teachers.future_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from teachers.data.shards import (
    atomic_write_parquet,
    check_header,
    read_manifest,
    read_shard_table,
    shard_paths,
)
from teachers.errors import InputFormatError, PredictionShardError

TARGETS_VERSION = 1
#: Tolerance on the sum of a scenario's target confidences.
CONF_SUM_ATOL = 1e-3


def targets_schema(future_steps: int) -> pa.Schema:
    """Arrow schema of a teacher-target shard for ``T = future_steps``."""
    return pa.schema(
        [("scenario_id", pa.string()), ("target_index", pa.int32()),
         ("confidence", pa.float32()),
         ("trajectory_xy", pa.list_(pa.float32(), 2 * future_steps))],
        metadata={b"teachers.targets_version": str(TARGETS_VERSION).encode(),
                  b"teachers.future_steps": str(future_steps).encode()},
    )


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

    Raises:
        PredictionShardError: From :meth:`validate`.
    """

    scenario_ids: list[str]
    teacher_xy_m: np.ndarray
    teacher_conf: np.ndarray
    teacher_mask: np.ndarray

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
                summing to 1.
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


def targets_to_table(targets: TeacherTargets) -> pa.Table:
    """Encode teacher targets as a target-shard table (present slots only)."""
    s, j, t, _ = targets.teacher_xy_m.shape
    keep = targets.teacher_mask.reshape(-1)
    ids = np.repeat(np.asarray(targets.scenario_ids, dtype=object), j)[keep]
    index = np.tile(np.arange(j, dtype=np.int32), s)[keep]
    flat = targets.teacher_xy_m.reshape(s * j, t * 2)[keep].astype(np.float32).reshape(-1)
    traj = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 2 * t)
    return pa.Table.from_arrays(
        [pa.array(ids.tolist(), pa.string()), pa.array(index, pa.int32()),
         pa.array(targets.teacher_conf.reshape(-1)[keep].astype(np.float32), pa.float32()),
         traj],
        schema=targets_schema(t))


def write_targets(path: Path, targets: TeacherTargets) -> None:
    """Write one teacher-target shard atomically (byte-stream-split + zstd floats)."""
    atomic_write_parquet(path, targets_to_table(targets),
                         use_byte_stream_split=["confidence", "trajectory_xy"],
                         use_dictionary=["scenario_id"])


def num_targets_of(path: Path) -> int:
    """``J`` of a target shard set, as its manifest records it (the cluster stage's config).

    For a single shard file (no manifest): one more than its largest ``target_index``.

    Raises:
        InputFormatError: Not a finished target shard set, or no ``num_targets`` recorded.
    """
    if path.is_file():
        index = read_shard_table(path).column("target_index").to_numpy()
        return int(index.max()) + 1 if len(index) else 1
    manifest = read_manifest(path) if path.is_dir() else None
    if manifest is None:
        raise InputFormatError(f"{path}: not a finished target shard set (no manifest.json)")
    value = manifest.get("config", {}).get("num_targets")
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputFormatError(f"{path}/manifest.json: config.num_targets is {value!r}, "
                               "expected an integer >= 1")
    return value


def load_targets(path: Path, scenario_ids: list[str], future_steps: int, num_targets: int,
                 ) -> TeacherTargets:
    """Teacher targets aligned with ``scenario_ids``.

    Args:
        path: A target shard set directory or one shard file.
        scenario_ids: ``S`` scenario ids to align to.
        future_steps: T the reader expects.
        num_targets: J, the number of target slots.

    Returns:
        The targets, in the order of ``scenario_ids``.

    Raises:
        PredictionShardError: NaN trajectories, confidences outside [0, 1] or not summing to 1,
            duplicate (scenario, target) rows, more than J targets, or a scenario of
            ``scenario_ids`` with no targets.
        SchemaVersionError: A shard of another version or horizon.
    """
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    s = len(scenario_ids)
    xy = np.zeros((s, num_targets, future_steps, 2), np.float32)
    conf = np.zeros((s, num_targets), np.float32)
    mask = np.zeros((s, num_targets), bool)
    for shard in shard_paths(path):
        table = read_shard_table(shard)
        check_header(shard, table.schema.metadata, "targets", TARGETS_VERSION, future_steps)
        ids = table.column("scenario_id").to_pylist()
        index = table.column("target_index").to_numpy()
        values = table.column("confidence").to_numpy()
        traj = pc.list_flatten(table.column("trajectory_xy")).to_numpy().reshape(
            -1, future_steps, 2)
        for row, sid in enumerate(ids):
            i = position.get(sid)
            if i is None:
                continue
            j = int(index[row])
            where = f"{shard}: scenario {sid} target {j}"
            if not 0 <= j < num_targets:
                raise PredictionShardError(f"{where}: index outside [0, {num_targets})")
            if mask[i, j]:
                raise PredictionShardError(f"{where}: duplicate row")
            if not np.isfinite(traj[row]).all():
                raise PredictionShardError(f"{where}: trajectory holds NaN or inf")
            if not 0.0 <= values[row] <= 1.0:
                raise PredictionShardError(f"{where}: confidence {values[row]} outside [0, 1]")
            xy[i, j], conf[i, j], mask[i, j] = traj[row], values[row], True
    missing = np.flatnonzero(~mask.any(axis=1))
    if len(missing):
        raise PredictionShardError(f"{path}: no teacher targets for {len(missing)} scenarios, "
                                   f"e.g. {scenario_ids[int(missing[0])]}")
    try:
        return TeacherTargets(list(scenario_ids), xy, conf, mask)
    except PredictionShardError as err:
        raise PredictionShardError(f"{path}: {err}") from err
