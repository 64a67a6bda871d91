"""bench/checkpoint_selection.py: the rules, the vehicle halves, the held-out scoring."""

from __future__ import annotations

import numpy as np
import pytest

from bench.checkpoint_selection import choose_epoch, held_out_scores, vehicle_halves

# curve -> epoch kept by best / last / late (0-based)
CURVES = [
    pytest.param([1.8, 1.2, 1.4, 1.3, 1.25, 1.22], (1, 5, 5), id="early-dip"),
    pytest.param([2.0, 1.5, 1.3, 1.1], (3, 3, 3), id="still-falling"),
    pytest.param([1.0, 1.0, 1.0, 1.0], (0, 3, 2), id="flat-ties-take-the-first"),
    pytest.param([3.0], (0, 0, 0), id="one-epoch"),
    pytest.param([2.0, 1.9, 1.95, 1.5, 1.6], (3, 4, 3), id="late-minimum"),
]


@pytest.mark.parametrize(("curve", "want"), CURVES)
def test_each_rule_keeps_its_epoch(curve: list[float], want: tuple[int, int, int]) -> None:
    assert tuple(choose_epoch(np.array(curve), r) for r in ("best", "last", "late")) == want


def test_unknown_rule_and_empty_curve_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown rule 'first'"):
        choose_epoch(np.array([1.0]), "first")
    with pytest.raises(ValueError, match="non-empty"):
        choose_epoch(np.array([]), "best")


def test_every_vehicle_falls_in_one_half() -> None:
    ids = [f"rec-{r}/{t}/{s}" for r in range(3) for t in range(7)
           for s in range(0, 10 * (t % 3 + 1), 10)]
    a, b = vehicle_halves(ids, seed=4)
    assert sorted([*a, *b]) == list(range(len(ids)))
    vehicles_a = {ids[i].rsplit("/", 1)[0] for i in a}
    vehicles_b = {ids[i].rsplit("/", 1)[0] for i in b}
    assert not vehicles_a & vehicles_b
    assert abs(len(a) - len(b)) <= 3  # at most one vehicle's windows apart
    again = vehicle_halves(ids, seed=4)
    assert np.array_equal(again[0], a) and np.array_equal(again[1], b)


def test_ids_without_a_vehicle_part_are_their_own_vehicles() -> None:
    a, b = vehicle_halves(["x", "y", "z", "w"], seed=0)
    assert (len(a), len(b)) == (2, 2)


def test_one_vehicle_cannot_be_split() -> None:
    with pytest.raises(ValueError, match="at least 2 vehicles, got 1"):
        vehicle_halves(["r/1/0", "r/1/10"])


def test_held_out_scoring_by_hand() -> None:
    # half a dips at epoch 0 (noise), half b at epoch 2; both are best at epoch 3 in fact
    per = {"a": {"brier_min_fde_6": [1.0, 1.5, 1.4, 1.2], "min_fde_6": [0.9, 0.8, 0.7, 0.6]},
           "b": {"brier_min_fde_6": [1.6, 1.5, 1.1, 1.2], "min_fde_6": [1.0, 0.8, 0.7, 0.6]}}
    best = held_out_scores(per, "best")
    # chosen on a: epoch 0, scored on b: 1.6 / 1.0; chosen on b: epoch 2, scored on a: 1.4 / 0.7
    assert best["brier_min_fde_6"] == pytest.approx(1.5)
    assert best["min_fde_6"] == pytest.approx(0.85)
    assert (best["epoch_a"], best["epoch_b"]) == (0, 2)
    last = held_out_scores(per, "last")
    assert last["brier_min_fde_6"] == pytest.approx(1.2)
    assert last["min_fde_6"] == pytest.approx(0.6)
