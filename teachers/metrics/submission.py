"""Argoverse 2 motion-forecasting submission files (the devkit's ``ChallengeSubmission`` layout).

One Parquet row per (scenario, track, mode) with the columns of ``SUBMISSION_SCHEMA``:
``scenario_id`` and ``track_id`` (string), ``probability`` (float64) and
``predicted_trajectory_x`` / ``predicted_trajectory_y`` (``list<float64>`` of 60 world-frame
positions in metres, 6 s at 10 Hz). Rows keep the order of the inputs: scenario by scenario,
modes in the given order.

:func:`export_av2_submission` writes one member's prediction shards (a trained member's or an
imported one's) as such a file: each prediction shard records its scenarios' focal frames, so
only the focal track ids come from the scenario shards. It works on scenarios without a
future (the Argoverse 2 test split) as on any other.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from teachers.data.formats.predictions_arrow import read_prediction_shard
from teachers.data.formats.shards import atomic_write_parquet, read_manifest, shard_paths
from teachers.data.tools.export_targets import focal_tracks
from teachers.data.tools.import_predictions import AV2_SUBMISSION_SCHEMA
from teachers.data.view.features import to_source
from teachers.errors import (
    DuplicateIdError,
    HorizonMismatchError,
    InputFormatError,
    MetricInputError,
    MissingColumnError,
    UnknownScenarioError,
)
from teachers.metrics.displacement import PROB_SUM_ATOL, validate_probs

AV2_PRED_STEPS = 60
"""Future steps of an Argoverse 2 forecast (6 s at 10 Hz)."""

#: The layout (defined beside its reader, :mod:`teachers.data.tools.import_predictions`).
SUBMISSION_SCHEMA = AV2_SUBMISSION_SCHEMA

__all__ = [
    "AV2_PRED_STEPS",
    "SUBMISSION_SCHEMA",
    "Av2Submission",
    "export_av2_submission",
    "read_av2_submission",
    "submission_table",
    "write_av2_submission",
]


class Av2Submission(NamedTuple):
    """Predictions of a submission file, one entry per (scenario, track).

    Attributes:
        scenario_ids: ``S`` scenario ids.
        track_ids: ``S`` track ids.
        pred_xy: ``[S, K, 60, 2]`` world-frame positions, metres.
        probs: ``[S, K]`` mode probabilities.
    """

    scenario_ids: list[str]
    track_ids: list[str]
    pred_xy: np.ndarray
    probs: np.ndarray


def _check_ids(name: str, ids: Sequence[str], num: int) -> list[str]:
    out = list(ids)
    if len(out) != num:
        raise MetricInputError(f"{name}: expected {num} ids (one per scenario), got {len(out)}")
    for i, value in enumerate(out):
        if not isinstance(value, str) or not value:
            raise MetricInputError(f"{name}: expected a non-empty str at {i}, got {value!r}")
    return out


def submission_table(
    scenario_ids: Sequence[str],
    track_ids: Sequence[str],
    pred_xy: np.ndarray,
    probs: np.ndarray,
    *,
    prob_atol: float = PROB_SUM_ATOL,
) -> pa.Table:
    """Validate predictions and lay them out as a submission table.

    Args:
        scenario_ids: ``S`` scenario ids.
        track_ids: ``S`` focal track ids, one per scenario.
        pred_xy: ``[S, K, 60, 2]`` world-frame positions, metres.
        probs: ``[S, K]`` mode probabilities (>= 0, each row summing to 1).
        prob_atol: Allowed ``|row sum - 1|``.

    Returns:
        A table with ``SUBMISSION_SCHEMA``, ``S * K`` rows.

    Raises:
        MetricInputError: On a shape mismatch, a non-finite position or bad probabilities.
        DuplicateIdError: If a (scenario_id, track_id) pair occurs twice.
    """
    pred = np.asarray(pred_xy, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[2:] != (AV2_PRED_STEPS, 2) or pred.shape[1] == 0:
        raise MetricInputError(
            f"pred_xy: expected shape [S, K, {AV2_PRED_STEPS}, 2] with K >= 1, got {pred.shape}"
        )
    num, modes, _, _ = pred.shape
    finite = np.isfinite(pred).reshape(num, -1).all(axis=1)
    if not finite.all():
        raise MetricInputError(f"pred_xy: scenario {int(np.argmin(finite))} has NaN/inf")
    prob = validate_probs(probs, num, modes, prob_atol)
    scenarios = _check_ids("scenario_ids", scenario_ids, num)
    tracks = _check_ids("track_ids", track_ids, num)
    seen: set[tuple[str, str]] = set()
    for key in zip(scenarios, tracks, strict=True):
        if key in seen:
            raise DuplicateIdError(f"scenario {key[0]!r}: track {key[1]!r} is predicted twice")
        seen.add(key)

    offsets = pa.array(np.arange(num * modes + 1, dtype=np.int32) * AV2_PRED_STEPS)
    return pa.Table.from_arrays(
        [
            pa.array(np.repeat(scenarios, modes).tolist(), pa.string()),
            pa.array(np.repeat(tracks, modes).tolist(), pa.string()),
            pa.array(prob.reshape(-1), pa.float64()),
            pa.ListArray.from_arrays(offsets, pa.array(pred[..., 0].reshape(-1))),
            pa.ListArray.from_arrays(offsets, pa.array(pred[..., 1].reshape(-1))),
        ],
        schema=SUBMISSION_SCHEMA,
    )


def write_av2_submission(
    path: Path,
    scenario_ids: Sequence[str],
    track_ids: Sequence[str],
    pred_xy: np.ndarray,
    probs: np.ndarray,
    *,
    prob_atol: float = PROB_SUM_ATOL,
) -> None:
    """Write an Argoverse 2 submission Parquet file atomically (temporary name, then rename).

    Args:
        path: Output ``.parquet`` path; its directory is created.
        scenario_ids: ``S`` scenario ids.
        track_ids: ``S`` focal track ids, one per scenario.
        pred_xy: ``[S, K, 60, 2]`` world-frame positions, metres.
        probs: ``[S, K]`` mode probabilities (>= 0, each row summing to 1).
        prob_atol: Allowed ``|row sum - 1|``.

    Raises:
        MetricInputError: See :func:`submission_table`; nothing is written then.
        DuplicateIdError: If a (scenario_id, track_id) pair occurs twice.
    """
    table = submission_table(scenario_ids, track_ids, pred_xy, probs, prob_atol=prob_atol)
    atomic_write_parquet(Path(path), table)


def read_av2_submission(path: Path) -> Av2Submission:
    """Read a submission file back, grouping consecutive rows by (scenario_id, track_id).

    Args:
        path: A file written by :func:`write_av2_submission` (or of the same layout, rows of
            one (scenario, track) contiguous).

    Returns:
        The predictions, in file order.

    Raises:
        MissingColumnError: If a submission column is missing.
        MetricInputError: If a trajectory is not 60 steps long, or tracks differ in mode count.
    """
    table = pq.read_table(path)
    missing = [name for name in SUBMISSION_SCHEMA.names if name not in table.column_names]
    if missing:
        raise MissingColumnError(f"{path}: missing submission columns {missing}")
    scenario_col = table.column("scenario_id").to_pylist()
    track_col = table.column("track_id").to_pylist()
    prob_col = table.column("probability").to_numpy().astype(np.float64)
    coords = []
    for name in ("predicted_trajectory_x", "predicted_trajectory_y"):
        lists = table.column(name).combine_chunks()
        lengths = lists.value_lengths().to_numpy(zero_copy_only=False)
        if (lengths != AV2_PRED_STEPS).any():
            row = int(np.argmax(lengths != AV2_PRED_STEPS))
            raise MetricInputError(
                f"{path}: {name} of row {row} has {lengths[row]} steps, expected {AV2_PRED_STEPS}"
            )
        coords.append(lists.flatten().to_numpy().astype(np.float64).reshape(-1, AV2_PRED_STEPS))
    xy = np.stack(coords, axis=-1)  # [rows, 60, 2]

    keys = list(zip(scenario_col, track_col, strict=True))
    starts = [i for i in range(len(keys)) if i == 0 or keys[i] != keys[i - 1]]
    bounds = [*starts, len(keys)]
    counts = {bounds[i + 1] - bounds[i] for i in range(len(starts))}
    if len(counts) > 1:
        raise MetricInputError(f"{path}: tracks have different mode counts {sorted(counts)}")
    modes = counts.pop() if counts else 0
    return Av2Submission(
        scenario_ids=[keys[i][0] for i in starts],
        track_ids=[keys[i][1] for i in starts],
        pred_xy=xy.reshape(len(starts), modes, AV2_PRED_STEPS, 2),
        probs=prob_col.reshape(len(starts), modes),
    )


def export_av2_submission(member_dir: Path, shards: Path, out: Path) -> int:
    """Write a member's prediction shard set as an Argoverse 2 submission file.

    Args:
        member_dir: ``PRED/<member_id>``, a finished prediction shard set of T = 60.
        shards: The scenario shard set it was predicted on (for the focal track ids).
        out: The ``.parquet`` file to write.

    Returns:
        The number of scenarios written.

    Raises:
        InputFormatError: Not a finished prediction set.
        HorizonMismatchError: The member predicts another T than 60.
        UnknownScenarioError: A predicted scenario is not in ``shards``.
        MetricInputError: From :func:`submission_table`.
    """
    manifest = read_manifest(member_dir) if member_dir.is_dir() else None
    if manifest is None or manifest.get("kind") != "predictions":
        raise InputFormatError(f"{member_dir}: not a finished prediction shard set (expected "
                               "PRED/<member_id> with a manifest.json of kind predictions)")
    steps = manifest.get("future_steps")
    if steps != AV2_PRED_STEPS:
        raise HorizonMismatchError(f"{member_dir}: predicts T={steps} steps, an Argoverse 2 "
                                   f"submission needs T={AV2_PRED_STEPS}")
    tracks = focal_tracks(shards)
    ids: list[str] = []
    xy_parts, prob_parts = [], []
    for path in shard_paths(member_dir):
        pred = read_prediction_shard(path, AV2_PRED_STEPS)
        for i, sid in enumerate(pred.scenario_ids):
            if sid not in tracks:
                raise UnknownScenarioError(f"{path}: scenario {sid} is not in {shards}")
            xy_parts.append(to_source(pred.pred_xy_m[i].astype(np.float64),
                                      pred.origin_xy_m[i], float(pred.rotation_rad[i])))
        ids += pred.scenario_ids
        prob_parts.append(pred.probs.astype(np.float64))
    if not ids:
        raise InputFormatError(f"{member_dir}: holds no predictions")
    write_av2_submission(out, ids, [tracks[sid] for sid in ids], np.stack(xy_parts),
                         np.concatenate(prob_parts))
    return len(ids)
