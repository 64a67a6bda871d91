"""Overlays for scenario plots: members' modes, teacher targets and a student's prediction."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from teachers.data.formats.paths import check_utf8_path
from teachers.data.formats.scenario import Scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig, to_source
from teachers.errors import PredictionShardError


def _source(xy: np.ndarray, origin: np.ndarray, rotation: float) -> np.ndarray:
    return to_source(np.asarray(xy, np.float64), origin, rotation)


def teacher_overlays(scenario: Scenario, predictions: Path | None, targets: Path | None,
                     checkpoint: Path | None) -> dict[str, Any]:
    """Overlay arrays for :func:`teachers.data.tools.summary.plot_scenario`, in the source frame.

    Args:
        scenario: The scenario drawn.
        predictions: Prediction directory with one sub-directory per member, or None.
        targets: Teacher-target shard set, or None.
        checkpoint: Student checkpoint, or None.
    """
    from teachers.data.formats.predictions_arrow import read_prediction_shard
    from teachers.data.formats.shards import shard_paths
    from teachers.data.formats.targets_arrow import load_targets, num_targets_of

    extra: dict[str, Any] = {}
    features = FeatureConfig(future_steps=min(30, scenario.future_steps),
                             history_steps=min(20, scenario.history_steps))
    store = None
    if checkpoint is not None:
        from teachers.models.inference import predict_store
        from teachers.train.checkpoint import model_from_checkpoint

        model, cfg = model_from_checkpoint(checkpoint)
        features = cfg.features
        store = build_feature_store([scenario], features, total=1)
        pred, probs = predict_store(model, store)
        origin, rot = store.arrays["origin_xy_m"][0], float(store.arrays["rotation_rad"][0])
        extra["pred_xy"] = _source(pred[0], origin, rot)
        extra["pred_prob"] = probs[0]
    if store is None:
        store = build_feature_store([scenario], features, total=1)
    origin, rot = store.arrays["origin_xy_m"][0], float(store.arrays["rotation_rad"][0])
    if predictions is not None:
        members = []
        for member_dir in sorted(p for p in predictions.iterdir() if p.is_dir()):
            check_utf8_path(member_dir, "member folder")
            for shard in shard_paths(member_dir):
                pred_set = read_prediction_shard(shard, features.future_steps)
                if scenario.scenario_id in pred_set.scenario_ids:
                    i = pred_set.scenario_ids.index(scenario.scenario_id)
                    members.append(_source(pred_set.pred_xy_m[i], origin, rot))
                    break
        if not members:
            raise PredictionShardError(f"{predictions}: no member predicted scenario "
                                       f"{scenario.scenario_id}")
        extra["members_xy"] = np.stack(members)
    if targets is not None:
        found = load_targets(targets, [scenario.scenario_id], features.future_steps,
                             num_targets_of(targets))
        mask = found.teacher_mask[0]
        extra["teacher_xy_m"] = _source(found.teacher_xy_m[0][mask], origin, rot)
        extra["teacher_conf"] = found.teacher_conf[0][mask]
    return extra
