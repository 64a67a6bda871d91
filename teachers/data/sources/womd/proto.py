"""The Waymo Open Motion Dataset message schema, built at run time without generated code.

The tables below transcribe the official ``scenario.proto`` and ``map.proto``
(``waymo-research/waymo-open-dataset``, ``src/waymo_open_dataset/protos/``, proto2, package
``waymo.open_dataset``): every message, field name, field number, type, label, nested enum and
the ``MapFeature.feature_data`` oneof. :func:`message_classes` turns them into a
``FileDescriptorProto``, adds it to a private descriptor pool and returns the message classes,
so no ``protoc`` output is vendored and the classes work with the protobuf that commonroad-io
pins (3.20.2, whose pure-Python parser is the one installed here) as well as with 4.x.

One departure, on purpose: ``Scenario.compressed_frame_laser_data`` (12) and
``Scenario.frame_camera_tokens`` (13) are messages of two other files (lidar, camera tokens) that
the motion import never reads; they are declared ``bytes``, which has the same wire type
(length-delimited), so such records parse and the payloads stay undecoded.
"""

from __future__ import annotations

import functools
from typing import Any

from google.protobuf import descriptor_pb2

from teachers.data.formats.protobuf_schema import (
    WAYMO_PACKAGE,
    build_file_descriptor,
    build_message_classes,
)

PACKAGE = WAYMO_PACKAGE
#: Name of the file in the private pool (not the official path, so it never clashes).
FILE_NAME = "teachers/womd/scenario_and_map.proto"

#: Enum name -> [(value name, number)], as in the protos; nested in the message before the dot.
ENUMS: dict[str, list[tuple[str, int]]] = {
    "Track.ObjectType": [("TYPE_UNSET", 0), ("TYPE_VEHICLE", 1), ("TYPE_PEDESTRIAN", 2),
                         ("TYPE_CYCLIST", 3), ("TYPE_OTHER", 4)],
    "RequiredPrediction.DifficultyLevel": [("NONE", 0), ("LEVEL_1", 1), ("LEVEL_2", 2)],
    "TrafficSignalLaneState.State": [
        ("LANE_STATE_UNKNOWN", 0), ("LANE_STATE_ARROW_STOP", 1), ("LANE_STATE_ARROW_CAUTION", 2),
        ("LANE_STATE_ARROW_GO", 3), ("LANE_STATE_STOP", 4), ("LANE_STATE_CAUTION", 5),
        ("LANE_STATE_GO", 6), ("LANE_STATE_FLASHING_STOP", 7),
        ("LANE_STATE_FLASHING_CAUTION", 8)],
    "LaneCenter.LaneType": [("TYPE_UNDEFINED", 0), ("TYPE_FREEWAY", 1),
                            ("TYPE_SURFACE_STREET", 2), ("TYPE_BIKE_LANE", 3)],
    "RoadEdge.RoadEdgeType": [("TYPE_UNKNOWN", 0), ("TYPE_ROAD_EDGE_BOUNDARY", 1),
                              ("TYPE_ROAD_EDGE_MEDIAN", 2)],
    "RoadLine.RoadLineType": [
        ("TYPE_UNKNOWN", 0), ("TYPE_BROKEN_SINGLE_WHITE", 1), ("TYPE_SOLID_SINGLE_WHITE", 2),
        ("TYPE_SOLID_DOUBLE_WHITE", 3), ("TYPE_BROKEN_SINGLE_YELLOW", 4),
        ("TYPE_BROKEN_DOUBLE_YELLOW", 5), ("TYPE_SOLID_SINGLE_YELLOW", 6),
        ("TYPE_SOLID_DOUBLE_YELLOW", 7), ("TYPE_PASSING_DOUBLE_YELLOW", 8)],
}

#: Message -> [(field name, number, "[repeated |packed ]type"[, oneof])]. A type is a scalar
#: (double, float, int32, int64, bool, string, bytes), a message or an enum of these tables;
#: "packed" is a repeated field with ``[packed = true]``. Every field is ``optional`` (proto2)
#: unless repeated.
MESSAGES: dict[str, list[tuple[Any, ...]]] = {
    # scenario.proto
    "ObjectState": [
        ("center_x", 2, "double"), ("center_y", 3, "double"), ("center_z", 4, "double"),
        ("length", 5, "float"), ("width", 6, "float"), ("height", 7, "float"),
        ("heading", 8, "float"), ("velocity_x", 9, "float"), ("velocity_y", 10, "float"),
        ("valid", 11, "bool"),
    ],
    "Track": [
        ("id", 1, "int32"), ("object_type", 2, "Track.ObjectType"),
        ("states", 3, "repeated ObjectState"),
    ],
    "DynamicMapState": [("lane_states", 1, "repeated TrafficSignalLaneState")],
    "RequiredPrediction": [
        ("track_index", 1, "int32"), ("difficulty", 2, "RequiredPrediction.DifficultyLevel"),
    ],
    "Scenario": [  # field 9 is reserved
        ("scenario_id", 5, "string"),
        ("timestamps_seconds", 1, "repeated double"),
        ("current_time_index", 10, "int32"),
        ("tracks", 2, "repeated Track"),
        ("dynamic_map_states", 7, "repeated DynamicMapState"),
        ("map_features", 8, "repeated MapFeature"),
        ("sdc_track_index", 6, "int32"),
        ("objects_of_interest", 4, "repeated int32"),
        ("tracks_to_predict", 11, "repeated RequiredPrediction"),
        ("compressed_frame_laser_data", 12, "repeated bytes"),  # CompressedFrameLaserData
        ("frame_camera_tokens", 13, "repeated bytes"),  # FrameCameraTokens
    ],
    # map.proto
    "Map": [
        ("map_features", 1, "repeated MapFeature"),
        ("dynamic_states", 2, "repeated DynamicState"),
    ],
    "DynamicState": [
        ("timestamp_seconds", 1, "double"),
        ("lane_states", 2, "repeated TrafficSignalLaneState"),
    ],
    "TrafficSignalLaneState": [
        ("lane", 1, "int64"), ("state", 2, "TrafficSignalLaneState.State"),
        ("stop_point", 3, "MapPoint"),
    ],
    "MapFeature": [
        ("id", 1, "int64"),
        ("lane", 3, "LaneCenter", "feature_data"),
        ("road_line", 4, "RoadLine", "feature_data"),
        ("road_edge", 5, "RoadEdge", "feature_data"),
        ("stop_sign", 7, "StopSign", "feature_data"),
        ("crosswalk", 8, "Crosswalk", "feature_data"),
        ("speed_bump", 9, "SpeedBump", "feature_data"),
        ("driveway", 10, "Driveway", "feature_data"),
    ],
    "MapPoint": [("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double")],
    "BoundarySegment": [
        ("lane_start_index", 1, "int32"), ("lane_end_index", 2, "int32"),
        ("boundary_feature_id", 3, "int64"), ("boundary_type", 4, "RoadLine.RoadLineType"),
    ],
    "LaneNeighbor": [
        ("feature_id", 1, "int64"),
        ("self_start_index", 2, "int32"), ("self_end_index", 3, "int32"),
        ("neighbor_start_index", 4, "int32"), ("neighbor_end_index", 5, "int32"),
        ("boundaries", 6, "repeated BoundarySegment"),
    ],
    "LaneCenter": [
        ("speed_limit_mph", 1, "double"), ("type", 2, "LaneCenter.LaneType"),
        ("interpolating", 3, "bool"), ("polyline", 8, "repeated MapPoint"),
        ("entry_lanes", 9, "packed int64"), ("exit_lanes", 10, "packed int64"),
        ("left_boundaries", 13, "repeated BoundarySegment"),
        ("right_boundaries", 14, "repeated BoundarySegment"),
        ("left_neighbors", 11, "repeated LaneNeighbor"),
        ("right_neighbors", 12, "repeated LaneNeighbor"),
    ],
    "RoadEdge": [("type", 1, "RoadEdge.RoadEdgeType"), ("polyline", 2, "repeated MapPoint")],
    "RoadLine": [("type", 1, "RoadLine.RoadLineType"), ("polyline", 2, "repeated MapPoint")],
    "StopSign": [("lane", 1, "repeated int64"), ("position", 2, "MapPoint")],
    "Crosswalk": [("polygon", 1, "repeated MapPoint")],
    "SpeedBump": [("polygon", 1, "repeated MapPoint")],
    "Driveway": [("polygon", 1, "repeated MapPoint")],
}

def file_descriptor_proto() -> descriptor_pb2.FileDescriptorProto:
    """The schema tables as one proto2 ``FileDescriptorProto``."""
    return build_file_descriptor(FILE_NAME, PACKAGE, MESSAGES, ENUMS)


@functools.cache
def message_classes() -> dict[str, Any]:
    """Message name (``Scenario``, ``Track``, ...) -> its class, built once per process."""
    return build_message_classes(file_descriptor_proto())


def scenario_class() -> Any:
    """The ``waymo.open_dataset.Scenario`` message class."""
    return message_classes()["Scenario"]


def enum_name(message: str, enum: str, number: int) -> str:
    """Name of an enum value, e.g. ``enum_name("Track", "ObjectType", 1) == "TYPE_VEHICLE"``.

    Unknown numbers (a newer dataset release) come back as ``"<number>"``.
    """
    for value_name, value in ENUMS[f"{message}.{enum}"]:
        if value == number:
            return value_name
    return str(number)
