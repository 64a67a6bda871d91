"""Teacher targets out: one Parquet file in the world frame, for any trainer.

``teachers targets export TARGETS --out FILE`` writes the targets of a target shard set
(version 2: each row records its focal frame, see :mod:`teachers.data.formats.targets_arrow`)
in the Argoverse 2 submission layout, one row per (scenario, target), so a trainer outside
this package reads them with pyarrow alone::

    scenario_id             string
    track_id                string (null)   the focal track, where --shards names the scenarios
    target_index            int32           0 .. J-1, by decreasing confidence
    probability             float64         the target's confidence; sums to 1 per scenario
    predicted_trajectory_x  list<float64>   T positions, metres, world (source) frame
    predicted_trajectory_y  list<float64>

Key-value metadata: ``teachers.export`` (``targets``), ``teachers.future_steps`` (T),
``teachers.num_targets`` (J) and, where the set records it, ``teachers.sample_rate_hz``.
Rows come scenario by scenario in shard order, targets by index: the same set gives the same
bytes. Targets without a recorded frame (version 1 shards) cannot be placed in the world
frame and are refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.scenario import MAX_ABS_COORDINATE_M
from teachers.data.formats.shards import atomic_write_parquet, read_shard_table, shard_paths
from teachers.data.formats.targets_arrow import (
    FRAME_COLUMNS,
    read_targets_header,
    target_reach_m,
)
from teachers.errors import (
    HorizonMismatchError,
    InputFormatError,
    PredictionShardError,
    SchemaVersionError,
    UnknownScenarioError,
)

EXPORT_KIND = b"targets"


def export_schema(future_steps: int, num_targets: int, sample_rate_hz: float | None
                  ) -> pa.Schema:
    """Arrow schema of an exported target file (see the module docstring)."""
    metadata = {b"teachers.export": EXPORT_KIND,
                b"teachers.future_steps": str(future_steps).encode(),
                b"teachers.num_targets": str(num_targets).encode()}
    if sample_rate_hz is not None:
        metadata[b"teachers.sample_rate_hz"] = repr(float(sample_rate_hz)).encode()
    return pa.schema(
        [pa.field("scenario_id", pa.string(), nullable=False),
         pa.field("track_id", pa.string()),
         pa.field("target_index", pa.int32(), nullable=False),
         pa.field("probability", pa.float64(), nullable=False),
         pa.field("predicted_trajectory_x", pa.list_(pa.float64()), nullable=False),
         pa.field("predicted_trajectory_y", pa.list_(pa.float64()), nullable=False)],
        metadata=metadata)


def focal_tracks(shards: Path) -> dict[str, str]:
    """Scenario id -> focal track id of a scenario shard set (two columns read)."""
    out: dict[str, str] = {}
    for path in shard_paths(shards):
        try:
            table = read_shard_table(path, columns=["scenario_id", "focal_track_id"])
        except (pa.ArrowInvalid, KeyError) as err:
            raise InputFormatError(f"{path}: not a scenario shard ({err})") from err
        out.update(zip(table.column("scenario_id").to_pylist(),
                       table.column("focal_track_id").to_pylist(), strict=True))
    return out


def targets_world_table(targets: Path, tracks: dict[str, str] | None = None) -> pa.Table:
    """The export table of a target shard set or shard file.

    Args:
        targets: A target shard set (version 2).
        tracks: Scenario id -> focal track id; every scenario must be there (None: null
            track ids).

    Raises:
        SchemaVersionError: A version 1 shard (no frames) or one of another version.
        HorizonMismatchError: Shards of different T.
        InputFormatError: A target row without a frame.
        PredictionShardError: A trajectory holding NaN or inf, or reaching beyond 1e7 m (it or
            its frame origin).
        UnknownScenarioError: A scenario ``tracks`` does not hold.
    """
    parts = []
    horizons: set[int] = set()
    num_targets = 0
    rates: set[float] = set()
    for shard in shard_paths(targets):
        table = read_shard_table(shard)
        header = read_targets_header(shard, table.schema.metadata)
        if header.version < 2:
            raise SchemaVersionError(f"{shard}: targets version {header.version} records no "
                                     "focal frames; re-run `teachers cluster` to write "
                                     "version 2")
        horizons.add(header.future_steps)
        num_targets = max(num_targets, header.num_targets or 0)
        if header.sample_rate_hz is not None:
            rates.add(header.sample_rate_hz)
        parts.append((shard, table, header.future_steps))
    if len(horizons) > 1:
        raise HorizonMismatchError(f"{targets}: shards of several horizons T={sorted(horizons)}")
    t = horizons.pop() if horizons else 0
    columns: dict[str, list[np.ndarray | list[str | None]]] = {
        "sid": [], "track": [], "index": [], "prob": [], "x": [], "y": []}
    for shard, table, _ in parts:
        frame = np.stack([table.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
                          for c in FRAME_COLUMNS], axis=1)
        ids = table.column("scenario_id").to_pylist()
        bad = ~np.isfinite(frame).all(axis=1)
        if bad.any():
            raise InputFormatError(f"{shard}: scenario {ids[int(np.argmax(bad))]} target has no "
                                   "recorded frame (null origin/rotation); it cannot be placed "
                                   "in the world frame")
        local = pc.list_flatten(table.column("trajectory_xy")).to_numpy().astype(
            np.float64).reshape(-1, t, 2)
        reach = target_reach_m(local, frame)
        bad = ~(reach <= MAX_ABS_COORDINATE_M)
        if bad.any():
            row = int(np.argmax(bad))
            target = int(table.column("target_index")[row].as_py())
            where = f"{shard}: scenario {ids[row]} target {target}"
            if not np.isfinite(local[row]).all():
                raise PredictionShardError(f"{where}: trajectory holds NaN or inf")
            raise PredictionShardError(f"{where}: |xy| reaches {reach[row]:.6g} m (the "
                                       "trajectory or its frame origin), expected at most "
                                       f"{MAX_ABS_COORDINATE_M:g} m")
        c, s = np.cos(frame[:, 2])[:, None], np.sin(frame[:, 2])[:, None]
        # source = R(rotation) @ xy + origin, row by row.
        columns["x"].append(c * local[..., 0] - s * local[..., 1] + frame[:, :1])
        columns["y"].append(s * local[..., 0] + c * local[..., 1] + frame[:, 1:2])
        columns["sid"].append(ids)
        if tracks is None:
            columns["track"].append([None] * len(ids))
        else:
            unknown = [sid for sid in ids if sid not in tracks]
            if unknown:
                raise UnknownScenarioError(f"{shard}: scenario {unknown[0]} is not in the "
                                           "scenario shards given for its track id")
            columns["track"].append([tracks[sid] for sid in ids])
        columns["index"].append(table.column("target_index").to_numpy())
        columns["prob"].append(table.column("confidence").to_numpy().astype(np.float64))
    rows = sum(len(ids) for ids in columns["sid"])
    offsets = pa.array(np.arange(rows + 1, dtype=np.int32) * t)

    def flat(key: str) -> np.ndarray:
        parts_ = columns[key]
        return np.concatenate([np.asarray(p) for p in parts_]) if parts_ else np.zeros(0)

    return pa.Table.from_arrays(
        [pa.array([v for p in columns["sid"] for v in p], pa.string()),
         pa.array([v for p in columns["track"] for v in p], pa.string()),
         pa.array(flat("index").astype(np.int32), pa.int32()),
         pa.array(flat("prob").astype(np.float64), pa.float64()),
         pa.ListArray.from_arrays(offsets, pa.array(flat("x").reshape(-1), pa.float64())),
         pa.ListArray.from_arrays(offsets, pa.array(flat("y").reshape(-1), pa.float64()))],
        schema=export_schema(t, num_targets, rates.pop() if len(rates) == 1 else None))


def export_targets(targets: Path, out: Path, shards: Path | None = None) -> int:
    """Write ``targets`` in the world frame to the Parquet file ``out``; return its rows.

    Args:
        targets: A target shard set (version 2) or one shard file.
        out: The file to write (atomically).
        shards: The scenario shard set, for the focal track ids (optional).

    Raises:
        OutputPathError: ``out`` is, or lies inside, ``targets`` or ``shards``.
    """
    refuse_overlap(out, {"target set": targets, "scenario shard set": shards}, "output file")
    table = targets_world_table(targets, focal_tracks(shards) if shards is not None else None)
    atomic_write_parquet(out, table)
    return table.num_rows
