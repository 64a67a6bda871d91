from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from teachers.errors import DuplicateIdError, MetricInputError, MissingColumnError
from teachers.metrics.submission import (
    AV2_PRED_STEPS,
    SUBMISSION_SCHEMA,
    read_av2_submission,
    write_av2_submission,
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
    write_av2_submission(path, ["scn-a", "scn-b"], ["17", "42"], pred, probs)
    back = read_av2_submission(path)
    assert back.scenario_ids == ["scn-a", "scn-b"]
    assert back.track_ids == ["17", "42"]
    np.testing.assert_array_equal(back.pred_xy, pred)
    np.testing.assert_array_equal(back.probs, probs)
    assert [p.name for p in path.parent.iterdir()] == ["submission.parquet"]  # no temp files


def test_layout_one_row_per_mode(tmp_path: Path) -> None:
    pred, probs = _predictions(1)
    path = tmp_path / "submission.parquet"
    write_av2_submission(path, ["scn-a", "scn-b"], ["17", "42"], pred, probs)
    table = pq.read_table(path)
    assert table.schema.equals(SUBMISSION_SCHEMA)
    assert table.schema.field("predicted_trajectory_x").type == pa.list_(pa.float64())
    assert table.num_rows == N * K
    rows = table.to_pylist()
    assert rows[K]["scenario_id"] == "scn-b" and rows[K]["track_id"] == "42"
    assert rows[K + 2]["probability"] == probs[1, 2]
    assert rows[K + 2]["predicted_trajectory_y"] == pred[1, 2, :, 1].tolist()


BAD_INPUTS = [
    ({"probs": np.full((N, K), 0.1)}, MetricInputError, "sum to 1"),
    ({"probs": np.tile([1.5, -0.5, 0, 0, 0, 0], (N, 1))}, MetricInputError, ">= 0"),
    ({"probs": np.full((N, K - 1), 1 / (K - 1))}, MetricInputError, "probs"),
    ({"pred_xy": np.zeros((N, K, 30, 2))}, MetricInputError, "60"),
    ({"pred_xy": np.full((N, K, AV2_PRED_STEPS, 2), np.nan)}, MetricInputError, "NaN"),
    ({"scenario_ids": ["scn-a"]}, MetricInputError, "scenario_ids"),
    ({"track_ids": ["17", ""]}, MetricInputError, "track_ids"),
    ({"scenario_ids": ["scn-a", "scn-a"], "track_ids": ["17", "17"]}, DuplicateIdError, "scn-a"),
]


@pytest.mark.parametrize(
    ("override", "error", "match"),
    BAD_INPUTS,
    ids=["probs-sum", "probs-negative", "probs-shape", "wrong-horizon", "nan", "id-count",
         "empty-track-id", "duplicate"],
)
def test_bad_inputs_raise_and_write_nothing(tmp_path: Path, override, error, match) -> None:
    pred, probs = _predictions()
    args = {"scenario_ids": ["scn-a", "scn-b"], "track_ids": ["17", "42"], "pred_xy": pred,
            "probs": probs, **override}
    path = tmp_path / "submission.parquet"
    with pytest.raises(error, match=match):
        write_av2_submission(path, **args)
    assert not path.exists()


def test_read_rejects_missing_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.parquet"
    pq.write_table(pa.table({"scenario_id": ["a"], "track_id": ["1"]}), path)
    with pytest.raises(MissingColumnError, match="probability"):
        read_av2_submission(path)
