"""The joint mode scorer: shapes, equivariance, joint view, and that it learns what a
per-mode linear scorer cannot."""

import pytest
import torch
from torch import nn

from teachers.errors import ConfigError
from teachers.models.config import ModelConfig
from teachers.models.heads import CompletionHead, RefinementHead
from teachers.models.scorer import JointModeScorer, ScorerKind

B, K, T, C, D = 5, 6, 4, 8, 12


def _inputs(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return (torch.randn(B, K, D, generator=gen), torch.randn(B, K, T, 2, generator=gen),
            torch.randn(B, C, generator=gen))


def test_shape_and_mode_permutation_equivariance() -> None:
    torch.manual_seed(0)
    scorer = JointModeScorer(D, C, T, num_heads=2).eval()
    feat, traj, phi = _inputs()
    scores = scorer(feat, traj, phi)
    assert scores.shape == (B, K)
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    torch.testing.assert_close(scorer(feat[:, perm], traj[:, perm], phi), scores[:, perm])


def test_each_score_sees_the_other_modes_and_the_scene() -> None:
    torch.manual_seed(0)
    scorer = JointModeScorer(D, C, T, num_heads=2).eval()
    feat, traj, phi = _inputs()
    base = scorer(feat, traj, phi)
    moved = traj.clone()
    moved[:, 5] += 3.0  # only mode 5's trajectory changes
    assert not torch.allclose(scorer(feat, moved, phi)[:, 0], base[:, 0])
    assert not torch.allclose(scorer(feat, traj, phi + 1.0), base)


def test_no_gradient_reaches_the_trajectories() -> None:
    scorer = JointModeScorer(D, C, T, num_heads=2)
    feat, traj, phi = _inputs()
    traj.requires_grad_(True)
    phi.requires_grad_(True)
    scorer(feat, traj, phi).sum().backward()
    assert traj.grad is None
    assert phi.grad is not None and phi.grad.abs().sum() > 0


def _task(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The scene (phi) names a direction; the right mode is the candidate that goes there.

    Candidates are K random unit directions; mode features carry no information, so the
    answer needs the scene and the trajectory together.
    """
    gen = torch.Generator().manual_seed(seed)
    angles = torch.rand(n, K, generator=gen) * 6.283
    ends = torch.stack([angles.cos(), angles.sin()], -1)  # [n, K, 2]
    traj = ends[:, :, None, :] * torch.linspace(0.25, 1.0, T)[None, None, :, None]
    best = torch.randint(0, K, (n,), generator=gen)
    goal = ends[torch.arange(n), best]
    phi = torch.cat([goal, torch.zeros(n, C - 2)], -1)
    return torch.zeros(n, K, D), traj, phi, best


def test_joint_scorer_learns_the_scene_dependent_mode_a_linear_scorer_cannot() -> None:
    torch.manual_seed(0)
    feat, traj, phi, best = _task(512, 0)
    scorer = JointModeScorer(D, C, T, num_heads=2)
    linear = nn.Linear(D, 1)
    for model in (scorer, linear):
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for _ in range(300):
            logits = scorer(feat, traj, phi) if model is scorer else linear(feat).squeeze(-1)
            loss = nn.functional.cross_entropy(logits, best)
            opt.zero_grad()
            loss.backward()
            opt.step()
    feat_t, traj_t, phi_t, best_t = _task(256, 1)
    with torch.no_grad():
        p_joint = scorer(feat_t, traj_t, phi_t).softmax(-1)[torch.arange(256), best_t]
        p_linear = linear(feat_t).squeeze(-1).softmax(-1)[torch.arange(256), best_t]
    assert float(p_joint.mean()) > 0.6
    assert float(p_linear.mean()) == pytest.approx(1 / K, abs=0.02)


@pytest.mark.parametrize("kind", list(ScorerKind))
def test_heads_score_with_the_chosen_scorer(kind: ScorerKind) -> None:
    torch.manual_seed(0)
    ref = RefinementHead(C, 3, T, 10.0, scorer=kind, num_heads=2)
    comp = CompletionHead(C, T, 10.0, with_scores=True, scorer=kind, num_heads=2)
    phi = torch.randn(B, C)
    delta, scores = ref(phi, torch.randn(B, K, T, 2), torch.randn(B, 3, 2))
    assert delta.shape == (B, K, T, 2) and scores.shape == (B, K)
    traj, scores1 = comp(phi, torch.randn(B, K, 2))
    assert traj.shape == (B, K, T, 2) and scores1 is not None and scores1.shape == (B, K)
    names = {n.split(".")[0] for n, _ in ref.named_parameters()}
    assert ("scorer" in names) is (kind is ScorerKind.JOINT)
    assert ("cls" in names) is (kind is ScorerKind.LINEAR)


def test_scorer_config() -> None:
    assert ModelConfig().scorer is ScorerKind.JOINT
    assert ModelConfig.from_dict({"scorer": "linear"}).scorer is ScorerKind.LINEAR
    with pytest.raises(ConfigError, match="scorer"):
        ModelConfig.from_dict({"scorer": "attention"})
    with pytest.raises(ConfigError, match="scorer_layers"):
        ModelConfig(scorer_layers=0)


def test_mode_prior_learns_how_often_each_slot_is_best() -> None:
    """Scores that carry no per-scene information learn the slot frequencies through the bias."""
    from teachers.models.misc import MISCModel
    from teachers.models.testing import make_synthetic_batch

    torch.manual_seed(0)
    config = ModelConfig(hidden_dim=16, num_heads=2, grid_channels=8, grid_extent_m=16.0,
                         voxel_size_m=4.0, mode_prior=True)
    model = MISCModel(config)
    assert model.mode_bias is not None and model.mode_bias.shape == (6,)
    batch = make_synthetic_batch(4, 3, 4, config.history_steps, config.future_steps,
                                 config.lane_points, seed=0)
    out = model(batch)
    # the bias is added to every scenario's scores: zero at init, so outputs are unchanged
    base = MISCModel(ModelConfig(**{**config.__dict__, "mode_prior": False}))
    base.load_state_dict({k: v for k, v in model.state_dict().items() if k != "mode_bias"})
    torch.testing.assert_close(base(batch)["scores"], out["scores"])
    target = torch.tensor([0.05, 0.1, 0.4, 0.3, 0.1, 0.05])
    opt = torch.optim.Adam([model.mode_bias], lr=0.05)
    for _ in range(300):
        logp = model(batch)["scores"].log_softmax(-1)
        loss = -(target * logp).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    probs = model(batch)["scores"].softmax(-1).mean(0).detach()
    assert int(probs.argmax()) == 2
    assert float((probs - target).abs().max()) < 0.1


# (history [M, 2] with its last two steps, trajectory ends [K, 2], T, scale, expected logits)
KINEMATIC_CASES = [
    # 1 m/step along x, T = 3: cv_end = (3, 0) + 3 * (1, 0) = (6, 0)
    ([[2.0, 0.0], [3.0, 0.0]], [[6.0, 0.0], [6.0, 4.0], [3.0, 0.0]], 3, 1.0, [0.0, -4.0, -3.0]),
    # the same at scale 2 m: halved
    ([[2.0, 0.0], [3.0, 0.0]], [[6.0, 0.0], [6.0, 4.0], [3.0, 0.0]], 3, 2.0, [0.0, -2.0, -1.5]),
    # standing still: cv_end is the anchor (1, 1); a 3-4-5 triangle
    ([[1.0, 1.0], [1.0, 1.0]], [[4.0, 5.0], [1.0, 1.0], [1.0, 2.0]], 2, 1.0, [-5.0, 0.0, -1.0]),
]


@pytest.mark.parametrize("hist, ends, steps, scale, expected", KINEMATIC_CASES)
def test_kinematic_prior_hand_worked(hist, ends, steps, scale, expected) -> None:
    from teachers.models.scorer import kinematic_prior_logits

    hist_xy = torch.tensor([[[0.0, 0.0], *hist]])  # [1, M=3, 2]: only the last two count
    traj = torch.zeros(1, len(ends), steps, 2)
    traj[0, :, -1] = torch.tensor(ends)
    got = kinematic_prior_logits(traj, hist_xy, scale)
    torch.testing.assert_close(got, torch.tensor([expected]))


def test_kinematic_prior_in_the_model() -> None:
    """Off by default; on, it adds ``w * prior`` (w learned, 1 at init) and moves no trajectory."""
    from teachers.models.misc import MISCModel
    from teachers.models.scorer import kinematic_prior_logits
    from teachers.models.testing import make_synthetic_batch

    small = {"hidden_dim": 16, "num_heads": 2, "grid_channels": 8, "grid_extent_m": 16.0,
             "voxel_size_m": 4.0}
    assert ModelConfig().kinematic_prior_m == 0.0
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ConfigError, match="kinematic_prior_m"):
            ModelConfig(kinematic_prior_m=bad)
    torch.manual_seed(0)
    model = MISCModel(ModelConfig(**small, kinematic_prior_m=2.0))
    base = MISCModel(ModelConfig(**small))
    base.load_state_dict({k: v for k, v in model.state_dict().items()
                          if k != "kinematic_weight"})
    batch = make_synthetic_batch(4, 3, 4, 20, 30, 10, seed=1)
    out, plain = model(batch), base(batch)
    prior = kinematic_prior_logits(out["traj_xy"], out["hist_xy"], 2.0)
    torch.testing.assert_close(out["scores"], plain["scores"] + prior)
    torch.testing.assert_close(out["traj_xy"], plain["traj_xy"])
    # refine() (the spatial consistency's second pass) adds the same prior
    delta, scores = model.refine(out["phi"], out["traj_stage1_xy"], out["hist_xy"])
    torch.testing.assert_close(scores, out["scores"])
    # the prior's gradient reaches its weight, not the trajectories
    traj = out["traj_xy"].detach().requires_grad_(True)
    assert not kinematic_prior_logits(traj, out["hist_xy"].detach(), 2.0).requires_grad
    out["scores"].logsumexp(-1).sum().backward()
    assert model.kinematic_weight is not None and model.kinematic_weight.grad is not None
