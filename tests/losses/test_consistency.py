from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from teachers.errors import LossInputError
from teachers.losses.consistency import (
    LOSS_MATCHINGS,
    SpatialPerturbation,
    flip_y,
    match_trajectories,
    overlap_cost,
    perturb_inputs,
    spatial_consistency_loss,
    temporal_consistency_loss,
    unperturb_offsets,
)
from teachers.losses.wta import huber_xy, select_winner


def _windows(orig_end_x: list[float], shift_end_x: list[float]) -> tuple[torch.Tensor, ...]:
    """T = 2, s = 1: the overlap is original step 1 versus shifted step 0 (x only).

    Shifted step 1 (outside the overlap) is set far away to show it does not matter.
    """
    num_modes = len(orig_end_x)
    pred = torch.zeros(1, num_modes, 2, 2, dtype=torch.float64)
    shift = torch.zeros(1, num_modes, 2, 2, dtype=torch.float64)
    pred[0, :, 1, 0] = torch.tensor(orig_end_x, dtype=torch.float64)
    pred[0, :, 0, 0] = -7.0
    shift[0, :, 0, 0] = torch.tensor(shift_end_x, dtype=torch.float64)
    shift[0, :, 1, 0] = torch.arange(num_modes, dtype=torch.float64) * 100.0
    return pred, shift


# cost[m, n] = |A_m - B_n| with A = [0, 1, 10], B = [0.9, 1.2, 5]:
#   forward  0->0, 1->0, 2->2;  backward 0<-1, 1<-1, 2<-1;  hungarian 0-0, 1-1, 2-2
MATCH_CASES = [
    ("forward", [0, 1, 2], [0, 0, 2], [True] * 3),
    ("backward", [1, 1, 1], [0, 1, 2], [True] * 3),
    ("bidirectional", [0, 1, 2, 1, 1, 1], [0, 0, 2, 0, 1, 2],
     [True, True, True, False, True, True]),
    ("hungarian", [0, 1, 2], [0, 1, 2], [True] * 3),
]


@pytest.mark.parametrize(
    ("strategy", "idx_a", "idx_b", "mask"), MATCH_CASES, ids=[c[0] for c in MATCH_CASES]
)
@pytest.mark.parametrize("solver", ["scipy", "enumerate"])
def test_matching_strategies_hand_built(strategy, idx_a, idx_b, mask, solver) -> None:
    pred, shift = _windows([0.0, 1.0, 10.0], [0.9, 1.2, 5.0])
    pairs = match_trajectories(pred, shift, 1, strategy, "fde", solver=solver)
    assert pairs.idx_a.tolist() == [idx_a]
    assert pairs.idx_b.tolist() == [idx_b]
    assert pairs.pair_mask.tolist() == [mask]


@pytest.mark.parametrize(
    ("similarity", "expected"), [("fde", [0, 0]), ("ade", [1, 1])], ids=["fde", "ade"]
)
def test_matching_similarity_ade_vs_fde(similarity, expected) -> None:
    # T = 3, s = 1: overlap is original steps 1, 2 versus shifted steps 0, 1
    pred = torch.zeros(1, 2, 3, 2)
    shift = torch.zeros(1, 2, 3, 2)
    shift[0, 0, 0, 0], shift[0, 0, 1, 0] = 5.0, 0.4  # end close, start far: FDE 0.4, ADE 2.7
    shift[0, 1, 0, 0], shift[0, 1, 1, 0] = 0.0, 0.5  # FDE 0.5, ADE 0.25
    pairs = match_trajectories(pred, shift, 1, "forward", similarity)
    assert pairs.idx_b.tolist() == [expected]


def test_overlap_cost_values_and_no_grad() -> None:
    pred, shift = _windows([0.0, 1.0], [0.9, 1.2])
    pred.requires_grad_(True)
    cost = overlap_cost(pred, shift, 1, "fde")
    assert not cost.requires_grad
    assert cost[0].flatten().tolist() == pytest.approx([0.9, 1.2, 0.1, 0.2])


def test_no_gradient_through_matching() -> None:
    # `probe` enters only the matching distances; a loss built on the pair indices
    # must leave probe.grad empty
    probe = torch.randn(2, 3, 4, 2, requires_grad=True)
    other = torch.randn(2, 3, 4, 2, requires_grad=True)
    pairs = match_trajectories(probe, other, 1, "bidirectional", "fde")
    rows = torch.arange(2)[:, None]
    loss = other[rows, pairs.idx_b].sum() + other[rows, pairs.idx_a].sum()
    loss.backward()
    assert probe.grad is None
    assert other.grad is not None


@pytest.mark.parametrize("strategy", LOSS_MATCHINGS)
def test_temporal_gradient_equals_gradient_with_frozen_matching(strategy) -> None:
    gen = torch.Generator().manual_seed(0)
    pred = torch.randn(2, 3, 5, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    shift = torch.randn(2, 3, 5, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    winner = torch.tensor([2, 0])  # used by "winner" only
    loss = temporal_consistency_loss(pred, shift, 2, strategy, "fde", winner=winner)
    grad_pred, grad_shift = torch.autograd.grad(loss, (pred, shift))

    pairs = match_trajectories(pred, shift, 2, strategy, "fde", winner)
    rows = torch.arange(2)[:, None]
    per_pair = huber_xy(pred[:, :, 2:][rows, pairs.idx_a], shift[:, :, :3][rows, pairs.idx_b])
    mask = pairs.pair_mask.double()
    frozen = ((per_pair.mean(-1) * mask).sum(-1) / mask.sum(-1)).mean()
    ref_pred, ref_shift = torch.autograd.grad(frozen, (pred, shift))
    assert torch.allclose(loss, frozen)
    assert torch.allclose(grad_pred, ref_pred) and torch.allclose(grad_shift, ref_shift)
    assert grad_pred.abs().sum() > 0 and grad_shift.abs().sum() > 0  # both windows learn


def test_temporal_loss_hand_value_and_stop_grad() -> None:
    pred, shift = _windows([0.0], [0.5])
    pred.requires_grad_(True)
    shift.requires_grad_(True)
    loss = temporal_consistency_loss(pred, shift, 1, "forward", "fde", stop_grad_shifted=True)
    assert loss.item() == pytest.approx(0.125)
    loss.backward()
    assert shift.grad is None
    assert pred.grad is not None
    assert pred.grad[0, 0, 0].abs().sum() == 0  # step 0 is outside the overlap


@pytest.mark.parametrize(("gap_m", "beta_m", "loss", "grad"), [
    # smooth L1 on one coordinate: 0.5 d^2 / beta below beta, d - beta / 2 above; its
    # gradient d / beta below, 1 above; averaged over the T - s = 1 overlapping step
    (0.2, 1.0, 0.02, 0.2),     # the default: quadratic, a fifth of the linear pull
    (0.2, 0.1, 0.15, 1.0),     # linear: the pull does not fall with the gap
    (0.05, 0.1, 0.0125, 0.5),  # below a small beta: quadratic again
    (2.0, 1.0, 1.5, 1.0),      # beyond either beta: linear
], ids=["default-quadratic", "small-beta-linear", "below-small-beta", "far-linear"])
def test_temporal_loss_beta_hand_worked(gap_m: float, beta_m: float, loss: float,
                                        grad: float) -> None:
    pred, shift = _windows([0.0], [gap_m])
    pred.requires_grad_(True)
    value = temporal_consistency_loss(pred, shift, 1, "hungarian", "fde",
                                      stop_grad_shifted=True, beta=beta_m)
    assert value.item() == pytest.approx(loss)
    value.backward()
    assert pred.grad is not None
    assert pred.grad[0, 0, 1, 0].item() == pytest.approx(-grad)  # towards the shifted one


def test_temporal_bidirectional_duplicates_count_once() -> None:
    # K = 2, A = [0, 10], B = [0.5, 9]: all pairs mutual -> 2 unique pairs
    pred, shift = _windows([0.0, 10.0], [0.5, 9.0])
    loss = temporal_consistency_loss(pred, shift, 1, "bidirectional", "fde")
    assert loss.item() == pytest.approx((0.125 + 0.5) / 2)


def test_temporal_sample_mask_excludes_items() -> None:
    pred = torch.zeros(2, 1, 2, 2)
    shift = torch.zeros(2, 1, 2, 2)
    shift[0, 0, 0, 0] = 0.5
    shift[1, 0, 0, 0] = 30.0
    loss = temporal_consistency_loss(pred, shift, 1, sample_mask=torch.tensor([True, False]))
    assert loss.item() == pytest.approx(0.125)


# --- the winner matching: only the WTA winner's pair ---------------------------------------

# _windows([0, 1, 10], [0.9, 1.2, 5]) (T = 2, s = 1): the winner by FDE is the original mode
# whose step-1 x is nearest the ground truth's step-1 x; its partner is the shifted mode whose
# step-0 x is nearest the winner's (cost rows: 0 -> [0.9, 1.2, 5], 1 -> [0.1, 0.2, 4],
# 2 -> [9.1, 8.8, 5]); the loss is Huber(winner step 1, partner step 0), one pair, one step.
WINNER_CASES = [
    # (gt x at step 1, winner, partner, loss)
    (9.0, 2, 2, 4.5),  # |10 - 5| = 5 -> 5 - 0.5
    (1.4, 1, 0, 0.005),  # |1 - 0.9| = 0.1 -> 0.5 * 0.01
    (0.2, 0, 0, 0.405),  # |0 - 0.9| = 0.9 -> 0.5 * 0.81
    (0.5, 0, 0, 0.405),  # modes 0 and 1 both 0.5 away: the tie goes to mode 0
]


@pytest.mark.parametrize(
    ("gt_x", "winner", "partner", "loss"), WINNER_CASES,
    ids=["far-mode", "middle-mode", "first-mode", "tie-to-lowest"],
)
def test_winner_matching_hand_worked(gt_x, winner, partner, loss) -> None:
    pred, shift = _windows([0.0, 1.0, 10.0], [0.9, 1.2, 5.0])
    gt = torch.zeros(1, 2, 2, dtype=torch.float64)
    gt[0, 1, 0] = gt_x
    chosen = select_winner(pred, gt, torch.ones(1, 2, dtype=torch.bool))
    assert chosen.tolist() == [winner]
    pairs = match_trajectories(pred, shift, 1, "winner", "fde", chosen)
    assert (pairs.idx_a.tolist(), pairs.idx_b.tolist(), pairs.pair_mask.tolist()) == (
        [[winner]], [[partner]], [[True]])
    value = temporal_consistency_loss(pred, shift, 1, "winner", "fde", winner=chosen)
    assert value.item() == pytest.approx(loss)


def test_winner_loss_averages_items_and_honours_the_sample_mask() -> None:
    # two items of the far-mode and middle-mode cases: the mean of 4.5 and 0.005; masking the
    # first leaves the second
    pred, shift = _windows([0.0, 1.0, 10.0], [0.9, 1.2, 5.0])
    pred, shift = pred.expand(2, -1, -1, -1), shift.expand(2, -1, -1, -1)
    winner = torch.tensor([2, 1])
    both = temporal_consistency_loss(pred, shift, 1, "winner", winner=winner)
    assert both.item() == pytest.approx((4.5 + 0.005) / 2)
    second = temporal_consistency_loss(pred, shift, 1, "winner", winner=winner,
                                       sample_mask=torch.tensor([False, True]))
    assert second.item() == pytest.approx(0.005)


@pytest.mark.parametrize("stop_grad_shifted", [False, True], ids=["both-learn", "stop-grad"])
def test_only_the_winner_gets_consistency_gradient(stop_grad_shifted) -> None:
    gen = torch.Generator().manual_seed(4)
    pred = torch.randn(3, 4, 6, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    shift = torch.randn(3, 4, 6, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    gt = torch.randn(3, 6, 2, generator=gen, dtype=torch.float64)
    winner = select_winner(pred, gt, torch.ones(3, 6, dtype=torch.bool))
    rows = torch.arange(3)
    grads = {}
    for strategy in ("winner", "forward"):
        loss = temporal_consistency_loss(pred, shift, 2, strategy, winner=winner,
                                         stop_grad_shifted=stop_grad_shifted)
        grads[strategy] = torch.autograd.grad(loss, pred)[0].abs().sum(dim=(2, 3))  # [B, K]
    is_winner = torch.zeros(3, 4, dtype=torch.bool)
    is_winner[rows, winner] = True
    assert (grads["winner"][is_winner] > 0).all()
    assert (grads["winner"][~is_winner] == 0).all()  # the other modes get none
    assert (grads["forward"] > 0).all()  # forward pulls every mode


@settings(max_examples=40, deadline=None)
@given(
    pred=arrays("float64", st.tuples(st.integers(1, 3), st.integers(1, 5), st.just(4),
                                     st.just(2)),
                elements=st.floats(-30, 30, allow_nan=False, width=64)),
    data=st.data(),
)
def test_winner_pair_is_the_forward_pair_of_its_row(pred, data) -> None:
    pred_t = torch.from_numpy(pred)
    shift_t = torch.from_numpy(data.draw(arrays("float64", pred.shape,
                                                elements=st.floats(-30, 30, width=64))))
    winner = torch.tensor(data.draw(st.lists(st.integers(0, pred.shape[1] - 1),
                                             min_size=pred.shape[0], max_size=pred.shape[0])))
    pairs = match_trajectories(pred_t, shift_t, 1, "winner", "ade", winner)
    forward = match_trajectories(pred_t, shift_t, 1, "forward", "ade")
    assert pairs.idx_a[:, 0].tolist() == winner.tolist()
    assert pairs.idx_b[:, 0].tolist() == forward.idx_b[torch.arange(len(winner)), winner].tolist()


@settings(max_examples=40, deadline=None)
@given(
    pred=arrays("float64", st.tuples(st.integers(1, 3), st.integers(1, 5), st.just(4),
                                     st.just(2)),
                elements=st.floats(-30, 30, allow_nan=False, width=64)),
    data=st.data(),
    similarity=st.sampled_from(["fde", "ade"]),
    solver=st.sampled_from(["scipy", "enumerate"]),
)
def test_hungarian_is_a_permutation_of_least_cost(pred, data, similarity, solver) -> None:
    pred_t = torch.from_numpy(pred)
    shift_t = torch.from_numpy(data.draw(arrays("float64", pred.shape,
                                                elements=st.floats(-30, 30, width=64))))
    pairs = match_trajectories(pred_t, shift_t, 1, "hungarian", similarity, solver=solver)
    cost = overlap_cost(pred_t, shift_t, 1, similarity)
    num_modes = pred.shape[1]
    for item in range(pred.shape[0]):
        assert pairs.idx_a[item].tolist() == list(range(num_modes))
        assert sorted(pairs.idx_b[item].tolist()) == list(range(num_modes))  # one-to-one
        total = cost[item, pairs.idx_a[item], pairs.idx_b[item]].sum().item()
        best = min(sum(cost[item, m, n].item() for m, n in enumerate(perm))
                   for perm in itertools.permutations(range(num_modes)))
        assert total == pytest.approx(best, rel=1e-9, abs=1e-9)
    assert pairs.pair_mask.all()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), 3),
         "shift_steps"),
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), -1),
         "shift_steps"),
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 3, 3, 2), 1),
         "shift_xy"),
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), 1,
                                    "sideways"), "strategy"),  # type: ignore[arg-type]
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), 1,
                                    "forward", "iou"), "similarity"),  # type: ignore[arg-type]
        (lambda: match_trajectories(torch.full((1, 2, 3, 2), float("nan")),
                                    torch.zeros(1, 2, 3, 2), 1, "hungarian"), "non-finite"),
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), 1,
                                    "hungarian", solver="lp"),  # type: ignore[arg-type]
         "solver"),
        (lambda: match_trajectories(torch.zeros(1, 9, 3, 2), torch.zeros(1, 9, 3, 2), 1,
                                    "hungarian", solver="enumerate"), "K = 9"),
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), 1,
                                    "winner"), "needs winner"),
        (lambda: match_trajectories(torch.zeros(2, 2, 3, 2), torch.zeros(2, 2, 3, 2), 1,
                                    "winner", winner=torch.tensor([0])), "winner"),
        (lambda: match_trajectories(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 3, 2), 1,
                                    "winner", winner=torch.tensor([0.0])), "int64"),
        (lambda: perturb_inputs(torch.zeros(1, 2, 3, 2), torch.zeros(1, 4, 2), True, -1.0),
         "noise_sigma_m"),
        (lambda: spatial_consistency_loss(torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, 4, 2)),
         "delta_perturbed_back_xy"),
    ],
    ids=["shift-too-large", "shift-negative", "mode-mismatch", "unknown-strategy",
         "unknown-similarity", "hungarian-nan", "unknown-solver", "enumerate-too-many-modes",
         "winner-missing", "winner-shape",
         "winner-dtype", "negative-sigma", "spatial-shape"],
)
def test_bad_inputs_raise(call, match: str) -> None:
    with pytest.raises(LossInputError, match=match):
        call()


# --- spatial consistency -----------------------------------------------------------------


def test_flip_y_is_an_involution() -> None:
    xy = torch.tensor([[1.0, 2.0], [-3.0, -4.0]])
    assert flip_y(xy).tolist() == [[1.0, -2.0], [-3.0, 4.0]]
    assert torch.equal(flip_y(flip_y(xy)), xy)


@pytest.mark.parametrize(
    "flip", [True, False, torch.tensor([True, False])], ids=["flip", "no-flip", "per-item"]
)
def test_perturbation_offsets_round_trip(flip) -> None:
    gen = torch.Generator().manual_seed(3)
    traj = torch.randn(2, 3, 4, 2, generator=gen)
    hist = torch.randn(2, 5, 2, generator=gen)
    delta = torch.randn(2, 3, 4, 2, generator=gen)
    pert = SpatialPerturbation(flip=flip, noise_sigma_m=0.0)
    traj_z, hist_z = pert.apply(traj, hist)
    # without noise Z is its own inverse on positions, and Z^-1 undoes it on offsets
    assert torch.allclose(unperturb_offsets(traj_z, flip), traj)
    assert torch.allclose(unperturb_offsets(hist_z[:, None], flip)[:, 0], hist)
    assert torch.allclose(pert.inverse_offsets(unperturb_offsets(delta, flip)), delta)
    if flip is True:
        assert torch.equal(traj_z, flip_y(traj))
    if isinstance(flip, torch.Tensor):
        assert torch.equal(traj_z[0], flip_y(traj[0])) and torch.equal(traj_z[1], traj[1])


def test_noise_is_seeded_and_on_anchors_only() -> None:
    traj = torch.zeros(2, 3, 4, 2)
    hist = torch.ones(2, 5, 2)
    a, hist_a = perturb_inputs(traj, hist, False, 0.3, torch.Generator().manual_seed(7))
    b, _ = perturb_inputs(traj, hist, False, 0.3, torch.Generator().manual_seed(7))
    c, _ = perturb_inputs(traj, hist, False, 0.3, torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(hist_a, hist)
    assert 0.1 < a.std().item() < 0.6


def test_equivariant_head_gives_zero_spatial_loss() -> None:
    # a head that commutes with the flip (a per-point linear map) is spatially consistent
    def head(traj: torch.Tensor) -> torch.Tensor:
        return 0.1 * traj

    traj = torch.randn(2, 3, 4, 2, generator=torch.Generator().manual_seed(1))
    pert = SpatialPerturbation.random(2, 0.5, 0.0, torch.Generator().manual_seed(2))
    traj_z, _ = pert.apply(traj, torch.zeros(2, 1, 2))
    back = pert.inverse_offsets(head(traj_z))
    assert spatial_consistency_loss(head(traj), back).item() == pytest.approx(0.0, abs=1e-12)


def test_spatial_loss_hand_value_mask_and_gradients() -> None:
    delta = torch.zeros(1, 2, 2, 2, requires_grad=True)
    back = torch.zeros(1, 2, 2, 2)
    back[0, :, 0, 0] = 0.5  # step 0: Huber 0.125 on both modes
    back[0, :, 1, 0] = 40.0  # step 1: masked out
    back.requires_grad_(True)
    valid = torch.tensor([[True, False]])
    loss = spatial_consistency_loss(delta, back, valid)
    assert loss.item() == pytest.approx(0.125)
    loss.backward()
    assert delta.grad is not None and back.grad is not None
    assert delta.grad[0, :, 1].abs().sum() == 0
    stopped = spatial_consistency_loss(delta, back, valid, stop_grad_clean=True)
    assert not torch.autograd.grad(stopped, back)[0].eq(0).all()


# --- properties ----------------------------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    full=arrays(
        "float64",
        st.tuples(st.integers(1, 2), st.integers(1, 3), st.just(6), st.just(2)),
        elements=st.floats(-50, 50, allow_nan=False, width=64),
    ),
    shift=st.integers(0, 2),
    strategy=st.sampled_from(LOSS_MATCHINGS),
    similarity=st.sampled_from(["fde", "ade"]),
    winner_mode=st.integers(0, 2),
)
def test_temporal_loss_is_zero_for_identical_shifted_predictions(
    full, shift, strategy, similarity, winner_mode
) -> None:
    num_steps = 6 - 3
    full_t = torch.from_numpy(full)
    pred = full_t[:, :, :num_steps]
    shifted = full_t[:, :, shift : shift + num_steps]
    if similarity == "fde":
        # an endpoint shared by two different modes would make the FDE match ambiguous
        ends = pred[:, :, -1]
        assume(torch.cdist(ends, ends).add(torch.eye(ends.shape[1]) * 1e9).min() > 1e-9)
    winner = torch.full((pred.shape[0],), min(winner_mode, pred.shape[1] - 1))
    loss = temporal_consistency_loss(pred, shifted, shift, strategy, similarity, winner=winner)
    assert loss.item() == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=30, deadline=None)
@given(
    traj=arrays("float64", (2, 2, 3, 2), elements=st.floats(-100, 100, width=64)),
    flip=st.lists(st.booleans(), min_size=2, max_size=2),
)
def test_flip_round_trip_property(traj, flip) -> None:
    traj_t = torch.from_numpy(traj)
    flip_t = torch.tensor(flip)
    traj_z, _ = perturb_inputs(traj_t, traj_t[:, 0, :, :], flip_t, 0.0)
    assert torch.equal(unperturb_offsets(traj_z, flip_t), traj_t)
