"""WOMD ``Scenario`` records decoded straight from the protobuf wire format into arrays.

:func:`decode_scenario` turns the bytes of one record into a
:class:`~teachers.data.sources.womd.record.WomdRecord` (the fields the import reads, shapes there)
without building a message object per state or map point, which is where protobuf's
pure-Python parser (3.20.2, pinned by commonroad-io) spends its time.

How. The fields of a batch of messages of one type become a :class:`FieldTable` (field number,
wire type, value start and end offsets, owning message; wire order within each message):

* messages with many fields each (``Scenario``, ``Track``, ``MapFeature``, ``LaneCenter``,
  ``DynamicMapState``) by a Python loop, one iteration per field, where a run of one field at
  one length (a track's states, a polyline's points) is one iteration (:func:`scan_messages`);
* the many small messages (``ObjectState``, ``MapPoint``, ``LaneNeighbor``,
  ``TrafficSignalLaneState``, ``RequiredPrediction``) are read by :func:`decode_leaves`: those
  of a length many share through the layout of the first of them, checked byte for byte where
  a parse looks, the others in lock step, one numpy pass per field position
  (:func:`scan_messages_lockstep`).

Values are read with numpy: doubles and floats as little-endian views of their 8 or 4 bytes,
varints in a loop over their (at most 10) bytes.

As protobuf parses (what the field-by-field test against it checks):

* a singular field given more than once keeps its last value;
* repeated scalars are read packed or unpacked, in any mix, in wire order;
* proto2 enums are closed: a number the enum does not declare leaves the field as it was
  (protobuf files it as an unknown field);
* int32 keeps the low 32 bits of the varint as a signed number, bool is any non-zero varint;
* a field the schema (:mod:`teachers.data.sources.womd.proto`) does not declare is skipped by
  its wire type (groups included);
* of the ``MapFeature.feature_data`` oneof the last member given is the one set, and
  occurrences of that member since it became the set one are merged (their fields
  concatenated), as protobuf merges repeated occurrences of a message field.

Errors, a :class:`~teachers.errors.ProtoDecodeError` naming the byte offset and the message: a
varint cut short or over 10 bytes, a length or value past the end of its message, field number
0, wire type 6 or 7, an end-group tag without its start, a packed run that ends inside a value,
a ``scenario_id`` that is not UTF-8. Departures from protobuf, on purpose:

* a declared field given with another wire type than its type's is an error; protobuf files it
  as an unknown field and silently leaves the field unset;
* payloads the import never reads are skipped unparsed: map features other than lanes, lane
  boundaries, traffic-signal stop points, laser data, camera tokens (the record's CRC-32C,
  checked by :mod:`teachers.data.sources.womd.tfrecord`, guards their bytes);
* tags are decoded as varints; the pure-Python protobuf parser looks tags up byte for byte, so a
  non-minimal tag encoding (which no writer produces) is an unknown field there.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from teachers.data.sources.womd.proto import ENUMS, MESSAGES
from teachers.data.sources.womd.record import LANE_KIND, MAP_FEATURE_KINDS, WomdRecord
from teachers.errors import ProtoDecodeError

__all__ = ["FieldTable", "decode_leaves", "decode_scenario", "scan_messages",
           "scan_messages_lockstep"]

_VARINT, _FIXED64, _LEN, _START_GROUP, _END_GROUP, _FIXED32 = range(6)
_NATURAL_WIRE = {"double": _FIXED64, "float": _FIXED32, "int32": _VARINT, "int64": _VARINT,
                 "bool": _VARINT, "string": _LEN, "bytes": _LEN}
_WIRE_NAMES = ("varint", "fixed64", "length-delimited", "start-group", "end-group", "fixed32",
               "6", "7")
#: Zero bytes after the record, so a 10-byte varint window never reads past the buffer.
_PAD = 16
_TEN = np.arange(10, dtype=np.int64)
_SHIFTS = (7 * _TEN).astype(np.uint64)
_ONEOF = frozenset(MAP_FEATURE_KINDS)
_BYTES = [bytes([value]) for value in range(256)]


@dataclass(frozen=True)
class FieldTable:
    """The fields of a batch of ``n`` messages of one type, ``f`` fields in all.

    Attributes:
        number: ``[f]`` int64 field numbers.
        wire: ``[f]`` int64 wire types.
        start: ``[f]`` int64 byte offset of each value (after a length-delimited field's length).
        end: ``[f]`` int64 byte offset just past each value.
        owner: ``[f]`` int64 message of each field, ``0 .. n - 1``, non-decreasing; wire order
            within a message.
    """

    number: np.ndarray
    wire: np.ndarray
    start: np.ndarray
    end: np.ndarray
    owner: np.ndarray

    def select(self, number: int) -> np.ndarray:
        """``[g]`` indices of the fields of ``number``, in table order."""
        return np.flatnonzero(self.number == number)


def _error(offset: int, message: str, what: str) -> ProtoDecodeError:
    return ProtoDecodeError(f"byte {offset}: {what} in a {message} message")


# ----------------------------------------------------------------------------- schema rules


@dataclass(frozen=True)
class _Rules:
    allowed: np.ndarray  # [max number + 1, 8] bool: wire types of each declared field
    declared: np.ndarray  # [max number + 1] bool
    refused: np.ndarray  # [8 * (max number + 2)] bool by tag (number << 3 | wire)
    names: dict[int, str]
    types: dict[int, str]


@functools.cache
def _rules(message: str) -> _Rules:
    specs = MESSAGES[message]
    size = max(spec[1] for spec in specs) + 1
    allowed = np.zeros((size, 8), np.bool_)
    declared = np.zeros(size, np.bool_)
    names, types = {}, {}
    for spec in specs:
        name, number, kind = spec[:3]
        label, _, type_name = kind.rpartition(" ")
        natural = _NATURAL_WIRE.get(type_name, _VARINT if type_name in ENUMS else _LEN)
        allowed[number, natural] = declared[number] = True
        if label in ("repeated", "packed") and natural != _LEN:
            allowed[number, _LEN] = True  # a repeated scalar may come packed or not
        names[number], types[number] = name, type_name
    # One more row, all False, for every undeclared number above the declared ones.
    refused = np.append((declared[:, None] & ~allowed).reshape(-1), np.zeros(8, np.bool_))
    return _Rules(allowed, declared, refused, names, types)


def _check_wires(table: FieldTable, message: str) -> None:
    """Refuse field number 0 and declared fields of the wrong wire type."""
    if table.number.size and not table.number.all():
        at = int(table.start[np.argmin(table.number)])
        raise _error(at, message, "field number 0 (illegal)")
    rules = _rules(message)
    numbers = np.minimum(table.number, len(rules.declared))  # undeclared: the last row
    refused = rules.refused[numbers * 8 + table.wire]
    if refused.any():
        bad = int(np.argmax(refused))
        number, wire = int(table.number[bad]), int(table.wire[bad])
        expected = " or ".join(_WIRE_NAMES[w] for w in np.flatnonzero(rules.allowed[number]))
        raise _error(int(table.start[bad]), message,
                     f"field {rules.names[number]} ({number}) has wire type "
                     f"{_WIRE_NAMES[wire]}, expected {expected} for a {rules.types[number]}")


# ----------------------------------------------------------------------------- scanning


def _varint(data: bytes, pos: int, message: str) -> tuple[int, int]:
    # One varint at pos (as protobuf's decoder: at most 10 bytes, bits past 64 dropped).
    result, shift, start = 0, 0, pos
    while True:
        byte = data[pos]
        result |= (byte & 0x7F) << shift
        pos += 1
        if byte < 0x80:
            return result & 0xFFFFFFFFFFFFFFFF, pos
        shift += 7
        if shift >= 70:
            raise _error(start, message, "varint longer than 10 bytes")


def _skip_value(data: bytes, pos: int, end: int, wire: int, message: str) -> int:
    # Position after the value of a field of ``wire`` whose tag ended at pos.
    if wire == _VARINT:
        return _varint(data, pos, message)[1]
    if wire == _FIXED64:
        return pos + 8
    if wire == _FIXED32:
        return pos + 4
    if wire == _LEN:
        size, pos = _varint(data, pos, message)
        return pos + size
    if wire == _START_GROUP:
        return _skip_group(data, pos, end, message)
    if wire == _END_GROUP:
        raise _error(pos - 1, message, "end-group tag without its start-group")
    raise _error(pos - 1, message, f"invalid wire type {wire}")


def _skip_group(data: bytes, pos: int, end: int, message: str) -> int:
    # Position after the end-group tag closing a group (fields skipped, nested groups too).
    start = pos
    while pos < end:
        tag, pos = _varint(data, pos, message)
        if tag & 7 == _END_GROUP:
            return pos
        pos = _skip_value(data, pos, end, tag & 7, message)
    raise _error(start, message, "group without its end-group tag (truncated)")


def scan_messages(data: bytes, starts: Sequence[int], ends: Sequence[int], message: str,
                  owners: Sequence[int] | None = None) -> FieldTable:
    """The fields of the messages ``data[starts[i]:ends[i]]``, one Python step per field.

    A run of one length-delimited field at one length (a track's states, a lane's polyline
    points) is one step: its tag and length bytes are compared at C speed (``bytes.lstrip``
    of every stride-th byte) and its fields placed by numpy (:func:`_with_runs`).

    Args:
        data: The record.
        starts: ``[n]`` byte offsets where each message's fields start.
        ends: ``[n]`` byte offsets where they end.
        message: Message type, for errors.
        owners: ``[n]`` owning message of each span (non-decreasing: several spans of one
            message are one merged message); the span index where None.

    Returns:
        The field table, wire types not yet checked against the schema.

    Raises:
        ProtoDecodeError: A truncated or over-long field, wire type 4 (unmatched), 6 or 7.
        IndexError: A field runs past the end of ``data``.
    """
    numbers: list[int] = []
    wires: list[int] = []
    value_starts: list[int] = []
    value_ends: list[int] = []
    counts: list[int] = []
    # Runs of one field at one length: where they go among the single fields, and their shape.
    run_at: list[int] = []
    run_number: list[int] = []
    run_first: list[int] = []
    run_count: list[int] = []
    run_stride: list[int] = []
    run_span: list[int] = []
    add_number, add_wire = numbers.append, wires.append
    add_start, add_end = value_starts.append, value_ends.append
    for span, (span_start, span_end) in enumerate(zip(starts, ends, strict=True)):
        before = len(numbers)
        pos = span_start
        while pos < span_end:
            tag = data[pos]
            pos += 1
            if tag >= 0x80:
                tag, pos = _varint(data, pos - 1, message)
            wire = tag & 7
            if wire == _LEN:
                size = data[pos]
                pos += 1
                if size >= 0x80:
                    if data[pos] < 0x80:
                        size = (size & 0x7F) | data[pos] << 7
                        pos += 1
                    else:
                        size, pos = _varint(data, pos - 1, message)
                value = pos
                pos += size
                if pos < span_end and data[pos] == tag < 0x80 and size < 0x80:
                    # A run of this field at this length (a track's states, a polyline's
                    # points): its tag and length bytes, every stride-th byte, are compared
                    # by bytes.lstrip at C speed, and its fields added at once.
                    stride = size + 2
                    room = (span_end - pos) // stride
                    stop = pos + room * stride
                    run = room - max(len(data[pos:stop:stride].lstrip(_BYTES[tag])),
                                     len(data[pos + 1:stop:stride].lstrip(_BYTES[size])))
                    if run:
                        pos += run * stride
                        run_at.append(len(numbers))
                        run_number.append(tag >> 3)
                        run_first.append(value)
                        run_count.append(run + 1)
                        run_stride.append(stride)
                        run_span.append(span)
                        continue
            elif wire == _VARINT:
                value = pos
                while data[pos] >= 0x80:
                    pos += 1
                pos += 1
            elif wire == _FIXED64:
                value = pos
                pos += 8
            elif wire == _FIXED32:
                value = pos
                pos += 4
            else:
                value = pos
                pos = _skip_value(data, pos, span_end, wire, message)
            add_number(tag >> 3)
            add_wire(wire)
            add_start(value)
            add_end(pos)
        if pos != span_end:
            raise _error(span_start, message, f"a field runs {pos - span_end} byte(s) past the "
                         f"message's end at byte {span_end} (truncated, or a wrong length)")
        counts.append(len(numbers) - before)
    spans = np.arange(len(counts), dtype=np.int64) if owners is None else np.asarray(owners,
                                                                                     np.int64)
    single = FieldTable(number=np.array(numbers, np.int64), wire=np.array(wires, np.int64),
                        start=np.array(value_starts, np.int64),
                        end=np.array(value_ends, np.int64), owner=np.repeat(spans, counts))
    if not run_at:
        return single
    return _with_runs(single, np.array(run_at, np.int64), np.array(run_number, np.int64),
                      np.array(run_first, np.int64), np.array(run_count, np.int64),
                      np.array(run_stride, np.int64), spans[np.array(run_span, np.int64)])


def _with_runs(single: FieldTable, at: np.ndarray, number: np.ndarray, first: np.ndarray,
               count: np.ndarray, stride: np.ndarray, owner: np.ndarray) -> FieldTable:
    """The table of single fields with ``R`` runs of length-delimited fields put in place.

    Args:
        single: The fields found one at a time.
        at: ``[R]`` index into ``single`` each run goes before (non-decreasing).
        number: ``[R]`` field number of each run.
        first: ``[R]`` value start of its first field.
        count: ``[R]`` fields of each run.
        stride: ``[R]`` bytes from one field's value to the next's (the value + 2).
        owner: ``[R]`` message of each run.
    """
    n = len(single.number)
    placed = np.concatenate([[0], np.cumsum(count)])
    single_pos = np.arange(n, dtype=np.int64) + placed[np.searchsorted(at, np.arange(n),
                                                                       side="right")]
    run_pos = at + placed[:-1]
    entries = _ranges(run_pos, run_pos + count)
    run = np.repeat(np.arange(len(at)), count)
    step = entries - run_pos[run]
    total = n + int(placed[-1])

    def merged(singles: np.ndarray, runs: np.ndarray) -> np.ndarray:
        out = np.empty(total, np.int64)
        out[single_pos] = singles
        out[entries] = runs
        return out

    starts = first[run] + step * stride[run]
    return FieldTable(number=merged(single.number, number[run]),
                      wire=merged(single.wire, np.full(len(run), _LEN, np.int64)),
                      start=merged(single.start, starts),
                      end=merged(single.end, starts + stride[run] - 2),
                      owner=merged(single.owner, owner[run]))


def _varints_at(buf: np.ndarray, pos: np.ndarray, message: str) -> tuple[np.ndarray, np.ndarray]:
    """``[n]`` uint64 values and int64 byte lengths of the varints that start at ``pos``."""
    first = buf[pos]
    if not (first & 0x80).any():
        return first.astype(np.uint64), np.ones(len(pos), np.int64)
    window = buf[pos[:, None] + _TEN]
    more = window >= 0x80
    endless = more.all(axis=1)
    if endless.any():
        raise _error(int(pos[np.argmax(endless)]), message, "varint longer than 10 bytes")
    length = np.argmin(more, axis=1).astype(np.int64) + 1
    return _assemble(window, length), length


def _assemble(window: np.ndarray, length: np.ndarray) -> np.ndarray:
    """``[n]`` uint64 values of varints: their bytes ``window [n, 10]``, ``length [n]`` used."""
    used = _TEN[None, : window.shape[1]] < length[:, None]
    digits = (window & 0x7F).astype(np.uint64) * used
    return np.bitwise_or.reduce(digits << _SHIFTS[: window.shape[1]], axis=1)


def scan_messages_lockstep(buf: np.ndarray, data: bytes, starts: np.ndarray, ends: np.ndarray,
                           message: str) -> FieldTable:
    """The fields of many small messages, read in lock step: one numpy pass per field position.

    Args:
        buf: ``data`` as uint8 followed by at least 16 zero bytes.
        data: The record (for messages that hold groups, read by :func:`scan_messages`).
        starts: ``[n]`` int64 byte offsets where each message's fields start.
        ends: ``[n]`` int64 byte offsets where they end.
        message: Message type, for errors.

    Returns:
        The same table :func:`scan_messages` gives.

    Raises:
        ProtoDecodeError: As :func:`scan_messages`.
    """
    count = len(starts)
    starts = np.asarray(starts, np.int64)
    ends = np.asarray(ends, np.int64)
    pos = starts.copy()
    live = np.flatnonzero(pos < ends)
    rounds: list[tuple[np.ndarray, ...]] = []
    grouped = np.zeros(count, np.bool_)
    while live.size:
        at, end = pos[live], ends[live]
        tag, tag_length = _varints_at(buf, at, message)
        wire = (tag & np.uint64(7)).astype(np.int64)
        number = (tag >> np.uint64(3)).astype(np.int64)
        bad = (wire == _END_GROUP) | (wire > _FIXED32)
        if bad.any():
            first = int(np.argmax(bad))
            what = ("end-group tag without its start-group" if wire[first] == _END_GROUP
                    else f"invalid wire type {wire[first]}")
            raise _error(int(at[first]), message, what)
        value = at + tag_length
        value_end = value.copy()
        is_varint = np.flatnonzero(wire == _VARINT)
        if is_varint.size:
            value_end[is_varint] += _varints_at(buf, value[is_varint], message)[1]
        value_end[wire == _FIXED64] += 8
        value_end[wire == _FIXED32] += 4
        is_len = np.flatnonzero(wire == _LEN)
        if is_len.size:
            size, size_length = _varints_at(buf, value[is_len], message)
            value[is_len] += size_length
            room = end[is_len] - value[is_len]
            past = (room < 0) | (size > np.maximum(room, 0).astype(np.uint64))
            if past.any():
                raise _error(int(value[is_len][np.argmax(past)]), message,
                             "a length runs past the message's end (truncated, or a wrong "
                             "length)")
            value_end[is_len] = value[is_len] + size.astype(np.int64)
        group = wire == _START_GROUP
        past = (value_end > end) & ~group
        if past.any():
            raise _error(int(value[np.argmax(past)]), message,
                         "a field runs past the message's end (truncated)")
        if group.any():
            grouped[live[group]] = True
        keep = ~group
        rounds.append((live[keep], number[keep], wire[keep], value[keep], value_end[keep]))
        pos[live] = value_end
        live = live[keep & (value_end < end)]
    owner, number, wire, value, value_end = (
        np.concatenate([r[i] for r in rounds]) if rounds else np.zeros(0, np.int64)
        for i in range(5))
    if grouped.any():
        # Rare (groups are deprecated): those messages are read by the scalar loop instead.
        others = ~grouped[owner]
        which = np.flatnonzero(grouped)
        scalar = scan_messages(data, starts[which].tolist(), ends[which].tolist(), message,
                               owners=which.tolist())
        owner, number, wire, value, value_end = (
            np.concatenate([mine[others], theirs]) for mine, theirs in (
                (owner, scalar.owner), (number, scalar.number), (wire, scalar.wire),
                (value, scalar.start), (value_end, scalar.end)))
    order = np.argsort(owner, kind="stable")
    return FieldTable(number=number[order], wire=wire[order], start=value[order],
                      end=value_end[order], owner=owner[order])


# ----------------------------------------------------------------------------- values


def _window(buf: np.ndarray, start: np.ndarray, end: np.ndarray,
            message: str) -> np.ndarray:
    """``[n, w]`` uint8: the bytes of the values ``[start, end)``, ``w`` the longest (<= 10)."""
    length = end - start
    if length.size and length.max() > 10:
        raise _error(int(start[np.argmax(length)]), message, "varint longer than 10 bytes")
    width = int(length.max()) if length.size else 1
    return buf[start[:, None] + _TEN[:width]]


def _ranges(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Flat indices of every ``[start[i], end[i])``, in order."""
    length = end - start
    shift = start - (np.cumsum(length) - length)
    return np.arange(int(length.sum()), dtype=np.int64) + np.repeat(shift, length)


def _to_int32(values: np.ndarray) -> np.ndarray:
    return (values & np.uint64(0xFFFFFFFF)).astype(np.uint32).view(np.int32)


def _decoder(message: str, number: int) -> tuple[Callable[..., np.ndarray], np.dtype[Any],
                                                  np.ndarray | None]:
    type_name = _rules(message).types[number]
    enum = None
    dtype: np.dtype[Any]
    if type_name == "double":
        dtype = np.dtype(np.float64)
    elif type_name == "float":
        dtype = np.dtype(np.float32)
    elif type_name == "int64":
        dtype = np.dtype(np.int64)
    elif type_name == "bool":
        dtype = np.dtype(np.bool_)
    else:  # int32 and enums (protobuf reads an enum as a signed 32-bit varint)
        dtype = np.dtype(np.int32)
        if type_name in ENUMS:
            enum = np.array([value for _, value in ENUMS[type_name]], np.int32)

    def decode(window: np.ndarray, length: np.ndarray) -> np.ndarray:
        # Values from their bytes: window [n, >= the longest], length [n] bytes of each.
        if dtype.kind == "f":
            return np.ascontiguousarray(window[:, :dtype.itemsize]).view(
                dtype.newbyteorder("<")).reshape(-1)
        raw = (window[:, 0].astype(np.uint64) if window.shape[1] == 1
               else _assemble(window, length))
        if dtype == np.int64:
            return raw.view(np.int64)
        if dtype == np.bool_:
            return raw != 0
        return _to_int32(raw)

    return decode, dtype, enum


def _last(buf: np.ndarray, table: FieldTable, count: int, message: str,
          number: int) -> np.ndarray:
    """``[count]`` value of a singular scalar field per message: the last one given, or 0."""
    decode, dtype, enum = _decoder(message, number)
    out = np.zeros(count, dtype)
    chosen = table.select(number)
    if not chosen.size:
        return out
    start, end = table.start[chosen], table.end[chosen]
    values = decode(_window(buf, start, end, message), end - start)
    owner = table.owner[chosen]
    if enum is not None:  # closed enum: an undeclared number leaves the field as it was
        declared = np.isin(values, enum)
        values, owner = values[declared], owner[declared]
    last = np.ones(len(owner), np.bool_)
    last[:-1] = owner[1:] != owner[:-1]
    out[owner[last]] = values[last]
    return out


def _repeated_varints(buf: np.ndarray, table: FieldTable, count: int, message: str,
                      number: int) -> tuple[np.ndarray, np.ndarray]:
    """Values of a repeated varint field, packed runs and single values in wire order.

    Returns:
        ``[m]`` uint64 values and ``[count]`` int64 values per message.
    """
    chosen = table.select(number)
    start, end = table.start[chosen], table.end[chosen]
    stream = np.concatenate([buf[_ranges(start, end)], np.zeros(_PAD, np.uint8)])
    size = len(stream) - _PAD
    stops = np.flatnonzero(stream[:size] < 0x80)
    run_ends = np.cumsum(end - start)
    # Every run must end on a value's last byte: a packed run cut inside a value is refused.
    cut = (end > start) & (stream[np.maximum(run_ends - 1, 0)] >= 0x80)
    if cut.any():
        raise _error(int(start[np.argmax(cut)]), message,
                     f"packed field {_rules(message).names[number]} ends inside a varint")
    firsts = np.concatenate([[0], stops[:-1] + 1]).astype(np.int64)
    length = stops - firsts + 1
    if length.size and length.max() > 10:
        raise _error(int(start[0]), message, "varint longer than 10 bytes")
    if not length.size or length.max() == 1:
        values = stream[stops].astype(np.uint64)
    else:
        values = _assemble(stream[firsts[:, None] + _TEN], length)
    run = np.searchsorted(run_ends, stops, side="right")
    per_run = np.bincount(run, minlength=len(chosen)) if len(chosen) else np.zeros(0, np.int64)
    counts = np.bincount(table.owner[chosen], weights=per_run, minlength=count).astype(np.int64)
    return values, counts


def _repeated_doubles(buf: np.ndarray, table: FieldTable, message: str,
                      number: int) -> np.ndarray:
    """``[m]`` float64 values of a repeated double field, packed runs and single values."""
    chosen = table.select(number)
    start, end = table.start[chosen], table.end[chosen]
    ragged = (end - start) % 8 != 0
    if ragged.any():
        raise _error(int(start[np.argmax(ragged)]), message,
                     f"packed field {_rules(message).names[number]} of "
                     f"{int((end - start)[np.argmax(ragged)])} bytes, expected a multiple of 8")
    return buf[_ranges(start, end)].view("<f8").astype(np.float64)


#: Messages of one length that make a template worth trying (:func:`decode_leaves`).
_TEMPLATE_MIN = 16


def _same_lengths(lengths: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """``(length, [m] indices)`` of each length > 0 that ``_TEMPLATE_MIN`` or more share."""
    if len(lengths) < _TEMPLATE_MIN:
        return []
    if (lengths == lengths[0]).all():
        return [(int(lengths[0]), np.arange(len(lengths)))] if lengths[0] > 0 else []
    values, which, sizes = np.unique(lengths, return_inverse=True, return_counts=True)
    return [(int(values[k]), np.flatnonzero(which == k))
            for k in np.flatnonzero((sizes >= _TEMPLATE_MIN) & (values > 0)).tolist()]


def _template(buf: np.ndarray, data: bytes, starts: np.ndarray, ends: np.ndarray,
              members: np.ndarray, message: str) -> tuple[FieldTable, np.ndarray] | None:
    """The layout of the first of ``members`` (messages of one length), and who shares it.

    A member whose tag and length bytes equal the first one's, and whose varint values have
    the same continuation bits, parses to the same fields at the same offsets: a parse reads
    nothing else to find where the fields are.

    Returns:
        The first member's field table (wire types checked) and the members laid out the same,
        or None where it holds a group.
    """
    first = int(members[0])
    base = int(starts[first])
    layout = scan_messages(data, [base], [int(ends[first])], message)
    _check_wires(layout, message)
    if (layout.wire == _START_GROUP).any():
        return None
    heads = _ranges(np.concatenate([[base], layout.end[:-1]]), layout.start)
    is_varint = layout.wire == _VARINT
    bodies = _ranges(layout.start[is_varint], layout.end[is_varint])
    shift = (starts[members] - base)[:, None]
    same = (buf[shift + heads] == buf[heads]).all(axis=1)
    if bodies.size:
        same &= ((buf[shift + bodies] ^ buf[bodies]) < 0x80).all(axis=1)
    return layout, members[same]


def decode_leaves(buf: np.ndarray, data: bytes, starts: np.ndarray, ends: np.ndarray,
                  message: str, numbers: Sequence[int]) -> dict[int, np.ndarray]:
    """The scalar fields ``numbers`` of ``n`` small messages: each one's last value, or 0.

    Messages of a length many of them share are read through a template, the layout of the
    first of them (:func:`_template`): writers lay out a message type's fields the same way
    every time, so these need no scan of their own. The others are read in lock step
    (:func:`scan_messages_lockstep`).

    Args:
        buf: ``data`` as uint8 followed by at least 16 zero bytes.
        data: The record.
        starts: ``[n]`` int64 byte offsets where each message's fields start.
        ends: ``[n]`` int64 byte offsets where they end.
        message: Message type (of :data:`~teachers.data.sources.womd.proto.MESSAGES`).
        numbers: Field numbers of singular scalar fields of ``message``.

    Returns:
        Field number -> ``[n]`` values (dtype of the field's type, enums int32).

    Raises:
        ProtoDecodeError: Malformed wire data in one of the messages.
    """
    count = len(starts)
    decoders = {number: _decoder(message, number) for number in numbers}
    out = {number: np.zeros(count, dtype) for number, (_, dtype, _) in decoders.items()}
    rest = starts < ends
    for length, candidates in _same_lengths(ends - starts):
        found = _template(buf, data, starts, ends, candidates, message)
        if found is not None:
            layout, members = found
            base = int(starts[candidates[0]])
            block = buf[starts[members][:, None] + np.arange(length)]
            for number, (decode, _, enum) in decoders.items():
                values = out[number]
                for field in layout.select(number).tolist():  # in wire order: the last wins
                    first, stop = int(layout.start[field]) - base, int(layout.end[field]) - base
                    if stop - first > 10:
                        raise _error(int(layout.start[field]), message,
                                     "varint longer than 10 bytes")
                    got = decode(block[:, first:stop], np.full(len(members), stop - first))
                    if enum is None:
                        values[members] = got
                    else:
                        declared = np.isin(got, enum)
                        values[members[declared]] = got[declared]
            rest[members] = False
    others = np.flatnonzero(rest)
    if others.size:
        table = scan_messages_lockstep(buf, data, starts[others], ends[others], message)
        _check_wires(table, message)
        for number in numbers:
            out[number][others] = _last(buf, table, len(others), message, number)
    return out


def _children(table: FieldTable, count: int, number: int) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """Spans of a repeated message field: ``[m]`` starts, ``[m]`` ends, ``[count]`` per owner."""
    chosen = table.select(number)
    counts = np.bincount(table.owner[chosen], minlength=count).astype(np.int64)
    return table.start[chosen], table.end[chosen], counts


def _feature_kinds(features: FieldTable, count: int) -> tuple[np.ndarray,
                                                                list[tuple[int, int, int]]]:
    """The ``feature_data`` member set per map feature, and the lane fields of the lanes.

    Returns ``[count]`` int32 member field numbers (0: none) and the ``(feature, start, end)``
    spans of the lane fields that make up each lane feature, in feature then wire order. The
    last member given is the one set; a member given after another starts afresh, and repeats
    of the set member merge (protobuf's oneof and message-merge rules).
    """
    kinds = np.zeros(count, np.int32)
    spans: dict[int, list[tuple[int, int, int]]] = {}
    members = np.flatnonzero(np.isin(features.number, list(_ONEOF)))
    for index in members.tolist():
        feature, number = int(features.owner[index]), int(features.number[index])
        if number != kinds[feature]:
            kinds[feature] = number
            spans[feature] = []
        if number == LANE_KIND:
            spans[feature].append((feature, int(features.start[index]),
                                   int(features.end[index])))
    lanes = [span for feature, kind in enumerate(kinds.tolist()) if kind == LANE_KIND
             for span in spans[feature]]
    return kinds, lanes


# ----------------------------------------------------------------------------- the record


def decode_scenario(data: bytes) -> WomdRecord:
    """The :class:`WomdRecord` of one serialized ``waymo.open_dataset.Scenario``.

    Args:
        data: The record's bytes (one TFRecord record of a WOMD scenario file).

    Returns:
        The fields the import reads, equal to
        :func:`~teachers.data.sources.womd.record.record_from_message` of protobuf's parse.

    Raises:
        ProtoDecodeError: Malformed wire data (see the module docstring), naming the byte
            offset and the message.
    """
    try:
        return _decode(data)
    except IndexError as err:
        raise ProtoDecodeError(f"a field runs past the end of the {len(data)} bytes (a "
                               "truncated record)") from err


def _decode(data: bytes) -> WomdRecord:
    buf = np.frombuffer(data + bytes(_PAD), np.uint8)

    def table(starts: np.ndarray, ends: np.ndarray, message: str,
              owners: Sequence[int] | None = None) -> FieldTable:
        scanned = scan_messages(data, np.asarray(starts).tolist(), np.asarray(ends).tolist(),
                                message, owners)
        _check_wires(scanned, message)
        return scanned

    def leaves(parent: FieldTable, count: int, number: int, message: str,
               fields: Sequence[int]) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        # Per parent the number of children of field ``number``, and the children's fields.
        starts, ends, counts = _children(parent, count, number)
        return counts, decode_leaves(buf, data, starts, ends, message, fields)

    top = table(np.zeros(1, np.int64), np.full(1, len(data)), "Scenario")
    ids = top.select(5)
    scenario_id = ""
    if ids.size:
        raw = data[int(top.start[ids[-1]]):int(top.end[ids[-1]])]
        try:
            scenario_id = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise _error(int(top.start[ids[-1]]), "Scenario",
                         f"scenario_id is not UTF-8 ({err.reason})") from err
    objects, _ = _repeated_varints(buf, top, 1, "Scenario", 4)

    starts, ends, _ = _children(top, 1, 2)
    num_tracks = len(starts)
    tracks = table(starts, ends, "Track")
    state_counts, states = leaves(tracks, num_tracks, 3, "ObjectState", range(2, 12))
    _, required = leaves(top, 1, 11, "RequiredPrediction", (1, 2))
    starts, ends, _ = _children(top, 1, 7)
    signal_counts, signals = leaves(table(starts, ends, "DynamicMapState"), len(starts), 1,
                                    "TrafficSignalLaneState", (1, 2))

    starts, ends, _ = _children(top, 1, 8)
    features = table(starts, ends, "MapFeature")
    kinds, lane_spans = _feature_kinds(features, len(starts))
    lane_of_feature = np.cumsum(kinds == LANE_KIND) - 1
    num_lanes = int((kinds == LANE_KIND).sum())
    lanes = table(np.array([s for _, s, _ in lane_spans], np.int64),
                  np.array([e for _, _, e in lane_spans], np.int64), "LaneCenter",
                  owners=[int(lane_of_feature[f]) for f, _, _ in lane_spans])
    point_counts, points = leaves(lanes, num_lanes, 8, "MapPoint", (1, 2, 3))
    entry, entry_counts = _repeated_varints(buf, lanes, num_lanes, "LaneCenter", 9)
    exit_, exit_counts = _repeated_varints(buf, lanes, num_lanes, "LaneCenter", 10)
    # Left (11) and right (12) neighbours in one batch, split after.
    left_starts, left_ends, left_counts = _children(lanes, num_lanes, 11)
    right_starts, right_ends, right_counts = _children(lanes, num_lanes, 12)
    neighbors = decode_leaves(buf, data, np.concatenate([left_starts, right_starts]),
                              np.concatenate([left_ends, right_ends]), "LaneNeighbor", (1, 2, 3))
    rows = np.stack([neighbors[field].astype(np.int64) for field in (1, 2, 3)], axis=1)
    sides = [(left_counts, rows[:len(left_starts)]), (right_counts, rows[len(left_starts):])]

    def scalar(number: int) -> int:
        return int(_last(buf, top, 1, "Scenario", number)[0])

    return WomdRecord(
        scenario_id=scenario_id,
        timestamps_s=_repeated_doubles(buf, top, "Scenario", 1),
        current_time_index=scalar(10),
        sdc_track_index=scalar(6),
        objects_of_interest=_to_int32(objects),
        track_ids=_last(buf, tracks, num_tracks, "Track", 1),
        object_types=_last(buf, tracks, num_tracks, "Track", 2),
        state_counts=state_counts,
        center_x_m=states[2], center_y_m=states[3], center_z_m=states[4],
        length_m=states[5], width_m=states[6], height_m=states[7],
        heading_rad=states[8], velocity_x_mps=states[9], velocity_y_mps=states[10],
        valid=states[11],
        predict_track_index=required[1],
        predict_difficulty=required[2],
        signal_counts=signal_counts,
        signal_lane_ids=signals[1],
        signal_states=signals[2],
        feature_ids=_last(buf, features, len(kinds), "MapFeature", 1),
        feature_kinds=kinds,
        lane_point_counts=point_counts,
        lane_points_m=np.stack([points[field] for field in (1, 2, 3)], axis=1),
        lane_entry_counts=entry_counts,
        lane_entry_ids=entry.view(np.int64),
        lane_exit_counts=exit_counts,
        lane_exit_ids=exit_.view(np.int64),
        left_neighbor_counts=sides[0][0],
        left_neighbors=sides[0][1],
        right_neighbor_counts=sides[1][0],
        right_neighbors=sides[1][1],
    )
