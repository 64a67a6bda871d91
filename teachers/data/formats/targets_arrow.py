"""Teacher-target shards: J weighted trajectories per scenario, on disk, and their readers.

The type is :class:`~teachers.data.formats.targets.TeacherTargets`.

Schema, version 2 (one Parquet row per scenario and target)::

    scenario_id    string
    target_index   int32                       0 .. J-1, by decreasing confidence
    confidence     float32                     in [0, 1], sums to 1 over a scenario's targets
    trajectory_xy  fixed_size_list<float32>    T*2 values (x0, y0, x1, y1, ...), metres, in the
                                               focal agent frame of the scenario's reference
                                               window (teachers.data.view.features), the frame the
                                               model predicts in, so no transform is needed
    origin_x_m     float64 (null)              that frame's origin in the scenario's source
    origin_y_m     float64 (null)              (world) frame, as in prediction shards;
    rotation_rad   float64 (null)              source = R(rotation) @ xy + origin. Null only
                                               where the targets were made without frames

The Parquet key-value metadata holds ``teachers.targets_version`` (2),
``teachers.future_steps`` (T), ``teachers.num_targets`` (J) and, where known,
``teachers.sample_rate_hz`` and ``teachers.member_modes`` (JSON: member id -> its K); the
set's ``manifest.json`` records the same. Every reader checks T, J (a shard with more target
slots than the reader holds is refused before any row is read) and the sample rate where both
sides know it, and :func:`load_targets` moves targets recorded in another frame than the
reader's into the reader's frame.

Version 1 (the same without the three frame columns and with only the version and T in the
metadata) is still read; its targets carry no frame (``origin_xy_m`` is None) and cannot be
exported to the world frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from teachers.data.formats.scenario import MAX_ABS_COORDINATE_M
from teachers.data.formats.shards import (
    atomic_write_parquet,
    check_header,
    read_manifest,
    read_shard_table,
    shard_paths,
)
from teachers.data.formats.targets import TeacherTargets
from teachers.errors import InputFormatError, PredictionShardError, SchemaVersionError

TARGETS_VERSION = 2
#: Versions :func:`load_targets` reads.
READABLE_TARGETS_VERSIONS = (1, 2)
#: Frames closer than this (metres, radians) count as the same frame.
FRAME_ATOL = 1e-6
FRAME_COLUMNS = ["origin_x_m", "origin_y_m", "rotation_rad"]
_VERSION_KEY = b"teachers.targets_version"
_NUM_TARGETS_KEY = b"teachers.num_targets"
_RATE_KEY = b"teachers.sample_rate_hz"
_MODES_KEY = b"teachers.member_modes"


def target_reach_m(trajectory_xy_m: np.ndarray, frame: np.ndarray | None) -> np.ndarray:
    """``[R]`` the largest ``|x|`` or ``|y|`` of each target row, metres (NaN where one is NaN).

    Bounded by :data:`~teachers.data.formats.scenario.MAX_ABS_COORDINATE_M` (1e7 m) in every
    reader: beyond it is a unit or encoding error, one target at 1e30 m collapses every later
    k-means or loss, and beyond float32's range a value becomes inf.

    Args:
        trajectory_xy_m: ``[R, T, 2]`` positions in the focal frame, metres.
        frame: ``[R, 3]`` origin x, y (metres) and rotation, NaN where not recorded; or None.
    """
    rows = len(trajectory_xy_m)
    flat = np.abs(trajectory_xy_m.reshape(rows, -1).astype(np.float64))
    reach = flat.max(axis=1, initial=0.0)
    reach[np.isnan(flat).any(axis=1)] = np.nan
    if frame is not None:
        origin = np.abs(frame[:, :2])
        reach = np.maximum(reach, np.where(np.isnan(origin), 0.0, origin).max(axis=1))
    return reach


def targets_schema(future_steps: int, num_targets: int | None = None,
                   sample_rate_hz: float | None = None,
                   member_modes: dict[str, int] | None = None) -> pa.Schema:
    """Arrow schema of a teacher-target shard for ``T = future_steps`` (and J, rate, K)."""
    metadata = {_VERSION_KEY: str(TARGETS_VERSION).encode(),
                b"teachers.future_steps": str(future_steps).encode()}
    if num_targets is not None:
        metadata[_NUM_TARGETS_KEY] = str(num_targets).encode()
    if sample_rate_hz is not None:
        metadata[_RATE_KEY] = repr(float(sample_rate_hz)).encode()
    if member_modes is not None:
        metadata[_MODES_KEY] = json.dumps(dict(sorted(member_modes.items()))).encode()
    return pa.schema(
        [("scenario_id", pa.string()), ("target_index", pa.int32()),
         ("confidence", pa.float32()),
         ("trajectory_xy", pa.list_(pa.float32(), 2 * future_steps)),
         ("origin_x_m", pa.float64()), ("origin_y_m", pa.float64()),
         ("rotation_rad", pa.float64())],
        metadata=metadata,
    )




def targets_to_table(targets: TeacherTargets, sample_rate_hz: float | None = None,
                     member_modes: dict[str, int] | None = None) -> pa.Table:
    """Encode teacher targets as a target-shard table (present slots only).

    Args:
        targets: The targets; without frames the frame columns are null.
        sample_rate_hz: Recorded in the metadata where given.
        member_modes: Member id -> K, recorded in the metadata where given.
    """
    s, j, t, _ = targets.teacher_xy_m.shape
    keep = targets.teacher_mask.reshape(-1)
    rows = np.repeat(np.arange(s, dtype=np.int64), j)[keep]
    ids = np.asarray(targets.scenario_ids, dtype=object)[rows]
    index = np.tile(np.arange(j, dtype=np.int32), s)[keep]
    flat = targets.teacher_xy_m.reshape(s * j, t * 2)[keep].astype(np.float32).reshape(-1)
    traj = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 2 * t)
    if targets.origin_xy_m is None or targets.rotation_rad is None:
        frame = [pa.nulls(len(rows), pa.float64()) for _ in FRAME_COLUMNS]
    else:
        frame = [pa.array(np.asarray(v, np.float64)[rows], pa.float64())
                 for v in (targets.origin_xy_m[:, 0], targets.origin_xy_m[:, 1],
                           targets.rotation_rad)]
    return pa.Table.from_arrays(
        [pa.array(ids.tolist(), pa.string()), pa.array(index, pa.int32()),
         pa.array(targets.teacher_conf.reshape(-1)[keep].astype(np.float32), pa.float32()),
         traj, *frame],
        schema=targets_schema(t, j, sample_rate_hz, member_modes))


def write_targets(path: Path, targets: TeacherTargets, sample_rate_hz: float | None = None,
                  member_modes: dict[str, int] | None = None) -> None:
    """Write one teacher-target shard atomically (byte-stream-split + zstd floats)."""
    atomic_write_parquet(path, targets_to_table(targets, sample_rate_hz, member_modes),
                         use_byte_stream_split=["confidence", "trajectory_xy", *FRAME_COLUMNS],
                         use_dictionary=["scenario_id"])


@dataclass(frozen=True)
class TargetsHeader:
    """What a target shard's key-value metadata records.

    Attributes:
        version: The format version (1 or 2).
        future_steps: T.
        num_targets: J, or None (version 1).
        sample_rate_hz: Hz, or None where not recorded.
        member_modes: Member id -> K, or None where not recorded.
    """

    version: int
    future_steps: int
    num_targets: int | None
    sample_rate_hz: float | None
    member_modes: dict[str, int] | None


def read_targets_header(path: Path, metadata: dict[bytes, bytes] | None = None
                        ) -> TargetsHeader:
    """The header of target shard ``path`` (its footer is read unless ``metadata`` is given).

    Raises:
        SchemaVersionError: No version, or one this package does not read.
        InputFormatError: An unreadable file or a malformed value.
    """
    if metadata is None:
        try:
            metadata = pq.read_schema(path).metadata
        except (pa.ArrowInvalid, OSError) as err:
            raise InputFormatError(f"{path}: not a readable Parquet file ({err})") from err
    meta = metadata or {}
    raw = meta.get(_VERSION_KEY)
    versions = {str(v).encode(): v for v in READABLE_TARGETS_VERSIONS}
    if raw not in versions:
        raise SchemaVersionError(f"{path}: targets version {raw!r}, this package reads "
                                 f"{list(READABLE_TARGETS_VERSIONS)}")
    try:
        steps = int(meta.get(b"teachers.future_steps", b""))
        num = int(meta[_NUM_TARGETS_KEY]) if _NUM_TARGETS_KEY in meta else None
        rate = float(meta[_RATE_KEY]) if _RATE_KEY in meta else None
        modes = json.loads(meta[_MODES_KEY]) if _MODES_KEY in meta else None
    except (ValueError, KeyError) as err:
        raise InputFormatError(f"{path}: malformed teachers.* metadata ({err})") from err
    return TargetsHeader(versions[raw], steps, num, rate, modes)


def num_targets_of(path: Path) -> int:
    """``J`` of a target shard set, as its manifest records it (the cluster stage's config).

    For a single shard file (no manifest): the J its metadata records (version 2), else one
    more than its largest ``target_index``.

    Raises:
        InputFormatError: Not a finished target shard set, or no ``num_targets`` recorded.
    """
    if path.is_file():
        header = read_targets_header(path)
        if header.num_targets is not None:
            return header.num_targets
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
                 frames: tuple[np.ndarray, np.ndarray] | None = None,
                 sample_rate_hz: float | None = None) -> TeacherTargets:
    """Teacher targets aligned with ``scenario_ids``.

    Args:
        path: A target shard set directory or one shard file.
        scenario_ids: ``S`` scenario ids to align to.
        future_steps: T the reader expects.
        num_targets: J, the number of target slots the reader holds (a set of a larger J is
            refused; a smaller one leaves the last slots empty).
        frames: The reader's focal frames, ``[S, 2]`` origins and ``[S]`` rotations: targets
            recorded in another frame are moved into these (version 2 shards). The returned
            targets carry these frames. None: keep the recorded ones.
        sample_rate_hz: The rate the reader expects; a shard recording another is refused.

    Returns:
        The targets, in the order of ``scenario_ids``.

    Raises:
        PredictionShardError: NaN trajectories or positions beyond 1e7 m (of a trajectory or
            its frame origin), confidences outside [0, 1] or not summing to 1,
            duplicate (scenario, target) rows, more than J targets, or a scenario of
            ``scenario_ids`` with no targets.
        SchemaVersionError: A shard of another version, horizon or sample rate.
    """
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    s = len(scenario_ids)
    xy = np.zeros((s, num_targets, future_steps, 2), np.float32)
    conf = np.zeros((s, num_targets), np.float32)
    mask = np.zeros((s, num_targets), bool)
    origin = np.full((s, 2), np.nan)
    rotation = np.full(s, np.nan)
    for shard in shard_paths(path):
        table = read_shard_table(shard)
        header = read_targets_header(shard, table.schema.metadata)
        check_header(shard, table.schema.metadata, "targets", header.version, future_steps)
        if header.num_targets is not None and header.num_targets > num_targets:
            raise PredictionShardError(f"{shard}: holds J={header.num_targets} targets per "
                                       f"scenario, the reader holds {num_targets} slots")
        if sample_rate_hz is not None and header.sample_rate_hz is not None and \
                abs(header.sample_rate_hz - sample_rate_hz) > 1e-6:
            raise SchemaVersionError(f"{shard}: targets at {header.sample_rate_hz} Hz, the "
                                     f"reader expects {sample_rate_hz} Hz")
        ids = table.column("scenario_id").to_pylist()
        index = table.column("target_index").to_numpy()
        values = table.column("confidence").to_numpy()
        traj = pc.list_flatten(table.column("trajectory_xy")).to_numpy().reshape(
            -1, future_steps, 2)
        frame_cols = None
        if header.version >= 2:
            frame_cols = np.stack([table.column(c).to_numpy(zero_copy_only=False).astype(
                np.float64) for c in FRAME_COLUMNS], axis=1)
        reach = target_reach_m(traj, frame_cols)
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
            if not reach[row] <= MAX_ABS_COORDINATE_M:
                raise PredictionShardError(f"{where}: |xy| reaches {reach[row]:.6g} m (the "
                                           "trajectory or its frame origin), expected at most "
                                           f"{MAX_ABS_COORDINATE_M:g} m")
            if not 0.0 <= values[row] <= 1.0:
                raise PredictionShardError(f"{where}: confidence {values[row]} outside [0, 1]")
            xy[i, j], conf[i, j], mask[i, j] = traj[row], values[row], True
            if frame_cols is not None:
                origin[i], rotation[i] = frame_cols[row, :2], frame_cols[row, 2]
    missing = np.flatnonzero(~mask.any(axis=1))
    if len(missing):
        raise PredictionShardError(f"{path}: no teacher targets for {len(missing)} scenarios, "
                                   f"e.g. {scenario_ids[int(missing[0])]}")
    framed = np.isfinite(origin).all(axis=1) & np.isfinite(rotation)
    if frames is not None:
        xy = _into_frames(xy, mask, origin, rotation, framed, frames)
        origin, rotation = np.asarray(frames[0], np.float64), np.asarray(frames[1], np.float64)
        framed = np.ones(s, bool)
    try:
        return TeacherTargets(list(scenario_ids), xy, conf, mask,
                              origin if framed.all() else None,
                              rotation if framed.all() else None)
    except PredictionShardError as err:
        raise PredictionShardError(f"{path}: {err}") from err


def _into_frames(xy_m: np.ndarray, mask: np.ndarray, origin_xy_m: np.ndarray,
                 rotation_rad: np.ndarray, framed: np.ndarray,
                 frames: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``[S, J, T, 2]`` targets moved from their recorded frames into ``frames`` (float64).

    ``mask`` ``[S, J]``: empty slots stay 0.

    Scenarios without a recorded frame, or recorded in (nearly) the reader's frame, are kept
    as they are, so the usual case costs nothing and changes no bit.
    """
    want_origin = np.asarray(frames[0], np.float64)
    want_rot = np.asarray(frames[1], np.float64)
    moved = framed & ((np.abs(origin_xy_m - want_origin).max(axis=1) > FRAME_ATOL) |
                      (np.abs(np.angle(np.exp(1j * (rotation_rad - want_rot)))) > FRAME_ATOL))
    if not moved.any():
        return xy_m
    out = xy_m.copy()
    for i in np.flatnonzero(moved):
        c, s = np.cos(rotation_rad[i]), np.sin(rotation_rad[i])
        world = xy_m[i].astype(np.float64) @ np.array([[c, s], [-s, c]]) + origin_xy_m[i]
        c, s = np.cos(want_rot[i]), np.sin(want_rot[i])
        local = (world - want_origin[i]) @ np.array([[c, -s], [s, c]])
        out[i] = np.where(mask[i][:, None, None], local, 0.0).astype(np.float32)
    return out
