"""Feature stores (and the scenarios they come from) kept in memory between commands.

The study's pipeline runs stage after stage in a few reusable worker processes
(:mod:`teachers.pipeline.worker`), and every training run and every evaluation of a study
builds the features of the same shard sets again: the NGSIM study's train split takes about
13 s to read and cut, and each run's evaluation builds val, test and test shifted by
s = 1..5. With the cache on (:func:`enable`, which the study's jobs call), a worker builds each
of them once.

A cached object is keyed by what it is made of: the shard set's path and digest
(:func:`~teachers.data.formats.shards.set_digest`, the sha256 of its manifest, so a set remade
at the same path with other content is another key), the scenario limit and the feature
config; callers add what else their object depends on. Every array of a cached store is made
read-only, so code that wrote into one would fail loudly instead of changing what the next
command reads. Off by default: a one-shot command gains nothing from it. A process started
with ``TEACHERS_STORE_CACHE=1`` in its environment starts with it on (``teachers ablate`` sets
it for its pipeline, so that every stage a worker runs, ``teachers predict`` of one member
included, finds what the worker's earlier stages built). Least recently used entries are
dropped beyond :data:`MAX_ENTRIES` objects or :data:`MAX_BYTES` of arrays.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections import OrderedDict
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from teachers.data.formats.shards import set_digest

__all__ = ["ENV_VAR", "MAX_BYTES", "MAX_ENTRIES", "cached", "clear", "enable", "enabled", "set_key",
           "shard_key"]

#: Objects kept at most (the study's worker holds train, val, test and test at 5 shifts, and
#: the per-shard stores of ``teachers predict``).
MAX_ENTRIES = 48
#: The environment variable that turns the cache on in a new process (value ``1``).
ENV_VAR = "TEACHERS_STORE_CACHE"
#: Bytes of arrays kept at most (NGSIM's train store is about 0.1 GB); an object larger than
#: this is built and returned but not kept.
MAX_BYTES = 4 * 2**30

T = TypeVar("T")

_entries: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()  # key -> (object, bytes)
_on = os.environ.get(ENV_VAR, "").strip() == "1"


def enable(on: bool = True) -> None:
    """Turn the cache on (or off, which also empties it) for this process."""
    global _on  # noqa: PLW0603 - one switch per process, as torch.set_num_threads
    _on = on
    if not on:
        clear()


def enabled() -> bool:
    """Whether :func:`cached` keeps what it builds."""
    return _on


def clear() -> None:
    """Drop every cached object."""
    _entries.clear()


def set_key(path: str | Path, limit: int, features: Any = None) -> tuple[str, str, int, str]:
    """The key of what is made from the first ``limit`` scenarios of a shard set.

    Args:
        path: The shard set.
        limit: Scenarios read (0: all).
        features: A :class:`~teachers.data.view.features.FeatureConfig` (or None for the
            scenarios themselves).

    Returns:
        ``(resolved path, set digest, limit, feature config as canonical JSON)``.
    """
    return str(Path(path).resolve()), set_digest(path) or "", int(limit), _config_key(features)


def shard_key(path: str | Path, sha256: str, features: Any) -> tuple[str, str, str, str]:
    """The key of the feature store of one scenario shard (``teachers predict``'s).

    Args:
        path: The shard file.
        sha256: Its content's sha256 (verified when the store is built from it).
        features: The :class:`~teachers.data.view.features.FeatureConfig`.
    """
    return "shard", str(Path(path).resolve()), sha256, _config_key(features)


def _config_key(features: Any) -> str:
    """A feature config as canonical JSON ("" for None)."""
    return json.dumps(features.to_dict(), sort_keys=True) if features is not None else ""


def _freeze(value: Any, depth: int = 0) -> int:
    """Make every NumPy array in ``value`` read-only, 4 levels deep.

    Arrays themselves, dataclass fields (a feature store, a scenario, its lanes) and the items
    of lists, tuples and dicts.

    Returns:
        The bytes of the arrays frozen.
    """
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
        return int(value.nbytes)
    if depth > 4:
        return 0
    if isinstance(value, dict):
        return sum(_freeze(item, depth + 1) for item in value.values())
    if isinstance(value, list | tuple):
        return sum(_freeze(item, depth + 1) for item in value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return sum(_freeze(getattr(value, field.name), depth + 1)
                   for field in dataclasses.fields(value))
    return 0


def cached(key: Hashable, build: Callable[[], T]) -> T:
    """``build()``, or what it returned for ``key`` before while the cache is on.

    Every array in what is kept is made read-only first (a feature store's, a scenario's).
    """
    if not _on:
        return build()
    if key in _entries:
        _entries.move_to_end(key)
        return _entries[key][0]
    value = build()
    size = _freeze(value)
    if size > MAX_BYTES:
        return value
    _entries[key] = (value, size)
    while len(_entries) > MAX_ENTRIES or sum(n for _, n in _entries.values()) > MAX_BYTES:
        _entries.popitem(last=False)
    return value
