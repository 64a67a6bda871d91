"""The scoring kernel: hand-worked tables, and properties against the copies it replaced."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.errors import MetricInputError
from teachers.metrics.scoring import (
    best_mode,
    brier_terms,
    check_mode_valid,
    check_probs,
    check_step_valid,
    has_final_step,
    top_k_modes,
)

# (probs [K], mode_valid [K] or None, top_k, expected indices)
TOP_K_CASES = [
    ([0.2, 0.5, 0.3], None, 2, [1, 2]),
    ([0.25, 0.25, 0.5], None, 3, [2, 0, 1]),                 # tie: the lower index first
    ([0.0, 0.0, 0.0], None, 2, [0, 1]),                      # equal scores: the given order
    ([0.5, 0.0, 0.5], [True, False, True], 3, [0, 2, 1]),    # an invalid mode comes last
    ([0.0, 1.0, 0.0], [True, False, True], 2, [0, 2]),       # ... even when more probable
]


@pytest.mark.parametrize(("probs", "valid", "top_k", "expected"), TOP_K_CASES,
                         ids=["distinct", "prob-tie", "no-scores", "padded-last",
                              "padded-never-first"])
def test_top_k_modes_table(probs: list[float], valid: list[bool] | None, top_k: int,
                           expected: list[int]) -> None:
    v = None if valid is None else np.array([valid])
    assert top_k_modes(np.array([probs]), top_k, v).tolist() == [expected]


def test_equal_logits_tie_in_float32_and_the_lower_index_wins() -> None:
    probs = torch.softmax(torch.zeros(1, 6), -1).numpy()  # six equal float32 values
    assert len(set(probs[0].tolist())) == 1
    top = top_k_modes(probs, 6)
    assert top.tolist() == [[0, 1, 2, 3, 4, 5]]
    assert best_mode(np.full((1, 6), 2.0), top).tolist() == [0]


# (fde [K], probs [K], mode_valid [K] or None, top_k, expected best mode)
BEST_CASES = [
    ([1.0, 3.0], [0.75, 0.25], None, 2, 0),
    ([4.0, 2.0], [0.75, 0.25], None, 2, 1),
    ([4.0, 2.0], [0.75, 0.25], None, 1, 0),                     # top 1: the only candidate
    ([2.0, 2.0], [0.3, 0.7], None, 2, 1),                       # FDE tie: the more probable
    ([2.0, 2.0, 2.0], [0.2, 0.4, 0.4], None, 3, 1),             # ... then the lower index
    ([5.0, 0.0], [1.0, 0.0], [True, False], 2, 0),              # a padded slot is never best
    ([3.0, 1.0, 0.5], [0.5, 0.3, 0.2], None, 2, 1),             # mode 2 is not in the top 2
]


@pytest.mark.parametrize(("fde", "probs", "valid", "top_k", "best"), BEST_CASES,
                         ids=["likely-right", "unlikely-right", "top1", "fde-tie",
                              "fde-and-prob-tie", "padded", "outside-top-k"])
def test_best_mode_table(fde: list[float], probs: list[float], valid: list[bool] | None,
                         top_k: int, best: int) -> None:
    v = None if valid is None else np.array([valid])
    top = top_k_modes(np.array([probs]), top_k, v)
    assert best_mode(np.array([fde]), top, v).tolist() == [best]


# (probs [K], mode_valid [K] or None, top_k, best mode, expected p_best)
BRIER_CASES = [
    ([0.75, 0.25], None, 2, 1, 0.25),
    ([0.5, 0.3, 0.2], None, 2, 0, 0.5 / 0.8),                   # renormalised over the top 2
    ([0.2, 0.5, 0.3], None, 1, 1, 1.0),                         # top 1: probability 1
    ([0.6, 0.0, 0.4], [True, False, True], 3, 2, 0.4),          # padded slot adds nothing
]


@pytest.mark.parametrize(("probs", "valid", "top_k", "best", "p_best"), BRIER_CASES,
                         ids=["two-modes", "renormalised", "top1", "padded"])
def test_brier_terms_table(probs: list[float], valid: list[bool] | None, top_k: int, best: int,
                           p_best: float) -> None:
    v = None if valid is None else np.array([valid])
    p = np.array([probs])
    got_p, penalty = brier_terms(p, top_k_modes(p, top_k, v), np.array([best]), v)
    assert got_p.tolist() == pytest.approx([p_best])
    assert penalty.tolist() == pytest.approx([(1 - p_best) ** 2])


def test_masks() -> None:
    valid = np.array([[True, False, True], [True, True, False]])
    assert has_final_step(valid).tolist() == [True, False]
    assert check_step_valid(valid, 2, 3) is not None
    assert check_mode_valid(None, 2, 3).all()
    assert check_mode_valid(valid, 2, 3).tolist() == valid.tolist()


BAD_CALLS = [
    (lambda: top_k_modes(np.full((1, 3), 1 / 3), 4), "top_k"),
    (lambda: top_k_modes(np.full((1, 3), 1 / 3), 0), "top_k"),
    (lambda: top_k_modes(np.full((1, 3), 1 / 3), 1.0), "top_k"),  # type: ignore[arg-type]
    (lambda: top_k_modes(np.full((1, 3), 1 / 3), 1, np.ones((1, 2), bool)), "mode_valid"),
    (lambda: top_k_modes(np.full((1, 2), 0.5), 1, np.zeros((1, 2), bool)), "no valid mode"),
    (lambda: best_mode(np.ones((2, 2)), np.zeros((1, 2), np.int64)), "error_m"),
    (lambda: check_step_valid(np.ones((1, 3)), 1, 3), "dtype bool"),
    (lambda: check_step_valid(np.ones((1, 2), bool), 1, 3), "valid_mask"),
    (lambda: check_probs(np.array([[0.2, 0.2]]), 1, 2), "sum to 1"),
    (lambda: check_probs(np.array([[1.2, -0.2]]), 1, 2), ">= 0"),
    (lambda: check_probs(np.array([[np.nan, 1.0]]), 1, 2), "NaN"),
    (lambda: check_probs(np.array([[0.5, 0.5]]), 1, 3), "probs"),
]


@pytest.mark.parametrize(("call", "match"), BAD_CALLS,
                         ids=["k-too-large", "k-zero", "k-float", "mode-valid-shape",
                              "no-valid-mode", "top-rows", "mask-dtype", "mask-shape",
                              "probs-sum", "probs-negative", "probs-nan", "probs-shape"])
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(MetricInputError, match=match):
        call()


def test_probability_error_names_expected_and_actual() -> None:
    with pytest.raises(MetricInputError, match=r"scenario 1 sums to 0\.9"):
        check_probs(np.array([[0.5, 0.5], [0.45, 0.45]]), 2, 2)
    check_probs(np.array([[0.5, 0.5 + 1e-7]]), 1, 2)  # within tolerance


# --- the copies the kernel replaced, frozen as they were, and properties against them ------


def _old_displacement(fde: np.ndarray, probs: np.ndarray | None,
                      top_k: int) -> tuple[np.ndarray, np.ndarray]:
    """metrics/displacement.py: stable argsort of -probs, first minimum FDE; (best, brier)."""
    num, modes = fde.shape
    top = (np.broadcast_to(np.arange(top_k), (num, top_k)) if probs is None
           else np.argsort(-probs, axis=1, kind="stable")[:, :top_k])
    rows = np.arange(num)[:, None]
    pos = np.argmin(fde[rows, top], axis=1)
    best = top[np.arange(num), pos]
    if probs is None:
        return best, np.zeros(num)
    probs_top = probs[rows, top]
    p_best = probs_top[np.arange(num), pos] / probs_top.sum(axis=1)
    return best, fde[np.arange(num), best] + (1.0 - p_best) ** 2


def _old_report_best(fde: np.ndarray, probs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """report/calibration.py best_mode: lexsort (lowest FDE, highest probability, index)."""
    order = np.lexsort((np.broadcast_to(np.arange(fde.shape[1]), fde.shape), -probs,
                        np.where(valid, fde, np.inf)), axis=1)
    return order[:, 0]


def _old_report_min_fde(fde: np.ndarray, probs: np.ndarray, top_k: int,
                        valid: np.ndarray) -> np.ndarray:
    """report/calibration.py min_fde_top_k_m."""
    order = np.argsort(np.where(valid, -probs, np.inf), axis=1, kind="stable")[:, :top_k]
    rows = np.arange(len(fde))[:, None]
    return np.where(valid[rows, order], fde[rows, order], np.inf).min(axis=1)


def _old_report_brier(fde: np.ndarray, probs: np.ndarray, top_k: int,
                      valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """report/calibration.py brier_terms, per scenario: (min_fde, p_best)."""
    k = min(top_k, fde.shape[1])
    order = np.argsort(np.where(valid, -probs, np.inf), axis=1, kind="stable")[:, :k]
    rows = np.arange(len(fde))[:, None]
    top_valid = valid[rows, order]
    top_prob = np.where(top_valid, probs[rows, order], 0.0)
    top_prob = top_prob / top_prob.sum(axis=1, keepdims=True)
    best = _old_report_best(fde[rows, order], top_prob, top_valid)
    return fde[rows, order][np.arange(len(fde)), best], top_prob[np.arange(len(fde)), best]


@st.composite
def tied_scores(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``fde [S, K]``, ``probs [S, K]`` and ``mode_valid [S, K]`` full of ties."""
    num, modes = draw(st.integers(1, 4)), draw(st.integers(1, 8))
    fde = np.array(draw(st.lists(st.sampled_from([0.0, 0.5, 1.0, 2.0]), min_size=num * modes,
                                 max_size=num * modes))).reshape(num, modes)
    logits = np.array(draw(st.lists(st.sampled_from([0.0, 0.0, 1.0, -30.0, -200.0]),
                                    min_size=num * modes, max_size=num * modes)),
                      np.float32).reshape(num, modes)
    probs = torch.softmax(torch.from_numpy(logits), -1).numpy().astype(np.float64)
    valid = np.array(draw(st.lists(st.booleans(), min_size=num * modes,
                                   max_size=num * modes))).reshape(num, modes)
    valid[:, 0] |= ~valid.any(axis=1)
    return fde, probs, valid


@settings(max_examples=200, deadline=None)
@given(scores=tied_scores(), top_k=st.integers(1, 8))
def test_kernel_equals_the_metric_copy(scores, top_k) -> None:
    fde, probs, _ = scores
    top_k = min(top_k, fde.shape[1])
    old_best, old_brier = _old_displacement(fde, probs, top_k)
    top = top_k_modes(probs, top_k)
    best = best_mode(fde, top)
    assert best.tolist() == old_best.tolist()
    _, penalty = brier_terms(probs, top, best)
    assert (fde[np.arange(len(fde)), best] + penalty).tobytes() == old_brier.tobytes()
    no_probs_best, _ = _old_displacement(fde, None, top_k)
    assert best_mode(fde, top_k_modes(np.zeros(fde.shape), top_k)).tolist() == \
        no_probs_best.tolist()


@settings(max_examples=200, deadline=None)
@given(scores=tied_scores(), top_k=st.integers(1, 8))
def test_kernel_equals_the_report_copy(scores, top_k) -> None:
    fde, probs, valid = scores
    modes = fde.shape[1]
    rows = np.arange(len(fde))
    best_all = best_mode(fde, top_k_modes(probs, modes, valid), valid)
    assert best_all.tolist() == _old_report_best(fde, probs, valid).tolist()
    k = min(top_k, modes)
    top = top_k_modes(probs, k, valid)
    best = best_mode(fde, top, valid)
    assert fde[rows, best].tobytes() == _old_report_min_fde(fde, probs, k, valid).tobytes()
    # valid modes may all underflow to probability 0 (logit -200): NaN in both copies alike
    with np.errstate(invalid="ignore"):
        p_best, _ = brier_terms(probs, top, best, valid)
        old_min_fde, old_p_best = _old_report_brier(fde, probs, top_k, valid)
    assert fde[rows, best].tobytes() == old_min_fde.tobytes()
    assert p_best.tobytes() == old_p_best.tobytes()
