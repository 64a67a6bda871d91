"""Argoverse 2 adapter: the real sample, synthetic variants of it, bad inputs, the CLI."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import subprocess
import sys
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.cli.main import cli
from teachers.data.formats.scenario import OBJECT_TYPES, Scenario
from teachers.data.formats.shards import load_scenarios
from teachers.data.sources.argoverse2 import (
    AV2_OBJECT_TYPES,
    Argoverse2Adapter,
    Argoverse2Config,
    av2_lane_graph,
)
from teachers.data.sources.base import convert
from teachers.data.view.lanes import polyline_distances_m
from teachers.errors import (
    ColumnTypeError,
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    StaleShardsError,
    TrackTooShortError,
)

from .causal import assert_future_does_not_leak

SID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
FOCAL = "138951"
OTHER = "138902"  # a vehicle observed at steps 0..48
LANE = "205119120"  # has left neighbour 205119290


@pytest.fixture(scope="module")
def sample_files(av2_sample_dir: Path) -> tuple[Path, Path]:
    scenario_dir = av2_sample_dir / SID
    return scenario_dir / f"scenario_{SID}.parquet", scenario_dir / f"log_map_archive_{SID}.json"


@pytest.fixture(scope="module")
def sample_table(sample_files: tuple[Path, Path]) -> pa.Table:
    return pq.read_table(sample_files[0])


@pytest.fixture(scope="module")
def sample_map(sample_files: tuple[Path, Path]) -> dict[str, Any]:
    return json.loads(sample_files[1].read_text())


def write_scenario(root: Path, table: pa.Table, map_obj: Any, scenario_id: str = SID,
                   map_text: str | None = None) -> tuple[Path, Path]:
    """Write one scenario in the official layout; returns (parquet, json)."""
    folder = root / scenario_id
    folder.mkdir(parents=True, exist_ok=True)
    parquet = folder / f"scenario_{scenario_id}.parquet"
    map_path = folder / f"log_map_archive_{scenario_id}.json"
    pq.write_table(table, parquet)
    map_path.write_text(map_text if map_text is not None else json.dumps(map_obj))
    return parquet, map_path


def set_column(table: pa.Table, name: str, values: Any, dtype: pa.DataType | None = None
               ) -> pa.Table:
    index = table.schema.get_field_index(name)
    return table.set_column(index, name, pa.array(values, dtype or table.schema.field(name).type))


def row_of(table: pa.Table, track: str, step: int) -> int:
    mask = pc.and_(pc.equal(table["track_id"], track), pc.equal(table["timestep"], step))
    return int(np.flatnonzero(mask.to_numpy(zero_copy_only=False))[0])


def with_value(table: pa.Table, name: str, track: str, step: int, value: Any) -> pa.Table:
    values = table[name].to_pylist()
    values[row_of(table, track, step)] = value
    return set_column(table, name, values)


def without_rows(table: pa.Table, keep: Any) -> pa.Table:
    return table.filter(pa.array(np.asarray(keep, bool)))


def steps_of(table: pa.Table, track: str) -> np.ndarray:
    return np.asarray(pc.equal(table["track_id"], track).to_numpy(zero_copy_only=False))


def lane_min_distance(points: list[dict[str, float]], cx: float, cy: float) -> float:
    """Brute-force point-to-polyline distance, plain Python (independent of the adapter)."""
    best = math.inf
    for a, b in zip(points[:-1], points[1:], strict=True):
        ax, ay, bx, by = a["x"], a["y"], b["x"], b["y"]
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((cx - ax) * dx + (cy - ay) * dy)
                                                  / length2))
        best = min(best, math.hypot(cx - ax - t * dx, cy - ay - t * dy))
    return best


def focal_last_xy(table: pa.Table) -> tuple[float, float]:
    row = row_of(table, FOCAL, 49)
    return table["position_x"][row].as_py(), table["position_y"][row].as_py()


# ----------------------------------------------------------------------------- the real sample


def test_real_sample_round_trip(av2_sample_dir: Path, sample_table: pa.Table,
                                sample_map: dict[str, Any], tmp_path: Path) -> None:
    adapter = Argoverse2Adapter(Argoverse2Config(root=av2_sample_dir))
    manifest = convert(adapter, tmp_path / "out")
    assert manifest["num_rows"] == 1
    (sc,) = load_scenarios(tmp_path / "out")

    assert sc.scenario_id == SID and sc.dataset == "av2"
    assert sc.source_ids == {"scenario_id": SID, "city": "austin"}
    assert (sc.history_steps, sc.future_steps, sc.num_steps) == (50, 60, 110)
    assert sc.num_agents == len(set(sample_table["track_id"].to_pylist())) == 58
    assert sc.focal_track_id == sample_table["focal_track_id"][0].as_py() == FOCAL
    assert int(sc.valid.sum()) == sample_table.num_rows == 2434

    cx, cy = focal_last_xy(sample_table)
    expected_lanes = {int(k) for k, seg in sample_map["lane_segments"].items()
                      if lane_min_distance(seg["centerline"], cx, cy) <= 100.0}
    assert sc.lanes.num_lanes == len(expected_lanes) == 63
    assert set(sc.lanes.lane_ids.tolist()) == expected_lanes

    # Every parquet row lands exactly, at its track and timestep.
    index = {t: i for i, t in enumerate(sc.track_ids)}
    rows = sample_table.to_pydict()
    a = np.array([index[t] for t in rows["track_id"]])
    s = np.array(rows["timestep"])
    np.testing.assert_array_equal(sc.xy_m[a, s, 0], rows["position_x"])
    np.testing.assert_array_equal(sc.xy_m[a, s, 1], rows["position_y"])
    np.testing.assert_array_equal(sc.heading_rad[a, s], np.float32(rows["heading"]))
    np.testing.assert_array_equal(sc.velocity_mps[a, s, 0], np.float32(rows["velocity_x"]))
    assert sc.valid[a, s].all()
    types = dict(zip(rows["track_id"], rows["object_type"], strict=True))
    assert [AV2_OBJECT_TYPES[types[t]] for t in sc.track_ids] == sc.object_types
    assert set(sc.object_types) <= set(OBJECT_TYPES)


def test_real_sample_lane_references(av2_sample_dir: Path, sample_map: dict[str, Any]) -> None:
    """The sample has successors/predecessors outside its archive: they are dropped, counted."""
    segments = sample_map["lane_segments"]
    ids = {int(k) for k in segments}
    outside = sum(r not in ids for seg in segments.values()
                  for r in seg["successors"] + seg["predecessors"])
    assert outside == 17  # 8 successors + 9 predecessors, as the module docstring says

    adapter = Argoverse2Adapter(Argoverse2Config(root=av2_sample_dir, lane_radius_m=1e6))
    (sc,) = list(adapter.scenarios())
    assert adapter.external_refs_pruned == 17
    assert sc.lanes.num_lanes == len(segments) == 71
    for i, lane in enumerate(sc.lanes.lane_ids.tolist()):
        seg = segments[str(lane)]
        assert sc.lanes.successors[i].tolist() == [r for r in seg["successors"] if r in ids]
        assert sc.lanes.predecessors[i].tolist() == [r for r in seg["predecessors"] if r in ids]
        assert int(sc.lanes.left_neighbor[i]) == (seg["left_neighbor_id"] or -1)
        assert int(sc.lanes.right_neighbor[i]) == (seg["right_neighbor_id"] or -1)
        assert bool(sc.lanes.is_intersection[i]) == seg["is_intersection"]
        np.testing.assert_array_equal(sc.lanes.centerlines_m[i],
                                      [[p["x"], p["y"]] for p in seg["centerline"]])


def test_small_radius_prunes_references_to_dropped_lanes(av2_sample_dir: Path,
                                                          sample_map: dict[str, Any]) -> None:
    (sc,) = list(Argoverse2Adapter(Argoverse2Config(root=av2_sample_dir, lane_radius_m=15.0))
                 .scenarios())
    kept = set(sc.lanes.lane_ids.tolist())
    assert 0 < len(kept) < 63
    refs = [r for s in sc.lanes.successors + sc.lanes.predecessors for r in s.tolist()]
    refs += [r for r in (*sc.lanes.left_neighbor.tolist(), *sc.lanes.right_neighbor.tolist())
             if r >= 0]
    assert set(refs) <= kept
    # A reference between two kept lanes survives.
    for i, lane in enumerate(sc.lanes.lane_ids.tolist()):
        expected = [r for r in sample_map["lane_segments"][str(lane)]["successors"] if r in kept]
        assert sc.lanes.successors[i].tolist() == expected


@settings(max_examples=25, deadline=None)
@given(r1=st.floats(1.0, 400.0), r2=st.floats(1.0, 400.0))
def test_crop_is_monotone_in_radius_and_exact(sample_map: dict[str, Any],
                                              sample_table: pa.Table, r1: float,
                                              r2: float) -> None:
    graph = av2_lane_graph(sample_map, "sample")
    center = np.array(focal_last_xy(sample_table))
    small, large = sorted((r1, r2))
    lanes_small = set(graph.crop(center, small).lane_ids.tolist())
    lanes_large = set(graph.crop(center, large).lane_ids.tolist())
    assert lanes_small <= lanes_large
    for k, seg in sample_map["lane_segments"].items():
        d = lane_min_distance(seg["centerline"], *center)
        if abs(d - small) > 1e-6:
            assert (int(k) in lanes_small) == (d <= small)


@pytest.mark.parametrize(
    ("points", "offsets", "center", "expected"),
    [
        ([[0, 0], [10, 0]], [0, 2], [5, 0], [0.0]),
        ([[0, 0], [10, 0]], [0, 2], [5, 3], [3.0]),
        ([[0, 0], [10, 0]], [0, 2], [13, 4], [5.0]),
        ([[0, 0], [0, 0], [4, 0]], [0, 3], [-3, 4], [5.0]),
        ([[0, 0], [10, 0], [20, 5], [20, 10]], [0, 2, 4], [15, 0], [5.0, math.sqrt(50.0)]),
    ],
    ids=["on-segment", "perpendicular", "beyond-end", "repeated-vertex", "two-lines-no-bridge"],
)
def test_polyline_distances(points: list, offsets: list, center: list, expected: list) -> None:
    got = polyline_distances_m(np.array(points, float), np.array(offsets), np.array(center, float))
    np.testing.assert_allclose(got, expected)


# ----------------------------------------------------------------------------- many scenarios


def make_variants(root: Path, table: pa.Table, map_obj: dict[str, Any], count: int,
                  seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """Write ``count`` perturbed copies of the sample; returns (id, xy offset) each."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        sid = str(uuid.UUID(bytes=rng.bytes(16), version=4))
        shift = rng.normal(0.0, 0.5, 2)
        variant = set_column(table, "scenario_id", [sid] * table.num_rows)
        variant = set_column(variant, "position_x", pc.add(table["position_x"], shift[0]))
        variant = set_column(variant, "position_y", pc.add(table["position_y"], shift[1]))
        write_scenario(root, variant, map_obj, sid)
        out.append((sid, shift))
    return out


def test_many_scenarios_round_trip_and_foreign_readers(sample_table: pa.Table,
                                                        sample_map: dict[str, Any],
                                                        tmp_path: Path) -> None:
    variants = make_variants(tmp_path / "in", sample_table, sample_map, 40)
    adapter = Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in"))
    manifest = convert(adapter, tmp_path / "out", shard_size=16)
    assert manifest["num_rows"] == 40 and len(manifest["shards"]) == 3
    assert adapter.external_refs_pruned == 40 * 17  # counted per archive, before the crop
    scenarios = load_scenarios(tmp_path / "out")
    assert [sc.scenario_id for sc in scenarios] == sorted(sid for sid, _ in variants)
    shifts = dict(variants)
    focal_row = row_of(sample_table, FOCAL, 30)
    for sc in scenarios:
        fx = sample_table["position_x"][focal_row].as_py() + shifts[sc.scenario_id][0]
        assert sc.xy_m[sc.focal_index, 30, 0] == pytest.approx(fx, abs=1e-9)
        assert sc.num_agents == 58 and sc.focal_track_id == FOCAL

    # Polars and duckdb read the shards in a process that never imports the package.
    script = f"""
import duckdb, polars as pl, sys
assert "teachers" not in sys.modules
df = pl.read_parquet({str(tmp_path / "out")!r} + "/shard-*.parquet")
assert df.height == 40, df.height
assert df.explode("tracks").height == 40 * 58
rows = duckdb.sql("SELECT count(*), sum(len(tracks)), min(len(lanes)) FROM read_parquet("
                  + repr({str(tmp_path / "out")!r} + "/shard-*.parquet") + ")").fetchall()
print(rows[0])
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          check=False, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(40, 2320, 63)"


def test_rerun_is_a_no_op_and_changed_config_is_stale(sample_table: pa.Table,
                                                       sample_map: dict[str, Any],
                                                       tmp_path: Path) -> None:
    make_variants(tmp_path / "in", sample_table, sample_map, 3)
    first = convert(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in")), tmp_path / "out")
    again = convert(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in")), tmp_path / "out")
    assert first == again
    wider = Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in", lane_radius_m=150.0))
    with pytest.raises(StaleShardsError, match="config"):
        convert(wider, tmp_path / "out")
    assert convert(wider, tmp_path / "out", overwrite=True)["config"]["lane_radius_m"] == 150.0


# ----------------------------------------------------------------------------- same output

#: sha256 of every field of the sample's scenario but ``source_file`` (a path), per lane radius,
#: as the reader of commit 2ef1749 imported it (string columns read as plain strings and hashed
#: by pc.dictionary_encode, per-lane Python checks): the faster reader must give the same values.
SAMPLE_DIGESTS = {
    100.0: "b588baec32add5f9d793d6b9dae945cf484b050522e570755e90e726b2c6080d",
    15.0: "d341b2af33e425cbb55e6a3ba92aa23f8a427ee14671044b4297e08c5f78f216",
    1e6: "7fb565d04f1327b5256f595f8c15dc2da6ac7ffaee9d9572acaa6f0bce2d4e48",
}


def scenario_digest(sc: Scenario) -> str:
    """sha256 of the scenario's fields (arrays with their dtype and shape), not its path."""
    digest = hashlib.sha256()
    lanes = sc.lanes
    for value in (sc.scenario_id, sc.dataset, sc.source_ids, sc.sample_rate_hz,
                  sc.history_steps, sc.future_steps, sc.track_ids, sc.object_types, sc.xy_m,
                  sc.heading_rad, sc.velocity_mps, sc.valid, sc.focal_index, lanes.lane_ids,
                  lanes.source_lane_ids, *lanes.centerlines_m, *lanes.successors,
                  *lanes.predecessors, lanes.left_neighbor, lanes.right_neighbor,
                  lanes.is_intersection):
        if isinstance(value, np.ndarray):
            digest.update(f"{value.dtype.str}{value.shape}".encode())
            digest.update(np.ascontiguousarray(value).tobytes())
        else:
            digest.update(repr(value).encode())
    return digest.hexdigest()


@pytest.mark.parametrize("radius", sorted(SAMPLE_DIGESTS), ids=str)
def test_sample_imports_to_the_reference_values(av2_sample_dir: Path, radius: float) -> None:
    (sc,) = Argoverse2Adapter(Argoverse2Config(root=av2_sample_dir, lane_radius_m=radius)
                              ).scenarios()
    assert scenario_digest(sc) == SAMPLE_DIGESTS[radius]


def _string_columns(table: pa.Table, change: Callable[[pa.ChunkedArray], pa.Array]) -> pa.Table:
    for name in ("track_id", "object_type", "scenario_id", "focal_track_id", "city"):
        table = table.set_column(table.schema.get_field_index(name), name, change(table[name]))
    return table


def _reordered_dictionary(column: pa.ChunkedArray) -> pa.DictionaryArray:
    # Entries sorted backwards plus one no row uses: not the order of first appearance.
    values = column.to_pylist()
    entries = [*sorted(set(values), reverse=True), "unused"]
    where = {v: i for i, v in enumerate(entries)}
    return pa.DictionaryArray.from_arrays(pa.array([where[v] for v in values], pa.int32()),
                                          pa.array(entries))


#: Other ways to write the same scenario parquet: (table change, pq.write_table options).
LAYOUTS: dict[str, tuple[Callable[[pa.Table], pa.Table], dict[str, Any]]] = {
    "plain-strings": (lambda t: t, {"use_dictionary": False}),
    "large-strings": (lambda t: _string_columns(t, lambda c: pc.cast(c, pa.large_string())),
                      {}),
    "row-groups": (lambda t: t, {"row_group_size": 500}),
    "reordered-dictionaries": (lambda t: _string_columns(t, _reordered_dictionary), {}),
}


@pytest.mark.parametrize("layout", LAYOUTS)
def test_parquet_layout_does_not_change_the_shards(layout: str, sample_table: pa.Table,
                                                   sample_map: dict[str, Any],
                                                   tmp_path: Path) -> None:
    # One path for both files (the shards store it): the reference, then the layout over it.
    parquet, _ = write_scenario(tmp_path / "in", sample_table, sample_map)
    convert(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in")), tmp_path / "ref")
    change, options = LAYOUTS[layout]
    before = parquet.read_bytes()
    pq.write_table(change(sample_table), parquet, **options)
    assert parquet.read_bytes() != before
    convert(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in")), tmp_path / "out")
    assert ((tmp_path / "out" / "shard-00000.parquet").read_bytes()
            == (tmp_path / "ref" / "shard-00000.parquet").read_bytes())
    if layout == "reordered-dictionaries":  # the case where the codes must be renumbered
        read = pq.ParquetFile(parquet, read_dictionary=["track_id"]).read(["track_id"])
        assert read["track_id"].chunk(0).dictionary[0].as_py() != sample_table["track_id"][0]


def test_lane_ids_of_an_int_subclass_are_ids(sample_map: dict[str, Any]) -> None:
    """The exact-type fast checks of the lane fields fall back to isinstance, as before."""

    class LaneId(int):
        pass

    obj = copy.deepcopy(sample_map)
    for seg in obj["lane_segments"].values():
        for side in ("left_neighbor_id", "right_neighbor_id"):
            if seg[side] is not None:
                seg[side] = LaneId(seg[side])
    got, want = av2_lane_graph(obj, "sub"), av2_lane_graph(sample_map, "plain")
    np.testing.assert_array_equal(got.left_index, want.left_index)
    np.testing.assert_array_equal(got.right_index, want.right_index)
    assert (got.left_index >= 0).any()


# ----------------------------------------------------------------------------- bad inputs

Mutation = Callable[[Path, pa.Table, dict[str, Any]], None]


def bad_table(change: Callable[[pa.Table], pa.Table]) -> Mutation:
    def mutate(root: Path, table: pa.Table, map_obj: dict[str, Any]) -> None:
        write_scenario(root, change(table), map_obj)
    return mutate


def bad_map(change: Callable[[dict[str, Any]], None]) -> Mutation:
    def mutate(root: Path, table: pa.Table, map_obj: dict[str, Any]) -> None:
        obj = copy.deepcopy(map_obj)
        change(obj)
        write_scenario(root, table, obj)
    return mutate


def lane(obj: dict[str, Any], key: str = LANE) -> dict[str, Any]:
    return dict(obj["lane_segments"][key])


def set_lane(field: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda obj: obj["lane_segments"][LANE].__setitem__(field, value)


def truncate(which: int, keep: float) -> Mutation:
    def mutate(root: Path, table: pa.Table, map_obj: dict[str, Any]) -> None:
        path = write_scenario(root, table, map_obj)[which]
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * keep)])
    return mutate


def only_file(which: str) -> Mutation:
    def mutate(root: Path, table: pa.Table, map_obj: dict[str, Any]) -> None:
        parquet, map_path = write_scenario(root, table, map_obj)
        (map_path if which == "parquet" else parquet).unlink()
    return mutate


def garbage_parquet(root: Path, table: pa.Table, map_obj: dict[str, Any]) -> None:
    write_scenario(root, table, map_obj)[0].write_bytes(b"PAR1 this is not parquet")


def nothing(root: Path, table: pa.Table, map_obj: dict[str, Any]) -> None:
    root.mkdir(parents=True, exist_ok=True)


def _del(field: str) -> Callable[[dict[str, Any]], None]:
    return lambda obj: obj["lane_segments"][LANE].pop(field)


BAD_INPUTS: list[tuple[str, Mutation, type[Exception], list[str]]] = [
    ("empty-directory", nothing, EmptyInputError, ["no scenario_<id>.parquet"]),
    ("map-file-missing", only_file("parquet"), InputFormatError, [SID, "log_map_archive_"]),
    ("parquet-truncated", truncate(0, 0.6), InputFormatError, [f"scenario_{SID}.parquet", SID]),
    ("parquet-garbage", garbage_parquet, InputFormatError, [f"scenario_{SID}.parquet", SID]),
    ("missing-column", bad_table(lambda t: t.drop_columns(["position_x"])), MissingColumnError,
     [SID, "'position_x'"]),
    ("wrong-dtype", bad_table(lambda t: set_column(t, "position_x", pc.cast(t["position_x"],
                                                   pa.string()), pa.string())),
     ColumnTypeError, [SID, "'position_x'", "string", "floating point"]),
    # a string column the dictionary read does not fit: the plain schema names its type
    ("binary-track-id", bad_table(lambda t: set_column(t, "track_id", pc.cast(t["track_id"],
                                                       pa.binary()), pa.binary())),
     ColumnTypeError, [SID, "'track_id' has type binary,", "expected string"]),
    ("missing-string-column", bad_table(lambda t: t.drop_columns(["city"])), MissingColumnError,
     [SID, "'city'"]),
    ("wrong-dtype-timestep", bad_table(lambda t: set_column(
        t, "timestep", pc.cast(t["timestep"], pa.float64()), pa.float64())),
     ColumnTypeError, [SID, "'timestep'", "integer"]),
    ("null-track-id", bad_table(lambda t: with_value(t, "track_id", OTHER, 3, None)),
     InvalidValueError, [SID, "'track_id'", "null"]),
    ("nan-position", bad_table(lambda t: with_value(t, "position_x", FOCAL, 10, math.nan)),
     InvalidValueError, [SID, f"track {FOCAL}", "position_x=nan", "timestep 10"]),
    ("inf-velocity", bad_table(lambda t: with_value(t, "velocity_y", OTHER, 7, math.inf)),
     InvalidValueError, [SID, f"track {OTHER}", "velocity_y=inf", "timestep 7"]),
    ("duplicate-row", bad_table(lambda t: pa.concat_tables([t, t.slice(row_of(t, FOCAL, 12),
                                                                       1)])),
     DuplicateIdError, [SID, f"track {FOCAL}", "timestep 12"]),
    ("focal-missing", bad_table(lambda t: without_rows(t, ~steps_of(t, FOCAL))),
     DanglingReferenceError, [SID, FOCAL]),
    ("focal-not-observed-at-49", bad_table(lambda t: without_rows(
        t, np.arange(t.num_rows) != row_of(t, FOCAL, 49))),
     TrackTooShortError, [SID, f"focal track {FOCAL}", "step 49"]),
    ("focal-future-gap", bad_table(lambda t: without_rows(
        t, ~(steps_of(t, FOCAL) & np.isin(t["timestep"].to_numpy(), [70, 71])))),
     TrackTooShortError, [SID, f"focal track {FOCAL}", "timestep 70"]),
    # 50 steps is the test split (no future, tests/data/test_byo.py); a cut future is not.
    ("too-few-steps", bad_table(lambda t: without_rows(t, t["timestep"].to_numpy() < 80)),
     TrackTooShortError, [SID, "80 steps", "110"]),
    ("negative-timestep", bad_table(lambda t: with_value(t, "timestep", OTHER, 0, -1)),
     InvalidValueError, [SID, f"track {OTHER}", "-1"]),
    ("observed-flag-wrong", bad_table(lambda t: with_value(t, "observed", FOCAL, 80, True)),
     InvalidValueError, [SID, f"track {FOCAL}", "timestep 80", "observed"]),
    ("unknown-object-type", bad_table(lambda t: set_column(
        t, "object_type", pc.if_else(steps_of(t, OTHER), "spaceship", t["object_type"]))),
     InvalidValueError, [SID, f"track {OTHER}", "'spaceship'"]),
    ("mixed-object-type", bad_table(lambda t: with_value(t, "object_type", OTHER, 5, "bus")),
     InvalidValueError, [SID, f"track {OTHER}", "'vehicle'", "'bus'"]),
    ("scenario-id-disagrees", bad_table(lambda t: set_column(t, "scenario_id",
                                                             ["other"] * t.num_rows)),
     InputFormatError, [SID, "'other'"]),
    ("two-focal-ids", bad_table(lambda t: with_value(t, "focal_track_id", OTHER, 1, OTHER)),
     InvalidValueError, [SID, "focal_track_id", OTHER]),
    ("empty-parquet", bad_table(lambda t: t.slice(0, 0)), EmptyInputError, [SID, "no rows"]),
    ("map-truncated", truncate(1, 0.5), InputFormatError, [f"log_map_archive_{SID}.json", SID,
                                                           "not valid JSON"]),
    ("map-without-lanes", bad_map(lambda obj: obj.pop("lane_segments")), InputFormatError,
     [f"log_map_archive_{SID}.json", SID, "'lane_segments'"]),
    ("map-dangling-neighbour", bad_map(set_lane("left_neighbor_id", 999999999)),
     DanglingReferenceError, [f"log_map_archive_{SID}.json", SID, f"lane {LANE}", "999999999"]),
    ("map-key-disagrees-with-id", bad_map(set_lane("id", 42)), InputFormatError,
     [SID, LANE, "42"]),
    ("map-one-point-centerline", bad_map(lambda obj: obj["lane_segments"][LANE].__setitem__(
        "centerline", lane(obj)["centerline"][:1])),
     InvalidValueError, [SID, f"lane {LANE}", "1 point", "at least 2"]),
    ("map-nan-centerline", bad_map(lambda obj: obj["lane_segments"][LANE]["centerline"][0]
                                   .__setitem__("x", math.nan)),
     InvalidValueError, [SID, f"lane {LANE}", "NaN"]),
    ("map-missing-field", bad_map(_del("successors")), InputFormatError,
     [SID, f"lane {LANE}", "'successors'"]),
    ("map-point-without-y", bad_map(lambda obj: obj["lane_segments"][LANE]["centerline"][0]
                                    .pop("y")),
     InputFormatError, [SID, f"lane {LANE}", "'y'"]),
    ("map-string-successor", bad_map(set_lane("successors", ["205119659"])), ColumnTypeError,
     [SID, f"lane {LANE}", "'successors'", "'205119659'", "integer lane ids"]),
    ("map-bool-predecessor", bad_map(set_lane("predecessors", [True])), ColumnTypeError,
     [SID, f"lane {LANE}", "'predecessors'", "True"]),
    ("map-float-neighbour", bad_map(set_lane("right_neighbor_id", 1.5)), ColumnTypeError,
     [SID, f"lane {LANE}", "'right_neighbor_id'", "1.5"]),
    ("map-successors-not-list", bad_map(set_lane("successors", 7)), ColumnTypeError,
     [SID, f"lane {LANE}", "'successors'", "expected a list"]),
    ("map-string-coordinate", bad_map(lambda obj: obj["lane_segments"][LANE]["centerline"][0]
                                      .__setitem__("x", "12.5")),
     ColumnTypeError, [SID, f"lane {LANE}", "'centerline'", "'12.5'", "numbers"]),
    ("map-intersection-not-bool", bad_map(set_lane("is_intersection", "no")), ColumnTypeError,
     [SID, f"lane {LANE}", "is_intersection", "'no'"]),
]


@pytest.mark.parametrize(("mutate", "error", "needles"), [c[1:] for c in BAD_INPUTS],
                         ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_raises_named_error(mutate: Mutation, error: type[Exception],
                                      needles: list[str], sample_table: pa.Table,
                                      sample_map: dict[str, Any], tmp_path: Path) -> None:
    mutate(tmp_path / "in", sample_table, sample_map)
    adapter = Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in"))
    with pytest.raises(error) as info:
        convert(adapter, tmp_path / "out")
    assert type(info.value) is error, repr(info.value)
    for needle in needles:
        assert needle in str(info.value), (needle, str(info.value))
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_sample_variant_without_mutation_imports(sample_table: pa.Table,
                                                 sample_map: dict[str, Any],
                                                 tmp_path: Path) -> None:
    """The no-raise row of the table above: the writer used by the mutations is sound."""
    write_scenario(tmp_path / "in", sample_table, sample_map)
    assert convert(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "in")),
                   tmp_path / "out")["num_rows"] == 1


@pytest.mark.parametrize("radius", [0.0, -1.0, math.nan, math.inf], ids=str)
def test_adapter_rejects_bad_radius(radius: float, tmp_path: Path) -> None:
    with pytest.raises(InvalidValueError, match="lane_radius_m"):
        Argoverse2Adapter(Argoverse2Config(root=tmp_path, lane_radius_m=radius))


# ----------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def app() -> Any:
    return cli


def test_cli_imports_sample(app: Any, av2_sample_dir: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["data", "import", "av2", str(av2_sample_dir), "--out",
                                      str(tmp_path / "out"), "--lane-radius-m", "50",
                                      "--shard-size", "5"])
    assert result.exit_code == 0, result.output
    assert "wrote 1 scenarios in 1 shard(s)" in result.output
    (sc,) = load_scenarios(tmp_path / "out")
    assert 0 < sc.lanes.num_lanes < 63
    again = CliRunner().invoke(app, ["data", "import", "av2", str(av2_sample_dir), "--out",
                                     str(tmp_path / "out"), "--overwrite"])
    assert again.exit_code == 0, again.output
    assert load_scenarios(tmp_path / "out")[0].lanes.num_lanes == 63


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--lane-radius-m", "0"], "--lane-radius-m"),
        (["--lane-radius-m", "-5"], "--lane-radius-m"),
        (["--lane-radius-m", "far"], "--lane-radius-m"),
        (["--shard-size", "0"], "--shard-size"),
        (["--shard-size", "1.5"], "--shard-size"),
    ],
    ids=["radius-zero", "radius-negative", "radius-text", "shard-size-zero", "shard-size-float"],
)
def test_cli_rejects_bad_options_at_parse_time(app: Any, av2_sample_dir: Path, tmp_path: Path,
                                               args: list[str], needle: str) -> None:
    result = CliRunner().invoke(app, ["data", "import", "av2", str(av2_sample_dir), "--out",
                                      str(tmp_path / "out"), *args])
    assert result.exit_code == 2 and needle in result.output
    assert not (tmp_path / "out").exists()


def test_cli_requires_existing_dir_and_out(app: Any, tmp_path: Path) -> None:
    missing = CliRunner().invoke(app, ["data", "import", "av2", str(tmp_path / "nope"), "--out",
                                       str(tmp_path / "out")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
    no_out = CliRunner().invoke(app, ["data", "import", "av2", str(tmp_path)])
    assert no_out.exit_code == 2 and "--out" in no_out.output


def test_main_turns_errors_into_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from teachers.cli.main import main

    (tmp_path / "empty").mkdir()
    monkeypatch.setattr(sys, "argv", ["teachers", "data", "import", "av2",
                                      str(tmp_path / "empty"), "--out", str(tmp_path / "out")])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("error: EmptyInputError:") and str(tmp_path / "empty") in err
    assert "Traceback" not in err


def test_what_a_window_observes_does_not_depend_on_its_future(
        sample_table: pa.Table, sample_map: dict[str, Any], tmp_path: Path) -> None:
    # bend the focal track's future (positions, heading, velocity of timesteps >= 50)
    step = sample_table["timestep"].to_numpy()
    future = steps_of(sample_table, FOCAL) & (step >= 50)
    table = sample_table
    for name, delta in (("position_x", -3.0), ("position_y", 7.0), ("heading", 0.4),
                        ("velocity_x", 1.5), ("velocity_y", -2.0)):
        values = table[name].to_numpy().copy()
        values[future] += delta * (step[future] - 49) / 60.0
        table = set_column(table, name, values)
    write_scenario(tmp_path / "a", sample_table, sample_map)
    write_scenario(tmp_path / "b", table, sample_map)
    (a,) = list(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "a")).scenarios())
    (b,) = list(Argoverse2Adapter(Argoverse2Config(root=tmp_path / "b")).scenarios())
    assert_future_does_not_leak(a, b)
