"""bench/teacher_mode_sharing.py: hand-worked cases of its one piece of math."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "teacher_mode_sharing.py"
_SPEC = importlib.util.spec_from_file_location("teacher_mode_sharing", _PATH)
assert _SPEC is not None and _SPEC.loader is not None
sharing = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(sharing)

MODES = [[0.0, 0.0], [10.0, 0.0]]

# (teacher ends, mask, conf, shared, unpicked, shared_conf); modes end at x = 0 and x = 10 m
CASES = [
    # two present teachers both nearest mode 0: shared, mode 1 unpicked, their conf 0.2 + 0.3
    ([[1, 0], [2, 0], [9, 0]], [True, True, False], [0.2, 0.3, 0.5], True, 1, 0.5),
    # the third teacher present too: it picks mode 1, and does not share
    ([[1, 0], [2, 0], [9, 0]], [True, True, True], [0.2, 0.3, 0.5], True, 0, 0.5),
    # one teacher per mode: nothing shared
    ([[1, 0], [9, 0]], [True, True], [0.2, 0.8], False, 0, 0.0),
    # an absent teacher on mode 0 beside a present one does not count
    ([[1, 0], [0, 0]], [True, False], [1.0, 0.0], False, 1, 0.0),
]


@pytest.mark.parametrize(("teachers", "mask", "conf", "shared", "unpicked", "shared_conf"),
                         CASES)
def test_nearest_mode_sharing_hand_cases(teachers, mask, conf, shared, unpicked,
                                         shared_conf) -> None:
    out = sharing.nearest_mode_sharing(np.array([MODES]), np.array([teachers], dtype=float),
                                       np.array([mask]), np.array([conf]))
    assert out["shared"].tolist() == [shared]
    assert out["unpicked"].tolist() == [unpicked]
    assert out["shared_conf"][0] == pytest.approx(shared_conf)
