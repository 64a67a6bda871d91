import json
import re
from dataclasses import replace
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.data.formats.scenario import LaneMap, Scenario
from teachers.data.formats.scenario_arrow import (
    SCENARIO_SCHEMA,
    scenarios_to_table,
    table_to_scenarios,
)
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    iter_scenarios,
    load_scenarios,
    shard_paths,
    write_scenario_shards,
)
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.errors import (
    DanglingReferenceError,
    DuplicateIdError,
    InputFormatError,
    InvalidValueError,
    SchemaError,
    SchemaVersionError,
    StaleShardsError,
    TrackTooShortError,
)


def _spec(shard_size: int = 2, config: dict | None = None) -> ShardSetSpec:
    return ShardSetSpec("scenarios", config or {"k": 1}, {"input.xml": "abc"}, shard_size)


def _fields(sc: Scenario) -> dict:
    return {f: getattr(sc, f) for f in Scenario.__dataclass_fields__}


def test_round_trip_preserves_every_field() -> None:
    scenarios = [straight_road_scenario(f"s/{i}", num_agents=i + 1, seed=i) for i in range(4)]
    back = table_to_scenarios(scenarios_to_table(scenarios))
    for a, b in zip(scenarios, back, strict=True):
        assert a.scenario_id == b.scenario_id and a.track_ids == b.track_ids
        np.testing.assert_array_equal(a.xy_m, b.xy_m)
        np.testing.assert_array_equal(a.heading_rad, b.heading_rad)
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.lanes.left_neighbor, b.lanes.left_neighbor)
        for la, lb in zip(a.lanes.centerlines_m, b.lanes.centerlines_m, strict=True):
            np.testing.assert_array_equal(la, lb)
        assert a.source_ids == b.source_ids and a.focal_index == b.focal_index


@settings(max_examples=25, deadline=None)
@given(num_agents=st.integers(1, 6), num_steps=st.integers(50, 70), seed=st.integers(0, 99),
       heading=st.floats(-3.1, 3.1))
def test_round_trip_property(num_agents: int, num_steps: int, seed: int, heading: float) -> None:
    sc = straight_road_scenario("p", num_agents, num_steps, heading_rad=heading, seed=seed)
    back = table_to_scenarios(scenarios_to_table([sc]))[0]
    np.testing.assert_array_equal(back.xy_m, sc.xy_m)
    assert back.num_steps == num_steps


def _mutate(**changes: object) -> Scenario:
    base = straight_road_scenario()
    fields = _fields(base)
    fields.update(changes)
    return Scenario(**fields)


_BASE = straight_road_scenario()
_NAN_XY = _BASE.xy_m.copy()
_NAN_XY[1, 3, 0] = np.nan
_NOT_OBSERVED = _BASE.valid.copy()
_NOT_OBSERVED[0, 19] = False
_DANGLING = replace(_BASE.lanes, successors=[np.array([999]), *_BASE.lanes.successors[1:]])
_DUP_LANE = replace(_BASE.lanes, lane_ids=np.array([10, 10, 12]))


@pytest.mark.parametrize(
    ("changes", "error", "needle"),
    [
        ({"xy_m": _NAN_XY}, InvalidValueError, "track veh1"),
        ({"track_ids": ["a", "a", "b"]}, DuplicateIdError, "track id a"),
        ({"valid": _NOT_OBSERVED}, TrackTooShortError, "focal track veh0"),
        ({"future_steps": 40}, TrackTooShortError, r"M \+ T"),
        ({"lanes": _DANGLING}, DanglingReferenceError, "lane 999"),
        ({"lanes": _DUP_LANE}, DuplicateIdError, "lane id 10"),
        ({"object_types": ["vehicle", "tank", "vehicle"]}, SchemaError, "tank"),
        ({"focal_index": 7}, SchemaError, "focal index"),
        ({"dataset": "kitti"}, SchemaError, "kitti"),
        ({"heading_rad": np.zeros((3, 10), np.float32)}, SchemaError, "heading_rad"),
    ],
    ids=["nan-xy", "dup-track", "focal-unobserved", "too-short", "dangling-lane", "dup-lane",
         "bad-type", "bad-focal", "bad-dataset", "bad-shape"],
)
def test_scenario_validation_names_the_problem(changes: dict, error: type, needle: str) -> None:
    with pytest.raises(error, match=needle) as info:
        _mutate(**changes)
    assert "synthetic/0" in str(info.value)


def test_shard_set_is_written_with_manifest_and_read_back(tmp_path: Path) -> None:
    scenarios = [straight_road_scenario(f"s/{i}", seed=i) for i in range(5)]
    manifest = write_scenario_shards(scenarios, tmp_path, _spec())
    assert [s["num_rows"] for s in manifest["shards"]] == [2, 2, 1]
    assert json.loads((tmp_path / MANIFEST_NAME).read_text())["num_rows"] == 5
    assert [sc.scenario_id for sc in iter_scenarios(tmp_path)] == [f"s/{i}" for i in range(5)]
    # Readable without the package.
    assert pl.read_parquet(tmp_path / "shard-00000.parquet").height == 2
    rows = duckdb.sql(f"select count(*) from '{tmp_path}/shard-*.parquet'").fetchall()
    assert rows == [(5,)]
    assert not list(tmp_path.glob("*.tmp"))


def test_resume_after_crash_gives_same_bytes(tmp_path: Path) -> None:
    scenarios = [straight_road_scenario(f"s/{i}", seed=i) for i in range(5)]
    full, crashed = tmp_path / "full", tmp_path / "crashed"
    write_scenario_shards(scenarios, full, _spec())

    def crashing():
        for i, sc in enumerate(scenarios):
            if i == 3:
                raise KeyboardInterrupt
            yield sc

    with pytest.raises(KeyboardInterrupt):
        write_scenario_shards(crashing(), crashed, _spec())
    assert not (crashed / MANIFEST_NAME).exists()
    with pytest.raises(InputFormatError, match="unfinished"):
        shard_paths(crashed)
    write_scenario_shards(scenarios, crashed, _spec())
    for name in ["shard-00000.parquet", "shard-00001.parquet", "shard-00002.parquet",
                 MANIFEST_NAME]:
        assert (full / name).read_bytes() == (crashed / name).read_bytes()


def test_stale_set_is_refused_then_overwritten(tmp_path: Path) -> None:
    scenarios = [straight_road_scenario(f"s/{i}", seed=i) for i in range(3)]
    write_scenario_shards(scenarios, tmp_path, _spec(config={"k": 1}))
    with pytest.raises(StaleShardsError, match="config"):
        write_scenario_shards(scenarios, tmp_path, _spec(config={"k": 2}))
    manifest = write_scenario_shards(scenarios[:1], tmp_path, _spec(config={"k": 2}),
                                     overwrite=True)
    assert manifest["num_rows"] == 1 and len(load_scenarios(tmp_path)) == 1


def test_duplicate_scenario_ids_are_refused(tmp_path: Path) -> None:
    scenarios = [straight_road_scenario("same", seed=i) for i in range(2)]
    with pytest.raises(DuplicateIdError, match="same"):
        write_scenario_shards(scenarios, tmp_path, _spec())


def test_foreign_and_truncated_shards_are_named(tmp_path: Path) -> None:
    table = scenarios_to_table([straight_road_scenario()])
    foreign = tmp_path / "foreign.parquet"
    pq.write_table(table.replace_schema_metadata({}), foreign)
    with pytest.raises(SchemaVersionError, match="foreign.parquet"):
        list(iter_scenarios(foreign))
    newer = tmp_path / "newer.parquet"
    pq.write_table(table.replace_schema_metadata({b"teachers.schema_version": b"99"}), newer)
    with pytest.raises(SchemaVersionError, match="version 99"):
        list(iter_scenarios(newer))
    truncated = tmp_path / "truncated.parquet"
    pq.write_table(table, truncated)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(InputFormatError, match="truncated.parquet"):
        list(iter_scenarios(truncated))
    assert SCENARIO_SCHEMA.names[0] == "scenario_id"


def test_empty_lane_map_is_valid() -> None:
    sc = _mutate(lanes=LaneMap.empty())
    back = table_to_scenarios(scenarios_to_table([sc]))[0]
    assert back.lanes.num_lanes == 0


@pytest.mark.parametrize(("field", "value", "fragment"), [
    ("speed", 3000.0, "velocity_mps of magnitude 3000"),
    ("x", 2e7, "xy_m of magnitude 2e+07 m"),
    ("heading", 90.0, "degrees given?"),
    ("lane", 1e308, "centerline has a coordinate of magnitude 1e+308 m"),
])
def test_values_outside_physical_bounds_are_named(field: str, value: float,
                                                  fragment: str) -> None:
    import dataclasses

    from teachers.data.sources.synthetic import straight_road_scenario
    from teachers.errors import InvalidValueError

    sc = straight_road_scenario("bounds/0", num_agents=2, speed_mps=10.0, heading_rad=0.0,
                                seed=0)
    with pytest.raises(InvalidValueError, match=re.escape(fragment)):
        if field == "speed":
            velocity = sc.velocity_mps.copy()
            velocity[1, 3] = [value, 0.0]
            dataclasses.replace(sc, velocity_mps=velocity).validate()
        elif field == "x":
            xy = sc.xy_m.copy()
            xy[1, 3, 0] = value
            dataclasses.replace(sc, xy_m=xy).validate()
        elif field == "heading":
            heading = sc.heading_rad.copy()
            heading[0, 2] = value
            dataclasses.replace(sc, heading_rad=heading).validate()
        else:
            lines = list(sc.lanes.centerlines_m)
            lines[0] = lines[0].copy()
            lines[0][0, 0] = value
            lanes = dataclasses.replace(sc.lanes, centerlines_m=lines)
            dataclasses.replace(sc, lanes=lanes).validate()
