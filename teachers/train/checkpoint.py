"""Atomic checkpoints of a training run: write, read (refusing code), rebuild the model.

Checkpoints hold tensors and plain data only (dicts, lists, strings, numbers: the config is
stored as plain data) and are read with ``torch.load(..., weights_only=True)``: a shared file
whose pickle would call anything else (``os.system``, a class constructor) is refused with a
:class:`~teachers.errors.CheckpointError` before any of it runs.

Where a run keeps them: :mod:`teachers.train.run_dir`.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import torch

from teachers.config import differing_keys
from teachers.data.formats.shards import atomic_write_bytes
from teachers.errors import CheckpointError, ConfigError
from teachers.models.misc import MISCModel
from teachers.train.config import TrainConfig, train_config_from_dict


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Serialise ``state`` with torch.save into a temporary file, then rename."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint on the CPU, naming the file in any error.

    Raises:
        CheckpointError: Missing, truncated or not a teachers checkpoint, or a file that holds
            more than tensors and plain data (refused unread: its pickle could run code).
    """
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path}: refused: it holds objects other than tensors and plain data, which a "
            f"teachers checkpoint never does, and loading it could run code ({err})") from err
    except Exception as err:  # torch raises many types for a damaged file; re-raised named.
        raise CheckpointError(f"{path}: not a readable checkpoint ({err})") from err
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise CheckpointError(f"{path}: not a teachers checkpoint (no model/config entries)")
    return state


def legacy_config(values: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's config dict with the defaults of the version that wrote it filled in.

    Checkpoints written before ``model.scorer`` existed scored modes with the linear layer;
    their configs lack the key, and today's default (``joint``) would not fit their weights.
    """
    model = dict(values.get("model", {}))
    if "scorer" in model:
        return values
    model["scorer"] = "linear"
    return {**values, "model": model}


def check_weights_fit(path: Path, cfg: TrainConfig, weights: dict[str, Any]) -> None:
    """Refuse weights that do not fit the model of ``cfg``, before that model is built.

    The model is laid out on torch's ``meta`` device (shapes only, nothing allocated), so a
    config asking for a model of 160 GB is refused by its shapes instead of exhausting memory.

    Raises:
        CheckpointError: A missing, unexpected or differently shaped tensor, naming it.
    """
    with torch.device("meta"):
        expected = {k: tuple(v.shape) for k, v in MISCModel(cfg.model).state_dict().items()}
    got = {k: tuple(v.shape) for k, v in weights.items() if isinstance(v, torch.Tensor)}
    missing = sorted(set(expected) - set(got))
    unexpected = sorted(set(got) - set(expected))
    wrong = sorted(k for k in set(expected) & set(got) if expected[k] != got[k])
    if missing or unexpected or wrong:
        first = wrong[0] if wrong else None
        detail = (f"{first}: {got[first]} in the file, {expected[first]} for the config"
                  if first else f"missing {missing[:3]}, unexpected {unexpected[:3]}")
        raise CheckpointError(f"{path}: weights do not fit the model of its config "
                              f"({len(missing)} missing, {len(unexpected)} unexpected, "
                              f"{len(wrong)} of another shape; e.g. {detail})")


def check_weights_finite(path: Path, weights: dict[str, Any]) -> None:
    """Refuse weights holding NaN or an infinity, naming the file and the first such tensor.

    Raises:
        CheckpointError: A floating-point tensor with a non-finite value.
    """
    bad = [k for k, v in weights.items() if isinstance(v, torch.Tensor)
           and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: {len(bad)} weight tensor(s) hold NaN or inf (first: "
                              f"{bad[0]}); expected finite weights (a run that diverged?)")


def _mappings(path: Path, state: dict[str, Any]) -> None:
    """Refuse a checkpoint whose ``config`` or ``model`` entry is not a mapping."""
    if not isinstance(state.get("config"), dict) or not isinstance(state.get("model"), dict):
        raise CheckpointError(f"{path}: expected a mapping 'config' and a mapping 'model' of "
                              f"weights, got {type(state.get('config')).__name__} and "
                              f"{type(state.get('model')).__name__}")


def check_resumable(path: Path, state: dict[str, Any], cfg: TrainConfig) -> None:
    """Refuse an epoch checkpoint that a run of ``cfg`` cannot go on from, naming the file.

    It must hold the run's exact config (as its ``config.json`` does), weights that fit
    ``cfg``'s model and are finite, an optimizer state, a history list and a best score.

    Raises:
        CheckpointError: Any of those missing, of another type or another value.
    """
    _mappings(path, state)
    differ = differing_keys(state["config"], cfg.to_dict())
    if differ:
        raise CheckpointError(f"{path}: its config is not its run's config (differ: "
                              f"{', '.join(differ[:5])}); expected the checkpoint of this run")
    check_weights_fit(path, cfg, state["model"])
    check_weights_finite(path, state["model"])
    kinds: dict[str, tuple[type, ...]] = {"optimizer": (dict,), "history": (list,),
                                          "best": (int, float)}
    for key, kind in kinds.items():
        if not isinstance(state.get(key), kind) or isinstance(state.get(key), bool):
            raise CheckpointError(f"{path}: expected an entry {key!r} of type "
                                  f"{' or '.join(k.__name__ for k in kind)}, got "
                                  f"{type(state.get(key)).__name__}")


def checked_config_and_weights(path: Path, state: dict[str, Any],
                               ) -> tuple[TrainConfig, dict[str, Any]]:
    """The training config and the weights of a loaded checkpoint, checked to fit each other.

    Raises:
        CheckpointError: ``config`` or ``model`` not a mapping, a config that is not a
            training config, weights that do not fit its model, or non-finite weights.
    """
    _mappings(path, state)
    try:
        cfg = train_config_from_dict(legacy_config(state["config"]))
    except ConfigError as err:
        raise CheckpointError(f"{path}: its config is not a training config ({err})") from err
    check_weights_fit(path, cfg, state["model"])
    check_weights_finite(path, state["model"])
    return cfg, state["model"]


def model_from_checkpoint(path: Path, device: torch.device | str = "cpu",
                          ) -> tuple[MISCModel, TrainConfig]:
    """Rebuild the model and its training config from a checkpoint.

    Raises:
        CheckpointError: Unreadable, refused (see the module docstring), weights that do
            not fit the model of its config, or non-finite weights.
    """
    state = load_checkpoint(path)
    cfg, weights = checked_config_and_weights(path, state)
    model = MISCModel(cfg.model)
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not fit the model of its config ({err})") \
            from err
    return model.to(device).eval(), cfg


