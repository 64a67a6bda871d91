"""The WOMD wire-format decoder against protobuf's parser, field by field; shards; workers."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.cli.main import cli
from teachers.data.sources.womd.adapter import Decoder, WomdAdapter, WomdConfig
from teachers.data.sources.womd.proto import scenario_class
from teachers.data.sources.womd.record import WomdRecord, record_from_message
from teachers.data.sources.womd.tfrecord import iter_records, record_bytes
from teachers.data.sources.womd.wire import decode_scenario
from teachers.errors import ProtoDecodeError

SID = b"637f20cafde22ff8"

# ----------------------------------------------------------------------------- wire writing


def varint(value: int) -> bytes:
    """``value`` as a varint (negative numbers as their 64-bit two's complement, 10 bytes)."""
    value &= (1 << 64) - 1
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def tag(number: int, wire: int) -> bytes:
    return varint(number << 3 | wire)


def f_varint(number: int, value: int) -> bytes:
    return tag(number, 0) + varint(value)


def f_double(number: int, value: float) -> bytes:
    return tag(number, 1) + struct.pack("<d", value)


def f_float(number: int, value: float) -> bytes:
    return tag(number, 5) + struct.pack("<f", value)


def f_len(number: int, payload: bytes) -> bytes:
    return tag(number, 2) + varint(len(payload)) + payload


def packed_varints(number: int, values: list[int]) -> bytes:
    return f_len(number, b"".join(varint(v) for v in values))


def unknowns(first: int) -> bytes:
    """Fields ``first`` .. ``first + 4`` of every wire type, a nested group among them."""
    group = tag(first + 4, 3) + f_varint(1, 7) + f_len(2, b"xyz") + tag(3, 3) + tag(3, 4) + \
        tag(first + 4, 4)
    return (f_varint(first, 300) + tag(first + 1, 1) + bytes(8) + f_len(first + 2, b"\x01\x02")
            + tag(first + 3, 5) + bytes(4) + group)


def state(x: float = 1.0, y: float = 2.0, valid: int = 1, extra: bytes = b"") -> bytes:
    """An ObjectState with every field, in field order."""
    return (f_double(2, x) + f_double(3, y) + f_double(4, -3.0) + f_float(5, 4.5)
            + f_float(6, 1.9) + f_float(7, 1.5) + f_float(8, 0.25) + f_float(9, 3.0)
            + f_float(10, -0.5) + f_varint(11, valid) + extra)


def point(x: float, y: float, extra: bytes = b"") -> bytes:
    return f_double(1, x) + f_double(2, y) + f_double(3, 0.5) + extra


def lane(points: list[bytes], entry: bytes = b"", exit_: bytes = b"", other: bytes = b"") -> bytes:
    return (f_double(1, 25.0) + f_varint(2, 2) + b"".join(f_len(8, p) for p in points)
            + entry + exit_ + other)


def scenario(*fields: bytes, sid: bytes = SID) -> bytes:
    return f_len(5, sid) + b"".join(fields)


def track(track_id: int, object_type: int, states: list[bytes], extra: bytes = b"") -> bytes:
    return f_len(2, f_varint(1, track_id) + f_varint(2, object_type)
                 + b"".join(f_len(3, s) for s in states) + extra)


def feature(feature_id: int, *members: tuple[int, bytes]) -> bytes:
    return f_len(8, f_varint(1, feature_id) + b"".join(f_len(n, p) for n, p in members))


def reference(data: bytes) -> WomdRecord:
    return record_from_message(scenario_class().FromString(data))


def assert_same(data: bytes) -> WomdRecord:
    """The wire decoder gives the record protobuf's parser gives, field by field."""
    ours, theirs = decode_scenario(data), reference(data)
    assert ours.differences(theirs) == []
    return ours


# ----------------------------------------------------------------------------- the real sample


@pytest.fixture(scope="module")
def sample_path(shared_data: Path) -> Path:
    return shared_data / "womd-sample" / "motion_data_one_scenario.tfrecord"


@pytest.fixture(scope="module")
def sample_data(sample_path: Path) -> bytes:
    (data,) = list(iter_records(sample_path))
    return data


def test_every_sample_record_decodes_as_protobuf_parses_it(sample_path: Path) -> None:
    records = list(iter_records(sample_path))
    assert len(records) == 1
    for data in records:
        ours = assert_same(data)
        assert ours.scenario_id == SID.decode() and len(ours.track_ids) == 83
        assert ours.state_counts.tolist() == [91] * 83 and int(ours.valid.sum()) == 4596
        assert len(ours.lane_ids) == 199 and len(ours.lane_points_m) == 10135
        assert ours.signal_counts.tolist() == [12] * 91


def test_a_record_is_refused_at_every_cut(sample_data: bytes) -> None:
    # Cut inside each level of nesting; the wire decoder names the byte offset.
    for size in (3, 17, 40, 1000, 5000, 500_000, len(sample_data) - 1):
        with pytest.raises(ProtoDecodeError, match="byte|past the end"):
            decode_scenario(sample_data[:size])
        with pytest.raises(Exception):  # noqa: B017 - protobuf refuses it too, in its own way
            scenario_class().FromString(sample_data[:size])


# ----------------------------------------------------------------------------- hand-built


def _mixed_layouts() -> bytes:
    # 20 neighbours of one layout, 20 of the same length with the same tag bytes at the same
    # places but other varint lengths: the first one's template must not be applied to them.
    one = f_varint(1, 5) + tag(1, 0) + b"\x81\x01"
    other = tag(1, 0) + b"\x81\x08" + f_varint(15, 7)
    assert len(one) == len(other) == 5
    neighbors = b"".join(f_len(11, other if i % 2 else one) for i in range(40))
    return scenario(f_double(1, 0.0), track(1, 1, [state()]),
                    feature(3, (3, lane([point(0, 0), point(1, 0)], other=neighbors))))


def _reordered_states() -> bytes:
    # States of one length, fields in two orders, and more than a template needs.
    swapped = (f_double(3, 9.0) + f_double(2, 8.0) + state()[18:])
    states = [state(float(i), float(-i)) if i % 3 else swapped for i in range(40)]
    return scenario(*[f_double(1, 0.1 * i) for i in range(40)], track(7, 2, states))


#: name -> a valid record that exercises one rule of the wire format.
VALID: dict[str, Callable[[], bytes]] = {
    "empty": lambda: b"",
    "id-only": lambda: scenario(),
    "timestamps-unpacked": lambda: scenario(*[f_double(1, 0.1 * i) for i in range(12)]),
    "timestamps-packed": lambda: scenario(
        f_len(1, b"".join(struct.pack("<d", 0.1 * i) for i in range(12)))),
    "timestamps-mixed": lambda: scenario(f_double(1, 0.0), f_len(1, struct.pack("<dd", .1, .2)),
                                         f_len(1, b""), f_double(1, 0.3)),
    "objects-of-interest": lambda: scenario(f_varint(4, 5), packed_varints(4, [1, 2**31 - 1]),
                                            f_varint(4, -7), packed_varints(4, [])),
    "int32-from-long-varints": lambda: scenario(f_varint(10, -1), f_varint(6, 2**40 + 3)),
    "last-value-wins": lambda: scenario(f_varint(10, 3), f_varint(10, 4), f_len(5, b"other"),
                                        track(1, 1, [state(1.0) + f_double(2, 7.0)])
                                        + f_len(2, f_varint(1, 2) + f_varint(1, 5))),
    "missing-fields-are-defaults": lambda: scenario(
        track(1, 1, [f_double(3, 2.0), b"", f_varint(11, 1), f_float(8, -1.0)]),
        f_len(2, b""), f_len(11, b""), f_len(11, f_varint(1, 1)), f_len(7, b""),
        feature(4), f_len(8, b"")),
    "closed-enums": lambda: scenario(
        track(1, 2, [state()]) + f_len(2, f_varint(1, 2) + f_varint(2, 1) + f_varint(2, 9)),
        f_len(11, f_varint(1, 0) + f_varint(2, 2) + f_varint(2, 7)),
        f_len(7, f_len(1, f_varint(1, 431) + f_varint(2, 6) + f_varint(2, 42)))),
    "bool-any-nonzero": lambda: scenario(track(1, 1, [f_varint(11, 2), f_varint(11, 2**64 - 1),
                                                      f_varint(11, 1) + f_varint(11, 0)])),
    "non-finite-values": lambda: scenario(track(1, 1, [state(math.nan, math.inf),
                                                       state(-math.inf, -0.0)])),
    "unknown-fields-everywhere": lambda: scenario(
        unknowns(20), track(1, 1, [state(extra=unknowns(20)), unknowns(30) + state()],
                            extra=unknowns(20)),
        f_len(11, f_varint(1, 0) + unknowns(20)),
        f_len(7, f_len(1, f_varint(1, 9) + unknowns(20) + f_len(3, point(1, 2)))
              + unknowns(20)),
        feature(5, (3, lane([point(0, 0, unknowns(20)), point(1, 0)],
                            other=f_len(11, f_varint(1, 6) + unknowns(20)) + unknowns(20)))),
        f_len(8, f_varint(1, 6) + unknowns(20) + f_len(3, lane([point(2, 2)])))),
    "oneof-last-member-and-merges": lambda: scenario(
        feature(1, (3, lane([point(0, 0)])), (4, f_varint(1, 1)), (3, lane([point(5, 5)]))),
        feature(2, (3, lane([point(0, 0)], packed_varints(9, [1]))),
                (3, lane([point(1, 1)], packed_varints(9, [2])))),
        feature(3, (3, lane([point(0, 0)])), (5, b"")),
        feature(4, (7, b""), (9, b""), (10, b""), (8, b""))),
    "lane-references": lambda: scenario(feature(10, (3, lane(
        [point(0, 0), point(1, 1)], packed_varints(9, [11, -2, 2**62]) + f_varint(9, 12)
        + packed_varints(9, []), f_varint(10, 13) + packed_varints(10, [14, 15]),
        f_len(11, f_varint(1, 11) + f_varint(2, 1) + f_varint(3, 9))
        + f_len(12, f_varint(1, 12) + f_varint(3, -4) + f_len(6, f_varint(1, 1)))
        + f_len(13, b"\x08\x01") + f_len(14, b""))))),
    "lanes-without-and-with-one-point": lambda: scenario(
        feature(1, (3, lane([]))), feature(2, (3, lane([point(3, 4)])))),
    "long-messages-and-runs": lambda: scenario(
        track(9, 3, [state(float(i)) for i in range(30)]
              + [state(extra=f_len(40, bytes(300)))] * 3 + [f_varint(11, 0)] * 20),
        feature(8, (3, lane([point(float(i), 0.0) for i in range(300)])))),
    "huge-field-numbers": lambda: scenario(tag(2**29 - 1, 0) + b"\x01",
                                           varint((2**61 - 1) << 3 | 5) + bytes(4)),
    "templates-see-varint-lengths": _mixed_layouts,
    "templates-see-field-order": _reordered_states,
}


@pytest.mark.parametrize("case", sorted(VALID), ids=str)
def test_hand_built_records_decode_as_protobuf_parses_them(case: str) -> None:
    assert_same(VALID[case]())


def test_hand_built_values_read_back() -> None:
    # A few of the cases above, by value, so the test also fails if both decoders were wrong.
    record = decode_scenario(VALID["closed-enums"]())
    assert record.object_types.tolist() == [2, 1]  # 9 is no ObjectType: the 1 before stays
    assert record.predict_difficulty.tolist() == [2]
    assert record.signal_states.tolist() == [6]
    record = decode_scenario(VALID["objects-of-interest"]())
    assert record.objects_of_interest.tolist() == [5, 1, 2**31 - 1, -7]
    record = decode_scenario(VALID["int32-from-long-varints"]())
    assert (record.current_time_index, record.sdc_track_index) == (-1, 3)
    record = decode_scenario(VALID["oneof-last-member-and-merges"]())
    assert record.feature_kinds.tolist() == [3, 3, 5, 8]
    assert record.lane_point_counts.tolist() == [1, 2]
    assert record.lane_points_m[:, 0].tolist() == [5.0, 0.0, 1.0]
    assert record.lane_entry_ids.tolist() == [1, 2]
    record = decode_scenario(VALID["lane-references"]())
    assert record.lane_entry_ids.tolist() == [11, -2, 2**62, 12]
    assert record.lane_exit_ids.tolist() == [13, 14, 15]
    assert record.left_neighbors.tolist() == [[11, 1, 9]]
    assert record.right_neighbors.tolist() == [[12, 0, -4]]
    record = decode_scenario(VALID["missing-fields-are-defaults"]())
    assert record.track_ids.tolist() == [1, 0] and record.state_counts.tolist() == [4, 0]
    assert record.center_y_m.tolist() == [2.0, 0.0, 0.0, 0.0]
    assert record.valid.tolist() == [False, False, True, False]
    assert record.feature_kinds.tolist() == [0, 0] and record.feature_ids.tolist() == [4, 0]


#: name -> (malformed record, text the error must hold).
MALFORMED: dict[str, tuple[bytes, str]] = {
    "truncated-varint": (scenario(tag(10, 0) + b"\x81"), "past the end"),
    "varint-over-10-bytes": (scenario(tag(10, 0) + b"\xff" * 10 + b"\x01"),
                             "longer than 10 bytes"),
    "length-past-end": (scenario(tag(2, 2) + varint(1000) + b"xx"), "past the"),
    "inner-length-past-end": (scenario(track(1, 1, [state()])[:-3]), "past the"),
    "field-number-0": (b"\x00\x01", "field number 0"),
    "wire-type-6": (bytes([(3 << 3) | 6]), "invalid wire type 6"),
    "wire-type-7-in-a-state": (scenario(track(1, 1, [state() + bytes([(12 << 3) | 7])] * 20)),
                               "invalid wire type 7"),
    "end-group-alone": (scenario(tag(30, 4)), "end-group"),
    "group-not-closed": (scenario(tag(30, 3) + f_varint(1, 1)), "group"),
    "known-field-wrong-wire": (scenario(tag(10, 1) + bytes(8)), "current_time_index (10) has "
                               "wire type fixed64, expected varint"),
    "state-field-wrong-wire": (scenario(track(1, 1, [f_varint(2, 1)])), "center_x"),
    "point-field-wrong-wire": (scenario(feature(1, (3, lane([f_float(1, 1.0)])))), "x (1)"),
    "lane-not-a-message": (scenario(f_len(8, f_varint(3, 1))), "lane (3)"),
    "packed-cut-in-a-varint": (scenario(f_len(4, b"\x01\x81")), "ends inside a varint"),
    "packed-doubles-ragged": (scenario(f_len(1, bytes(7))), "multiple of 8"),
    "scenario-id-not-utf8": (f_len(5, b"\xff\xfe"), "not UTF-8"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED), ids=str)
def test_malformed_wire_data_is_a_named_error(case: str) -> None:
    data, needle = MALFORMED[case]
    with pytest.raises(ProtoDecodeError) as info:
        decode_scenario(data)
    assert needle in str(info.value)


@pytest.mark.parametrize("decoder", list(Decoder), ids=lambda d: d.value)
def test_a_bad_record_names_file_and_record(decoder: Decoder, sample_data: bytes,
                                            tmp_path: Path) -> None:
    path = tmp_path / "bad.tfrecord"
    path.write_bytes(record_bytes(sample_data) + record_bytes(sample_data[:400_000]))
    with pytest.raises(ProtoDecodeError) as info:
        list(WomdAdapter(WomdConfig(root=path, decoder=decoder)).scenarios())
    assert f"{path}: record 1: 400000 bytes that are not a waymo.open_dataset.Scenario" in \
        str(info.value)


# ----------------------------------------------------------------------------- properties

_FLOATS = st.floats(width=32, allow_nan=False)
_INT32 = st.integers(-(2**31), 2**31 - 1)


@st.composite
def messages(draw: Any) -> Any:
    """A Scenario message with a random subset of the fields the import reads."""
    sc = scenario_class()()
    if draw(st.booleans()):
        sc.scenario_id = draw(st.text(max_size=8))
    sc.timestamps_seconds.extend(draw(st.lists(st.floats(allow_nan=False), max_size=4)))
    sc.current_time_index = draw(_INT32)
    if draw(st.booleans()):
        sc.sdc_track_index = draw(_INT32)
    sc.objects_of_interest.extend(draw(st.lists(_INT32, max_size=3)))
    for _ in range(draw(st.integers(0, 3))):
        tr = sc.tracks.add(id=draw(_INT32), object_type=draw(st.integers(0, 4)))
        for _ in range(draw(st.integers(0, 20))):
            s = tr.states.add()
            for name in draw(st.sets(st.sampled_from(["center_x", "center_y", "center_z"]))):
                setattr(s, name, draw(st.floats(allow_nan=False)))
            for name in draw(st.sets(st.sampled_from(["length", "width", "height", "heading",
                                                      "velocity_x", "velocity_y"]))):
                setattr(s, name, draw(_FLOATS))
            if draw(st.booleans()):
                s.valid = draw(st.booleans())
    for _ in range(draw(st.integers(0, 2))):
        sc.tracks_to_predict.add(track_index=draw(_INT32), difficulty=draw(st.integers(0, 2)))
    for _ in range(draw(st.integers(0, 2))):
        dyn = sc.dynamic_map_states.add()
        for _ in range(draw(st.integers(0, 3))):
            dyn.lane_states.add(lane=draw(st.integers(-(2**63), 2**63 - 1)),
                                state=draw(st.integers(0, 8)))
    for i in range(draw(st.integers(0, 4))):
        f = sc.map_features.add(id=i)
        kind = draw(st.sampled_from(["lane", "road_line", "crosswalk", "none"]))
        if kind == "lane":
            for _ in range(draw(st.integers(0, 20))):
                f.lane.polyline.add(x=draw(st.floats(allow_nan=False)), y=1.0)
            f.lane.entry_lanes.extend(draw(st.lists(st.integers(-5, 2**40), max_size=3)))
            f.lane.exit_lanes.extend(draw(st.lists(st.integers(0, 300), max_size=3)))
            for side in (f.lane.left_neighbors, f.lane.right_neighbors):
                for _ in range(draw(st.integers(0, 2))):
                    side.add(feature_id=draw(st.integers(0, 9)), self_start_index=draw(_INT32),
                             self_end_index=draw(_INT32))
        elif kind == "road_line":
            f.road_line.polyline.add(x=1.0)
        elif kind == "crosswalk":
            f.crosswalk.polygon.add(y=2.0)
    return sc


@settings(max_examples=40, deadline=None)
@given(messages())
def test_random_messages_decode_as_protobuf_parses_them(message: Any) -> None:
    assert_same(message.SerializeToString())


# ----------------------------------------------------------------------------- shards, workers


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _import(source: Path, out: Path, *options: str) -> None:
    result = CliRunner().invoke(cli, ["data", "import", "womd", str(source), "--out", str(out),
                                      *options], catch_exceptions=False)
    assert result.exit_code == 0, result.output


def test_both_decoders_write_the_same_shard_bytes(sample_path: Path, tmp_path: Path) -> None:
    _import(sample_path.parent, tmp_path / "wire")
    _import(sample_path.parent, tmp_path / "protobuf", "--decoder", "protobuf")
    wire, protobuf = _files(tmp_path / "wire"), _files(tmp_path / "protobuf")
    assert sorted(wire) == ["manifest.json", "shard-00000.parquet"]
    assert wire == protobuf


@pytest.fixture(scope="module")
def records_dir(sample_data: bytes, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two files of 3 and 2 records: the sample under other scenario ids."""
    folder = tmp_path_factory.mktemp("womd-records")
    old = f_len(5, SID)
    assert sample_data.count(old) == 1

    def copy(i: int) -> bytes:
        return record_bytes(sample_data.replace(old, f_len(5, f"{i:016x}".encode())))

    (folder / "a.tfrecord").write_bytes(b"".join(copy(i) for i in range(3)))
    (folder / "b.tfrecord").write_bytes(b"".join(copy(i) for i in range(3, 5)))
    return folder


def test_workers_do_not_change_the_shard_bytes(records_dir: Path, tmp_path: Path) -> None:
    _import(records_dir, tmp_path / "one", "--shard-size", "4")
    _import(records_dir, tmp_path / "two", "--shard-size", "4", "--workers", "2")
    one, two = _files(tmp_path / "one"), _files(tmp_path / "two")
    assert len(one) == 5  # 15 scenarios in 4 shards, and the manifest
    assert one == two


@pytest.mark.parametrize("damage, needle", [
    (lambda raw: raw[:-7], "truncated record"),
    (lambda raw: raw + record_bytes(b"\x0a\x09abc"), "record 2: 5 bytes that are not"),
], ids=["framing", "message"])
def test_workers_raise_the_first_bad_records_error(damage: Callable[[bytes], bytes],
                                                   needle: str, records_dir: Path,
                                                   tmp_path: Path) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    raw = (records_dir / "b.tfrecord").read_bytes()
    (folder / "a.tfrecord").write_bytes(damage(raw))
    (folder / "b.tfrecord").write_bytes(raw[:5])  # also bad, but after the first
    errors = []
    for workers in (1, 2):
        adapter = WomdAdapter(WomdConfig(root=folder), workers=workers)
        with pytest.raises(Exception) as info:
            list(adapter.scenarios())
        errors.append((type(info.value), str(info.value)))
    assert errors[0] == errors[1]
    assert str(folder / "a.tfrecord") in errors[0][1] and needle in errors[0][1]


def test_workers_are_checked(sample_path: Path) -> None:
    from teachers.errors import ConfigError

    with pytest.raises(ConfigError, match="workers=0"):
        WomdAdapter(WomdConfig(root=sample_path), workers=0)
