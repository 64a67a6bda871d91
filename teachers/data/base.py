"""The one interface every data source adapter implements, and the conversion driver.

An adapter turns its source (files or a simulator) into :class:`~teachers.data.schema.Scenario`
objects in a deterministic order; :func:`convert` hashes its inputs, writes the shard set
atomically and resumably, and shows progress.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from teachers.data.schema import Scenario
from teachers.data.shards import ShardSetSpec, file_sha256, write_scenario_shards
from teachers.progress import track


class SourceAdapter(abc.ABC):
    """A data source: its input files, its config, and the scenarios it yields."""

    #: Short name, one of :data:`teachers.data.schema.DATASETS`.
    name: str = ""

    @abc.abstractmethod
    def input_files(self) -> list[Path]:
        """Input files in a deterministic (sorted) order; may be empty for a simulator."""

    @abc.abstractmethod
    def config(self) -> dict[str, Any]:
        """Every setting that changes the output, JSON-serialisable."""

    @abc.abstractmethod
    def scenarios(self) -> Iterator[Scenario]:
        """Yield scenarios in a deterministic order, raising named errors on bad input."""

    def input_fingerprints(self) -> dict[str, str]:
        """Input name -> sha256; a simulator overrides this with its seed and versions."""
        return {p.name: file_sha256(p) for p in self.input_files()}

    def expected_count(self) -> int | None:
        """Number of scenarios, where known in advance (for the progress bar)."""
        return None


def convert(adapter: SourceAdapter, out_dir: Path, shard_size: int = 1000,
            overwrite: bool = False) -> dict[str, Any]:
    """Run ``adapter`` and write its scenarios as a shard set under ``out_dir``.

    Args:
        adapter: The source.
        out_dir: Output directory of the shard set.
        shard_size: Scenarios per shard.
        overwrite: Replace a shard set made from other inputs or config.

    Returns:
        The manifest written.
    """
    spec = ShardSetSpec(kind="scenarios", config={"source": adapter.name, **adapter.config()},
                        inputs=adapter.input_fingerprints(), shard_size=shard_size)
    stream = track(adapter.scenarios(), f"{adapter.name} -> {out_dir}",
                   total=adapter.expected_count())
    return write_scenario_shards(stream, out_dir, spec, overwrite=overwrite)
