"""Scenario shard sets: atomic Parquet shards plus a manifest keyed by what made them.

A shard set is a directory::

    out/
      shard-00000.parquet      scenarios 0 .. n-1 (SCENARIO_SCHEMA)
      shard-00001.parquet
      manifest.json            written last: schema version, config hash, input hashes,
                               package version, shard names, row counts and sha256,
                               the scenarios' rate and window (steps and seconds)

Every file is written to a temporary name in the same directory and renamed into place, so a
crash never leaves a partial file under a final name. While a set is being written a
``manifest.partial.json`` holds the config and input hashes; a re-run with the same inputs keeps
the shards already finished (their bytes are deterministic) and writes only the rest. A re-run
with other inputs or another config raises :class:`StaleShardsError` unless ``overwrite``.

Files get the mode the process umask gives new files (``0666 & ~umask``, as ``open`` would),
not the ``0600`` of a bare temporary file, so a shared data directory stays readable. Hidden
``.*.tmp`` files that a killed writer left behind are removed when the next writer of the same
set starts. A manifest is checked when read: a ``shards`` list of plain file names inside the
set (no ``..``, no separators) with integer row counts; :func:`shard_paths` also checks each
shard's row count against its Parquet footer.

Shards are checked against the manifest when read. The manifest records each shard's
``size_bytes`` and ``sha256``; before anything opens a listed shard, it must resolve inside the
set's folder (a symbolic link out of the set is refused), be a regular file (a FIFO or device
is refused, so a read cannot block on one) and have the recorded size (:func:`shard_paths` does
this for every shard before it reads their footers). :func:`read_shard_table`, which every
reader of rows uses (scenarios, predictions, targets), reads the file's bytes once and parses
the table from those bytes while a second thread hashes them, so verification costs no second
read and overlaps the parse (``bench/bench_shard_verify.py`` measures it). A difference raises
:class:`ShardIntegrityError` naming the shard and both sizes and digests. Sets written before
sizes were recorded are checked by their sha256 alone; a hand-written manifest that records
neither (``num_rows`` only) gets the checks above but no digest check. A shard file read on
its own is checked against the manifest beside it where that lists it. Footer-only reads (a
schema, the key-value metadata) are not hashed: they follow :func:`shard_paths`' checks and
precede a verified read of the rows.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import stat
import tempfile
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from teachers import __version__
from teachers.data.formats.scenario import Scenario
from teachers.data.formats.scenario_arrow import (
    SCHEMA_VERSION,
    scenarios_to_table,
    table_to_scenarios,
)
from teachers.errors import (
    DuplicateIdError,
    InputFormatError,
    OutputPathError,
    SchemaVersionError,
    ShardIntegrityError,
    StaleShardsError,
)

MANIFEST_NAME = "manifest.json"
PARTIAL_NAME = "manifest.partial.json"
SHARD_PATTERN = "shard-{:05d}.parquet"
#: Bytes read (and hashed) at a time.
READ_BLOCK = 1 << 20
_SHA256_HEX = frozenset("0123456789abcdef")

log = logging.getLogger(__name__)


def _new_file_mode() -> int:
    """``0o666 & ~umask``: the mode ``open`` gives a new file under the current umask."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def make_output_dir(path: Path) -> None:
    """``mkdir -p`` naming the path in a named error (below a file, no permission, ...).

    Raises:
        OutputPathError: The directory cannot be created.
    """
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError as err:
        raise OutputPathError(f"{path}: cannot create the output directory: {err.filename} "
                              "exists and is not a directory") from err
    except NotADirectoryError as err:
        raise OutputPathError(f"{path}: cannot create the output directory: a part of the "
                              "path is a regular file, expected directories") from err
    except OSError as err:
        raise OutputPathError(f"{path}: cannot create the output directory "
                              f"({err.strerror or err})") from err


def _temp_file(path: Path) -> tuple[int, str]:
    """A hidden temporary file beside ``path`` (``.NAME.XXXX.tmp``), as ``(fd, name)``."""
    make_output_dir(path.parent)
    try:
        return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise OutputPathError(f"{path}: cannot write in {path.parent} "
                              f"({err.strerror or err})") from err


def remove_stale_temp_files(out_dir: Path) -> list[Path]:
    """Delete the hidden ``.*.tmp`` files a killed writer left in ``out_dir``; return them."""
    removed = []
    if out_dir.is_dir():
        for tmp in sorted(out_dir.glob(".*.tmp")):
            if tmp.is_file():
                tmp.unlink(missing_ok=True)
                removed.append(tmp)
    return removed


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename."""
    fd, tmp = _temp_file(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, _new_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as canonical, sorted, indented JSON atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_write_parquet(path: Path, table: pa.Table, **kwargs: Any) -> None:
    """Write a Parquet file atomically (temporary name in the same directory, then rename)."""
    fd, tmp = _temp_file(path)
    os.close(fd)
    try:
        kwargs.setdefault("compression", "zstd")
        pq.write_table(table, tmp, **kwargs)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, _new_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    return file_size_and_sha256(path)[1]


def file_size_and_sha256(path: Path) -> tuple[int, str]:
    """A file's size in bytes and hex sha256, in one pass."""
    digest = hashlib.sha256()
    size = 0
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(READ_BLOCK), b""):
            digest.update(block)
            size += len(block)
    return size, digest.hexdigest()


def naming_file(path: str | Path) -> Path | None:
    """The file that names a shard set (its manifest) or a single file (None: none there)."""
    if not str(path):
        return None
    where = Path(path)
    file = where / MANIFEST_NAME if where.is_dir() else where
    return file if file.is_file() else None


def set_digest(path: str | Path) -> str | None:
    """sha256 naming a shard set (of its manifest) or a single file (None: nothing there).

    A manifest holds its shards' sha256, so shards remade with other content at the same path
    get another digest, and shards remade with the same bytes the same one.
    """
    file = naming_file(path)
    return file_sha256(file) if file is not None else None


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
    """The finished manifest of a shard set, or None where the set is not complete.

    Raises:
        InputFormatError: The manifest is not valid JSON, lacks its ``shards`` list, or names
            a shard outside the set or without an integer row count.
    """
    path = out_dir / MANIFEST_NAME
    if not path.exists():
        return None
    manifest = _read_json_file(path)
    check_manifest(manifest, path)
    return manifest


def _read_json_file(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputFormatError(f"{path}: manifest is not valid JSON ({err}); a truncated "
                               "write? re-run the stage with --overwrite") from err
    except UnicodeDecodeError as err:
        raise InputFormatError(f"{path}: manifest is not UTF-8 text ({err})") from err
    except RecursionError as err:
        raise InputFormatError(f"{path}: manifest nests too deeply to be a manifest (a "
                               "shard set's manifest is a few levels deep)") from err
    if not isinstance(data, dict):
        raise InputFormatError(f"{path}: manifest is a JSON {type(data).__name__}, expected "
                               "an object")
    return data


def shard_size_of(manifest: dict[str, Any], where: str) -> int:
    """The ``shard_size`` a finished manifest records (scenarios per shard).

    Raises:
        InputFormatError: Missing or not an integer >= 1, naming ``where``.
    """
    size = manifest.get("shard_size")
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise InputFormatError(f"{where}: manifest has shard_size={size!r}, expected an "
                               "integer >= 1 (scenarios per shard); written by hand?")
    return size


def check_manifest(manifest: dict[str, Any], path: Path) -> None:
    """Check the shard list of a finished manifest (see the module docstring).

    Raises:
        InputFormatError: Naming the manifest and the offending entry.
    """
    size = manifest.get("shard_size")
    if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
        raise InputFormatError(f"{path}: manifest has shard_size={size!r}, expected an integer "
                               ">= 1 (scenarios per shard)")
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise InputFormatError(f"{path}: manifest has no 'shards' list (got "
                               f"{type(shards).__name__}), expected one entry per shard file")
    for i, entry in enumerate(shards):
        name = entry.get("name") if isinstance(entry, dict) else None
        if not isinstance(name, str) or not name or name in (".", "..") or \
                Path(name).name != name or "\\" in name:
            raise InputFormatError(f"{path}: shards[{i}] names {name!r}, expected a plain file "
                                   "name inside the shard set (no directories, no '..')")
        rows = entry.get("num_rows")
        if isinstance(rows, bool) or not isinstance(rows, int) or rows < 0:
            raise InputFormatError(f"{path}: shards[{i}] ({name}) has num_rows={rows!r}, "
                                   "expected an integer >= 0")
        size = entry.get("size_bytes")
        if size is not None and (isinstance(size, bool) or not isinstance(size, int) or
                                 size < 0):
            raise InputFormatError(f"{path}: shards[{i}] ({name}) has size_bytes={size!r}, "
                                   "expected an integer >= 0")
        sha = entry.get("sha256")
        if sha is not None and (not isinstance(sha, str) or len(sha) != 64 or
                                not set(sha) <= _SHA256_HEX):
            raise InputFormatError(f"{path}: shards[{i}] ({name}) has sha256={sha!r}, "
                                   "expected 64 lower-case hex digits")


def prepare_output(out_dir: Path, spec: ShardSetSpec, overwrite: bool) -> bool:
    """Check an output directory against ``spec`` before writing.

    Returns:
        True where a finished set with the same spec is already there (nothing to do).

    Raises:
        StaleShardsError: The directory holds a set made from other inputs or config.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputPathError(f"{out_dir}: is a regular file, expected an output directory")
    make_output_dir(out_dir)
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise OutputPathError(f"{out_dir}: the output directory is not writable")
    remove_stale_temp_files(out_dir)
    header = spec.header()
    for name in (MANIFEST_NAME, PARTIAL_NAME):
        path = out_dir / name
        if not path.exists():
            continue
        try:
            old = _read_json_file(path)
        except InputFormatError:
            if not overwrite:
                raise
            path.unlink()
            continue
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


class ShardSetWriter:
    """The one resumable writer of a shard set, used by every stage (see the module docstring).

    The steps, in order::

        writer = ShardSetWriter(out_dir, spec, overwrite)
        manifest = writer.prepare()          # a finished, verified set of this spec: done
        for name in writer.missing(names):   # shards not yet under their final name
            write(writer.path(name))         # any atomic writer of this module
        manifest = writer.finish(entries, **fields)

    :meth:`prepare` refuses shard files with neither manifest nor partial manifest beside
    them (made by what?) unless ``overwrite``, refuses a set of another spec unless
    ``overwrite``, and checks a finished set's shards against their recorded sha256
    (:meth:`verify`), deleting any that differ so they are written again. :meth:`finish`
    records each shard's sha256 and the total ``num_rows``, writes ``manifest.json`` and
    removes the partial manifest.

    Attributes:
        out_dir: The shard set directory.
        spec: What the set is made from.
        overwrite: Replace a set made from another spec (or foreign shards).
    """

    def __init__(self, out_dir: Path, spec: ShardSetSpec, overwrite: bool = False) -> None:
        self.out_dir = out_dir
        self.spec = spec
        self.overwrite = overwrite

    def path(self, name: str) -> Path:
        """Where shard ``name`` goes."""
        return self.out_dir / name

    def prepare(self) -> dict[str, Any] | None:
        """Check the directory; the finished manifest where nothing is left to do, else None.

        Raises:
            OutputPathError: The path is a file or not writable.
            StaleShardsError: Another spec's set, or foreign shards, without ``overwrite``.
            InputFormatError: An unreadable manifest without ``overwrite``.
        """
        self._refuse_foreign()
        if prepare_output(self.out_dir, self.spec, self.overwrite):
            manifest = read_manifest(self.out_dir)
            assert manifest is not None
            if self.verify(manifest):
                return manifest
        atomic_write_json(self.out_dir / PARTIAL_NAME, self.spec.header())
        return None

    def missing(self, names: Iterable[str]) -> list[str]:
        """The shard names of ``names`` not yet written under their final name, in order."""
        return [name for name in names if not self.path(name).exists()]

    def finish(self, entries: list[dict[str, Any]], **fields: Any) -> dict[str, Any]:
        """Write the manifest and end the write.

        Args:
            entries: One per shard, with ``name`` and ``num_rows`` (its ``size_bytes`` and
                ``sha256`` are added).
            fields: Set-level fields added beside the header.
        """
        shards = []
        for entry in entries:
            size, sha = file_size_and_sha256(self.path(entry["name"]))
            shards.append({**entry, "size_bytes": size, "sha256": sha})
        manifest = {**self.spec.header(), **fields, "shards": shards,
                    "num_rows": sum(int(entry["num_rows"]) for entry in shards)}
        atomic_write_json(self.out_dir / MANIFEST_NAME, manifest)
        (self.out_dir / PARTIAL_NAME).unlink(missing_ok=True)
        return manifest

    def verify(self, manifest: dict[str, Any]) -> bool:
        """Whether every shard ``manifest`` lists is there with its size and sha256.

        Shards that differ, links out of the set and non-regular files in a shard's place are
        deleted (a link, not its target), to be written again.
        """
        ok = True
        for entry in manifest.get("shards", []):
            path = self.path(entry["name"])
            if not os.path.lexists(path):
                ok = False
                continue
            try:
                record = _record(path, self.out_dir / MANIFEST_NAME, entry)
                check_shard_file(record)
                if file_sha256(path) != entry.get("sha256"):
                    raise ShardIntegrityError(f"{path}: sha256 differs from {MANIFEST_NAME}")
            except InputFormatError as err:  # ShardIntegrityError, or a dangling link
                log.warning("%s; rebuilding it", err)
                path.unlink()
                ok = False
        return ok

    def _refuse_foreign(self) -> None:
        """Refuse shards with neither a finished nor a partial manifest beside them.

        A partial manifest with no shard beside it (a run that failed before writing any)
        holds nothing to protect and is removed, so that a run with another spec can start.
        """
        out_dir = self.out_dir
        if not out_dir.is_dir() or (out_dir / MANIFEST_NAME).exists():
            return
        foreign = sorted(out_dir.glob("shard-*.parquet"))
        if (out_dir / PARTIAL_NAME).exists():
            if not foreign:
                (out_dir / PARTIAL_NAME).unlink()
            return
        if foreign and not self.overwrite:
            raise StaleShardsError(f"{out_dir}: holds {len(foreign)} shards without a manifest "
                                   "(made by what?); pass --overwrite to replace them")
        for path in foreign:
            path.unlink()


def check_header(path: Path, metadata: dict[bytes, bytes] | None, kind: str, version: int,
                 future_steps: int) -> None:
    """Check the version and horizon a shard's Parquet key-value metadata records.

    Args:
        path: The shard, for messages.
        metadata: The Arrow schema metadata (``teachers.<kind>_version``,
            ``teachers.future_steps``).
        kind: ``predictions`` or ``targets``.
        version: The version this package reads.
        future_steps: ``T`` the reader expects.

    Raises:
        SchemaVersionError: Another version or horizon, or no such keys.
    """
    meta = metadata or {}
    got = meta.get(f"teachers.{kind}_version".encode())
    if got != str(version).encode():
        raise SchemaVersionError(f"{path}: {kind} version {got!r}, expected {version}")
    steps = meta.get(b"teachers.future_steps")
    if steps != str(future_steps).encode():
        raise SchemaVersionError(f"{path}: {kind} of T={steps!r} steps, expected "
                                 f"T={future_steps}")


def window_fields(windows: Iterable[tuple[float, int, int]]) -> dict[str, Any]:
    """The manifest's window fields of a scenario set, from each scenario's rate, M and T.

    Args:
        windows: ``(sample_rate_hz, history_steps, future_steps)`` per scenario.

    Returns:
        ``sample_rate_hz``, ``history_steps``, ``future_steps``, ``history_s`` (M / rate) and
        ``future_s`` (T / rate): each one value where every scenario agrees, else the sorted
        distinct values; empty for no scenario. 20 + 30 steps at 10 Hz -> 2 s + 3 s.
    """
    distinct = set(windows)
    if not distinct:
        return {}
    columns: dict[str, list[Any]] = {
        "sample_rate_hz": sorted({float(rate) for rate, _, _ in distinct}),
        "history_steps": sorted({int(m) for _, m, _ in distinct}),
        "future_steps": sorted({int(t) for _, _, t in distinct}),
        "history_s": sorted({round(m / rate, 9) for rate, m, _ in distinct}),
        "future_s": sorted({round(t / rate, 9) for rate, _, t in distinct}),
    }
    return {name: values[0] if len(values) == 1 else values for name, values in columns.items()}


def write_scenario_shards(
    scenarios: Iterable[Scenario],
    out_dir: Path,
    spec: ShardSetSpec,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write scenarios as shards of ``spec.shard_size`` rows, then the manifest.

    Resumable: shards that already exist under their final name from the same spec are kept.
    Scenario ids must be unique across the set. The manifest records the scenarios' rate and
    window (:func:`window_fields`) beside the header, so they do not change the set's identity
    (a set written before keeps its manifest).

    Args:
        scenarios: Scenarios in a deterministic order.
        out_dir: Output directory.
        spec: Identity of the set (config, inputs).
        overwrite: Replace a set made from another spec.

    Returns:
        The manifest written.
    """
    writer = ShardSetWriter(out_dir, spec, overwrite)
    finished = writer.prepare()
    if finished is not None:
        return finished
    entries = []
    seen: set[str] = set()
    windows: set[tuple[float, int, int]] = set()
    for index, chunk in enumerate(_chunks(scenarios, spec.shard_size)):
        for sc in chunk:
            if sc.scenario_id in seen:
                raise DuplicateIdError(f"{sc.source_file}: scenario id {sc.scenario_id} occurs "
                                       "twice in the shard set, expected unique ids")
            seen.add(sc.scenario_id)
            windows.add((sc.sample_rate_hz, sc.history_steps, sc.future_steps))
        name = SHARD_PATTERN.format(index)
        if writer.missing([name]):
            # Dictionary encoding of the float lists costs time and saves nothing.
            atomic_write_parquet(writer.path(name), scenarios_to_table(chunk),
                                 use_dictionary=["dataset", "source_file"])
        entries.append({"name": name, "num_rows": len(chunk)})
    return writer.finish(entries, **window_fields(windows))


def shard_paths(path: Path) -> list[Path]:
    """The shard files of a shard set directory (from its manifest) or a single shard file.

    Every listed shard is checked before its footer is read (:func:`check_shard_file`).

    Raises:
        InputFormatError: The path is missing, empty or its set is unfinished.
        ShardIntegrityError: A shard is a link out of the set, not a regular file (a FIFO:
            refused, not opened) or not of the size its manifest records.
    """
    if path.is_file():
        return [path]
    if not path.is_dir():
        _refuse_irregular_if_there(path)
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
    for p, entry in zip(paths, manifest["shards"], strict=True):
        # Before anything opens it: inside the set, a regular file, of the recorded size.
        check_shard_file(_record(p, path / MANIFEST_NAME, entry))
        try:
            rows = pq.read_metadata(p).num_rows
        except (pa.ArrowInvalid, OSError) as err:
            raise InputFormatError(f"{p}: not a readable Parquet file ({err})") from err
        if rows != entry["num_rows"]:
            raise InputFormatError(f"{p}: holds {rows} rows, {path / MANIFEST_NAME} says "
                                   f"{entry['num_rows']}; the set was altered after it was "
                                   "written, re-run the stage with --overwrite")
    return paths


@dataclass(frozen=True)
class ShardRecord:
    """What a finished manifest records of one of its shards, to check the file against.

    Attributes:
        path: The shard file (the set's folder / its name).
        manifest: The manifest that lists it.
        num_rows: Rows recorded.
        size_bytes: Bytes recorded; None in sets written before sizes were recorded.
        sha256: Hex digest recorded; None where a hand-written manifest records none.
    """

    path: Path
    manifest: Path
    num_rows: int
    size_bytes: int | None
    sha256: str | None


def _record(path: Path, manifest: Path, entry: dict[str, Any]) -> ShardRecord:
    return ShardRecord(path, manifest, int(entry["num_rows"]), entry.get("size_bytes"),
                       entry.get("sha256"))


def shard_record(path: Path) -> ShardRecord | None:
    """What the manifest beside shard file ``path`` records of it (None: no manifest lists it).

    Raises:
        InputFormatError: The manifest beside it is malformed (see :func:`check_manifest`).
    """
    manifest_path = path.parent / MANIFEST_NAME
    try:
        if not stat.S_ISREG(os.stat(manifest_path).st_mode):
            return None
    except OSError:
        return None
    manifest = _read_json_file(manifest_path)
    check_manifest(manifest, manifest_path)
    for entry in manifest["shards"]:
        if entry["name"] == path.name:
            return _record(path, manifest_path, entry)
    return None


def _file_kind(mode: int) -> str:
    kinds = [(stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO (named pipe)"),
             (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"),
             (stat.S_ISSOCK, "socket")]
    return next((name for test, name in kinds if test(mode)), "special file")


def _refuse_irregular(path: Path, mode: int) -> None:
    if not stat.S_ISREG(mode):
        raise ShardIntegrityError(f"{path}: is a {_file_kind(mode)}, expected a regular "
                                  "Parquet file; refused without opening it")


def _refuse_irregular_if_there(path: Path) -> None:
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # the reader names a missing or unreadable file
    _refuse_irregular(path, mode)


def _mismatch(record: ShardRecord, size: int, sha256: str, expected_sha256: str | None
              ) -> ShardIntegrityError:
    recorded = f"{record.size_bytes} bytes, " if record.size_bytes is not None else ""
    return ShardIntegrityError(
        f"{record.path}: {size} bytes, sha256 {sha256}; {record.manifest} records "
        f"{recorded}sha256 {expected_sha256}: the shard was replaced or altered after the set "
        "was written (a shard of another set?); re-run the stage that wrote the set with "
        "--overwrite")


def check_shard_file(record: ShardRecord) -> None:
    """The checks made before any open of a listed shard (see the module docstring).

    The shard must resolve inside its set's folder, be a regular file and, where the manifest
    records a size, have it. A size that differs is reported with both digests (the file is
    hashed for the message).

    Raises:
        InputFormatError: The shard is missing.
        ShardIntegrityError: A link out of the set, not a regular file, or another size.
    """
    path = record.path
    set_dir = path.parent.resolve()
    real = path.resolve()
    if not real.is_relative_to(set_dir):
        raise ShardIntegrityError(f"{path}: resolves to {real}, outside its shard set "
                                  f"{set_dir}; expected the file {record.manifest} lists "
                                  "inside the set")
    try:
        info = os.stat(path)
    except FileNotFoundError as err:
        raise InputFormatError(f"{path}: listed in {record.manifest} but missing") from err
    except OSError as err:
        raise InputFormatError(f"{path}: cannot stat the shard ({err.strerror or err})"
                               ) from err
    _refuse_irregular(path, info.st_mode)
    if record.size_bytes is not None and info.st_size != record.size_bytes:
        raise _mismatch(record, *file_size_and_sha256(path), record.sha256)


def verify_listed_shards(set_dir: Path, known: Mapping[str, Any] | None = None,
                         ) -> dict[str, list[Any]]:
    """Check every shard a finished set lists against its recorded size and sha256.

    For callers that hold a set as done without reading it (the pipeline's skip check). Each
    shard gets :func:`check_shard_file`'s checks (inside the set, a regular file, the recorded
    size); its sha256 is computed only where ``known`` (what an earlier call returned) does
    not hold the file's current ``[size, mtime_ns, inode, sha256]`` with the manifest's
    digest, so a set checked before costs one ``stat`` per shard. A shard copied, moved or
    written over since gets another inode or mtime, and is hashed again.

    Args:
        set_dir: The shard set directory (with a finished manifest).
        known: Shard name -> ``[size, mtime_ns, inode, sha256]`` from an earlier call (None,
            or entries of another shape: hash every shard).

    Returns:
        Shard name -> ``[size, mtime_ns, inode, sha256]`` of every listed shard whose
        manifest records a digest.

    Raises:
        InputFormatError: No finished manifest, a malformed one, or a listed shard missing.
        ShardIntegrityError: A shard out of the set, not a regular file, or of another size
            or sha256 than recorded (naming the shard and both digests).
    """
    manifest = read_manifest(set_dir)
    if manifest is None:
        raise InputFormatError(f"{set_dir}: no {MANIFEST_NAME}, not a finished shard set")
    known = known if isinstance(known, Mapping) else {}
    out: dict[str, list[Any]] = {}
    for entry in manifest["shards"]:
        record = _record(set_dir / entry["name"], set_dir / MANIFEST_NAME, entry)
        check_shard_file(record)
        if record.sha256 is None:
            continue
        info = os.stat(record.path)
        seen = [info.st_size, info.st_mtime_ns, info.st_ino, record.sha256]
        if known.get(entry["name"]) != seen:
            size, actual = file_size_and_sha256(record.path)
            _check_digest(record, size, actual, record.sha256)
        out[entry["name"]] = seen
    return out


def _read_all(handle: Any, size: int) -> bytearray:
    """All of an open file's bytes (``size`` expected; a file that shrank or grew: as is)."""
    data = bytearray(size)
    got = 0
    with memoryview(data) as view:
        while got < size:
            n = handle.readinto(view[got:got + READ_BLOCK])
            if not n:
                break
            got += n
    del data[got:]
    for block in iter(lambda: handle.read(READ_BLOCK), b""):  # grew after fstat
        data += block
    return data


def read_listed_bytes(record: ShardRecord) -> bytearray:
    """A listed shard's bytes, read once, after :func:`check_shard_file`'s checks.

    Raises:
        InputFormatError: The shard is missing or cannot be opened.
        ShardIntegrityError: See :func:`check_shard_file`.
    """
    check_shard_file(record)
    # O_NONBLOCK: a FIFO swapped in after the check cannot block the open either.
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(record.path, flags)
    except OSError as err:
        raise InputFormatError(f"{record.path}: cannot open the shard "
                               f"({err.strerror or err})") from err
    with open(fd, "rb", buffering=0) as handle:
        info = os.fstat(fd)
        _refuse_irregular(record.path, info.st_mode)
        return _read_all(handle, info.st_size)


class _Sha256Thread(threading.Thread):
    """Hashes a buffer on its own thread (hashlib releases the GIL) while pyarrow parses it."""

    def __init__(self, data: bytearray) -> None:
        super().__init__(name="shard-sha256", daemon=True)
        self.data = data
        self.hexdigest = ""

    def run(self) -> None:
        self.hexdigest = hashlib.sha256(self.data).hexdigest()


def _parse_verified(record: ShardRecord, data: bytearray, columns: list[str] | None,
                    expected_sha256: str | None) -> pa.Table:
    """The table in ``data``, once its size and sha256 are found to be the recorded ones.

    The digest is computed while the bytes are parsed; a mismatch is raised in place of the
    table or of any error the parse raised (the bytes are not the shard's, what they hold
    does not matter).
    """
    hasher = _Sha256Thread(data)
    hasher.start()
    try:
        table = pq.read_table(pa.BufferReader(pa.py_buffer(data)), columns=columns)
    except Exception as err:
        hasher.join()
        _check_digest(record, len(data), hasher.hexdigest, expected_sha256, err)
        raise
    hasher.join()
    _check_digest(record, len(data), hasher.hexdigest, expected_sha256)
    return table


def _check_digest(record: ShardRecord, size: int, actual: str, expected: str | None,
                  cause: BaseException | None = None) -> None:
    if (record.size_bytes is not None and size != record.size_bytes) or \
            (expected is not None and actual != expected):
        raise _mismatch(record, size, actual, expected) from cause


def read_shard_table(path: Path, columns: list[str] | None = None,
                     sha256: str | None = None) -> pa.Table:
    """Read one shard file (all columns or ``columns``), naming the file in any error.

    A shard its set's manifest lists is verified as it is read (see the module docstring):
    its bytes are read once and hashed on a second thread while pyarrow parses the same
    bytes. A file no manifest lists is read as it is.

    Args:
        path: The shard file.
        columns: The columns to decode (the whole file is still read and hashed).
        sha256: The digest the bytes must have, where the caller holds it from a manifest it
            read earlier (default: what the manifest beside the file records now).

    Raises:
        ShardIntegrityError: The file is not what the manifest records.
        InputFormatError: Not a readable Parquet file.
    """
    record = shard_record(path)
    if record is None and sha256 is not None:
        record = ShardRecord(path, path.parent / MANIFEST_NAME, 0, None, sha256)
    try:
        if record is None:
            _refuse_irregular_if_there(path)
            return pq.read_table(path, columns=columns)
        if record.size_bytes is None and record.sha256 is None and sha256 is None:
            check_shard_file(record)  # nothing recorded to verify the bytes against
            return pq.read_table(path, columns=columns)
        return _parse_verified(record, read_listed_bytes(record), columns,
                               sha256 or record.sha256)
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


def load_scenarios(path: Path, limit: int = 0) -> list[Scenario]:
    """The scenarios of a shard set, in order: all, or the first ``limit`` (0: all).

    For sets that fit in memory; use :func:`iter_scenarios` otherwise.
    """
    scenarios: list[Scenario] = []
    for sc in iter_scenarios(path):
        if limit and len(scenarios) >= limit:
            break
        scenarios.append(sc)
    return scenarios
