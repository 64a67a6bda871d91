"""Inference: a forecaster's predictions for every scenario of a feature store.

Used by every stage that runs a model (``predict``, ``evaluate``, validation during training,
the ablation's evaluations, ``plot``); it knows models and features, nothing of stages.
"""

from __future__ import annotations

import numpy as np
import torch

from teachers.data.dataset import FeatureStore, collate_indices
from teachers.data.features import FeatureConfig
from teachers.data.predictions import Predictions
from teachers.errors import ConfigError
from teachers.models.misc import MISCModel


@torch.no_grad()
def predict_store(model: MISCModel, store: FeatureStore, batch_size: int = 64,
                  device: torch.device | str = "cpu", window: str = "ref",
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Predictions of ``model`` for every scenario of ``store``, in the focal agent frame.

    Args:
        model: The forecaster (put in eval mode here, restored after).
        store: Scenario features.
        batch_size: Scenarios per forward pass.
        device: Where to run.
        window: ``"ref"`` (reference window) or ``"shift"`` (window shifted by the store's s).

    Returns:
        ``pred_xy [S, K, T, 2]`` float32 metres and ``probs [S, K]`` float32 summing to 1.
    """
    was_training = model.training
    model.eval()
    preds, probs = [], []
    for start in range(0, len(store), batch_size):
        idx = np.arange(start, min(start + batch_size, len(store)))
        batch = {k: v.to(device) for k, v in collate_indices(store, idx).items()}
        out = model(batch, window=window)
        preds.append(out["traj_xy"].float().cpu().numpy())
        probs.append(torch.softmax(out["scores"].float(), dim=-1).cpu().numpy())
    model.train(was_training)
    if not preds:
        k, t = model.config.num_modes, model.config.future_steps
        return np.zeros((0, k, t, 2), np.float32), np.zeros((0, k), np.float32)
    return np.concatenate(preds), np.concatenate(probs)



def predict_features(model: MISCModel, features: FeatureConfig, store: FeatureStore,
                     member_id: str, batch_size: int = 64,
                     device: torch.device | str = "cpu") -> Predictions:
    """A member's predictions of the reference window of the scenarios in ``store``.

    Args:
        model: The member's forecaster.
        features: The feature config it was trained with.
        store: Features built with ``features``, in scenario order.
        member_id: The member, for the result and messages.
        batch_size: Scenarios per forward pass.
        device: Where the forward passes run.

    Returns:
        ``pred_xy_m [S, K, T, 2]`` in each scenario's focal agent frame, softmax ``probs
        [S, K]``, and the frames' origins and rotations.

    Raises:
        ConfigError: ``store`` was built with another feature config.
    """
    if store.config != features:
        raise ConfigError(f"member {member_id}: features built with {store.config}, the "
                          f"model expects {features}")
    if not len(store):
        k, t = model.config.num_modes, model.config.future_steps
        return Predictions(member_id, [], np.zeros((0, k, t, 2), np.float32),
                                 np.zeros((0, k), np.float32), np.zeros((0, 2)), np.zeros(0))
    pred_xy, probs = predict_store(model, store, batch_size=batch_size, device=device,
                                   window="ref")
    return Predictions(member_id, list(store.scenario_ids), pred_xy, probs,
                             store.arrays["origin_xy_m"].astype(np.float64),
                             store.arrays["rotation_rad"].astype(np.float64))
