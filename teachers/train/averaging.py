"""Checkpoint averaging: one model whose weights are the mean of a run's last epochs.

Stochastic weight averaging without retraining (Izmailov et al., 2018, "Averaging Weights
Leads to Wider Optima"): a finished run keeps every epoch's checkpoint
(:mod:`teachers.train.run_dir`), and the mean of the weights of its last ``K`` epochs is a
model of the same config that predicts, evaluates and clusters as ``best.pt`` does. The models
of this package hold no running statistics (no batch norm), so the mean weights need no pass
over the data afterwards; a weight set with a non-floating tensor that differs between epochs
is refused.

``K`` is chosen on val like every other choice (pipelines/studies/demo-average.yaml).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from teachers.config import differing_keys
from teachers.errors import CheckpointError
from teachers.train.checkpoint import checked_config_and_weights, load_checkpoint, save_checkpoint
from teachers.train.run_dir import epoch_checkpoints

__all__ = ["average_run", "average_weights", "averaged_name"]


def average_weights(weights: Sequence[Mapping[str, Tensor]]) -> dict[str, Tensor]:
    """The element-wise mean of weight sets of one model.

    Args:
        weights: ``M >= 1`` state dicts with the same keys, shapes and dtypes.

    Returns:
        A state dict: each floating tensor the mean of the ``M`` (summed in float64 in the
        given order, then cast back to its dtype), each other tensor the first set's (all
        ``M`` must hold the same values).

    Raises:
        ValueError: No weight sets, or sets that differ in keys, shapes, dtypes or in the
            values of a non-floating tensor, naming the key.
    """
    if not weights:
        raise ValueError("average_weights: expected at least one weight set, got none")
    first = weights[0]
    for index, other in enumerate(weights[1:], start=1):
        if set(other) != set(first):
            extra = sorted(set(other) ^ set(first))
            raise ValueError(f"weight set {index} has other keys than set 0 (e.g. {extra[0]})")
        for key, value in other.items():
            ref = first[key]
            if value.shape != ref.shape or value.dtype != ref.dtype:
                raise ValueError(f"{key}: set {index} is {value.dtype} {tuple(value.shape)}, "
                                 f"set 0 {ref.dtype} {tuple(ref.shape)}")
            if not ref.is_floating_point() and not torch.equal(value, ref):
                raise ValueError(f"{key}: a non-floating tensor that differs between the "
                                 f"weight sets (set {index} against set 0) cannot be averaged")
    out: dict[str, Tensor] = {}
    for key, ref in first.items():
        if not ref.is_floating_point():
            out[key] = ref.clone()
            continue
        total = torch.zeros(ref.shape, dtype=torch.float64)
        for state in weights:
            total += state[key].detach().to(torch.float64)
        out[key] = (total / len(weights)).to(ref.dtype)
    return out


def averaged_name(last: int) -> str:
    """The file name :func:`average_run` writes into the run directory by default."""
    return f"average-last{last}.pt"


def average_run(run_dir: Path, last: int, out: Path | None = None) -> Path:
    """Write the mean of the weights of a finished run's last ``last`` epochs.

    The epochs are the last ``last`` of the run's schedule (``optim.epochs``), so the run must
    have finished them all. The written checkpoint holds the run's config, the mean weights,
    ``averaged_epochs`` (0-based) and ``source`` (the run directory); the same epochs give the
    same bytes, so re-running after a crash rewrites the same file.

    Args:
        run_dir: A run directory of ``teachers train`` or one member of ``teachers
            ensemble-train``.
        last: Number of final epochs to average, ``>= 1``.
        out: Where to write (default ``run_dir/average-last<last>.pt``), atomically.

    Returns:
        The path written.

    Raises:
        CheckpointError: ``last`` below 1 or above the schedule, a missing epoch checkpoint
            (an unfinished run), checkpoints of other configs, or weights that do not fit
            the config or are not finite; each names the run or file.
    """
    if last < 1:
        raise CheckpointError(f"{run_dir}: expected at least 1 epoch to average, got {last}")
    found = dict(epoch_checkpoints(run_dir))
    if not found:
        raise CheckpointError(f"{run_dir}: no epoch checkpoints (checkpoints/epoch-NNN.pt); "
                              "expected a run directory of teachers train")
    last_path = found[max(found)]
    last_state = load_checkpoint(last_path)
    cfg, _ = checked_config_and_weights(last_path, last_state)
    config = last_state["config"]
    epochs = cfg.optim.epochs
    if last > epochs:
        raise CheckpointError(f"{run_dir}: {last} epochs to average, but its schedule has "
                              f"{epochs}")
    wanted = list(range(epochs - last, epochs))
    missing = [e for e in wanted if e not in found]
    if missing:
        raise CheckpointError(f"{run_dir}: epoch checkpoint(s) {missing[:5]} (0-based) missing; "
                              f"expected a finished run of {epochs} epochs "
                              "(teachers train --resume finishes it)")
    weights = []
    for epoch in wanted:
        path = found[epoch]
        state = last_state if path == last_path else load_checkpoint(path)
        differ = differing_keys(state.get("config", {}), config)
        if differ:
            raise CheckpointError(f"{path}: its config differs from the run's last epoch "
                                  f"({', '.join(differ[:5])}); expected one run's checkpoints")
        weights.append(checked_config_and_weights(path, state)[1])
    try:
        mean = average_weights(weights)
    except ValueError as err:
        raise CheckpointError(f"{run_dir}: {err}") from err
    target = out if out is not None else run_dir / averaged_name(last)
    averaged: dict[str, Any] = {"config": config, "model": mean, "averaged_epochs": wanted,
                                "source": str(run_dir)}
    save_checkpoint(target, averaged)
    return target
