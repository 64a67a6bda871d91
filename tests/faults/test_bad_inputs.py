"""Bad-input table: malformed files fed to the real CLI must give one named error line.

Each case builds a malformed input in a fresh directory, runs ``python -m teachers ...`` as a
user would (the real ``main()`` error boundary) and checks: a non-zero exit, exactly one line
on stderr, starting ``error: <ExceptionName>:``, naming the file (and the id where the format
has ids) and what was expected, and no traceback. The adapters' own tests check the error
classes in-process; this table checks what a user sees. The cases run a few at a time in
threads (each is a subprocess), so the table costs about half its serial time.
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from teachers.data.formats.shards import file_size_and_sha256
from tests.data import test_argoverse1 as av1
from tests.data import test_argoverse2 as av2
from tests.data.test_commonroad import _edit, tiny_scenario_xml
from tests.faults.conftest import NGSIM_FILES, PipelineInputs, Tally, tiny_sets
from tests.faults.killer import ForkingRunner, cli, fast_env, run_once

#: Cases run at once (each a process).
WORKERS = 2
MEMBER = "m01-seed1-lr1e-03"  # the second member of conftest's ensemble


@dataclass(frozen=True)
class Ctx:
    """What a case may build on: its own directory and the shared, read-only inputs."""

    tmp: Path
    inputs: PipelineInputs
    shared: Path

    def copy(self, src: Path, name: str) -> Path:
        """A private copy of a directory, to corrupt."""
        dst = self.tmp / name
        shutil.copytree(src, dst)
        return dst


Setup = Callable[[Ctx], list[str]]


@dataclass(frozen=True)
class Case:
    """One malformed input.

    Attributes:
        id: Test id.
        setup: Builds the input; returns the ``teachers`` arguments.
        error: Expected exception name.
        needles: Fragments the message must hold ("{tmp}" is the case's directory).
    """

    id: str
    setup: Setup
    error: str
    needles: tuple[str, ...]


# ----------------------------------------------------------------------------- helpers


def _av2_sample(ctx: Ctx) -> tuple[pa.Table, dict[str, Any]]:
    folder = ctx.shared / "av2-sample" / av2.SID
    return (pq.read_table(folder / f"scenario_{av2.SID}.parquet"),
            json.loads((folder / f"log_map_archive_{av2.SID}.json").read_text()))


def av2_case(change_table: Callable[[pa.Table], pa.Table] | None = None,
             change_map: Callable[[dict[str, Any]], None] | None = None,
             change_files: Callable[[Path, Path], None] | None = None) -> Setup:
    """An AV2 directory holding the real sample with one change."""
    def setup(ctx: Ctx) -> list[str]:
        table, map_obj = _av2_sample(ctx)
        if change_table:
            table = change_table(table)
        if change_map:
            change_map(map_obj)
        parquet, map_path = av2.write_scenario(ctx.tmp / "in", table, map_obj)
        if change_files:
            change_files(parquet, map_path)
        return ["data", "import", "av2", str(ctx.tmp / "in"), "--out", str(ctx.tmp / "out")]
    return setup


def truncate_file(keep: float) -> Callable[[Path], None]:
    """Cut a file to a fraction of its bytes."""
    def cut(path: Path) -> None:
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * keep)])
    return cut


def cr_case(change: Callable[[str], str], real: bool = False) -> Setup:
    """A CommonRoad file (the hand-written tiny one, or a real NGSIM file) with one edit."""
    def setup(ctx: Ctx) -> list[str]:
        if real:
            source = ctx.shared / "ngsim-commonroad" / NGSIM_FILES[0]
            path, text = ctx.tmp / NGSIM_FILES[0], source.read_text()
        else:
            path, text = ctx.tmp / "ZAM_Test-1_1_T-1.xml", tiny_scenario_xml("2018b")
        path.write_text(change(text))
        return ["data", "import", "commonroad", str(path), "--out", str(ctx.tmp / "out")]
    return setup


def av1_case(writer_id: str) -> Setup:
    """One of tests/data/test_argoverse1.py's bad inputs, with a map dir (no warning line)."""
    write = dict((c[0], c[1]) for c in av1.BAD_INPUTS)[writer_id]

    def setup(ctx: Ctx) -> list[str]:
        write(ctx.tmp)
        if not (ctx.tmp / "maps").exists():
            av1.write_maps(ctx.tmp / "maps")
        return ["data", "import", "av1", str(ctx.tmp / "csv"), "--map-dir",
                str(ctx.tmp / "maps"), "--out", str(ctx.tmp / "out")]
    return setup


def scenario_case(change: Callable[[Path], None], command: str = "inspect") -> Setup:
    """A copy of the simulated scenario shard set with one change, read by a command."""
    def setup(ctx: Ctx) -> list[str]:
        sim = ctx.copy(ctx.inputs.scenarios, "sim")
        change(sim)
        if command == "inspect":
            return ["data", "inspect", str(sim)]
        if command == "predict":
            return ["predict", "--ensemble", str(ctx.inputs.ensemble), "--shards", str(sim),
                    "--backend", "serial", "--out", str(ctx.tmp / "pred")]
        return ["train", *tiny_sets(), "--train", str(sim), "--epochs", "1", "--out",
                str(ctx.tmp / "run")]
    return setup


def edit_manifest(change: Callable[[dict[str, Any]], None]) -> Callable[[Path], None]:
    """Change a shard set's manifest.json."""
    def apply(root: Path) -> None:
        manifest = json.loads((root / "manifest.json").read_text())
        change(manifest)
        (root / "manifest.json").write_text(json.dumps(manifest))
    return apply


def rewrite_parquet(name: str, change: Callable[[pa.Table], pa.Table],
                    manifest_counts: bool = True) -> Callable[[Path], None]:
    """Rewrite one Parquet file of a directory through ``change``, keeping schema metadata.

    With ``manifest_counts`` the directory's manifest is given the file's new row count, size
    and sha256, as a writer with a content bug would write it (so the content check is what
    fails); without, the manifest keeps the old ones (a file altered after the set was
    written).
    """
    def apply(root: Path) -> None:
        table = change(pq.read_table(root / name))
        pq.write_table(table, root / name)
        manifest_path = root / "manifest.json"
        if manifest_counts and manifest_path.exists():
            manifest = json.loads(manifest_path.read_text())
            for entry in manifest.get("shards", []):
                if entry.get("name") == name:
                    manifest["num_rows"] += table.num_rows - entry["num_rows"]
                    entry["num_rows"] = table.num_rows
                    entry["size_bytes"], entry["sha256"] = file_size_and_sha256(root / name)
            manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return apply


def replace_column(table: pa.Table, name: str, values: pa.Array) -> pa.Table:
    """``table`` with column ``name`` replaced, schema metadata kept."""
    index = table.schema.get_field_index(name)
    out = table.set_column(index, pa.field(name, values.type), values)
    return out.replace_schema_metadata(table.schema.metadata)


def pred_case(change: Callable[[Path], None], *extra: str) -> Setup:
    """A copy of the predictions with one member's set changed, clustered."""
    def setup(ctx: Ctx) -> list[str]:
        pred = ctx.copy(ctx.inputs.predictions, "pred")
        change(pred / MEMBER)
        return ["cluster", "--predictions", str(pred), "--out", str(ctx.tmp / "targets"),
                *extra]
    return setup


def traj_with_nan(table: pa.Table) -> pa.Table:
    """Prediction or target rows whose row 3 trajectory starts with NaN."""
    flat = pc.list_flatten(table["trajectory_xy"]).to_numpy().copy()
    width = table.schema.field("trajectory_xy").type.list_size
    flat[3 * width] = math.nan
    return replace_column(table, "trajectory_xy", pa.FixedSizeListArray.from_arrays(
        pa.array(flat, pa.float32()), width))


def scale_column(name: str, factor: float, rows: slice = slice(None)) -> Callable[
        [pa.Table], pa.Table]:
    """Multiply a float32 column's values (in ``rows``) by ``factor``."""
    def apply(table: pa.Table) -> pa.Table:
        values = table[name].to_numpy().copy()
        values[rows] *= factor
        return replace_column(table, name, pa.array(values, pa.float32()))
    return apply


def set_metadata(key: bytes, value: bytes) -> Callable[[pa.Table], pa.Table]:
    """Change one key of the schema metadata."""
    return lambda t: t.replace_schema_metadata({**(t.schema.metadata or {}), key: value})


def targets_case(change: Callable[[Path], None]) -> Setup:
    """A copy of the teacher targets with one change, trained on."""
    def setup(ctx: Ctx) -> list[str]:
        targets = ctx.copy(ctx.inputs.targets, "targets")
        change(targets)
        return ["train", *tiny_sets(), "--set", "data.max_train_scenarios=8", "--train",
                str(ctx.inputs.scenarios), "--targets", str(targets), "--epochs", "1", "--out",
                str(ctx.tmp / "run")]
    return setup


def config_file_case(text: str, command: str = "train") -> Setup:
    """A training config (or member list) file with ``text``."""
    def setup(ctx: Ctx) -> list[str]:
        path = ctx.tmp / ("members.yaml" if command == "list" else "train.yaml")
        path.write_text(text)
        if command == "list":
            return ["ensemble-train", *tiny_sets(), "--train", str(ctx.inputs.scenarios),
                    "--list", str(path), "--out", str(ctx.tmp / "ens")]
        return ["train", "--config", str(path), "--train", str(ctx.inputs.scenarios),
                "--out", str(ctx.tmp / "run")]
    return setup


def overrides_case(*overrides: str) -> Setup:
    """``teachers train`` with ``--set`` overrides."""
    def setup(ctx: Ctx) -> list[str]:
        sets = [a for o in overrides for a in ("--set", o)]
        return ["train", *tiny_sets(), *sets, "--train", str(ctx.inputs.scenarios),
                "--epochs", "1", "--out", str(ctx.tmp / "run")]
    return setup


def evaluate_truncated_checkpoint(ctx: Ctx) -> list[str]:
    """A member's best.pt cut in half, evaluated."""
    ckpt = ctx.tmp / "best.pt"
    ckpt.write_bytes((ctx.inputs.ensemble / MEMBER / "best.pt").read_bytes()[:5000])
    return ["evaluate", "--checkpoint", str(ckpt), "--shards", str(ctx.inputs.scenarios),
            "--out", str(ctx.tmp / "eval")]


def predict_corrupt_ensemble_json(ctx: Ctx) -> list[str]:
    """An ensemble whose ensemble.json is cut short."""
    ens = ctx.copy(ctx.inputs.ensemble, "ens")
    truncate_file(0.5)(ens / "ensemble.json")
    return ["predict", "--ensemble", str(ens), "--shards", str(ctx.inputs.scenarios),
            "--backend", "serial", "--out", str(ctx.tmp / "pred")]


def av2_empty_directory(ctx: Ctx) -> list[str]:
    """An AV2 root with nothing in it."""
    (ctx.tmp / "in").mkdir()
    return ["data", "import", "av2", str(ctx.tmp / "in"), "--out", str(ctx.tmp / "out")]


def _drop_scenario(table: pa.Table) -> pa.Table:
    first = table["scenario_id"][0]
    return table.filter(pc.not_equal(table["scenario_id"], first))


def _duplicate_rows(table: pa.Table) -> pa.Table:
    return pa.concat_tables([table, table.slice(0, 1)])


def _unlink(name: str) -> Callable[[Path], None]:
    return lambda root: (root / name).unlink()


def _remove_manifest_keep_partial(root: Path) -> None:
    (root / "manifest.json").rename(root / "manifest.partial.json")


def _touch_changed_shard(root: Path) -> None:
    # Same rows, other bytes: the manifest's sha256 no longer matches.
    table = pq.read_table(root / SHARD)
    pq.write_table(table, root / SHARD, compression="snappy")


def _swap_in_other_shard(root: Path) -> None:
    # Same schema, other scenarios: the next shard of the set under the first one's name. (A
    # FIFO in a shard's place is in test_shard_integrity.py, under a watchdog: the runner here
    # has no timeout.)
    shutil.copyfile(root / "shard-00001.parquet", root / SHARD)


def _strip_sizes(manifest: dict[str, Any]) -> None:
    # As written before manifests recorded sizes: the row count is checked before the sha256.
    for entry in manifest["shards"]:
        entry.pop("size_bytes", None)


def _then(*changes: Callable[[Path], None]) -> Callable[[Path], None]:
    def apply(root: Path) -> None:
        for change in changes:
            change(root)
    return apply


def _duplicate_listed_shard(root: Path) -> None:
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["shards"][1] = dict(manifest["shards"][0])
    (root / "manifest.json").write_text(json.dumps(manifest))


#: The first shard: a stage fails on it before doing the work of any other.
SHARD = "shard-00000.parquet"
MANIFEST = "manifest.json"
SID, LANE, FOCAL = av2.SID, av2.LANE, av2.FOCAL

CASES = [
    # --- Argoverse 2 scenario parquet and log map JSON
    Case("av2-parquet-truncated", av2_case(change_files=lambda p, m: truncate_file(0.6)(p)),
         "InputFormatError", (f"scenario_{SID}.parquet",)),
    Case("av2-parquet-empty-file", av2_case(change_files=lambda p, m: truncate_file(0.0)(p)),
         "InputFormatError", (f"scenario_{SID}.parquet",)),
    Case("av2-missing-column", av2_case(lambda t: t.drop_columns(["position_x"])),
         "MissingColumnError", (SID, "'position_x'")),
    Case("av2-wrong-dtype", av2_case(lambda t: av2.set_column(
        t, "position_x", pc.cast(t["position_x"], pa.string()), pa.string())),
         "ColumnTypeError", (SID, "'position_x'", "string")),
    Case("av2-nan-position", av2_case(lambda t: av2.with_value(t, "position_x", FOCAL, 10,
                                                               math.nan)),
         "InvalidValueError", (SID, f"track {FOCAL}", "timestep 10")),
    Case("av2-duplicate-row", av2_case(lambda t: pa.concat_tables(
        [t, t.slice(av2.row_of(t, FOCAL, 12), 1)])),
         "DuplicateIdError", (SID, f"track {FOCAL}", "timestep 12")),
    Case("av2-map-dangling-lane", av2_case(change_map=lambda m: m["lane_segments"][LANE]
                                           .__setitem__("left_neighbor_id", 999999999)),
         "DanglingReferenceError", (f"log_map_archive_{SID}.json", f"lane {LANE}",
                                    "999999999")),
    Case("av2-map-truncated-json", av2_case(change_files=lambda p, m: truncate_file(0.5)(m)),
         "InputFormatError", (f"log_map_archive_{SID}.json", "not valid JSON")),
    Case("av2-empty-directory", av2_empty_directory,
         "EmptyInputError", ("{tmp}/in",)),
    # --- CommonRoad XML
    Case("cr-unknown-version", cr_case(_edit('commonRoadVersion="2018b"',
                                             'commonRoadVersion="2017a"')),
         "UnsupportedVersionError", ("ZAM_Test-1_1_T-1.xml", "2017a", "2018b")),
    Case("cr-real-file-wrong-version", cr_case(_edit('commonRoadVersion="2018b"',
                                                     'commonRoadVersion="2019x"'), real=True),
         "UnsupportedVersionError", (NGSIM_FILES[0], "2019x", "2020a")),
    Case("cr-truncated", cr_case(lambda t: t[: len(t) // 2]), "InputFormatError",
         ("ZAM_Test-1_1_T-1.xml", "malformed or truncated")),
    Case("cr-empty-file", cr_case(lambda t: ""), "InputFormatError", ("ZAM_Test-1_1_T-1.xml",)),
    Case("cr-dangling-successor", cr_case(_edit('<successor ref="3"/>',
                                                '<successor ref="999"/>')),
         "DanglingReferenceError", ("ZAM_Test-1_1_T-1.xml", "lanelet 1", "999")),
    Case("cr-nan-position", cr_case(_edit(r"<x>3\.0</x>", "<x>nan</x>")), "InvalidValueError",
         ("ZAM_Test-1_1_T-1.xml", "obstacle 10", "time step 3")),
    Case("cr-duplicate-obstacle", cr_case(_edit('<obstacle id="11">', '<obstacle id="10">')),
         "DuplicateIdError", ("ZAM_Test-1_1_T-1.xml", "id 10")),
    Case("cr-missing-left-bound", cr_case(_edit(r"<leftBound>.*?</leftBound>", "")),
         "MissingElementError", ("ZAM_Test-1_1_T-1.xml", "lanelet 1", "<leftBound>")),
    # --- Argoverse 1 CSV and vector map
    Case("av1-truncated-csv", av1_case("truncated"), "InputFormatError",
         ("1234.csv", "malformed or truncated")),
    Case("av1-nan-x", av1_case("nan-x"), "InvalidValueError", ("1234.csv", av1.AV, "NaN")),
    Case("av1-map-dangling-neighbour", av1_case("map-dangling-neighbour"),
         "DanglingReferenceError", (av1.MAP, "lane 1003", "5555")),
    # --- scenario shard sets
    Case("shard-truncated", scenario_case(lambda r: truncate_file(0.5)(r / SHARD)),
         "ShardIntegrityError", (f"{{tmp}}/sim/{SHARD}", "bytes", "sha256")),
    Case("shard-swapped-for-another", scenario_case(_swap_in_other_shard),
         "ShardIntegrityError", (f"{{tmp}}/sim/{SHARD}", "sha256", "replaced")),
    Case("shard-swapped-for-another-train", scenario_case(_swap_in_other_shard, "train"),
         "ShardIntegrityError", (f"{{tmp}}/sim/{SHARD}", "sha256", "replaced")),
    Case("shard-schema-version", scenario_case(edit_manifest(
        lambda m: m.__setitem__("schema_version", 999))),
         "SchemaVersionError", (f"{{tmp}}/sim/{MANIFEST}", "999")),
    Case("shard-missing-column", scenario_case(rewrite_parquet(
        SHARD, lambda t: t.drop_columns(["lanes"]))),
         "SchemaError", (f"{{tmp}}/sim/{SHARD}", "lanes")),
    Case("shard-wrong-dtype", scenario_case(rewrite_parquet(
        SHARD, lambda t: replace_column(t, "sample_rate_hz", pc.cast(t["sample_rate_hz"],
                                                                     pa.string())))),
         "SchemaError", (f"{{tmp}}/sim/{SHARD}", "sample_rate_hz")),
    Case("shard-manifest-not-json", scenario_case(lambda r: truncate_file(0.5)(r / MANIFEST)),
         "InputFormatError", (f"{{tmp}}/sim/{MANIFEST}", "not valid JSON")),
    Case("shard-listed-but-missing", scenario_case(_unlink(SHARD)), "InputFormatError",
         (f"{{tmp}}/sim/{SHARD}", "missing")),
    Case("shard-set-unfinished", scenario_case(_remove_manifest_keep_partial),
         "InputFormatError", ("{tmp}/sim", "unfinished")),
    Case("shard-changed-after-manifest", scenario_case(_touch_changed_shard, "predict"),
         "ShardIntegrityError", (f"{{tmp}}/sim/{SHARD}", "sha256")),
    Case("shard-duplicate-scenarios", scenario_case(_duplicate_listed_shard),
         "DuplicateIdError", (f"{{tmp}}/sim/{SHARD}", "scenario id", "unique")),
    # --- prediction shards (cluster)
    Case("pred-member-missing-shard", pred_case(_unlink(SHARD)), "InputFormatError",
         (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "missing")),
    Case("pred-member-unfinished", pred_case(_unlink(MANIFEST)), "InputFormatError",
         (f"{{tmp}}/pred/{MEMBER}", "manifest")),
    Case("pred-missing-scenario", pred_case(rewrite_parquet(SHARD, _drop_scenario)),
         "PredictionShardError", (f"member {MEMBER}", "scenario")),
    Case("pred-rows-differ-from-manifest", pred_case(rewrite_parquet(
        SHARD, _drop_scenario, manifest_counts=False)), "ShardIntegrityError",
         (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "bytes", "sha256")),
    Case("pred-rows-differ-from-manifest-without-sizes", pred_case(_then(
        edit_manifest(_strip_sizes), rewrite_parquet(SHARD, _drop_scenario,
                                                     manifest_counts=False))),
         "InputFormatError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "says 96")),
    Case("pred-nan-trajectory", pred_case(rewrite_parquet(SHARD, traj_with_nan)),
         "PredictionShardError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "NaN")),
    Case("pred-duplicate-rows", pred_case(rewrite_parquet(SHARD, _duplicate_rows)),
         "PredictionShardError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "duplicated")),
    Case("pred-scores-not-sum-to-one", pred_case(rewrite_parquet(
        SHARD, scale_column("score", 3.0))),
         "PredictionShardError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "expected 1")),
    Case("pred-version-mismatch", pred_case(rewrite_parquet(
        SHARD, set_metadata(b"teachers.predictions_version", b"7"))),
         "SchemaVersionError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "expected 1")),
    Case("pred-missing-column", pred_case(rewrite_parquet(
        SHARD, lambda t: t.drop_columns(["score"]))),
         "SchemaError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "'score'")),
    Case("pred-truncated", pred_case(lambda r: truncate_file(0.5)(r / SHARD)),
         "ShardIntegrityError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "bytes", "sha256")),
    Case("pred-swapped-for-another", pred_case(_swap_in_other_shard),
         "ShardIntegrityError", (f"{{tmp}}/pred/{MEMBER}/{SHARD}", "sha256")),
    # --- teacher-target shards (train --targets)
    Case("targets-nan", targets_case(rewrite_parquet(SHARD, traj_with_nan)),
         "PredictionShardError", (f"{{tmp}}/targets/{SHARD}", "NaN")),
    Case("targets-confidence-out-of-range", targets_case(rewrite_parquet(
        SHARD, scale_column("confidence", -1.0, slice(0, 1)))),
         "PredictionShardError", (f"{{tmp}}/targets/{SHARD}", "outside [0, 1]")),
    Case("targets-version-mismatch", targets_case(rewrite_parquet(
        SHARD, set_metadata(b"teachers.targets_version", b"7"))),
         "SchemaVersionError", (f"{{tmp}}/targets/{SHARD}", "reads [1, 2]")),
    Case("targets-missing-scenarios", targets_case(rewrite_parquet(SHARD, _drop_scenario)),
         "PredictionShardError", ("{tmp}/targets", "no teacher targets")),
    # --- configs, checkpoints, ensembles
    Case("config-unknown-key", overrides_case("optim.lerning_rate=0.1"), "ConfigError",
         ("lerning_rate",)),
    Case("config-out-of-range", overrides_case("optim.lr=-1"), "ConfigError", ("lr",)),
    Case("config-file-unknown-section", config_file_case("optimiser:\n  lr: 0.001\n"),
         "ConfigError", ("{tmp}/train.yaml", "optimiser")),
    Case("config-file-malformed-yaml", config_file_case("optim: {lr: [0.1\n"), "ConfigError",
         ("{tmp}/train.yaml",)),
    Case("member-list-not-mappings", config_file_case("- 5\n- seed: 1\n", "list"),
         "ConfigError", ("{tmp}/members.yaml", "entry 0")),
    Case("checkpoint-truncated", evaluate_truncated_checkpoint, "CheckpointError",
         ("{tmp}/best.pt",)),
    Case("ensemble-json-truncated", predict_corrupt_ensemble_json, "ConfigError",
         ("{tmp}/ens/ensemble.json", "not valid JSON")),
]


@pytest.fixture(scope="module")
def outcomes(request: pytest.FixtureRequest, pipeline_inputs: PipelineInputs,
             shared_data: Path, tmp_path_factory: pytest.TempPathFactory,
             ) -> dict[str, tuple[Path, Any]]:
    """Every selected case built, then run (WORKERS at a time): id -> (tmp, result)."""
    selected = set()
    for item in request.session.items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if isinstance(params.get("case"), Case):
            selected.add(params["case"].id)
    built = []
    for case in CASES:
        if case.id in selected:
            tmp = tmp_path_factory.mktemp(case.id)
            built.append((case, tmp, case.setup(Ctx(tmp, pipeline_inputs, shared_data))))

    plain = os.environ.get("TEACHERS_FAULT_SUBPROCESS", "") == "1"
    runners = [] if plain else [ForkingRunner(fast_env()) for _ in range(WORKERS)]
    free: queue.Queue[ForkingRunner] = queue.Queue()
    for runner in runners:
        free.put(runner)

    def run(item: tuple[Case, Path, list[str]]) -> tuple[str, tuple[Path, Any]]:
        case, tmp, args = item
        if plain:
            return case.id, (tmp, run_once(cli(*args), tmp, fast_env(), timeout_s=180))
        runner = free.get()
        try:
            return case.id, (tmp, runner.run(args, tmp))
        finally:
            free.put(runner)

    try:
        with ThreadPoolExecutor(max_workers=WORKERS) as pool:
            return dict(pool.map(run, built))
    finally:
        for runner in runners:
            runner.close()


def test_table_is_large_and_ids_unique() -> None:
    assert len(CASES) >= 30
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_gives_one_named_error_line(case: Case, outcomes: dict[str, Any],
                                              tally: Tally) -> None:
    tmp, done = outcomes[case.id]
    tally.bad_inputs_tried += 1
    lines = done.stderr.strip().splitlines()
    assert done.returncode != 0, f"exit 0; stdout:\n{done.stdout}"
    assert "Traceback" not in done.stderr, done.stderr
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"error: {case.error}: "), lines[0]
    for needle in case.needles:
        assert needle.format(tmp=tmp) in lines[0], (needle.format(tmp=tmp), lines[0])
    assert done.returncode == 1
    tally.bad_inputs_handled += 1
