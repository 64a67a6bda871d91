"""Inference: a forecaster's predictions for every scenario of a feature store.

Used by every stage that runs a model (``predict``, ``evaluate``, validation during training,
the ablation's evaluations, ``plot``); it knows models and features, nothing of stages.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor
from torch.func import functional_call, stack_module_state, vmap
from torch.nn.attention import SDPBackend, sdpa_kernel

from teachers.data.formats.predictions import Predictions
from teachers.data.view.dataset import FeatureStore, collate_indices
from teachers.data.view.features import FeatureConfig
from teachers.errors import ConfigError
from teachers.models.devices import autocast
from teachers.models.misc import MISCModel


@torch.no_grad()
def predict_store(model: MISCModel, store: FeatureStore, batch_size: int = 64,
                  device: torch.device | str = "cpu", window: str = "ref", amp: bool = False,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Predictions of ``model`` for every scenario of ``store``, in the focal agent frame.

    Args:
        model: The forecaster (put in eval mode here, restored after).
        store: Scenario features.
        batch_size: Scenarios per forward pass.
        device: Where to run.
        window: ``"ref"`` (reference window) or ``"shift"`` (window shifted by the store's s).
        amp: bfloat16 autocast (:func:`~teachers.models.devices.autocast`: CUDA, or a CPU
            with native bfloat16); outputs are float32 either way.

    Returns:
        ``pred_xy [S, K, T, 2]`` float32 metres and ``probs [S, K]`` float32 summing to 1.
    """
    was_training = model.training
    model.eval()
    preds, probs = [], []
    for start in range(0, len(store), batch_size):
        idx = np.arange(start, min(start + batch_size, len(store)))
        batch = {k: v.to(device) for k, v in collate_indices(store, idx).items()}
        with autocast(device, amp):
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
                     device: torch.device | str = "cpu", amp: bool = False) -> Predictions:
    """A member's predictions of the reference window of the scenarios in ``store``.

    Args:
        model: The member's forecaster.
        features: The feature config it was trained with.
        store: Features built with ``features``, in scenario order.
        member_id: The member, for the result and messages.
        batch_size: Scenarios per forward pass.
        device: Where the forward passes run.
        amp: bfloat16 autocast (CUDA, or a CPU with native bfloat16).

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
                                   window="ref", amp=amp)
    return Predictions(member_id, list(store.scenario_ids), pred_xy, probs,
                             store.arrays["origin_xy_m"].astype(np.float64),
                             store.arrays["rotation_rad"].astype(np.float64))


@torch.no_grad()
def predict_store_batched(models: Sequence[MISCModel], store: FeatureStore,
                          batch_size: int = 64, device: torch.device | str = "cpu",
                          window: str = "ref", amp: bool = False,
                          ) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`predict_store` of several models of one architecture, one forward per batch.

    The members' parameters and buffers are stacked (:func:`torch.func.stack_module_state`)
    and one :func:`torch.func.vmap` of :func:`torch.func.functional_call` predicts every
    member from the same collated batch. The vmapped kernels sum in another order than a
    single model's, so results agree with :func:`predict_store` to float rounding, not bytes.

    Args:
        models: The members' forecasters, all built from one :class:`ModelConfig`, on
            ``device``.
        store: Scenario features.
        batch_size: Scenarios per forward pass.
        device: Where to run.
        window: ``"ref"`` or ``"shift"``.
        amp: bfloat16 autocast (CUDA, or a CPU with native bfloat16).

    Returns:
        One ``(pred_xy [S, K, T, 2], probs [S, K])`` float32 pair per model, in order.

    Raises:
        ConfigError: The models do not share one architecture.
    """
    configs = {m.config for m in models}
    if len(configs) != 1:
        raise ConfigError(f"batched prediction needs one model architecture, got {len(configs)}")
    params, buffers = stack_module_state(list(models))
    # A shell of the architecture: functional_call swaps in each member's tensors.
    shell = copy.deepcopy(models[0]).to("meta").eval()

    def one(member_params: dict[str, Tensor], member_buffers: dict[str, Tensor],
            batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        out = functional_call(shell, (member_params, member_buffers), (batch,),
                              {"window": window})
        return out["traj_xy"], out["scores"]

    preds: list[list[np.ndarray]] = [[] for _ in models]
    probs: list[list[np.ndarray]] = [[] for _ in models]
    # Neither the fused attention kernel nor nn.MultiheadAttention's inference fast path has
    # a batching rule (vmap would loop over the members).
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        for start in range(0, len(store), batch_size):
            idx = np.arange(start, min(start + batch_size, len(store)))
            batch = {k: v.to(device) for k, v in collate_indices(store, idx).items()}
            with sdpa_kernel(SDPBackend.MATH), autocast(device, amp):
                traj, scores = vmap(one, in_dims=(0, 0, None))(params, buffers, batch)
            traj_np = traj.float().cpu().numpy()
            probs_np = torch.softmax(scores.float(), dim=-1).cpu().numpy()
            for n in range(len(models)):
                preds[n].append(traj_np[n])
                probs[n].append(probs_np[n])
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    if not len(store):
        k, t = models[0].config.num_modes, models[0].config.future_steps
        return [(np.zeros((0, k, t, 2), np.float32), np.zeros((0, k), np.float32))
                for _ in models]
    return [(np.concatenate(p), np.concatenate(q)) for p, q in zip(preds, probs, strict=True)]

