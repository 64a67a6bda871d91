"""Scenario shard sets: atomic Parquet shards plus a manifest keyed by what made them.

A shard set is a directory::

    out/
      shard-00000.parquet      scenarios 0 .. n-1 (SCENARIO_SCHEMA)
      shard-00001.parquet
      manifest.json            written last: schema version, config hash, input hashes,
                               package version, shard names, row counts and sha256

Every file is written to a temporary name in the same directory and renamed into place, so a
crash never leaves a partial file under a final name. While a set is being written a
``manifest.partial.json`` holds the config and input hashes; a re-run with the same inputs keeps
the shards already finished (their bytes are deterministic) and writes only the rest. A re-run
with other inputs or another config raises :class:`StaleShardsError` unless ``overwrite``.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from teachers import __version__
from teachers.data.schema import SCHEMA_VERSION, Scenario, scenarios_to_table, table_to_scenarios
from teachers.errors import (
    DuplicateIdError,
    InputFormatError,
    SchemaVersionError,
    StaleShardsError,
)

MANIFEST_NAME = "manifest.json"
PARTIAL_NAME = "manifest.partial.json"
SHARD_PATTERN = "shard-{:05d}.parquet"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as canonical, sorted, indented JSON atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_write_parquet(path: Path, table: pa.Table, **kwargs: Any) -> None:
    """Write a Parquet file atomically (temporary name in the same directory, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        kwargs.setdefault("compression", "zstd")
        pq.write_table(table, tmp, **kwargs)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def config_hash(config: Any) -> str:
    """Hex sha256 of a JSON-serialisable config in canonical form."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True)
class ShardSetSpec:
    """What a shard set is made from; two sets with equal specs hold equal bytes.

    Attributes:
        kind: What the shards hold ("scenarios", "predictions", "targets").
        config: The producing stage's config, JSON-serialisable.
        inputs: Input name -> sha256 (files) or any stable fingerprint.
        shard_size: Rows per shard.
    """

    kind: str
    config: dict[str, Any]
    inputs: dict[str, str]
    shard_size: int

    def header(self) -> dict[str, Any]:
        """The manifest fields that identify the set (no shard list)."""
        return {
            "kind": self.kind,
            "schema_version": SCHEMA_VERSION,
            "package_version": __version__,
            "config": self.config,
            "config_hash": config_hash(self.config),
            "inputs": dict(sorted(self.inputs.items())),
            "shard_size": self.shard_size,
        }


def _chunks(items: Iterable[Scenario], size: int) -> Iterator[list[Scenario]]:
    chunk: list[Scenario] = []
    for item in items:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def read_manifest(out_dir: Path) -> dict[str, Any] | None:
    """The finished manifest of a shard set, or None where the set is not complete."""
    path = out_dir / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        return dict(json.loads(path.read_text()))
    except json.JSONDecodeError as err:
        raise InputFormatError(f"{path}: manifest is not valid JSON ({err})") from err


def prepare_output(out_dir: Path, spec: ShardSetSpec, overwrite: bool) -> bool:
    """Check an output directory against ``spec`` before writing.

    Returns:
        True where a finished set with the same spec is already there (nothing to do).

    Raises:
        StaleShardsError: The directory holds a set made from other inputs or config.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    header = spec.header()
    for name in (MANIFEST_NAME, PARTIAL_NAME):
        path = out_dir / name
        if not path.exists():
            continue
        old = json.loads(path.read_text())
        old_header = {k: old.get(k) for k in header}
        if old_header == header:
            return name == MANIFEST_NAME
        if not overwrite:
            changed = sorted(k for k in header if old_header.get(k) != header[k])
            raise StaleShardsError(f"{out_dir}: holds a {old.get('kind')} shard set made with "
                                   f"other {', '.join(changed)}; pass --overwrite to replace it "
                                   "or choose another output directory")
    if overwrite:
        for stale in out_dir.glob("shard-*.parquet"):
            stale.unlink()
        (out_dir / MANIFEST_NAME).unlink(missing_ok=True)
    return False


def write_scenario_shards(
    scenarios: Iterable[Scenario],
    out_dir: Path,
    spec: ShardSetSpec,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write scenarios as shards of ``spec.shard_size`` rows, then the manifest.

    Resumable: shards that already exist under their final name from the same spec are kept.
    Scenario ids must be unique across the set.

    Args:
        scenarios: Scenarios in a deterministic order.
        out_dir: Output directory.
        spec: Identity of the set (config, inputs).
        overwrite: Replace a set made from another spec.

    Returns:
        The manifest written.
    """
    if prepare_output(out_dir, spec, overwrite):
        manifest = read_manifest(out_dir)
        assert manifest is not None
        return manifest
    atomic_write_json(out_dir / PARTIAL_NAME, spec.header())
    shards = []
    seen: set[str] = set()
    for index, chunk in enumerate(_chunks(scenarios, spec.shard_size)):
        for sc in chunk:
            if sc.scenario_id in seen:
                raise DuplicateIdError(f"{sc.source_file}: scenario id {sc.scenario_id} occurs "
                                       "twice in the shard set, expected unique ids")
            seen.add(sc.scenario_id)
        path = out_dir / SHARD_PATTERN.format(index)
        if not path.exists():
            # Dictionary encoding of the float lists costs time and saves nothing.
            atomic_write_parquet(path, scenarios_to_table(chunk),
                                 use_dictionary=["dataset", "source_file"])
        shards.append({"name": path.name, "num_rows": len(chunk), "sha256": file_sha256(path)})
    # Shards left from an earlier, longer run of the same spec cannot exist (same bytes), but a
    # set truncated by a changed input would have been refused above.
    manifest = {**spec.header(), "shards": shards, "num_rows": sum(s["num_rows"] for s in shards)}
    atomic_write_json(out_dir / MANIFEST_NAME, manifest)
    (out_dir / PARTIAL_NAME).unlink(missing_ok=True)
    return manifest


def shard_paths(path: Path) -> list[Path]:
    """The shard files of a shard set directory (from its manifest) or a single shard file.

    Raises:
        InputFormatError: The path is missing, empty or its set is unfinished.
    """
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise InputFormatError(f"{path}: no such shard file or directory")
    manifest = read_manifest(path)
    if manifest is None:
        unfinished = (path / PARTIAL_NAME).exists()
        partial = " (an unfinished write: re-run the stage)" if unfinished else ""
        raise InputFormatError(f"{path}: no {MANIFEST_NAME}, not a finished shard set{partial}")
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise SchemaVersionError(f"{path / MANIFEST_NAME}: schema version "
                                 f"{manifest.get('schema_version')}, this package reads "
                                 f"{SCHEMA_VERSION}")
    paths = [path / s["name"] for s in manifest["shards"]]
    for p in paths:
        if not p.exists():
            raise InputFormatError(f"{p}: listed in {path / MANIFEST_NAME} but missing")
    return paths


def read_shard_table(path: Path) -> pa.Table:
    """Read one shard file, naming the file in any error."""
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: not a readable Parquet file ({err})") from err


def iter_scenarios(path: Path) -> Iterator[Scenario]:
    """Yield every scenario of a shard set directory or a shard file, in order.

    Raises:
        DuplicateIdError: A scenario id occurs twice (the writer never writes such a set).
    """
    seen: set[str] = set()
    for shard in shard_paths(path):
        for sc in table_to_scenarios(read_shard_table(shard), where=str(shard)):
            if sc.scenario_id in seen:
                raise DuplicateIdError(f"{shard}: scenario id {sc.scenario_id} occurs twice in "
                                       f"the shard set {path}, expected unique ids")
            seen.add(sc.scenario_id)
            yield sc


def load_scenarios(path: Path) -> list[Scenario]:
    """All scenarios of a shard set (small sets only; use :func:`iter_scenarios` otherwise)."""
    return list(iter_scenarios(path))
