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

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from teachers.data.shards import atomic_write_parquet, read_shard_table, shard_paths
from teachers.errors import PredictionShardError, SchemaVersionError

TARGETS_VERSION = 1
_VERSION_KEY = b"teachers.targets_version"
_STEPS_KEY = b"teachers.future_steps"


def targets_schema(future_steps: int) -> pa.Schema:
    """Arrow schema of a teacher-target shard for ``T = future_steps``."""
    return pa.schema(
        [("scenario_id", pa.string()), ("target_index", pa.int32()),
         ("confidence", pa.float32()),
         ("trajectory_xy", pa.list_(pa.float32(), 2 * future_steps))],
        metadata={_VERSION_KEY: str(TARGETS_VERSION).encode(),
                  _STEPS_KEY: str(future_steps).encode()},
    )


def targets_to_table(scenario_ids: list[str], target_xy_m: np.ndarray,
                     target_conf: np.ndarray, target_mask: np.ndarray) -> pa.Table:
    """Encode ``[N, J, T, 2]`` targets with ``[N, J]`` confidences and mask as a table."""
    n, j, t, _ = target_xy_m.shape
    keep = target_mask.reshape(-1)
    ids = np.repeat(np.asarray(scenario_ids, dtype=object), j)[keep]
    index = np.tile(np.arange(j, dtype=np.int32), n)[keep]
    flat = target_xy_m.reshape(n * j, t * 2)[keep].astype(np.float32).reshape(-1)
    traj = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 2 * t)
    return pa.Table.from_arrays(
        [pa.array(ids.tolist(), pa.string()), pa.array(index, pa.int32()),
         pa.array(target_conf.reshape(-1)[keep].astype(np.float32), pa.float32()), traj],
        schema=targets_schema(t))


def write_targets(path: Path, scenario_ids: list[str], target_xy_m: np.ndarray,
                  target_conf: np.ndarray, target_mask: np.ndarray) -> None:
    """Write one teacher-target shard atomically (byte-stream-split + zstd floats)."""
    table = targets_to_table(scenario_ids, target_xy_m, target_conf, target_mask)
    atomic_write_parquet(path, table, use_byte_stream_split=["confidence", "trajectory_xy"],
                         use_dictionary=["scenario_id"])


def load_targets(path: Path, scenario_ids: list[str], future_steps: int, max_targets: int,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Teacher targets aligned with ``scenario_ids``.

    Args:
        path: A target shard set directory or one shard file.
        scenario_ids: ``N`` scenario ids to align to.
        future_steps: T the trainer expects.
        max_targets: J, the number of target slots.

    Returns:
        ``target_xy_m [N, J, T, 2]`` float32, ``target_conf [N, J]`` float32 and
        ``target_mask [N, J]`` bool.

    Raises:
        PredictionShardError: NaN trajectories, confidences outside [0, 1] or not summing to 1,
            duplicate (scenario, target) rows, more than J targets, or a scenario of
            ``scenario_ids`` with no targets.
        SchemaVersionError: A shard of another version or horizon.
    """
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    n = len(scenario_ids)
    xy = np.zeros((n, max_targets, future_steps, 2), np.float32)
    conf = np.zeros((n, max_targets), np.float32)
    mask = np.zeros((n, max_targets), bool)
    for shard in shard_paths(path):
        table = read_shard_table(shard)
        meta = table.schema.metadata or {}
        if meta.get(_VERSION_KEY) != str(TARGETS_VERSION).encode():
            raise SchemaVersionError(f"{shard}: targets version {meta.get(_VERSION_KEY)!r}, "
                                     f"expected {TARGETS_VERSION}")
        if meta.get(_STEPS_KEY) != str(future_steps).encode():
            raise SchemaVersionError(f"{shard}: targets of T={meta.get(_STEPS_KEY)!r} steps, "
                                     f"the trainer needs T={future_steps}")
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
            if not 0 <= j < max_targets:
                raise PredictionShardError(f"{where}: index outside [0, {max_targets})")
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
    sums = conf.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-3)
    if len(bad):
        raise PredictionShardError(f"{path}: confidences of scenario "
                                   f"{scenario_ids[int(bad[0])]} sum to {sums[bad[0]]:.4f}, "
                                   "expected 1")
    return xy, conf, mask
