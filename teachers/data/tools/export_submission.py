"""A member's predictions out, as an Argoverse 2 or a Waymo Open Motion submission file.

``teachers predictions export MEMBER_DIR --shards SHARDS --av2-submission FILE`` writes one
member's prediction shards (a trained member's or an imported one's) in the layout of
:mod:`teachers.data.formats.av2_submission`: each prediction shard records its scenarios'
focal frames, so only the focal track ids come from the scenario shards. It works on
scenarios without a future (the Argoverse 2 test split) as on any other.

``teachers predictions export MEMBER_DIR --shards SHARDS --womd-submission FILE ...`` writes
a member of T = 80 on WOMD scenarios (test split or not) as a motion-challenge submission
(:mod:`teachers.data.formats.womd_submission`): the scenarios of one record (one per track to
predict) become that record's ``ChallengeScenarioPredictions``, records and tracks in shard
order; each track gets its member's 6 most probable modes, by decreasing probability, the
probability as the confidence (not renormalised over the six), positions in the world frame
at 2 Hz (every 5th step of the future, from its 5th). Every WOMD scenario of the shard set
must be predicted: the challenge wants every track to predict of every record.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from teachers.data.formats.av2_submission import AV2_PRED_STEPS, Av2Submission
from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.predictions_arrow import read_prediction_shard
from teachers.data.formats.shards import read_manifest, read_shard_table, shard_paths
from teachers.data.formats.womd_submission import (
    WOMD_SUBMISSION_CURRENT_INDEX,
    WOMD_SUBMISSION_FUTURE_INDEX,
    WOMD_SUBMISSION_FUTURE_STEPS,
    WOMD_SUBMISSION_MODES,
    WOMD_SUBMISSION_TRACK_RATE_HZ,
    WomdSubmission,
    WomdSubmissionHeader,
)
from teachers.data.tools.export_targets import focal_tracks
from teachers.data.view.features import to_source
from teachers.errors import (
    DanglingReferenceError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    UnknownScenarioError,
)


def export_av2_submission(member_dir: Path, shards: Path, out: Path) -> int:
    """Write a member's prediction shard set as an Argoverse 2 submission file.

    Args:
        member_dir: ``PRED/<member_id>``, a finished prediction shard set of T = 60.
        shards: The scenario shard set it was predicted on (for the focal track ids).
        out: The ``.parquet`` file to write (atomically).

    Returns:
        The number of scenarios written.

    Raises:
        OutputPathError: ``out`` is, or lies inside, ``member_dir`` or ``shards``.
        InputFormatError: Not a finished prediction set, or one holding no predictions.
        HorizonMismatchError: The member predicts another T than 60.
        UnknownScenarioError: A predicted scenario is not in ``shards``.
        ProbabilitySumError: Probabilities off 1 by more than the devkit allows (from
            :meth:`~teachers.data.formats.av2_submission.Av2Submission.to_parquet`).
    """
    refuse_overlap(out, {"member set": member_dir, "scenario shard set": shards},
                   "output file")
    _check_member(member_dir, AV2_PRED_STEPS, "an Argoverse 2")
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
    Av2Submission(ids, [tracks[sid] for sid in ids], np.stack(xy_parts),
                  np.concatenate(prob_parts)).to_parquet(out)
    return len(ids)


def _check_member(member_dir: Path, steps: int, kind: str) -> None:
    """Raise unless ``member_dir`` is a finished prediction set of ``steps`` future steps."""
    manifest = read_manifest(member_dir) if member_dir.is_dir() else None
    if manifest is None or manifest.get("kind") != "predictions":
        raise InputFormatError(f"{member_dir}: not a finished prediction shard set (expected "
                               "PRED/<member_id> with a manifest.json of kind predictions)")
    found = manifest.get("future_steps")
    if found != steps:
        raise HorizonMismatchError(f"{member_dir}: predicts T={found} steps, {kind} "
                                   f"submission needs T={steps}")


@dataclass(frozen=True)
class WomdTrackToPredict:
    """Where one WOMD scenario of a shard set sits in its record.

    Attributes:
        record_id: The record's ``scenario_id`` (the submission's scenario id).
        object_id: The focal track's id, the submission's ``object_id``.
    """

    record_id: str
    object_id: int


def womd_tracks_to_predict(shards: Path) -> dict[str, WomdTrackToPredict]:
    """Scenario id -> its record and track, for every scenario of a WOMD shard set, in order.

    Raises:
        InputFormatError: Not a scenario shard set, or a scenario of another dataset.
        InvalidValueError: A scenario not at 10 Hz, whose current_time_index is not 10, or
            whose focal track id is not an int32.
    """
    out: dict[str, WomdTrackToPredict] = {}
    columns = ["scenario_id", "dataset", "source_ids", "sample_rate_hz", "focal_track_id"]
    for path in shard_paths(shards):
        try:
            rows = read_shard_table(path, columns=columns).to_pydict()
        except (pa.ArrowInvalid, KeyError) as err:
            raise InputFormatError(f"{path}: not a scenario shard ({err})") from err
        for sid, dataset, ids, rate, track in zip(*(rows[c] for c in columns), strict=True):
            where = f"{path}: scenario {sid}"
            if dataset != "womd":
                raise InputFormatError(f"{where} is from dataset {dataset!r}, a WOMD "
                                       "submission needs womd scenarios")
            source_ids = json.loads(ids)
            current = source_ids.get("current_time_index")
            if current != WOMD_SUBMISSION_CURRENT_INDEX or rate != WOMD_SUBMISSION_TRACK_RATE_HZ:
                raise InvalidValueError(f"{where}: current_time_index {current} at {rate} Hz, "
                                        "a WOMD submission needs index "
                                        f"{WOMD_SUBMISSION_CURRENT_INDEX} at "
                                        f"{WOMD_SUBMISSION_TRACK_RATE_HZ:g} Hz (positions at "
                                        "steps 15, 20, ..., 90)")
            try:
                object_id = int(track)
            except (TypeError, ValueError):
                object_id = None
            if object_id is None or not -(2**31) <= object_id < 2**31:
                raise InvalidValueError(f"{where}: focal track id {track!r}, expected an int32 "
                                        "WOMD track id")
            out[sid] = WomdTrackToPredict(str(source_ids.get("scenario_id", "")), object_id)
    return out


def export_womd_submission(member_dir: Path, shards: Path, out: Path,
                           header: WomdSubmissionHeader) -> int:
    """Write a member's prediction shard set as a Waymo Open Motion challenge submission.

    Args:
        member_dir: ``PRED/<member_id>``, a finished prediction shard set of T = 80.
        shards: The WOMD scenario shard set it was predicted on; every scenario of it must be
            predicted.
        out: The serialized ``MotionChallengeSubmission`` to write (atomically).
        header: The submission's header fields.

    Returns:
        The number of (scenario, track) predictions written.

    Raises:
        OutputPathError: ``out`` is, or lies inside, ``member_dir`` or ``shards``.
        InputFormatError: Not a finished prediction set, one holding no predictions, or
            scenarios that are not WOMD ones (see :func:`womd_tracks_to_predict`).
        HorizonMismatchError: The member predicts another T than 80.
        UnknownScenarioError: A predicted scenario is not in ``shards``.
        DanglingReferenceError: A scenario of ``shards`` has no prediction.
    """
    refuse_overlap(out, {"member set": member_dir, "scenario shard set": shards},
                   "output file")
    _check_member(member_dir, WOMD_SUBMISSION_FUTURE_STEPS, "a WOMD")
    tracks = womd_tracks_to_predict(shards)
    world: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for path in shard_paths(member_dir):
        pred = read_prediction_shard(path, WOMD_SUBMISSION_FUTURE_STEPS)
        for i, sid in enumerate(pred.scenario_ids):
            if sid not in tracks:
                raise UnknownScenarioError(f"{path}: scenario {sid} is not in {shards}")
            # The top six by probability, most probable first (ties keep the member's order).
            order = np.argsort(-pred.probs[i], kind="stable")[:WOMD_SUBMISSION_MODES]
            xy = pred.pred_xy_m[i][order][:, WOMD_SUBMISSION_FUTURE_INDEX].astype(np.float64)
            world[sid] = (to_source(xy, pred.origin_xy_m[i], float(pred.rotation_rad[i])),
                          pred.probs[i][order])
    if not world:
        raise InputFormatError(f"{member_dir}: holds no predictions")
    missing = [sid for sid in tracks if sid not in world]
    if missing:
        raise DanglingReferenceError(f"{member_dir}: {len(missing)} of the {len(tracks)} "
                                     f"scenarios of {shards} have no prediction (e.g. "
                                     f"{missing[0]}), expected every track to predict")
    counts = {len(conf) for _, conf in world.values()}
    if len(counts) > 1:
        raise InputFormatError(f"{member_dir}: scenarios of {sorted(counts)} modes, expected "
                               "as many for every scenario")
    ids = list(tracks)  # shard order: records in order, their tracks to predict in order
    WomdSubmission(header, [tracks[sid].record_id for sid in ids],
                   [tracks[sid].object_id for sid in ids],
                   np.stack([world[sid][0] for sid in ids]),
                   np.stack([world[sid][1] for sid in ids])).write(out)
    return len(ids)
