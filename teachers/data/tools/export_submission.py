"""A member's predictions out, as an Argoverse 2 submission file.

``teachers predictions export MEMBER_DIR --shards SHARDS --av2-submission FILE`` writes one
member's prediction shards (a trained member's or an imported one's) in the layout of
:mod:`teachers.data.formats.av2_submission`: each prediction shard records its scenarios'
focal frames, so only the focal track ids come from the scenario shards. It works on
scenarios without a future (the Argoverse 2 test split) as on any other.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from teachers.data.formats.av2_submission import AV2_PRED_STEPS, Av2Submission
from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.predictions_arrow import read_prediction_shard
from teachers.data.formats.shards import read_manifest, shard_paths
from teachers.data.tools.export_targets import focal_tracks
from teachers.data.view.features import to_source
from teachers.errors import HorizonMismatchError, InputFormatError, UnknownScenarioError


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
    Av2Submission(ids, [tracks[sid] for sid in ids], np.stack(xy_parts),
                  np.concatenate(prob_parts)).to_parquet(out)
    return len(ids)
