"""Box sizes in the scenario format: validation, the optional ``boxes`` shard column, old bytes.

A scenario may hold ``length_m`` / ``width_m`` (``[A, W]``, WOMD); a shard holds the ``boxes``
column only where one of its scenarios has them, so the shards of every other source have the
bytes they had before the column existed (the digests below were taken with commit 579ce67,
before it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.data.formats.scenario import Scenario
from teachers.data.formats.scenario_arrow import (
    BOXES_FIELD,
    SCENARIO_SCHEMA,
    scenarios_to_table,
    table_to_scenarios,
)
from teachers.data.formats.shards import (
    ShardSetSpec,
    file_sha256,
    load_scenarios,
    write_scenario_shards,
)
from teachers.data.sources.argoverse2 import Argoverse2Adapter, Argoverse2Config
from teachers.data.sources.commonroad.adapter import CommonRoadAdapter, CommonRoadConfig
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.sources.womd.adapter import Decoder, WomdAdapter, WomdConfig
from teachers.data.sources.womd.record import record_from_message
from teachers.data.sources.womd.tfrecord import iter_records
from teachers.data.sources.womd.wire import decode_scenario
from teachers.errors import InvalidValueError, SchemaError

SPEC = ShardSetSpec("scenarios", {"k": 1}, {"in": "x"}, 2)


def boxed(sc: Scenario, seed: int = 0) -> Scenario:
    """``sc`` with seeded box sizes (a car's, give or take)."""
    rng = np.random.default_rng(seed)
    shape = sc.valid.shape
    return dataclasses.replace(sc, length_m=rng.uniform(3.5, 5.5, shape).astype(np.float32),
                               width_m=rng.uniform(1.6, 2.2, shape).astype(np.float32))


def shard_digests(scenarios: list[Scenario], out: Path) -> list[str]:
    write_scenario_shards(scenarios, out, SPEC)
    return [file_sha256(p) for p in sorted(out.glob("shard-*.parquet"))]


def fixed_source(scenarios: list[Scenario]) -> list[Scenario]:
    """The scenarios with a constant source file (the shards store the absolute path)."""
    return [dataclasses.replace(sc, source_file="input") for sc in scenarios]


# ----------------------------------------------------------------------------- round trip


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=5), st.integers(0, 2**16))
def test_boxes_round_trip_through_a_table(has: list[bool], seed: int) -> None:
    scenarios = [straight_road_scenario(f"s/{i}", num_agents=1 + i % 3, seed=seed + i)
                 for i in range(len(has))]
    scenarios = [boxed(sc, seed + i) if h else sc
                 for i, (sc, h) in enumerate(zip(scenarios, has, strict=True))]
    table = scenarios_to_table(scenarios)
    assert (BOXES_FIELD.name in table.schema.names) == any(has)
    back = table_to_scenarios(table)
    for sc, got in zip(scenarios, back, strict=True):
        assert got.has_boxes == sc.has_boxes
        if sc.has_boxes:
            assert got.length_m is not None and got.width_m is not None
            assert got.length_m.dtype == np.float32 and got.width_m.dtype == np.float32
            np.testing.assert_array_equal(got.length_m, sc.length_m)
            np.testing.assert_array_equal(got.width_m, sc.width_m)
        else:
            assert got.length_m is None and got.width_m is None
        np.testing.assert_array_equal(got.xy_m, sc.xy_m)


def test_boxes_round_trip_through_a_shard_set(tmp_path: Path) -> None:
    scenarios = [boxed(straight_road_scenario(f"s/{i}", seed=i), i) for i in range(3)]
    scenarios[1] = dataclasses.replace(scenarios[1], length_m=None, width_m=None)
    write_scenario_shards(scenarios, tmp_path, SPEC)
    back = load_scenarios(tmp_path)
    assert [sc.has_boxes for sc in back] == [True, False, True]
    for sc, got in zip(scenarios, back, strict=True):
        if sc.has_boxes:
            np.testing.assert_array_equal(got.length_m, sc.length_m)
            np.testing.assert_array_equal(got.width_m, sc.width_m)
    # shard 1 holds only scenario 2; shard 0 holds 0 (boxed) and 1 (null)
    shard0 = pq.read_table(tmp_path / "shard-00000.parquet")
    assert shard0.column("boxes").null_count == 1


def test_a_reader_of_the_old_columns_reads_a_shard_with_boxes(tmp_path: Path) -> None:
    # What a reader that checks the columns of SCENARIO_SCHEMA (as every reader before the
    # column did) sees: the same scenarios, without boxes.
    scenarios = [boxed(straight_road_scenario(f"s/{i}", seed=i), i) for i in range(2)]
    write_scenario_shards(scenarios, tmp_path, SPEC)
    table = pq.read_table(tmp_path / "shard-00000.parquet", columns=SCENARIO_SCHEMA.names)
    back = table_to_scenarios(table)
    assert [sc.has_boxes for sc in back] == [False, False]
    np.testing.assert_array_equal(back[1].xy_m, scenarios[1].xy_m)


# ----------------------------------------------------------------------------- validation


def _edit(**changes: Callable[[Scenario], object]) -> Callable[[Scenario], dict]:
    return lambda sc: {name: make(sc) for name, make in changes.items()}


def _sizes(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    assert sc.length_m is not None and sc.width_m is not None
    return sc.length_m, sc.width_m


def _with(values: np.ndarray, step: int, value: float) -> np.ndarray:
    out = values.copy()
    out[1, step] = value
    return out


# name -> (changes to a boxed 3-track scenario, error, texts the message must hold)
BAD_BOXES = {
    "length-without-width": (_edit(width_m=lambda sc: None), SchemaError,
                             ("length_m is given without width_m",)),
    "width-without-length": (_edit(length_m=lambda sc: None), SchemaError,
                             ("width_m is given without length_m",)),
    "wrong-shape": (_edit(length_m=lambda sc: _sizes(sc)[0][:, :-1]), SchemaError,
                    ("length_m has shape (3, 54)", "expected [3, 55]")),
    "not-floats": (_edit(width_m=lambda sc: np.ones(sc.valid.shape, np.int64)), SchemaError,
                   ("width_m", "dtype int64")),
    "nan-at-a-valid-step": (_edit(length_m=lambda sc: _with(_sizes(sc)[0], 7, np.nan)),
                            InvalidValueError, ("track veh1 has length_m nan at step 7",)),
    "inf": (_edit(width_m=lambda sc: _with(_sizes(sc)[1], 3, np.inf)), InvalidValueError,
            ("track veh1 has width_m inf at step 3",)),
    "negative": (_edit(length_m=lambda sc: _with(_sizes(sc)[0], 0, -1.0)), InvalidValueError,
                 ("track veh1 has length_m -1 at step 0", "[0, 100]")),
    "millimetres": (_edit(length_m=lambda sc: _with(_sizes(sc)[0], 9, 4500.0)),
                    InvalidValueError, ("track veh1 has length_m 4500 at step 9",
                                        "millimetres given?")),
}


@pytest.mark.parametrize("case", sorted(BAD_BOXES), ids=str)
def test_bad_box_sizes_are_named_errors(case: str) -> None:
    edit, error, needles = BAD_BOXES[case]
    sc = boxed(straight_road_scenario("w/bad", num_agents=3))
    with pytest.raises(error) as info:
        dataclasses.replace(sc, **edit(sc))
    message = str(info.value)
    assert "scenario w/bad" in message
    for needle in needles:
        assert needle in message, message


def test_values_of_invalid_steps_are_not_checked() -> None:
    sc = boxed(straight_road_scenario("w/ok", num_agents=2))
    valid = sc.valid.copy()
    valid[1, 40:] = False
    length = _sizes(sc)[0].copy()
    length[1, 40] = np.nan
    length[1, 41] = -1.0  # WOMD's "no box" marker, never read
    dataclasses.replace(sc, valid=valid, length_m=length)  # no error


def _set_boxes(table: pa.Table, column: pa.Array) -> pa.Table:
    return table.set_column(table.schema.get_field_index("boxes"), "boxes", column)


def _boxes_struct(lengths: list[list[float]], widths: list[list[float]]) -> pa.StructArray:
    return pa.StructArray.from_arrays(
        [pa.array(lengths, pa.list_(pa.float32())), pa.array(widths, pa.list_(pa.float32()))],
        names=["length", "width"])


def test_a_shard_with_bad_boxes_names_scenario_and_track() -> None:
    sc = boxed(straight_road_scenario("w/0", num_agents=2, num_steps=55))
    table = scenarios_to_table([sc])
    steps = [1.0] * 55
    one_box = pa.ListArray.from_arrays(pa.array([0, 1], pa.int32()),
                                       _boxes_struct([steps], [steps]))
    with pytest.raises(SchemaError, match=r"scenario w/0 has 1 boxes for 2 tracks"):
        table_to_scenarios(_set_boxes(table, one_box), where="shard.parquet")
    short = pa.ListArray.from_arrays(pa.array([0, 2], pa.int32()),
                                     _boxes_struct([steps, steps[:54]], [steps, steps]))
    with pytest.raises(SchemaError, match=r"scenario w/0 track veh1 has 54 box lengths"):
        table_to_scenarios(_set_boxes(table, short), where="shard.parquet")
    wrong = table.set_column(table.schema.get_field_index("boxes"), "boxes",
                             pa.array([[1.0, 2.0]], pa.list_(pa.float64())))
    with pytest.raises(SchemaError, match="column 'boxes' has type"):
        table_to_scenarios(wrong, where="shard.parquet")


# ----------------------------------------------------------------------------- old bytes

#: sha256 of each shard (SPEC: 2 scenarios a shard) of the scenarios below, source_file set to
#: "input", as commit 579ce67 (before box sizes) wrote them.
OLD_SHARD_DIGESTS = {
    "av2": ["a28ae891890935c8d137989dfc6058a953cd86cb79c8c13e1177d79878e41dc4"],
    "commonroad": ["413bda4588afce9837cbc44a696f9cefb81bbceb90060d7c05db95c5f6738803",
                   "c61cf4405e6c96bd6122a03b7ddebc8135d5ac588c3f06675e3100644fb4ca7f"],
    "synthetic": ["928c7b17e092e025d3793d4a5063f9dd03f50eb43458ea7d1db9ccef5fdb6faa",
                  "5eb9cb342ce392a3d4c77b6c0723764309632b125bb61bf985b64bf58777f8c3"],
    # the WOMD sample's scenarios without their boxes: the shards an old import wrote
    "womd-without-boxes": ["c8af432bfe53dcf46a0525a05951b1c120ce48038796b84bd29d0aae9cbf0d00",
                           "23152ebd361f53955a42a2ce795b2ffe7d3909938a34a1a778224b6033fdcf8e"],
}


def _old_byte_scenarios(name: str, shared: Path) -> list[Scenario]:
    if name == "av2":
        return fixed_source(list(Argoverse2Adapter(Argoverse2Config(
            root=shared / "av2-sample")).scenarios()))
    if name == "commonroad":
        adapter = CommonRoadAdapter([shared / "ngsim-commonroad" / "USA_Peach-4_6_T-1.xml"],
                                    CommonRoadConfig())
        return fixed_source(list(adapter.scenarios())[:4])
    if name == "synthetic":
        return [straight_road_scenario(f"s/{i}", seed=i) for i in range(3)]
    womd = WomdAdapter(WomdConfig(root=shared / "womd-sample")).scenarios()
    return [dataclasses.replace(sc, length_m=None, width_m=None)
            for sc in fixed_source(list(womd))]


#: The pyarrow that wrote the digests above: another release writes other Parquet bytes for the
#: same table (its name and version in every footer, and with 27.0.0 more than that), so the
#: bytes are compared under this one only. pyproject.toml keeps installs below 27, so a fresh
#: install (``make test``) has it.
RECORDED_PYARROW = "26.0.1"


@pytest.mark.skipif(pa.__version__ != RECORDED_PYARROW,
                    reason=f"shard digests recorded with pyarrow {RECORDED_PYARROW}, "
                           f"this is {pa.__version__}")
@pytest.mark.parametrize("name", sorted(OLD_SHARD_DIGESTS), ids=str)
def test_shards_without_boxes_keep_their_bytes(name: str, shared_data: Path,
                                               tmp_path: Path) -> None:
    scenarios = _old_byte_scenarios(name, shared_data)
    assert not any(sc.has_boxes for sc in scenarios)
    assert shard_digests(scenarios, tmp_path / "out") == OLD_SHARD_DIGESTS[name]
    assert BOXES_FIELD.name not in pq.read_schema(tmp_path / "out" / "shard-00000.parquet").names


# ----------------------------------------------------------------------------- WOMD


@pytest.fixture(scope="module")
def womd_sample(shared_data: Path) -> Path:
    return shared_data / "womd-sample" / "motion_data_one_scenario.tfrecord"


@pytest.mark.parametrize("decoder", list(Decoder), ids=lambda d: d.value)
def test_womd_boxes_are_the_records_length_and_width(womd_sample: Path,
                                                     decoder: Decoder) -> None:
    from teachers.data.sources.womd.proto import scenario_class

    (data,) = list(iter_records(womd_sample))
    record = decode_scenario(data)
    assert record_from_message(scenario_class().FromString(data)).differences(record) == []
    shape = (len(record.track_ids), len(record.timestamps_s))
    valid = record.valid.reshape(shape)
    scenarios = list(WomdAdapter(WomdConfig(root=womd_sample, decoder=decoder)).scenarios())
    assert len(scenarios) == 3
    for sc in scenarios:
        assert sc.has_boxes and sc.length_m is not None and sc.width_m is not None
        np.testing.assert_array_equal(sc.length_m, np.where(valid, record.length_m.reshape(shape),
                                                            0.0))
        np.testing.assert_array_equal(sc.width_m, np.where(valid, record.width_m.reshape(shape),
                                                           0.0))
    # the sample's boxes, by value: a pedestrian's and the longest (a bus or truck's)
    focal = scenarios[0]
    step = focal.history_steps - 1
    length, width = _sizes(focal)
    assert focal.object_types[focal.focal_index] == "pedestrian"
    assert (round(float(length[focal.focal_index, step]), 4),
            round(float(width[focal.focal_index, step]), 4)) == (0.9183, 0.8192)
    assert round(float(length.max()), 3) == 14.683


def test_womd_shards_hold_the_boxes(womd_sample: Path, tmp_path: Path) -> None:
    scenarios = list(WomdAdapter(WomdConfig(root=womd_sample)).scenarios())
    write_scenario_shards(scenarios, tmp_path, SPEC)
    assert BOXES_FIELD.name in pq.read_schema(tmp_path / "shard-00000.parquet").names
    for sc, got in zip(scenarios, load_scenarios(tmp_path), strict=True):
        np.testing.assert_array_equal(got.length_m, sc.length_m)
        np.testing.assert_array_equal(got.width_m, sc.width_m)
