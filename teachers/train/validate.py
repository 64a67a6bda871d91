"""Validation metrics of the trainer: displacement metrics of a model on a feature store.

The numbers come from the pure metric functions of :mod:`teachers.metrics.displacement`; the
predictions from :func:`teachers.models.inference.predict_store`.
"""

from __future__ import annotations

import numpy as np
import torch

from teachers.data.view.dataset import FeatureStore
from teachers.metrics.displacement import reported_top_ks, summarize
from teachers.models.inference import predict_store
from teachers.models.misc import MISCModel


def displacement_metrics(pred_xy: np.ndarray, probs: np.ndarray,
                         store: FeatureStore) -> dict[str, float]:
    """Displacement metrics of predictions against the store's ground truth."""
    gt = store.arrays["future_xy_m"].astype(np.float64)
    valid = store.arrays["future_valid"]
    top_ks = reported_top_ks(pred_xy.shape[1])
    metrics = summarize(pred_xy.astype(np.float64), gt, probs.astype(np.float64), valid,
                        top_ks=top_ks)
    return {k: float(v) for k, v in metrics.items()}


def evaluate_store(model: MISCModel, store: FeatureStore, batch_size: int = 64,
                   device: torch.device | str = "cpu") -> dict[str, float]:
    """Displacement metrics of ``model`` on ``store``."""
    pred, probs = predict_store(model, store, batch_size, device)
    return displacement_metrics(pred, probs, store)
