"""Values that used to pass the readers (hardening issue, items 2 to 4).

Item 2: forecasts and teacher targets of any finite size were read; one mode at 1e30 m
collapsed k-means later, and >= 3.4e38 overflowed float32 into an error naming no file. Now
every position beyond ``MAX_ABS_COORDINATE_M`` (1e7 m, the bound of the scenario import) is a
named error naming the file, the scenario and the value. Item 3: a forecast file of no rows
made a K=0 member that ``cluster`` refused even with ``--allow-missing-members``; now the
import refuses it (:class:`~teachers.errors.EmptyInputError`). Item 4: WOMD records with NaN
timestamps passed the 0.1 s check, a NaN lane point raised shapely's GEOSException, and a
0-byte file made an empty shard set with exit 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.scenario import MAX_ABS_COORDINATE_M
from teachers.data.formats.shards import ShardSetSpec, write_scenario_shards
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import load_targets, write_targets
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.sources.womd.adapter import WomdAdapter, WomdConfig, read_scenario_protos
from teachers.data.sources.womd.proto import scenario_class
from teachers.data.sources.womd.tfrecord import record_bytes
from teachers.data.tools.export_targets import export_targets
from teachers.data.tools.import_predictions import (
    ImportFormat,
    import_predictions,
    reference_frame,
)
from teachers.errors import (
    EmptyInputError,
    InvalidValueError,
    PredictionShardError,
    TeachersError,
    UnknownScenarioError,
)
from tests.faults.test_writer_safety import FUTURE_STEPS, WOMD_FILE, plain_forecasts

SIDS = ["s/0", "s/1"]


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two synthetic scenarios of T = 60 (so the Argoverse 2 layout imports too)."""
    out = tmp_path_factory.mktemp("values") / "S"
    scenarios = [straight_road_scenario(sid, num_agents=2, num_steps=20 + FUTURE_STEPS,
                                        future_steps=FUTURE_STEPS, seed=i)
                 for i, sid in enumerate(SIDS)]
    write_scenario_shards(scenarios, out, ShardSetSpec("scenarios", {"test": 1}, {}, 2))
    return out


# ----------------------------------------------------------------------------- item 2 and 3


def _plain(value: float) -> pa.Table:
    table = plain_forecasts(SIDS, FUTURE_STEPS).to_pylist()
    table[3]["trajectory_x"][-1] = value  # scenario s/1, mode 1, the last step
    return pa.Table.from_pylist(table)


def _av2(value: float, shards: Path) -> pa.Table:
    from teachers.data.formats.shards import load_scenarios

    rows = []
    for sc in load_scenarios(shards):
        origin, _ = reference_frame(sc)
        for k in range(2):
            x = (origin[0] + 10.0 * (k + 1) * np.arange(1, FUTURE_STEPS + 1) * 0.1).tolist()
            if sc.scenario_id == "s/1" and k == 1:
                x[-1] = value
            rows.append({"scenario_id": sc.scenario_id, "track_id": sc.focal_track_id,
                         "probability": 0.5, "predicted_trajectory_x": x,
                         "predicted_trajectory_y": [float(origin[1])] * FUTURE_STEPS})
    return pa.Table.from_pylist(rows)


def _empty(fmt: ImportFormat) -> Callable[[float, Path], pa.Table]:
    def make(value: float, shards: Path) -> pa.Table:
        table = _plain(0.0) if fmt is ImportFormat.PLAIN else _av2(0.0, shards)
        return table.slice(0, 0)
    return make


#: name -> (format, file table of (value, shards), value, --allow-missing, error, needles).
IMPORT_CASES: dict[str, tuple[ImportFormat, Callable[[float, Path], pa.Table], float, bool,
                              type[TeachersError] | None, tuple[str, ...]]] = {
    "plain-1e30": (ImportFormat.PLAIN, lambda v, s: _plain(v), 1e30, False, InvalidValueError,
                   ("row 3 (scenario s/1)", "1e+30 m", "at most 1e+07 m")),
    "plain-float32-overflow": (ImportFormat.PLAIN, lambda v, s: _plain(v), 3.5e38, False,
                               InvalidValueError, ("scenario s/1", "3.5e+38 m")),
    "plain-negative-1e8": (ImportFormat.PLAIN, lambda v, s: _plain(v), -1e8, False,
                           InvalidValueError, ("scenario s/1", "1e+08 m")),
    "plain-just-over-the-bound": (ImportFormat.PLAIN, lambda v, s: _plain(v),
                                  MAX_ABS_COORDINATE_M * 1.01, False, InvalidValueError,
                                  ("scenario s/1", "1.01e+07 m")),
    "av2-1e30": (ImportFormat.AV2, _av2, 1e30, False, InvalidValueError,
                 ("row 3 (scenario s/1)", "1e+30 m")),
    "av2-float32-overflow": (ImportFormat.AV2, _av2, 3.5e38, False, InvalidValueError,
                             ("scenario s/1", "3.5e+38 m")),
    "empty-plain-allow-missing": (ImportFormat.PLAIN, _empty(ImportFormat.PLAIN), 0.0, True,
                                  EmptyInputError, ("no forecast rows",)),
    "empty-plain": (ImportFormat.PLAIN, _empty(ImportFormat.PLAIN), 0.0, False,
                    EmptyInputError, ("no forecast rows",)),
    "empty-av2-allow-missing": (ImportFormat.AV2, _empty(ImportFormat.AV2), 0.0, True,
                                EmptyInputError, ("no forecast rows",)),
    "ok-plain-within-the-bound": (ImportFormat.PLAIN, lambda v, s: _plain(v), 9.0e6, False,
                                  None, ()),
}


@pytest.mark.parametrize("case", sorted(IMPORT_CASES), ids=str)
def test_predictions_import_refuses_values_beyond_the_bound(case: str, shards: Path,
                                                            tmp_path: Path) -> None:
    fmt, make, value, allow_missing, error, needles = IMPORT_CASES[case]
    path = tmp_path / "forecasts.parquet"
    pq.write_table(make(value, shards), path)
    pred = tmp_path / "P"
    if error is None:
        summary = import_predictions(path, fmt, shards, pred, "m", allow_missing)
        assert summary.num_scenarios == 2 and summary.num_modes == 2
        return
    with pytest.raises(error) as info:
        import_predictions(path, fmt, shards, pred, "m", allow_missing)
    message = str(info.value)
    assert message.startswith(f"{path}:")
    assert all(needle in message for needle in needles), message
    assert not pred.exists()


def test_an_empty_forecast_file_is_refused_by_the_cli(shards: Path, tmp_path: Path) -> None:
    path = tmp_path / "empty.parquet"
    pq.write_table(_plain(0.0).slice(0, 0), path)
    result = CliRunner().invoke(cli, ["predictions", "import", str(path), "--format", "plain",
                                      "--shards", str(shards), "--out", str(tmp_path / "P"),
                                      "--allow-missing"])
    assert isinstance(result.exception, EmptyInputError), result.output
    assert str(path) in str(result.exception)
    assert not (tmp_path / "P").exists()


def _stray(rows: pa.Table, sid: str, modes: int, probability: float,
           steps: int = FUTURE_STEPS, first: bool = False) -> pa.Table:
    """``rows`` plus ``modes`` rows of scenario ``sid`` copied from row 0 (T = ``steps``),
    after them (``first``: before them)."""
    extra = []
    for k in range(modes):
        row = dict(rows.slice(0, 1).to_pylist()[0], scenario_id=sid, probability=probability)
        for name in row:
            if name.endswith("_x") or name.endswith("_y"):
                row[name] = (row[name] * 2)[:steps]
        if "mode" in row:
            row["mode"] = k
        extra.append(row)
    stray = pa.Table.from_pylist(extra, schema=rows.schema)
    return pa.concat_tables([stray, rows] if first else [rows, stray])


#: name -> (format, file table of shards, needles). Each file names scenario "zz/9", which the
#: shards lack, with rows that are also wrong in another way (another K, T or sum): the import
#: used to blame those and never named the stray id.
UNKNOWN_CASES: dict[str, tuple[ImportFormat, Callable[[Path], pa.Table], tuple[str, ...]]] = {
    "plain-unknown-id-other-k": (ImportFormat.PLAIN, lambda s: _stray(_plain(0.0), "zz/9", 1,
                                                                      1.0), ()),
    "plain-unknown-id-other-t": (ImportFormat.PLAIN, lambda s: _stray(_plain(0.0), "zz/9", 2,
                                                                      0.5, 10), ()),
    "av2-unknown-id-other-k": (ImportFormat.AV2, lambda s: _stray(_av2(0.0, s), "zz/9", 3,
                                                                  1 / 3), ()),
    "av2-unknown-id-bad-sum": (ImportFormat.AV2, lambda s: _stray(_av2(0.0, s), "zz/9", 2,
                                                                  0.1), ()),
    "av2-unknown-id-first-rows": (ImportFormat.AV2, lambda s: _stray(
        _av2(0.0, s), "zz/9", 1, 1.0, first=True), ("first at row 0",)),
}


@pytest.mark.parametrize("case", sorted(UNKNOWN_CASES), ids=str)
def test_an_unknown_scenario_id_is_named_before_other_faults(case: str, shards: Path,
                                                             tmp_path: Path) -> None:
    fmt, make, needles = UNKNOWN_CASES[case]
    path = tmp_path / "forecasts.parquet"
    pq.write_table(make(shards), path)
    with pytest.raises(UnknownScenarioError) as info:
        import_predictions(path, fmt, shards, tmp_path / "P", "m")
    message = str(info.value)
    assert message.startswith(f"{path}: 1 scenario id(s) not in the scenario shards "
                              f"{shards}, e.g. ['zz/9']"), message
    assert all(needle in message for needle in needles), message
    assert not (tmp_path / "P").exists()


def _targets(value: float, origin_x_m: float = 100.0) -> TeacherTargets:
    xy = np.zeros((2, 2, FUTURE_STEPS, 2), np.float32)
    xy[:, :, :, 0] = np.arange(1, FUTURE_STEPS + 1) * 1.0
    xy[1, 1, -1, 1] = np.float32(value)  # scenario s/1, target 1
    return TeacherTargets(SIDS, xy, np.full((2, 2), 0.5, np.float32), np.ones((2, 2), bool),
                          np.array([[origin_x_m, 0.0], [origin_x_m, 0.0]]), np.zeros(2))


#: name -> (target value, origin x, reader, error, needles).
TARGET_CASES: dict[str, tuple[float, float, str, type[TeachersError] | None,
                              tuple[str, ...]]] = {
    "load-1e30": (1e30, 100.0, "load", PredictionShardError,
                  ("scenario s/1 target 1", "1e+30 m")),
    "load-float32-max": (3.0e38, 100.0, "load", PredictionShardError,
                         ("scenario s/1 target 1", "3e+38 m")),
    "load-origin-1e30": (0.0, 1e30, "load", PredictionShardError,
                         ("scenario s/0 target 0", "1e+30 m")),
    "export-1e30": (1e30, 100.0, "export", PredictionShardError,
                    ("scenario s/1 target 1", "1e+30 m")),
    "export-origin-1e30": (0.0, 1e30, "export", PredictionShardError,
                           ("scenario s/0 target 0", "1e+30 m")),
    "ok-load-within-the-bound": (9.0e6, 100.0, "load", None, ()),
    "ok-export-within-the-bound": (9.0e6, 100.0, "export", None, ()),
}


@pytest.mark.parametrize("case", sorted(TARGET_CASES), ids=str)
def test_target_readers_refuse_values_beyond_the_bound(case: str, tmp_path: Path) -> None:
    value, origin_x_m, reader, error, needles = TARGET_CASES[case]
    shard = tmp_path / "shard-00000.parquet"
    write_targets(shard, _targets(value, origin_x_m))

    def read() -> None:
        if reader == "load":
            load_targets(shard, SIDS, FUTURE_STEPS, 2)
        else:
            export_targets(shard, tmp_path / "out.parquet")

    if error is None:
        read()
        return
    with pytest.raises(error) as info:
        read()
    message = str(info.value)
    assert message.startswith(f"{shard}:") and all(n in message for n in needles), message


# ----------------------------------------------------------------------------- item 4: WOMD


@pytest.fixture(scope="module")
def small_proto(shared_data: Path) -> Any:
    """The WOMD sample with its first 20 lanes as its only map features (as test_womd.py)."""
    ((_, sample),) = list(read_scenario_protos(shared_data / "womd-sample" / WOMD_FILE))
    lanes = [f for f in sample.map_features if f.WhichOneof("feature_data") == "lane"][:20]
    del sample.map_features[:]
    sample.map_features.extend(lanes)
    return sample


def _timestamp(value: float) -> Callable[[Any], None]:
    def mutate(sc: Any) -> None:
        sc.timestamps_seconds[30] = value
    return mutate


def _lane_point(value: float) -> Callable[[Any], None]:
    def mutate(sc: Any) -> None:
        lane = [f for f in sc.map_features if f.WhichOneof("feature_data") == "lane"][3]
        lane.lane.polyline[1].y = value
    return mutate


def _lane_id(sc: Any) -> int:
    return int([f for f in sc.map_features if f.WhichOneof("feature_data") == "lane"][3].id)


#: name -> (mutation of the small sample, error, text the message must hold; {lane}: the id).
WOMD_CASES: dict[str, tuple[Callable[[Any], None], type[TeachersError], str]] = {
    "nan-timestamp": (_timestamp(math.nan), InvalidValueError,
                      "timestamps_seconds[30] is nan, expected finite seconds"),
    "inf-timestamp": (_timestamp(math.inf), InvalidValueError, "timestamps_seconds[30] is inf"),
    "nan-lane-point": (_lane_point(math.nan), InvalidValueError,
                       "lane {lane} has NaN or inf at polyline point 1"),
    "inf-lane-point": (_lane_point(-math.inf), InvalidValueError,
                       "lane {lane} has NaN or inf at polyline point 1"),
}


@pytest.mark.parametrize("case", sorted(WOMD_CASES), ids=str)
def test_womd_non_finite_values_name_file_scenario_and_lane(case: str, small_proto: Any,
                                                            tmp_path: Path) -> None:
    mutate, error, needle = WOMD_CASES[case]
    sc = scenario_class()()
    sc.CopyFrom(small_proto)
    mutate(sc)
    path = tmp_path / "bad.tfrecord"
    path.write_bytes(record_bytes(sc.SerializeToString()))
    with pytest.raises(error) as info:
        list(WomdAdapter(WomdConfig(root=path)).scenarios())
    assert f"{path}: record 0: scenario {sc.scenario_id}" in str(info.value)
    assert needle.format(lane=_lane_id(sc)) in str(info.value)


@pytest.mark.parametrize("layout", ["file", "directory-beside-a-good-file"])
def test_a_zero_byte_womd_file_is_an_empty_input(layout: str, small_proto: Any,
                                                tmp_path: Path) -> None:
    folder = tmp_path / "womd"
    folder.mkdir()
    empty = folder / "b.tfrecord"
    empty.write_bytes(b"")
    if layout == "file":
        given = empty
    else:
        (folder / "a.tfrecord").write_bytes(record_bytes(small_proto.SerializeToString()))
        given = folder
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["data", "import", "womd", str(given), "--out", str(out)])
    assert isinstance(result.exception, EmptyInputError), (result.exit_code, result.output)
    assert str(result.exception).startswith(f"{empty}: 0 bytes")
    assert not out.exists()
