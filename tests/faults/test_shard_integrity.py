"""Shards are checked against their manifest on read: size, sha256, place and file type.

A shard set's manifest records every shard's ``size_bytes`` and ``sha256``. The table crosses
four faults of one shard (another set's shard swapped in, a truncated shard, a symbolic link to
a copy outside the set, a FIFO in its place) with the readers of scenario, prediction and
target sets (the functions and the ``data inspect``, ``train``, ``cluster`` and ``targets
export`` commands): each must raise :class:`ShardIntegrityError` naming the shard, and for
changed bytes both digests. A FIFO must be refused before anything opens it: every read runs
under a watchdog that, should the read block on the FIFO, unblocks it and fails the test.
Untouched sets must read exactly as raw pyarrow reads them.
"""

from __future__ import annotations

import json
import os
import shutil
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import read_prediction_shard, write_prediction_shard
from teachers.data.formats.scenario_arrow import scenarios_to_table, table_to_scenarios
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    ShardSetWriter,
    file_sha256,
    iter_scenarios,
    load_scenarios,
    read_shard_table,
    shard_paths,
    write_scenario_shards,
)
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import load_targets, write_targets
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.errors import TeachersError

SHARD = "shard-00000.parquet"
PER_SHARD = 4
NUM_SHARDS = 2
T, K, J = 30, 6, 3
#: Seconds a read may take before the watchdog calls it blocked.
BLOCKED_S = 20.0
TINY = ["model.hidden_dim=16", "model.num_heads=2", "model.grid_channels=8",
        "model.grid_extent_m=16.0", "model.voxel_size_m=4.0", "features.max_agents=4",
        "features.max_lanes=8", "optim.batch_size=8", "num_threads=1"]


# ----------------------------------------------------------------------------- sets


def _ids(prefix: str) -> list[str]:
    return [f"{prefix}/{i}" for i in range(PER_SHARD * NUM_SHARDS)]


def _scenario_set(out: Path, prefix: str, seed: int) -> None:
    scenarios = [straight_road_scenario(sid, seed=seed + i, origin_xy_m=(10.0 * i, -5.0 * seed))
                 for i, sid in enumerate(_ids(prefix))]
    write_scenario_shards(scenarios, out, ShardSetSpec("scenarios", {"prefix": prefix}, {},
                                                       PER_SHARD))


def _chunks(ids: list[str]) -> list[list[str]]:
    return [ids[i:i + PER_SHARD] for i in range(0, len(ids), PER_SHARD)]


def _prediction_set(out: Path, prefix: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    spec = ShardSetSpec("predictions", {"member_id": "m0"}, {"prefix": prefix}, PER_SHARD)
    writer = ShardSetWriter(out, spec)
    writer.prepare()
    entries = []
    for index, ids in enumerate(_chunks(_ids(prefix))):
        s = len(ids)
        probs = rng.dirichlet(np.ones(K), s).astype(np.float32)
        pred = Predictions("m0", ids, rng.normal(0, 5, (s, K, T, 2)).astype(np.float32), probs,
                           rng.normal(0, 50, (s, 2)), rng.uniform(-3, 3, s))
        name = f"shard-{index:05d}.parquet"
        write_prediction_shard(writer.path(name), pred)
        entries.append({"name": name, "num_rows": s * K})
    writer.finish(entries, num_modes=K, future_steps=T)


def _target_set(out: Path, prefix: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    spec = ShardSetSpec("targets", {"num_targets": J, "future_steps": T}, {"prefix": prefix},
                        PER_SHARD)
    writer = ShardSetWriter(out, spec)
    writer.prepare()
    entries = []
    for index, ids in enumerate(_chunks(_ids(prefix))):
        s = len(ids)
        conf = rng.dirichlet(np.ones(J), s).astype(np.float32)
        targets = TeacherTargets(ids, rng.normal(0, 5, (s, J, T, 2)).astype(np.float32), conf,
                                 np.ones((s, J), bool), rng.normal(0, 50, (s, 2)),
                                 rng.uniform(-3, 3, s))
        name = f"shard-{index:05d}.parquet"
        write_targets(writer.path(name), targets, 10.0, {"m0": K})
        entries.append({"name": name, "num_rows": s * J})
    writer.finish(entries)


@dataclass(frozen=True)
class Sets:
    """Two sets of each kind (``a`` is read, ``b`` supplies the foreign shard)."""

    root: Path

    def scenarios(self, which: str = "a") -> Path:
        return self.root / f"sim-{which}"

    def members(self, which: str = "a") -> Path:
        return self.root / f"pred-{which}"

    def predictions(self, which: str = "a") -> Path:
        return self.members(which) / "m0"

    def targets(self, which: str = "a") -> Path:
        return self.root / f"targets-{which}"


@pytest.fixture()
def sets(tmp_path: Path) -> Sets:
    out = Sets(tmp_path)
    for which, seed in (("a", 0), ("b", 100)):
        _scenario_set(out.scenarios(which), which, seed)
        _prediction_set(out.predictions(which), which, seed)
        _target_set(out.targets(which), which, seed)
    return out


# ----------------------------------------------------------------------------- faults


def swap_in_other_sets_shard(shard: Path, other: Path, outside: Path) -> None:
    """The shard of the same name from another set of the same kind and schema."""
    shutil.copyfile(other, shard)


def truncate(shard: Path, other: Path, outside: Path) -> None:
    """The first half of the shard's bytes."""
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])


def symlink_outside(shard: Path, other: Path, outside: Path) -> None:
    """A link to a byte-identical copy outside the set: refused for where it points."""
    outside.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(shard, outside)
    shard.unlink()
    shard.symlink_to(outside)


def fifo(shard: Path, other: Path, outside: Path) -> None:
    """A named pipe in the shard's place: opening it for reading would block."""
    shard.unlink()
    os.mkfifo(shard)


Fault = Callable[[Path, Path, Path], None]


@dataclass(frozen=True)
class FaultCase:
    """One fault and what its message must hold besides the shard path.

    Attributes:
        id: Test id.
        apply: Alters ``shard`` (given the other set's shard and a path outside the set).
        digests: The message must name the manifest's and the file's sha256.
        needles: Further fragments the message must hold.
    """

    id: str
    apply: Fault
    digests: bool
    needles: tuple[str, ...]


FAULTS = [
    FaultCase("swapped-for-other-sets-shard", swap_in_other_sets_shard, True, ("sha256",)),
    FaultCase("truncated", truncate, True, ("bytes",)),
    FaultCase("symlink-outside-the-set", symlink_outside, False, ("outside its shard set",)),
    FaultCase("fifo", fifo, False, ("FIFO", "without opening it")),
]


# ----------------------------------------------------------------------------- readers


def _cli(*args: str) -> Callable[[Sets, Path], Any]:
    def run(sets: Sets, tmp: Path) -> Any:
        argv = [a.format(sim=sets.scenarios(), members=sets.members(),
                         targets=sets.targets(), tmp=tmp) for a in args]
        result = CliRunner().invoke(cli, argv)
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            raise result.exception
        return result
    return run


@dataclass(frozen=True)
class ReaderCase:
    """One reader of one kind of set.

    Attributes:
        id: Test id.
        kind: Which set the fault goes into ("scenarios", "predictions", "targets").
        read: Reads the sets (in ``tmp`` for outputs); raises on a faulted shard.
    """

    id: str
    kind: str
    read: Callable[[Sets, Path], Any]


READERS = [
    ReaderCase("iter_scenarios", "scenarios", lambda s, _: list(iter_scenarios(s.scenarios()))),
    ReaderCase("load_scenarios-one-shard-file", "scenarios",
               lambda s, _: load_scenarios(s.scenarios() / SHARD)),
    ReaderCase("read_prediction_shard", "predictions",
               lambda s, _: [read_prediction_shard(p, T) for p in shard_paths(s.predictions())]),
    ReaderCase("load_targets", "targets",
               lambda s, _: load_targets(s.targets(), _ids("a"), T, J)),
    ReaderCase("cli-data-inspect", "scenarios", _cli("data", "inspect", "{sim}")),
    ReaderCase("cli-train", "scenarios",
               _cli("train", *[x for item in TINY for x in ("--set", item)], "--train", "{sim}",
                    "--epochs", "1", "--out", "{tmp}/run")),
    ReaderCase("cli-cluster", "predictions",
               _cli("cluster", "--predictions", "{members}", "--out", "{tmp}/targets",
                    "--J", str(J))),
    ReaderCase("cli-targets-export", "targets",
               _cli("targets", "export", "{targets}", "--out", "{tmp}/world.parquet")),
    ReaderCase("cli-targets-export-focal-tracks", "scenarios",
               _cli("targets", "export", "{targets}", "--shards", "{sim}", "--out",
                    "{tmp}/world.parquet")),
]


def _set_of(sets: Sets, kind: str, which: str = "a") -> Path:
    return {"scenarios": sets.scenarios, "predictions": sets.predictions,
            "targets": sets.targets}[kind](which)


def _bounded(call: Callable[[], Any], fifo_path: Path | None) -> BaseException | None:
    """Run ``call``; the exception it raised, or None. Fails the test if it blocks.

    A read blocked opening ``fifo_path`` is released by opening the FIFO's other end, so the
    test fails instead of hanging.
    """
    outcome: list[BaseException | None] = []

    def target() -> None:
        try:
            call()
            outcome.append(None)
        except BaseException as err:  # handed to the test thread
            outcome.append(err)

    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(BLOCKED_S)
    if worker.is_alive():
        if fifo_path is not None:
            try:
                os.close(os.open(fifo_path, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        worker.join(BLOCKED_S)
        pytest.fail(f"the read blocked for {BLOCKED_S} s (opened {fifo_path} before checking "
                    "what it is?)")
    return outcome[0]


@pytest.mark.parametrize("fault", FAULTS, ids=[f.id for f in FAULTS])
@pytest.mark.parametrize("reader", READERS, ids=[r.id for r in READERS])
def test_faulted_shard_raises_shard_integrity_error_naming_it(
        sets: Sets, tmp_path: Path, reader: ReaderCase, fault: FaultCase) -> None:
    shard = _set_of(sets, reader.kind) / SHARD
    manifest = json.loads((shard.parent / MANIFEST_NAME).read_text())
    expected_sha = manifest["shards"][0]["sha256"]
    fault.apply(shard, _set_of(sets, reader.kind, "b") / SHARD, tmp_path / "outside" / SHARD)
    actual_sha = file_sha256(shard) if fault.digests else None
    err = _bounded(lambda: reader.read(sets, tmp_path / "out"),
                   shard if fault.apply is fifo else None)
    assert err is not None, "the faulted shard was read without a word"
    assert isinstance(err, TeachersError), repr(err)
    assert type(err).__name__ == "ShardIntegrityError", f"{type(err).__name__}: {err}"
    message = str(err)
    assert str(shard) in message
    if fault.digests:
        assert expected_sha in message and actual_sha in message, message
    for needle in fault.needles:
        assert needle in message, message
    if fault.apply is symlink_outside:
        assert shard.is_symlink()  # refused, not followed, not removed


# ----------------------------------------------------------------------------- untouched


@pytest.mark.parametrize("kind", ["scenarios", "predictions", "targets"])
def test_untouched_set_records_size_and_sha256_and_reads_as_raw_pyarrow(
        sets: Sets, kind: str) -> None:
    root = _set_of(sets, kind)
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    for entry in manifest["shards"]:
        path = root / entry["name"]
        assert entry["size_bytes"] == path.stat().st_size
        assert entry["sha256"] == file_sha256(path)
        for columns in (None, ["scenario_id"]):
            got = read_shard_table(path, columns=columns)
            want = pq.read_table(path, columns=columns)
            assert got.equals(want, check_metadata=True)
            assert got.schema.metadata == want.schema.metadata


def test_untouched_sets_read_identically_through_every_reader(sets: Sets, tmp_path: Path
                                                              ) -> None:
    raw = [table_to_scenarios(pq.read_table(p), where=str(p))
           for p in sorted(sets.scenarios().glob("shard-*.parquet"))]
    got = list(iter_scenarios(sets.scenarios()))
    assert scenarios_to_table(got).equals(scenarios_to_table([sc for r in raw for sc in r]))
    preds = [read_prediction_shard(p, T) for p in shard_paths(sets.predictions())]
    assert [sid for p in preds for sid in p.scenario_ids] == _ids("a")
    targets = load_targets(sets.targets(), _ids("a"), T, J)
    assert targets.teacher_mask.all()
    for reader in READERS:
        if reader.id.startswith("cli-"):
            result = reader.read(sets, tmp_path / reader.id)
            assert result.exit_code == 0, (reader.id, result.output)


# ----------------------------------------------------------------------------- older sets


def _strip_sizes(root: Path) -> None:
    """The manifest as written before sizes were recorded (sha256 only)."""
    path = root / MANIFEST_NAME
    manifest = json.loads(path.read_text())
    for entry in manifest["shards"]:
        del entry["size_bytes"]
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


@pytest.mark.parametrize("kind", ["scenarios", "predictions", "targets"])
def test_set_without_recorded_sizes_is_verified_by_sha256(sets: Sets, kind: str) -> None:
    root = _set_of(sets, kind)
    _strip_sizes(root)
    before = read_shard_table(root / SHARD)
    assert before.equals(pq.read_table(root / SHARD), check_metadata=True)
    expected_sha = json.loads((root / MANIFEST_NAME).read_text())["shards"][0]["sha256"]
    swap_in_other_sets_shard(root / SHARD, _set_of(sets, kind, "b") / SHARD, root)
    with pytest.raises(TeachersError) as caught:
        read_shard_table(root / SHARD)
    assert type(caught.value).__name__ == "ShardIntegrityError"
    assert str(root / SHARD) in str(caught.value)
    assert expected_sha in str(caught.value) and file_sha256(root / SHARD) in str(caught.value)


# ----------------------------------------------------------------------------- resumed writes


@pytest.mark.parametrize("fault", [f for f in FAULTS if not f.digests],
                         ids=[f.id for f in FAULTS if not f.digests])
def test_rewrite_of_a_set_replaces_a_linked_or_special_shard_without_opening_it(
        sets: Sets, tmp_path: Path, fault: FaultCase) -> None:
    root = sets.scenarios()
    want = (root / SHARD).read_bytes()
    outside = tmp_path / "outside" / SHARD
    fault.apply(root / SHARD, sets.scenarios("b") / SHARD, outside)
    err = _bounded(lambda: _scenario_set(root, "a", 0),
                   root / SHARD if fault.apply is fifo else None)
    assert err is None, repr(err)
    assert not (root / SHARD).is_symlink() and (root / SHARD).read_bytes() == want
    if outside.exists():
        assert outside.read_bytes() == want  # the link was removed, not its target
    assert len(list(iter_scenarios(root))) == PER_SHARD * NUM_SHARDS


# ----------------------------------------------------------------------------- pipeline skips


def _pipeline(tmp: Path, sets: Sets, kind: str, role: str) -> list[str]:
    """``pipeline run`` of one stage (``teachers --version``) with set ``a`` of ``kind`` as
    its input or its output (``role``)."""
    path = tmp / "p.yaml"
    listed = json.dumps([str(_set_of(sets, kind))])
    path.write_text(f"stages:\n  - {{name: a, run: [--version], {role}: {listed}}}\n")
    return ["pipeline", "run", str(path), "--workdir", str(tmp / "w")]


#: (kind of set, its role in the stage): every kind as an input, scenarios as an output.
SKIP_ROLES = [("scenarios", "inputs"), ("predictions", "inputs"), ("targets", "inputs"),
              ("scenarios", "outputs")]


@pytest.mark.parametrize(("kind", "role"), SKIP_ROLES, ids=[f"{k}-{r}" for k, r in SKIP_ROLES])
@pytest.mark.parametrize("fault", FAULTS, ids=[f.id for f in FAULTS])
def test_pipeline_skip_check_sees_a_faulted_shard(sets: Sets, tmp_path: Path, fault: FaultCase,
                                                  kind: str, role: str) -> None:
    """The skip check used to fingerprint the manifest alone: the stage stayed up to date."""
    args = _pipeline(tmp_path, sets, kind, role)
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.output
    again = CliRunner().invoke(cli, args)
    assert "up to date, skipped" in again.output, again.output
    shard = _set_of(sets, kind) / SHARD
    expected_sha = json.loads((shard.parent / MANIFEST_NAME).read_text())["shards"][0]["sha256"]
    fault.apply(shard, _set_of(sets, kind, "b") / SHARD, tmp_path / "outside" / SHARD)
    actual_sha = file_sha256(shard) if fault.digests else None
    holder: list[Any] = []
    err = _bounded(lambda: holder.append(CliRunner().invoke(cli, args)),
                   shard if fault.apply is fifo else None)
    assert err is None, repr(err)
    result = holder[0]
    assert type(result.exception).__name__ == "ShardIntegrityError", result.output
    message = str(result.exception)
    assert str(shard) in message, message
    if fault.digests:
        assert expected_sha in message and actual_sha in message, message
    for needle in fault.needles:
        assert needle in message, message


def _hashed_shards(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Every shard file the package hashes from now on (manifests and others not counted)."""
    import teachers.data.formats.shards as shards_module

    hashed: list[Path] = []
    real = shards_module.file_size_and_sha256

    def counting(path: Path) -> tuple[int, str]:
        if str(path).endswith(".parquet"):
            hashed.append(Path(path))
        return real(path)

    monkeypatch.setattr(shards_module, "file_size_and_sha256", counting)
    return hashed


def test_pipeline_skip_check_hashes_only_shards_changed_on_disk(
        sets: Sets, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    args = _pipeline(tmp_path, sets, "scenarios", "inputs")
    root = sets.scenarios()
    record = tmp_path / "w" / ".pipeline" / "a.json"
    hashed = _hashed_shards(monkeypatch)
    assert CliRunner().invoke(cli, args).exit_code == 0
    assert sorted(p.name for p in hashed) == [SHARD, "shard-00001.parquet"]  # recorded once
    entry = json.loads(record.read_text())["shards"][str(root)][SHARD]
    info = (root / SHARD).stat()
    assert entry[:3] == [info.st_size, info.st_mtime_ns, info.st_ino]
    hashed.clear()
    assert "skipped" in CliRunner().invoke(cli, args).output
    assert hashed == []  # nothing changed on disk: one stat per shard
    os.utime(root / SHARD, ns=(info.st_atime_ns, info.st_mtime_ns + 1_000_000))
    assert "skipped" in CliRunner().invoke(cli, args).output
    assert hashed == [root / SHARD]  # touched, same bytes: hashed again, still current
    hashed.clear()
    assert "skipped" in CliRunner().invoke(cli, args).output
    assert hashed == []  # and the record holds its new mtime
    # A record written before shards were recorded: every shard hashed once, then recorded.
    old = json.loads(record.read_text())
    del old["shards"]
    record.write_text(json.dumps(old))
    assert "skipped" in CliRunner().invoke(cli, args).output
    assert len(hashed) == NUM_SHARDS and "shards" in json.loads(record.read_text())
    hashed.clear()
    assert "skipped" in CliRunner().invoke(cli, args).output
    assert hashed == []
