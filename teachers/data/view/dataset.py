"""Scenario features stacked into tensors, a torch Dataset over them, collate and augmentation.

Features are computed once per scenario (:func:`build_feature_store`) and kept as stacked arrays
``[S, ...]``; a batch is an index into them, trimmed to the agents and lanes actually used.
Augmentation (random flip about the x axis with p=0.5, global scaling in [0.8, 1.25], as in the
paper's experimental details) is applied to whole batches in torch.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from teachers.data.formats.scenario import Scenario
from teachers.data.view.features import FeatureConfig, scenario_features
from teachers.progress import track

#: Keys holding xy coordinates in metres, which flips and scaling act on.
XY_KEYS = ("agent_xy_m", "shift_agent_xy_m", "lane_xy_m", "future_xy_m", "shift_future_xy_m",
           "teacher_xy_m")
_AGENT_KEYS = ("agent_xy_m", "agent_valid", "agent_type", "shift_agent_xy_m", "shift_agent_valid")
_LANE_KEYS = ("lane_xy_m", "lane_valid", "lane_is_intersection")


@dataclass(frozen=True, eq=False)
class FeatureStore:
    """Stacked features of ``S`` scenarios.

    Attributes:
        scenario_ids: ``S`` scenario ids, in order.
        arrays: Feature name -> ``[S, ...]`` array (names as in :mod:`teachers.data.view.features`).
        config: The feature config that made them.
    """

    scenario_ids: list[str]
    arrays: dict[str, np.ndarray]
    config: FeatureConfig

    def __len__(self) -> int:
        return len(self.scenario_ids)


def build_feature_store(scenarios: Iterable[Scenario], cfg: FeatureConfig,
                        total: int | None = None) -> FeatureStore:
    """Compute and stack the features of every scenario (with a progress bar)."""
    ids: list[str] = []
    rows: list[dict[str, np.ndarray]] = []
    for sc in track(scenarios, "features", total=total):
        ids.append(sc.scenario_id)
        rows.append(scenario_features(sc, cfg))
    if not rows:
        return FeatureStore([], {}, cfg)
    arrays = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
    return FeatureStore(ids, arrays, cfg)


def collate_indices(store: FeatureStore, indices: np.ndarray) -> dict[str, torch.Tensor]:
    """Batch of the given scenarios, trimmed to the agents and lanes any of them uses.

    Returns:
        Feature name -> tensor with a leading batch dimension ``B = len(indices)``.
    """
    batch = {key: torch.from_numpy(np.ascontiguousarray(arr[indices]))
             for key, arr in store.arrays.items()}
    used_agents = int(batch["agent_valid"].any(dim=2).any(dim=0).nonzero().max()) + 1
    lane_used = batch["lane_valid"].any(dim=2).any(dim=0).nonzero()
    used_lanes = int(lane_used.max()) + 1 if len(lane_used) else 1
    for key in _AGENT_KEYS:
        batch[key] = batch[key][:, :used_agents]
    for key in _LANE_KEYS:
        batch[key] = batch[key][:, :used_lanes]
    batch["index"] = torch.from_numpy(np.asarray(indices, np.int64))
    return batch


class FeatureDataset(Dataset[int]):
    """A torch Dataset of scenario indices; pair it with :class:`FeatureCollate`."""

    def __init__(self, store: FeatureStore) -> None:
        self.store = store

    def __len__(self) -> int:
        return len(self.store)

    def __getitem__(self, index: int) -> int:
        return index


class FeatureCollate:
    """Collate function turning a list of indices into a batch (picklable for workers)."""

    def __init__(self, store: FeatureStore) -> None:
        self.store = store

    def __call__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        """Collate the scenarios at ``indices``."""
        return collate_indices(self.store, np.asarray(indices, np.int64))


def augment_batch(batch: dict[str, torch.Tensor], generator: torch.Generator,
                  flip_prob: float = 0.5, scale_range: tuple[float, float] = (0.8, 1.25),
                  ) -> dict[str, torch.Tensor]:
    """Random flip about the frame's x axis and global scaling, per scenario.

    Args:
        batch: A collated batch; its xy tensors (:data:`XY_KEYS`) are ``[B, ...,  2]``.
        generator: Source of randomness (seeded by the trainer).
        flip_prob: Probability of mirroring a scenario (y -> -y).
        scale_range: Inclusive range of the uniform scale factor.

    Returns:
        A new batch dict; inputs are not modified.
    """
    size = batch["agent_xy_m"].shape[0]
    flip = torch.rand(size, generator=generator) < flip_prob
    lo, hi = scale_range
    scale = lo + (hi - lo) * torch.rand(size, generator=generator)
    factor = torch.stack([scale, torch.where(flip, -scale, scale)], dim=1)  # [B, 2]
    out = dict(batch)
    for key in XY_KEYS:
        if key in batch:
            view = factor.view(size, *([1] * (batch[key].dim() - 2)), 2)
            out[key] = batch[key] * view
    return out
