"""The Argoverse 2 submission format: round trips, layout, and one named error per fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teachers.data.formats.av2_submission import (
    AV2_PRED_STEPS,
    AV2_PROB_SUM_ATOL,
    SUBMISSION_SCHEMA,
    Av2Submission,
)
from teachers.errors import (
    DuplicateIdError,
    HorizonMismatchError,
    InputFormatError,
    InvalidValueError,
    MissingColumnError,
    ProbabilitySumError,
)

N, K = 2, 6


def _predictions(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pred = rng.normal(scale=50.0, size=(N, K, AV2_PRED_STEPS, 2)) + 3000.0  # world frame
    weights = rng.uniform(0.1, 1.0, size=(N, K))
    return pred, weights / weights.sum(axis=1, keepdims=True)


def test_round_trip(tmp_path: Path) -> None:
    pred, probs = _predictions()
    path = tmp_path / "out" / "submission.parquet"
    Av2Submission(["scn-a", "scn-b"], ["17", "42"], pred, probs).to_parquet(path)
    back = Av2Submission.from_parquet(path)
    assert back.scenario_ids == ["scn-a", "scn-b"]
    assert back.track_ids == ["17", "42"]
    np.testing.assert_array_equal(back.pred_xy_m, pred)
    np.testing.assert_array_equal(back.probs, probs)
    assert [p.name for p in path.parent.iterdir()] == ["submission.parquet"]  # no temp files


def test_layout_one_row_per_mode(tmp_path: Path) -> None:
    pred, probs = _predictions(1)
    path = tmp_path / "submission.parquet"
    Av2Submission(["scn-a", "scn-b"], ["17", "42"], pred, probs).to_parquet(path)
    table = pq.read_table(path)
    assert table.schema.equals(SUBMISSION_SCHEMA)
    assert table.schema.field("predicted_trajectory_x").type == pa.list_(pa.float64())
    assert table.num_rows == N * K
    rows = table.to_pylist()
    assert rows[K]["scenario_id"] == "scn-b" and rows[K]["track_id"] == "42"
    assert rows[K + 2]["probability"] == probs[1, 2]
    assert rows[K + 2]["predicted_trajectory_y"] == pred[1, 2, :, 1].tolist()


BAD_INPUTS = [
    ({"probs": np.full((N, K), 0.1)}, ProbabilitySumError, "sum to 0.6"),
    ({"probs": np.tile([1.5, -0.5, 0, 0, 0, 0], (N, 1))}, InvalidValueError, ">= 0"),
    ({"probs": np.full((N, K - 1), 1 / (K - 1))}, InputFormatError, "probs"),
    ({"pred_xy": np.zeros((N, K, 30, 2))}, HorizonMismatchError, "T=60"),
    ({"pred_xy": np.full((N, K, AV2_PRED_STEPS, 2), np.nan)}, InvalidValueError, "NaN"),
    ({"scenario_ids": ["scn-a"]}, InputFormatError, "scenario_ids"),
    ({"track_ids": ["17", ""]}, InvalidValueError, "track_ids"),
    ({"scenario_ids": ["scn-a", "scn-a"], "track_ids": ["17", "17"]}, DuplicateIdError, "scn-a"),
    # Within what this package reads (1e-3), beyond what the devkit accepts (1e-5).
    ({"probs": np.tile([0.5 + 5e-4, 0.5, 0, 0, 0, 0], (N, 1))}, ProbabilitySumError,
     "the devkit's tolerance"),
]


@pytest.mark.parametrize(
    ("override", "error", "match"),
    BAD_INPUTS,
    ids=["probs-sum", "probs-negative", "probs-shape", "wrong-horizon", "nan", "id-count",
         "empty-track-id", "duplicate", "probs-sum-beyond-the-devkit"],
)
def test_bad_inputs_raise_and_write_nothing(tmp_path: Path, override, error, match) -> None:
    pred, probs = _predictions()
    args = {"scenario_ids": ["scn-a", "scn-b"], "track_ids": ["17", "42"], "pred_xy": pred,
            "probs": probs, **override}
    path = tmp_path / "submission.parquet"
    with pytest.raises(error, match=match):
        Av2Submission(args["scenario_ids"], args["track_ids"], args["pred_xy"],
                      args["probs"]).to_parquet(path)
    assert not path.exists()


def test_read_rejects_missing_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.parquet"
    pq.write_table(pa.table({"scenario_id": ["a"], "track_id": ["1"]}), path)
    with pytest.raises(MissingColumnError, match="probability"):
        Av2Submission.from_parquet(path)


def test_a_59_step_trajectory_is_a_horizon_mismatch_naming_file_and_row(tmp_path: Path
                                                                        ) -> None:
    pred, probs = _predictions()
    table = Av2Submission(["scn-a", "scn-b"], ["17", "42"], pred, probs).to_table()
    xs = table.column("predicted_trajectory_x").to_pylist()
    xs[7] = xs[7][:59]
    path = tmp_path / "bad.parquet"
    pq.write_table(table.set_column(3, "predicted_trajectory_x", pa.array(xs)), path)
    with pytest.raises(HorizonMismatchError,
                       match=rf"{path}: row 7 \(scenario scn-b\) has 59 steps .* T=60"):
        Av2Submission.from_parquet(path)


def test_rows_of_a_track_need_not_be_contiguous(tmp_path: Path) -> None:
    pred, probs = _predictions(2)
    table = Av2Submission(["scn-a", "scn-b"], ["17", "42"], pred, probs).to_table()
    path = tmp_path / "shuffled.parquet"
    # scn-a's first mode, then the rest interleaved; modes keep their row order per track.
    order = [0, K, 1, K + 1, *range(2, K), *range(K + 2, 2 * K)]
    pq.write_table(table.take(pa.array(order)), path)
    back = Av2Submission.from_parquet(path)
    assert back.scenario_ids == ["scn-a", "scn-b"] and back.track_ids == ["17", "42"]
    np.testing.assert_array_equal(back.pred_xy_m, pred)
    np.testing.assert_array_equal(back.probs, probs)


def test_any_writer_types_read_the_same(tmp_path: Path) -> None:
    """float32 probabilities, large lists and dictionary-encoded ids (polars, pandas)."""
    pred, probs = _predictions(3)
    probs32 = probs.astype(np.float32)
    probs32 /= probs32.sum(axis=1, keepdims=True)
    table = Av2Submission(["scn-a", "scn-b"], ["17", "42"], pred, probs).to_table()
    other = pa.table({
        "scenario_id": table.column("scenario_id").cast(pa.string()).dictionary_encode(),
        "track_id": table.column("track_id").cast(pa.large_string()),
        "probability": pa.array(probs32.reshape(-1), pa.float32()),
        "predicted_trajectory_x": table.column("predicted_trajectory_x").cast(
            pa.large_list(pa.float64())),
        "predicted_trajectory_y": table.column("predicted_trajectory_y"),
    })
    pq.write_table(other, tmp_path / "other.parquet")
    back = Av2Submission.from_parquet(tmp_path / "other.parquet")
    np.testing.assert_array_equal(back.pred_xy_m, pred)
    np.testing.assert_array_equal(back.probs, probs32.astype(np.float64))


def test_the_devkit_tolerance_is_tighter_than_the_readers() -> None:
    from teachers.data.formats.predictions import SCORE_SUM_ATOL

    assert AV2_PROB_SUM_ATOL < SCORE_SUM_ATOL


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(num=st.integers(0, 5), modes=st.integers(1, 7), seed=st.integers(0, 2**31 - 1),
       shuffle=st.booleans())
def test_property_write_read_is_the_identity_in_any_row_order(
        tmp_path: Path, num: int, modes: int, seed: int, shuffle: bool) -> None:
    """Any file's rows, in any order that keeps each track's modes in order, read the same."""
    rng = np.random.default_rng(seed)
    pred = rng.normal(scale=100.0, size=(num, modes, AV2_PRED_STEPS, 2))
    probs = rng.dirichlet(np.ones(modes), num) if num else np.zeros((0, modes))
    ids = [f"scn-{i}" for i in range(num)]
    tracks = [str(rng.integers(1, 10**6)) for _ in range(num)]
    sub = Av2Submission(ids, tracks, pred, probs)
    table = sub.to_table()
    if shuffle and num:
        # Interleave tracks at random; a track's rows stay in mode order.
        owner = rng.permutation(np.repeat(np.arange(num), modes))
        order = np.empty(num * modes, np.int64)
        for s in range(num):
            order[owner == s] = np.arange(s * modes, (s + 1) * modes)
        table = table.take(pa.array(order))
    path = tmp_path / f"sub-{num}-{modes}-{seed}-{shuffle}.parquet"
    pq.write_table(table, path)
    back = Av2Submission.from_parquet(path)
    first_seen = list(dict.fromkeys(table.column("scenario_id").to_pylist()))
    position = [ids.index(sid) for sid in first_seen]
    assert back.scenario_ids == first_seen
    assert back.track_ids == [tracks[i] for i in position]
    np.testing.assert_array_equal(back.pred_xy_m, pred[position].reshape(back.pred_xy_m.shape))
    np.testing.assert_array_equal(back.probs, probs[position].reshape(back.probs.shape))
