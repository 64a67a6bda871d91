"""The fields of one WOMD ``Scenario`` record that the import reads, as flat arrays.

Both decoders produce a :class:`WomdRecord`: the wire-format decoder
(:func:`teachers.data.sources.womd.wire.decode_scenario`, bytes -> arrays) and the protobuf one
(:func:`record_from_message`, a parsed ``waymo.open_dataset.Scenario`` message -> arrays), so the
adapter has one input type and the two paths write the same shards when their records are equal
(:meth:`WomdRecord.differences`).

Sizes: ``W`` timestamps, ``A`` tracks, ``S`` object states of all tracks (track after track,
``S = state_counts.sum()``), ``K`` objects of interest, ``P`` tracks to predict, ``D`` dynamic
map states, ``N`` traffic-signal lane states of all of them, ``F`` map features, ``L`` lane
features (``feature_kinds == LANE_KIND``, in feature order), ``Q`` polyline points of all lanes,
``E`` / ``X`` entry / exit lane references, ``NL`` / ``NR`` left / right neighbours. Integers keep
their protobuf type (int32 fields as int32, int64 as int64, enums as int32 numbers); a field the
record does not hold has the protobuf default (0, 0.0, False, empty).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from teachers.data.sources.womd.proto import MESSAGES

#: MapFeature ``feature_data`` member field number -> name (``lane`` is 3); 0 is "unset".
MAP_FEATURE_KINDS: dict[int, str] = {spec[1]: spec[0] for spec in MESSAGES["MapFeature"]
                                     if len(spec) > 3}
LANE_KIND = 3


@dataclass(frozen=True, eq=False)
class WomdRecord:
    """One Scenario record as arrays (sizes in the module docstring).

    Attributes:
        scenario_id: ``Scenario.scenario_id``.
        timestamps_s: ``[W]`` float64, ``timestamps_seconds``.
        current_time_index: ``current_time_index``.
        sdc_track_index: ``sdc_track_index``.
        objects_of_interest: ``[K]`` int32 track ids.
        track_ids: ``[A]`` int32 ``Track.id``.
        object_types: ``[A]`` int32 ``Track.ObjectType`` numbers.
        state_counts: ``[A]`` int64 states per track.
        center_x_m: ``[S]`` float64.
        center_y_m: ``[S]`` float64.
        center_z_m: ``[S]`` float64.
        length_m: ``[S]`` float32.
        width_m: ``[S]`` float32.
        height_m: ``[S]`` float32.
        heading_rad: ``[S]`` float32.
        velocity_x_mps: ``[S]`` float32.
        velocity_y_mps: ``[S]`` float32.
        valid: ``[S]`` bool.
        predict_track_index: ``[P]`` int32 ``RequiredPrediction.track_index``.
        predict_difficulty: ``[P]`` int32 ``DifficultyLevel`` numbers.
        signal_counts: ``[D]`` int64 lane states per dynamic map state.
        signal_lane_ids: ``[N]`` int64 ``TrafficSignalLaneState.lane``.
        signal_states: ``[N]`` int32 ``TrafficSignalLaneState.State`` numbers.
        feature_ids: ``[F]`` int64 ``MapFeature.id``.
        feature_kinds: ``[F]`` int32 field number of the ``feature_data`` member set
            (:data:`MAP_FEATURE_KINDS`), 0 where none is.
        lane_point_counts: ``[L]`` int64 polyline points per lane.
        lane_points_m: ``[Q, 3]`` float64 polyline x, y, z, lane after lane.
        lane_entry_counts: ``[L]`` int64.
        lane_entry_ids: ``[E]`` int64 ``entry_lanes``.
        lane_exit_counts: ``[L]`` int64.
        lane_exit_ids: ``[X]`` int64 ``exit_lanes``.
        left_neighbor_counts: ``[L]`` int64.
        left_neighbors: ``[NL, 3]`` int64 ``feature_id``, ``self_start_index``,
            ``self_end_index`` of each ``left_neighbors`` entry.
        right_neighbor_counts: ``[L]`` int64.
        right_neighbors: ``[NR, 3]`` int64, as ``left_neighbors``.
    """

    scenario_id: str
    timestamps_s: np.ndarray
    current_time_index: int
    sdc_track_index: int
    objects_of_interest: np.ndarray
    track_ids: np.ndarray
    object_types: np.ndarray
    state_counts: np.ndarray
    center_x_m: np.ndarray
    center_y_m: np.ndarray
    center_z_m: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    height_m: np.ndarray
    heading_rad: np.ndarray
    velocity_x_mps: np.ndarray
    velocity_y_mps: np.ndarray
    valid: np.ndarray
    predict_track_index: np.ndarray
    predict_difficulty: np.ndarray
    signal_counts: np.ndarray
    signal_lane_ids: np.ndarray
    signal_states: np.ndarray
    feature_ids: np.ndarray
    feature_kinds: np.ndarray
    lane_point_counts: np.ndarray
    lane_points_m: np.ndarray
    lane_entry_counts: np.ndarray
    lane_entry_ids: np.ndarray
    lane_exit_counts: np.ndarray
    lane_exit_ids: np.ndarray
    left_neighbor_counts: np.ndarray
    left_neighbors: np.ndarray
    right_neighbor_counts: np.ndarray
    right_neighbors: np.ndarray

    @property
    def lane_ids(self) -> np.ndarray:
        """``[L]`` int64 feature ids of the lane features."""
        return self.feature_ids[self.feature_kinds == LANE_KIND]

    def differences(self, other: WomdRecord) -> list[str]:
        """Names of the fields whose values, dtype or shape differ (NaN equals NaN).

        Floats are compared by value, so -0.0 equals 0.0 and NaNs of any payload are equal.
        """
        differ = []
        for spec in dataclasses.fields(self):
            mine, theirs = getattr(self, spec.name), getattr(other, spec.name)
            if isinstance(mine, np.ndarray):
                same = (isinstance(theirs, np.ndarray) and mine.dtype == theirs.dtype
                        and mine.shape == theirs.shape
                        and bool(np.array_equal(mine, theirs,
                                                equal_nan=mine.dtype.kind == "f")))
            else:
                same = type(mine) is type(theirs) and mine == theirs
            if not same:
                differ.append(spec.name)
        return differ


def _counts(groups: list[Any]) -> np.ndarray:
    return np.array([len(g) for g in groups], np.int64)


def _neighbors(lanes: list[Any], side: str) -> tuple[np.ndarray, np.ndarray]:
    groups = [getattr(lane, side) for lane in lanes]
    rows = [(n.feature_id, n.self_start_index, n.self_end_index) for g in groups for n in g]
    return _counts(groups), np.array(rows, np.int64).reshape(-1, 3)


def record_from_message(proto: Any) -> WomdRecord:
    """The :class:`WomdRecord` of a parsed ``waymo.open_dataset.Scenario`` message.

    Args:
        proto: The message (:func:`teachers.data.sources.womd.proto.scenario_class`).

    Returns:
        Its fields as arrays; Python loops over every state and map point (the protobuf path).
    """
    tracks = proto.tracks
    states = [s for track in tracks for s in track.states]

    def column(name: str, dtype: Any) -> np.ndarray:
        return np.array([getattr(s, name) for s in states], dtype).reshape(-1)

    features = proto.map_features
    kinds = [feature.WhichOneof("feature_data") for feature in features]
    numbers = {name: number for number, name in MAP_FEATURE_KINDS.items()}
    lanes = [f.lane for f, kind in zip(features, kinds, strict=True) if kind == "lane"]
    signals = proto.dynamic_map_states
    left_counts, left = _neighbors(lanes, "left_neighbors")
    right_counts, right = _neighbors(lanes, "right_neighbors")
    return WomdRecord(
        scenario_id=proto.scenario_id,
        timestamps_s=np.array(proto.timestamps_seconds, np.float64).reshape(-1),
        current_time_index=int(proto.current_time_index),
        sdc_track_index=int(proto.sdc_track_index),
        objects_of_interest=np.array(proto.objects_of_interest, np.int32).reshape(-1),
        track_ids=np.array([t.id for t in tracks], np.int32).reshape(-1),
        object_types=np.array([t.object_type for t in tracks], np.int32).reshape(-1),
        state_counts=_counts([t.states for t in tracks]),
        center_x_m=column("center_x", np.float64),
        center_y_m=column("center_y", np.float64),
        center_z_m=column("center_z", np.float64),
        length_m=column("length", np.float32),
        width_m=column("width", np.float32),
        height_m=column("height", np.float32),
        heading_rad=column("heading", np.float32),
        velocity_x_mps=column("velocity_x", np.float32),
        velocity_y_mps=column("velocity_y", np.float32),
        valid=column("valid", np.bool_),
        predict_track_index=np.array([r.track_index for r in proto.tracks_to_predict],
                                     np.int32).reshape(-1),
        predict_difficulty=np.array([r.difficulty for r in proto.tracks_to_predict],
                                    np.int32).reshape(-1),
        signal_counts=_counts([d.lane_states for d in signals]),
        signal_lane_ids=np.array([s.lane for d in signals for s in d.lane_states],
                                 np.int64).reshape(-1),
        signal_states=np.array([s.state for d in signals for s in d.lane_states],
                               np.int32).reshape(-1),
        feature_ids=np.array([f.id for f in features], np.int64).reshape(-1),
        feature_kinds=np.array([numbers[k] if k else 0 for k in kinds], np.int32).reshape(-1),
        lane_point_counts=_counts([lane.polyline for lane in lanes]),
        lane_points_m=np.array([(p.x, p.y, p.z) for lane in lanes for p in lane.polyline],
                               np.float64).reshape(-1, 3),
        lane_entry_counts=_counts([lane.entry_lanes for lane in lanes]),
        lane_entry_ids=np.array([i for lane in lanes for i in lane.entry_lanes],
                                np.int64).reshape(-1),
        lane_exit_counts=_counts([lane.exit_lanes for lane in lanes]),
        lane_exit_ids=np.array([i for lane in lanes for i in lane.exit_lanes],
                               np.int64).reshape(-1),
        left_neighbor_counts=left_counts,
        left_neighbors=left,
        right_neighbor_counts=right_counts,
        right_neighbors=right,
    )
