"""The trainer's validation metrics: displacement metrics of a model on a feature store.

Not an integrity check (``validate()`` elsewhere is one): this scores predictions against the
store's ground truth with :func:`teachers.metrics.displacement.reported_metrics` (the metrics
``metrics.csv``, ``metrics.json`` and the ablation record); the predictions come from
:func:`teachers.models.inference.predict_store`.
"""

from __future__ import annotations

import numpy as np
import torch

from teachers.data.view.dataset import FeatureStore
from teachers.metrics.displacement import reported_metrics
from teachers.models.inference import predict_store
from teachers.models.misc import MISCModel


def metrics_of_predictions(pred_xy: np.ndarray, probs: np.ndarray,
                           store: FeatureStore) -> dict[str, float]:
    """Displacement metrics of predictions against the store's ground truth.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions of the store's scenarios, focal frame, metres.
        probs: ``[S, K]`` their mode probabilities.
        store: The feature store (``future_xy_m [S, T, 2]``, ``future_valid [S, T]``).

    Returns:
        :func:`~teachers.metrics.displacement.reported_metrics`, every value a float.
    """
    return reported_metrics(pred_xy, store.arrays["future_xy_m"], probs,
                            store.arrays["future_valid"])


def metrics_of_model(model: MISCModel, store: FeatureStore, batch_size: int = 64,
                     device: torch.device | str = "cpu") -> dict[str, float]:
    """Displacement metrics of ``model``'s predictions on ``store``.

    Args:
        model: The model, run in batches of ``batch_size`` on ``device``.
        store: The feature store.
        batch_size: Scenarios per forward pass.
        device: Where the model runs.

    Returns:
        :func:`metrics_of_predictions` of its predictions.
    """
    pred, probs = predict_store(model, store, batch_size, device)
    return metrics_of_predictions(pred, probs, store)
