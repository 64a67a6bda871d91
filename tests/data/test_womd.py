"""Waymo Open Motion adapter: the real sample record, its schema, bad records, CLI, a model."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.scenario import Scenario, has_future
from teachers.data.formats.shards import load_scenarios
from teachers.data.sources.womd.adapter import (
    WOMD_OBJECT_TYPES,
    WomdAdapter,
    WomdConfig,
    find_tfrecords,
    read_scenario_protos,
    womd_lane_graph,
)
from teachers.data.sources.womd.proto import (
    ENUMS,
    MESSAGES,
    enum_name,
    message_classes,
    scenario_class,
)
from teachers.data.sources.womd.record import record_from_message
from teachers.data.sources.womd.tfrecord import crc32c, iter_records, masked_crc32c, record_bytes
from teachers.data.view.lanes import polyline_distances_m
from teachers.errors import (
    DanglingReferenceError,
    DuplicateIdError,
    EmptyInputError,
    InputFormatError,
    InvalidValueError,
    ProtoDecodeError,
    RecordFormatError,
    TrackTooShortError,
)
from teachers.metrics.horizons import (
    WOMD_HORIZONS_S,
    horizon_steps,
    metrics_at_horizons,
)
from tests.train.conftest import TINY

from .causal import assert_future_does_not_leak

SID = "637f20cafde22ff8"
#: tracks_to_predict of the sample: (track index, track id, difficulty).
TO_PREDICT = [(72, "2320", "LEVEL_1"), (43, "1676", "LEVEL_1"), (42, "1675", "LEVEL_2")]


@pytest.fixture(scope="module")
def sample_path(shared_data: Path) -> Path:
    return shared_data / "womd-sample" / "motion_data_one_scenario.tfrecord"


@pytest.fixture(scope="module")
def sample_proto(sample_path: Path) -> Any:
    records = list(read_scenario_protos(sample_path))
    assert [index for index, _ in records] == [0]
    return records[0][1]


@pytest.fixture(scope="module")
def imported(sample_path: Path) -> tuple[WomdAdapter, list[Scenario]]:
    adapter = WomdAdapter(WomdConfig(root=sample_path))
    return adapter, list(adapter.scenarios())


# ----------------------------------------------------------------------------- framing, schema


@pytest.mark.parametrize("data, expected", [
    (b"", 0x00000000),
    (b"123456789", 0xE3069283),
    (bytes(32), 0x8A9136AA),  # RFC 3720 B.4
    (b"\xff" * 32, 0x62A8AB43),
    (bytes(range(32)), 0x46DD794E),
], ids=["empty", "check-string", "zeros", "ones", "incrementing"])
def test_crc32c_known_values(data: bytes, expected: int) -> None:
    assert crc32c(data) == expected


def test_sample_framing_and_checksums(sample_path: Path) -> None:
    raw = sample_path.read_bytes()
    records = list(iter_records(sample_path))
    assert len(records) == 1
    length = int.from_bytes(raw[:8], "little")
    assert length == len(records[0]) == len(raw) - 16
    assert int.from_bytes(raw[8:12], "little") == masked_crc32c(raw[:8])
    assert int.from_bytes(raw[-4:], "little") == masked_crc32c(records[0])
    assert record_bytes(records[0]) == raw


def test_sample_counts_from_the_parsed_proto(sample_proto: Any) -> None:
    sc = sample_proto
    assert sc.scenario_id == SID and sc.current_time_index == 10
    assert len(sc.timestamps_seconds) == 91
    assert len(sc.tracks) == 83 and all(len(t.states) == 91 for t in sc.tracks)
    assert len(sc.map_features) == 301
    assert len(sc.dynamic_map_states) == 91
    assert [(r.track_index, str(sc.tracks[r.track_index].id),
             enum_name("RequiredPrediction", "DifficultyLevel", r.difficulty))
            for r in sc.tracks_to_predict] == TO_PREDICT
    kinds: dict[str, int] = {}
    for feature in sc.map_features:
        kind = feature.WhichOneof("feature_data")
        kinds[kind] = kinds.get(kind, 0) + 1
    assert kinds == {"lane": 199, "road_line": 59, "road_edge": 28, "stop_sign": 8,
                     "crosswalk": 4, "speed_bump": 3}
    # Every field of the record is one the schema declares.
    samples = [sc, sc.tracks[0], sc.tracks[0].states[0], sc.dynamic_map_states[0],
               sc.dynamic_map_states[0].lane_states[0], sc.tracks_to_predict[0]]
    samples += [getattr(f, f.WhichOneof("feature_data")) for f in sc.map_features]
    samples += [f.lane.left_neighbors[0] for f in sc.map_features
                if f.WhichOneof("feature_data") == "lane" and f.lane.left_neighbors][:5]
    assert all(len(m.UnknownFields()) == 0 for m in samples)


#: Field numbers checked against the official scenario.proto / map.proto, one row per message.
OFFICIAL_NUMBERS = {
    "ObjectState": {"center_x": 2, "center_y": 3, "center_z": 4, "length": 5, "width": 6,
                    "height": 7, "heading": 8, "velocity_x": 9, "velocity_y": 10, "valid": 11},
    "Track": {"id": 1, "object_type": 2, "states": 3},
    "DynamicMapState": {"lane_states": 1},
    "RequiredPrediction": {"track_index": 1, "difficulty": 2},
    "Scenario": {"scenario_id": 5, "timestamps_seconds": 1, "current_time_index": 10,
                 "tracks": 2, "dynamic_map_states": 7, "map_features": 8, "sdc_track_index": 6,
                 "objects_of_interest": 4, "tracks_to_predict": 11,
                 "compressed_frame_laser_data": 12, "frame_camera_tokens": 13},
    "TrafficSignalLaneState": {"lane": 1, "state": 2, "stop_point": 3},
    "MapFeature": {"id": 1, "lane": 3, "road_line": 4, "road_edge": 5, "stop_sign": 7,
                   "crosswalk": 8, "speed_bump": 9, "driveway": 10},
    "MapPoint": {"x": 1, "y": 2, "z": 3},
    "BoundarySegment": {"lane_start_index": 1, "lane_end_index": 2, "boundary_feature_id": 3,
                        "boundary_type": 4},
    "LaneNeighbor": {"feature_id": 1, "self_start_index": 2, "self_end_index": 3,
                     "neighbor_start_index": 4, "neighbor_end_index": 5, "boundaries": 6},
    "LaneCenter": {"speed_limit_mph": 1, "type": 2, "interpolating": 3, "polyline": 8,
                   "entry_lanes": 9, "exit_lanes": 10, "left_boundaries": 13,
                   "right_boundaries": 14, "left_neighbors": 11, "right_neighbors": 12},
    "RoadEdge": {"type": 1, "polyline": 2},
    "RoadLine": {"type": 1, "polyline": 2},
    "StopSign": {"lane": 1, "position": 2},
    "Crosswalk": {"polygon": 1},
    "SpeedBump": {"polygon": 1},
    "Driveway": {"polygon": 1},
}


@pytest.mark.parametrize("message", sorted(OFFICIAL_NUMBERS), ids=str)
def test_schema_field_numbers(message: str) -> None:
    descriptor = message_classes()[message].DESCRIPTOR
    assert {f.name: f.number for f in descriptor.fields} == OFFICIAL_NUMBERS[message]


def test_schema_details() -> None:
    classes = message_classes()
    lane = classes["LaneCenter"].DESCRIPTOR
    assert lane.fields_by_name["entry_lanes"].GetOptions().packed
    oneof = classes["MapFeature"].DESCRIPTOR.oneofs_by_name["feature_data"]
    assert [f.name for f in oneof.fields] == ["lane", "road_line", "road_edge", "stop_sign",
                                              "crosswalk", "speed_bump", "driveway"]
    assert set(MESSAGES) >= set(OFFICIAL_NUMBERS) | {"Map", "DynamicState"}
    assert ENUMS["TrafficSignalLaneState.State"][-1] == ("LANE_STATE_FLASHING_CAUTION", 8)
    assert enum_name("Track", "ObjectType", 9) == "9"
    # Round trip through the wire format, every level of nesting.
    sc = scenario_class()(scenario_id="x", current_time_index=1)
    sc.timestamps_seconds.extend([0.0, 0.1])
    feature = sc.map_features.add(id=7)
    feature.lane.polyline.add(x=1.0, y=2.0)
    feature.lane.exit_lanes.extend([8, 9])
    assert scenario_class().FromString(sc.SerializeToString()) == sc


# ----------------------------------------------------------------------------- the import


def test_every_track_and_state_is_in_every_scenario(
        sample_proto: Any, imported: tuple[WomdAdapter, list[Scenario]]) -> None:
    adapter, scenarios = imported
    assert [sc.scenario_id for sc in scenarios] == [f"{SID}/{tid}" for _, tid, _ in TO_PREDICT]
    proto_valid = np.array([[s.valid for s in t.states] for t in sample_proto.tracks])
    proto_xy = np.array([[(s.center_x, s.center_y) for s in t.states]
                         for t in sample_proto.tracks])
    assert int(proto_valid.sum()) == 4596
    for sc, (index, track_id, difficulty) in zip(scenarios, TO_PREDICT, strict=True):
        assert sc.dataset == "womd" and sc.sample_rate_hz == 10.0
        assert (sc.history_steps, sc.future_steps, sc.num_steps) == (11, 80, 91)
        assert sc.focal_index == index and sc.focal_track_id == track_id
        assert sc.source_ids["difficulty"] == difficulty
        assert sc.source_ids["num_dynamic_map_states"] == 91
        assert sc.track_ids == [str(t.id) for t in sample_proto.tracks]
        assert sc.object_types == [WOMD_OBJECT_TYPES[t.object_type] for t in sample_proto.tracks]
        np.testing.assert_array_equal(sc.valid.sum(axis=1), proto_valid.sum(axis=1))
        np.testing.assert_array_equal(sc.valid, proto_valid)
        np.testing.assert_array_equal(sc.xy_m[proto_valid], proto_xy[proto_valid])
        assert not sc.xy_m[~proto_valid].any()
    assert adapter.stats.records == 1 and adapter.stats.scenarios == 3
    assert adapter.stats.tracks == 83 and adapter.stats.valid_states == 4596
    assert adapter.stats.other_map_features == {"road_line": 59, "road_edge": 28,
                                                 "stop_sign": 8, "crosswalk": 4,
                                                 "speed_bump": 3}


def test_every_lane_center_is_in_the_graph(sample_proto: Any) -> None:
    graph = womd_lane_graph(record_from_message(sample_proto), "sample")
    lanes = [f for f in sample_proto.map_features if f.WhichOneof("feature_data") == "lane"]
    assert graph.num_lanes == len(lanes) == 199
    assert graph.lane_ids.tolist() == [f.id for f in lanes]
    assert graph.external_refs_pruned == 0
    for feature, line in zip(lanes, graph.centerlines_m, strict=True):
        points = np.array([(p.x, p.y) for p in feature.lane.polyline])
        # The one single-point lane (id 529) is kept as a zero-length two-point lane.
        expected = np.repeat(points, 2, axis=0) if len(points) == 1 else points
        np.testing.assert_array_equal(line, expected)
    succ: dict[int, list[int]] = {int(graph.lane_ids[o]): [] for o in range(graph.num_lanes)}
    for owner, target in zip(graph.succ_owner.tolist(), graph.succ_target.tolist(), strict=True):
        succ[int(graph.lane_ids[owner])].append(int(graph.lane_ids[target]))
    assert succ == {f.id: list(f.lane.exit_lanes) for f in lanes}
    assert graph.pred_owner.size == sum(len(f.lane.entry_lanes) for f in lanes)
    for i, feature in enumerate(lanes):
        for side, index in (("left_neighbors", graph.left_index[i]),
                            ("right_neighbors", graph.right_index[i])):
            ids = [n.feature_id for n in getattr(feature.lane, side)]
            assert (index < 0) == (not ids)
            assert index < 0 or int(graph.lane_ids[index]) in ids
    assert 0 < int(graph.is_intersection.sum()) < graph.num_lanes


def test_lanes_are_cropped_around_the_focal_agent(
        imported: tuple[WomdAdapter, list[Scenario]], sample_proto: Any) -> None:
    graph = womd_lane_graph(record_from_message(sample_proto), "sample")
    all_ids = set(graph.lane_ids.tolist())
    for sc in imported[1]:
        center = sc.xy_m[sc.focal_index, sc.history_steps - 1]
        lines = sc.lanes.centerlines_m
        assert 0 < sc.lanes.num_lanes < graph.num_lanes
        assert set(sc.lanes.lane_ids.tolist()) <= all_ids
        offsets = np.cumsum([0] + [len(line) for line in lines])
        dist = polyline_distances_m(np.concatenate(lines), offsets, center)
        assert dist.max() <= 100.0
        dropped = ~np.isin(graph.lane_ids, sc.lanes.lane_ids)
        all_dist = polyline_distances_m(graph.points_m, graph.point_offsets, center)
        assert all_dist[dropped].min() > 100.0


def test_cli_import_inspect_plot(sample_path: Path, tmp_path: Path, sample_proto: Any) -> None:
    runner = CliRunner()
    out = tmp_path / "womd"
    result = runner.invoke(cli, ["data", "import", "womd", str(sample_path.parent), "--out",
                                 str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "wrote 3 scenarios" in result.output
    assert "83 tracks, 4596 valid states, 199 lanes" in result.output
    shard = load_scenarios(out)
    proto_valid = np.array([[s.valid for s in t.states] for t in sample_proto.tracks])
    for sc in shard:  # the shard holds every valid state of every track
        np.testing.assert_array_equal(sc.valid.sum(axis=1), proto_valid.sum(axis=1))
    assert [sc.focal_track_id for sc in shard] == [tid for _, tid, _ in TO_PREDICT]
    result = runner.invoke(cli, ["data", "inspect", str(out)], catch_exceptions=False)
    assert result.exit_code == 0 and "womd: 3" in result.output
    png = tmp_path / "plot.png"
    result = runner.invoke(cli, ["data", "plot", f"{SID}/1676", "--shards", str(out), "--out",
                                 str(png)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    short = runner.invoke(cli, ["data", "import", "womd", str(sample_path), "--out",
                                str(tmp_path / "short"), "--future-steps", "30"],
                          catch_exceptions=False)
    assert short.exit_code == 0, short.output
    assert {sc.future_steps for sc in load_scenarios(tmp_path / "short")} == {30}
    bad = runner.invoke(cli, ["data", "import", "womd", str(sample_path), "--out",
                              str(tmp_path / "bad"), "--future-steps", "81"])
    assert bad.exit_code == 2 and "81" in bad.output


# ----------------------------------------------------------------------------- bad input


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _flip(data: bytes, offset: int) -> bytes:
    return data[:offset] + bytes([data[offset] ^ 0x01]) + data[offset + 1:]


#: name -> (file bytes from the sample file's bytes, error, text the message must hold).
FRAMING_CASES: dict[str, tuple[Callable[[bytes], bytes], type[Exception], str]] = {
    "truncated-length": (lambda raw: raw[:5], RecordFormatError, "record 0 (byte offset 0): "
                         "truncated header"),
    "bad-length-crc": (lambda raw: _flip(raw, 9), RecordFormatError, "length checksum"),
    "bad-length": (lambda raw: _flip(raw, 2), RecordFormatError, "length checksum"),
    "bad-data-crc": (lambda raw: _flip(raw, len(raw) - 2), RecordFormatError, "data checksum"),
    "bad-data": (lambda raw: _flip(raw, 5000), RecordFormatError, "data checksum"),
    "truncated-data": (lambda raw: raw[: len(raw) // 2], RecordFormatError, "truncated record"),
    "no-data-crc": (lambda raw: raw[:-4], RecordFormatError, "truncated record"),
    "second-record-truncated": (lambda raw: raw + raw[:11], RecordFormatError,
                                "record 1 (byte offset 952963): truncated header"),
    "garbage-proto": (lambda raw: record_bytes(b"\xff\xff\xff\xff\xff"), ProtoDecodeError,
                      "record 0: 5 bytes that are not a waymo.open_dataset.Scenario"),
    "garbage-second-proto": (lambda raw: raw + record_bytes(b"\x0a\x09abc"), ProtoDecodeError,
                             "record 1"),
    "empty-message": (lambda raw: record_bytes(b""), InputFormatError, "no scenario_id"),
}


@pytest.mark.parametrize("case", sorted(FRAMING_CASES), ids=str)
def test_malformed_records_raise_named_errors(case: str, sample_path: Path,
                                             tmp_path: Path) -> None:
    make, error, needle = FRAMING_CASES[case]
    path = _write(tmp_path / "bad.tfrecord", make(sample_path.read_bytes()))
    with pytest.raises(error) as info:
        list(WomdAdapter(WomdConfig(root=path)).scenarios())
    assert str(path) in str(info.value)
    assert needle in str(info.value)


@pytest.fixture(scope="module")
def small_proto(sample_proto: Any) -> Any:
    """The sample with its first 20 lanes as its only map features: fast to re-serialise."""
    small = scenario_class()()
    small.CopyFrom(sample_proto)
    lanes = [f for f in small.map_features if f.WhichOneof("feature_data") == "lane"][:20]
    del small.map_features[:]
    small.map_features.extend(lanes)
    return small


def _set_type(sc: Any) -> None:
    sc.tracks[5].object_type = 0


def _drop_state(sc: Any) -> None:
    del sc.tracks[7].states[-1]


def _bad_predict_index(sc: Any) -> None:
    sc.tracks_to_predict[1].track_index = 83


def _focal_invalid(sc: Any) -> None:
    sc.tracks[43].states[10].valid = False


def _duplicate_track(sc: Any) -> None:
    sc.tracks[3].id = sc.tracks[4].id


def _duplicate_predict(sc: Any) -> None:
    sc.tracks_to_predict.add(track_index=72)


def _nan_state(sc: Any) -> None:
    sc.tracks[42].states[20].center_x = math.nan


def _slow_clock(sc: Any) -> None:
    del sc.timestamps_seconds[:]
    sc.timestamps_seconds.extend([0.2 * i for i in range(91)])


def _bad_current(sc: Any) -> None:
    sc.current_time_index = 91


def _no_tracks(sc: Any) -> None:
    del sc.tracks[:]


def _duplicate_lane(sc: Any) -> None:
    lanes = [f for f in sc.map_features if f.WhichOneof("feature_data") == "lane"]
    lanes[1].id = lanes[0].id


#: name -> (mutation of the small sample, error, text the message must hold).
RECORD_CASES: dict[str, tuple[Callable[[Any], None], type[Exception], str]] = {
    "unset-type": (_set_type, InvalidValueError, "track 1602 has object_type TYPE_UNSET"),
    "state-count": (_drop_state, InputFormatError, "has 90 states, expected one per timestamp"),
    "predict-index": (_bad_predict_index, DanglingReferenceError, "track index 83"),
    "focal-invalid": (_focal_invalid, TrackTooShortError, "track to predict 1676 is not valid"),
    "duplicate-track": (_duplicate_track, DuplicateIdError, "occurs twice"),
    "duplicate-predict": (_duplicate_predict, DuplicateIdError, "track 2320 is in "
                          "tracks_to_predict twice"),
    "nan-state": (_nan_state, InvalidValueError, "track 1675 has NaN or inf"),
    "time-step": (_slow_clock, InvalidValueError, "0.2 s apart"),
    "current-index": (_bad_current, InvalidValueError, "current_time_index 91"),
    "no-tracks": (_no_tracks, EmptyInputError, "0 tracks"),
    "duplicate-lane": (_duplicate_lane, DuplicateIdError, "lane id"),
}


@pytest.mark.parametrize("case", sorted(RECORD_CASES), ids=str)
def test_bad_scenarios_name_file_record_scenario_and_track(case: str, small_proto: Any,
                                                           tmp_path: Path) -> None:
    mutate, error, needle = RECORD_CASES[case]
    _assert_bad_record(small_proto, [mutate], error, needle, tmp_path)


def _assert_bad_record(proto: Any, edits: list[Callable[[Any], None]], error: type[Exception],
                       needle: str, tmp_path: Path) -> None:
    """A copy of ``proto`` with ``edits`` applied imports to ``error`` naming its record."""
    sc = scenario_class()()
    sc.CopyFrom(proto)
    for edit in edits:
        edit(sc)
    path = _write(tmp_path / "bad.tfrecord", record_bytes(sc.SerializeToString()))
    with pytest.raises(error) as info:
        list(WomdAdapter(WomdConfig(root=path)).scenarios())
    assert f"{path}: record 0: scenario {SID}" in str(info.value)
    assert needle in str(info.value)


def test_unmodified_small_sample_imports(small_proto: Any, tmp_path: Path) -> None:
    path = _write(tmp_path / "ok.tfrecord", record_bytes(small_proto.SerializeToString()) * 2)
    adapter = WomdAdapter(WomdConfig(root=path))
    scenarios = list(adapter.scenarios())
    assert len(scenarios) == 6 and adapter.stats.records == 2
    assert [sc.source_ids["record_index"] for sc in scenarios] == [0, 0, 0, 1, 1, 1]


def test_too_few_future_steps_and_bad_settings(sample_path: Path, tmp_path: Path) -> None:
    with pytest.raises(TrackTooShortError, match="80 steps after the current one"):
        list(WomdAdapter(WomdConfig(root=sample_path, future_steps=81)).scenarios())
    with pytest.raises(InvalidValueError, match="lane_radius_m"):
        WomdAdapter(WomdConfig(root=sample_path, lane_radius_m=0.0))
    with pytest.raises(EmptyInputError, match="no \\*.tfrecord\\* files"):
        find_tfrecords(tmp_path)
    with pytest.raises(InputFormatError, match="no such file"):
        find_tfrecords(tmp_path / "missing")


# ----------------------------------------------------------------------------- test split


def cut_to_history(sc: Any, steps: int = 11) -> None:
    """Cut a Scenario message to its first ``steps`` steps, as a test-split record holds."""
    del sc.timestamps_seconds[steps:]
    del sc.dynamic_map_states[steps:]
    for track in sc.tracks:
        del track.states[steps:]


def test_a_test_split_record_imports_without_a_future(small_proto: Any, tmp_path: Path) -> None:
    full = _write(tmp_path / "full.tfrecord", record_bytes(small_proto.SerializeToString()))
    cut = scenario_class()()
    cut.CopyFrom(small_proto)
    cut_to_history(cut)
    path = _write(tmp_path / "testing.tfrecord-00000-of-00150",
                  record_bytes(cut.SerializeToString()))
    out = tmp_path / "shards"
    result = CliRunner().invoke(cli, ["data", "import", "womd", str(path), "--out", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "wrote 3 scenarios" in result.output
    shard = load_scenarios(out)
    reference = list(WomdAdapter(WomdConfig(root=full)).scenarios())
    assert [sc.scenario_id for sc in shard] == [sc.scenario_id for sc in reference]
    for sc, ref in zip(shard, reference, strict=True):
        assert not has_future(sc) and has_future(ref)
        assert sc.source_ids == {**ref.source_ids, "has_future": False,
                                 "num_dynamic_map_states": 11}
        assert (sc.history_steps, sc.future_steps, sc.num_steps) == (11, 80, 91)
        assert sc.focal_track_id == ref.focal_track_id
        # The history is the full record's; the future is padding: invalid zeros.
        np.testing.assert_array_equal(sc.valid[:, :11], ref.valid[:, :11])
        np.testing.assert_array_equal(sc.xy_m[:, :11], ref.xy_m[:, :11])
        np.testing.assert_array_equal(sc.velocity_mps[:, :11], ref.velocity_mps[:, :11])
        assert not sc.valid[:, 11:].any()
        assert not sc.xy_m[:, 11:].any() and not sc.heading_rad[:, 11:].any()
        np.testing.assert_array_equal(sc.lanes.lane_ids, ref.lanes.lane_ids)
    short = WomdAdapter(WomdConfig(root=path, future_steps=30))
    assert {sc.future_steps for sc in short.scenarios()} == {30}


def _partial_future(sc: Any) -> None:
    cut_to_history(sc, 40)


#: name -> (mutation of the cut (11-step) sample, error, text the message must hold): the
#: test split gets the checks of every other record.
TEST_SPLIT_CASES: dict[str, tuple[Callable[[Any], None], type[Exception], str]] = {
    "unset-type": (_set_type, InvalidValueError, "track 1602 has object_type TYPE_UNSET"),
    "state-count": (_drop_state, InputFormatError, "has 10 states, expected one per timestamp"),
    "predict-index": (_bad_predict_index, DanglingReferenceError, "track index 83"),
    "focal-invalid": (_focal_invalid, TrackTooShortError, "track to predict 1676 is not valid"),
    "duplicate-track": (_duplicate_track, DuplicateIdError, "occurs twice"),
    "current-index": (_bad_current, InvalidValueError, "current_time_index 91"),
}


@pytest.mark.parametrize("case", sorted(TEST_SPLIT_CASES), ids=str)
def test_bad_test_split_records_raise_the_same_named_errors(case: str, small_proto: Any,
                                                            tmp_path: Path) -> None:
    mutate, error, needle = TEST_SPLIT_CASES[case]
    _assert_bad_record(small_proto, [cut_to_history, mutate], error, needle, tmp_path)


def test_a_record_with_part_of_its_future_is_still_too_short(small_proto: Any,
                                                             tmp_path: Path) -> None:
    sc = scenario_class()()
    sc.CopyFrom(small_proto)
    cut_to_history(sc, 40)
    path = _write(tmp_path / "short.tfrecord", record_bytes(sc.SerializeToString()))
    with pytest.raises(TrackTooShortError, match="29 steps after the current one"):
        list(WomdAdapter(WomdConfig(root=path)).scenarios())


# ----------------------------------------------------------------------------- a trained model


def test_a_tiny_model_trains_on_and_predicts_the_sample(sample_path: Path,
                                                        tmp_path: Path) -> None:
    from teachers.data.view.dataset import build_feature_store
    from teachers.models.inference import predict_store
    from teachers.train.checkpoint import model_from_checkpoint
    from teachers.train.config import load_train_config
    from teachers.train.loop import train

    shards = tmp_path / "womd"
    assert CliRunner().invoke(cli, ["data", "import", "womd", str(sample_path), "--out",
                                    str(shards)]).exit_code == 0
    cfg = load_train_config(None, [*TINY, "optim.epochs=1", "features.history_steps=11",
                                   "features.future_steps=80", "model.future_steps=80",
                                   f"data.train={shards}", f"data.val={shards}"])
    result = train(cfg, tmp_path / "run")
    model, model_cfg = model_from_checkpoint(result.best_checkpoint, "cpu")
    store = build_feature_store(load_scenarios(shards), model_cfg.features)
    pred, probs = predict_store(model, store)
    assert pred.shape[:3] == (3, pred.shape[1], 80) and np.isfinite(pred).all()
    metrics = metrics_at_horizons(pred, store.arrays["future_xy_m"], probs,
                                  store.arrays["future_valid"],
                                  horizon_steps(WOMD_HORIZONS_S, 10.0), top_ks=(1, 6))
    assert metrics["num_scenarios@3s"] == 3 and metrics["num_scenarios@8s"] == 2
    assert 0 <= metrics["min_fde_6@3s"] and 0 <= metrics["mr_6@8s"] <= 1
    evaluation = CliRunner().invoke(cli, ["evaluate", "--checkpoint", str(result.best_checkpoint),
                                          "--shards", str(shards), "--out", str(tmp_path / "ev"),
                                          "--max-shift", "1"], catch_exceptions=False)
    assert evaluation.exit_code == 0, evaluation.output
    assert "min_fde_6" in evaluation.output
    # On WOMD scenarios evaluate reports the dataset's horizons by default, with the same
    # numbers as the pure function.
    rows = json.loads((tmp_path / "ev" / "metrics.json").read_text())["rows"]
    row = next(iter(rows.values()))
    for key in ("min_fde_6@3s", "min_ade_6@5s", "mr_6@8s", "num_scenarios@8s"):
        assert row[key] == pytest.approx(metrics[key]), key
    assert "min_fde_6@8s" in evaluation.output
    # the official overlap rate too: the shards hold the records' box sizes
    for label in ("3s", "5s", "8s"):
        assert 0.0 <= row[f"womd_overlap_rate@{label}"] <= 1.0
    assert "womd_overlap_rate@8s" in evaluation.output


def test_what_a_window_observes_does_not_depend_on_its_future(small_proto: Any,
                                                              tmp_path: Path) -> None:
    # every track moves 2 m/s faster along x after the current step (positions and velocities
    # consistent): each scenario's observed arrays and model inputs stay byte-identical
    bent = scenario_class()()
    bent.CopyFrom(small_proto)
    now = bent.current_time_index
    for track in bent.tracks:
        for k, state in enumerate(track.states):
            if k > now and state.valid:
                state.center_x += 0.2 * (k - now)
                state.velocity_x += 2.0
    paths = [_write(tmp_path / f"{name}.tfrecord", record_bytes(sc.SerializeToString()))
             for name, sc in (("a", small_proto), ("b", bent))]
    a, b = (list(WomdAdapter(WomdConfig(root=p)).scenarios()) for p in paths)
    assert len(a) == len(b) == 3
    for one, other in zip(a, b, strict=True):
        assert_future_does_not_leak(one, other)
