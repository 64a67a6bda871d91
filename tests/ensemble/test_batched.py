"""Batched ensemble members: one stacked model, one run directory per member."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from teachers.data.view.dataset import augment_batch
from teachers.ensemble.batched import (
    StackedMembers,
    batch_groups,
    batched_losses,
    member_batches,
    unbatchable_reason,
)
from teachers.ensemble.members import grid_members, load_base_values, train_ensemble
from teachers.models import devices
from teachers.models.misc import MISCModel
from teachers.models.testing import make_synthetic_batch
from teachers.parallel import Backend, ParallelConfig
from teachers.train.checkpoint import load_checkpoint, model_from_checkpoint
from teachers.train.config import LossConfig, train_config_from_dict
from teachers.train.loop import epoch_generator, epoch_order, init_model, load_store, new_optimizer
from teachers.train.objective import MISCObjective, draw_spatial
from teachers.train.run_dir import epoch_checkpoints
from tests.train.conftest import TINY, write_synthetic

SERIAL = ParallelConfig(Backend.SERIAL)
VECTORNET = [*TINY, "model.backbone=vectornet", "loss.temporal=true", "loss.spatial=true"]
IDS = ["m00-seed0-lr1e-03", "m01-seed0-lr5e-04", "m02-seed1-lr1e-03"]


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("batched-data")
    train, val = write_synthetic(root / "train", 24, 0), write_synthetic(root / "val", 8, 1)
    return load_base_values(None, [*VECTORNET, f"data.train={train}", f"data.val={val}"])


@pytest.fixture(scope="module")
def members(base: dict) -> list:
    return grid_members(base, [0, 1], [1e-3, 5e-4], 3)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, members: list) -> Path:
    ens = tmp_path_factory.mktemp("batched") / "ENS"
    summaries = train_ensemble(members, ens, SERIAL)
    assert [s.status for s in summaries] == ["trained"] * 3
    return ens


def _bytes(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in [run / "best.pt", run / "metrics.csv",
                                             *(path for _, path in epoch_checkpoints(run))]}


def _same_weights(a: Path, b: Path) -> bool:
    sa, sb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_draw_spatial_gives_the_objectives_own_draws() -> None:
    torch.manual_seed(0)
    cfg = train_config_from_dict({"model": {"backbone": "vectornet", "hidden_dim": 16,
                                            "num_heads": 2}})
    loss = LossConfig(temporal=True, spatial=True)
    objective = MISCObjective(MISCModel(cfg.model), loss, 1)
    batch = make_synthetic_batch(4, 3, 5, 20, 30, 10, seed=0)
    drawn = objective(batch, generator=torch.Generator().manual_seed(7))
    given = objective(batch, spatial_draws=draw_spatial(loss, 4, 6, 30,
                                                        torch.Generator().manual_seed(7)))
    assert drawn.keys() == given.keys()
    assert all(torch.equal(drawn[k], given[k]) for k in drawn)


@pytest.mark.parametrize("matching", ["bidirectional", "hungarian"])
def test_batched_losses_equal_each_members_own(base: dict, matching: str) -> None:
    # Hungarian: the batched objective enumerates permutations, each member's own uses SciPy.
    with_matching = {**base, "loss": {**base.get("loss", {}), "matching": matching}}
    cfgs = [m.config for m in grid_members(with_matching, [0, 1], [1e-3, 5e-4], 3)]
    assert all(c.loss.temporal and c.loss.matching.value == matching for c in cfgs)
    models = [init_model(c) for c in cfgs]
    optimizers = [new_optimizer(m, c) for m, c in zip(models, cfgs, strict=True)]
    stacked = StackedMembers(models, optimizers)
    store = load_store(cfgs[0].data.train, cfgs[0], 0)
    idx = [epoch_order(c, 0, len(store))[:8] for c in cfgs]
    batch, draws = member_batches(store, cfgs, idx, [epoch_generator(c, 0) for c in cfgs])
    objective = MISCObjective(MISCModel(cfgs[0].model), cfgs[0].loss, 1, vmapped=True)
    got = batched_losses(objective, stacked.params, batch, draws)
    for n, model in enumerate(models):
        own = MISCObjective(model, cfgs[0].loss, 1)(
            {k: v[n] for k, v in batch.items()}, spatial_draws=(draws[0][n], draws[1][n]))
        for key, value in own.items():
            torch.testing.assert_close(got[key][n], value, rtol=1e-5, atol=1e-5)


def test_member_batches_follow_each_members_order_and_generator(members: list) -> None:
    cfgs = [m.config for m in members]
    store = load_store(cfgs[0].data.train, cfgs[0], 0)
    idx = [epoch_order(c, 1, len(store))[8:16] for c in cfgs]
    batch, draws = member_batches(store, cfgs, idx, [epoch_generator(c, 1) for c in cfgs])
    assert not np.array_equal(idx[0], idx[2])  # seeds 0 and 1 order the epoch differently
    for n, cfg in enumerate(cfgs):
        gen = epoch_generator(cfg, 1)
        own = augment_batch({k: torch.from_numpy(a[idx[n]]) for k, a in store.arrays.items()},
                            gen)
        flip, noise = draw_spatial(cfg.loss, 8, 6, 30, gen)
        assert all(torch.equal(batch[k][n], own[k]) for k in batch)
        assert torch.equal(draws[0][n], flip) and torch.equal(draws[1][n], noise)


def test_stacked_adamw_is_torch_adamw_per_member() -> None:
    torch.manual_seed(0)
    models = [torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.LayerNorm(4))
              for _ in range(3)]
    lrs, decays = [1e-3, 5e-4, 0.0], [1e-4, 1e-2, 1e-4]
    reference = [torch.optim.AdamW(m.parameters(), lr=lr, weight_decay=wd)
                 for m, lr, wd in zip(models, lrs, decays, strict=True)]
    before = [[p.detach().clone() for p in m.parameters()] for m in models]
    stacked = StackedMembers(models, [torch.optim.AdamW(m.parameters()) for m in models])
    for _ in range(3):
        grads = {name: torch.randn_like(p) for name, p in stacked.params.items()}
        for name, param in stacked.params.items():
            param.grad = grads[name].clone()
        stacked.adamw_step(lrs, decays)
        for n, (model, opt) in enumerate(zip(models, reference, strict=True)):
            for name, param in model.named_parameters():
                param.grad = grads[name][n].clone()
            opt.step()
    for n, model in enumerate(models):
        for name, param in model.named_parameters():
            assert torch.equal(stacked.params[name][n], param), (n, name)
    # lr 0 leaves the member where it started (decoupled weight decay scales by 1 - lr * wd).
    assert all(torch.equal(stacked.params[name][2], start)
               for (name, _), start in zip(models[2].named_parameters(), before[2],
                                                   strict=True))


def test_stacked_clip_is_clip_grad_norm_per_member() -> None:
    torch.manual_seed(0)
    models = [torch.nn.Linear(5, 3) for _ in range(3)]
    stacked = StackedMembers(models, [torch.optim.AdamW(m.parameters()) for m in models])
    for param in stacked.params.values():
        param.grad = torch.randn_like(param) * 3
    expected = []
    for n, model in enumerate(models):
        for name, param in model.named_parameters():
            param.grad = stacked.params[name].grad[n].clone()
        torch.nn.utils.clip_grad_norm_(model.parameters(), [1.0, 0.0, 100.0][n] or 1e9)
        expected.append({name: p.grad for name, p in model.named_parameters()})
    stacked.clip_grad_norm([1.0, 0.0, 100.0])
    for n in range(3):
        for name, param in stacked.params.items():
            torch.testing.assert_close(param.grad[n], expected[n][name])


@pytest.mark.parametrize(
    ("overrides", "groups"),
    [
        ([{}, {"seed": 1}, {"optim.lr": 5e-4, "optim.schedule": "step"}], [[0, 1, 2]]),
        ([{}, {"model.hidden_dim": 32}, {"seed": 1}], [[0, 2], [1]]),
        ([{}, {"augment.enabled": False, "optim.grad_clip_norm": 0.0}], [[0, 1]]),
        ([{}, {"optim.epochs": 3}], [[0], [1]]),
        ([{"model.dropout": 0.1}, {"model.dropout": 0.1, "seed": 1}], [[0], [1]]),
        ([{"loss.matching": "hungarian"}, {"loss.matching": "hungarian", "seed": 1}],
         [[0, 1]]),
        ([{"loss.matching": "hungarian", "model.num_modes": 9},
          {"loss.matching": "hungarian", "model.num_modes": 9, "seed": 1}], [[0], [1]]),
    ],
    ids=["seed-lr-schedule", "other-width", "augment-clip", "other-epochs", "dropout",
         "hungarian", "hungarian-9-modes"],
)
def test_batch_groups(base: dict, overrides: list[dict], groups: list[list[int]]) -> None:
    from teachers.ensemble.members import member_config

    configs = [member_config(base, o) for o in overrides]
    assert batch_groups(configs) == groups
    alone = {i for g in groups if len(g) == 1 for i in g}
    assert all((unbatchable_reason(c) is not None) == ("model.dropout" in o or
                                                      "model.num_modes" in o)
               for i, (c, o) in enumerate(zip(configs, overrides, strict=True)) if i in alone)


def test_run_dirs_are_those_of_teachers_train(trained: Path, members: list) -> None:
    for spec in members:
        run = trained / spec.member_id
        assert [e for e, _ in epoch_checkpoints(run)] == [0, 1]
        assert (run / "best.pt").is_file() and (run / "config.json").is_file()
        log = (run / "train.log").read_text()
        assert "one batch of 3" in log and "epoch 1:" in log and "finished" in log
        assert all(other.member_id not in log.split("one batch")[0]
                   for other in members if other is not spec)
        state = load_checkpoint(run / "checkpoints/epoch-001.pt")
        assert state["config"] == spec.config.to_dict() and state["batched"] is True
        # The member loads and predicts alone, and its optimizer state fits a plain AdamW.
        model, cfg = model_from_checkpoint(run / "best.pt")
        assert cfg == spec.config
        traj, probs = model.predict(make_synthetic_batch(2, 3, 5, 20, 30, 10, seed=1))
        assert torch.isfinite(traj).all() and torch.allclose(probs.sum(-1), torch.ones(2))
        optimizer = new_optimizer(model, cfg)
        optimizer.load_state_dict(state["optimizer"])
        assert optimizer.param_groups[0]["lr"] == state["history"][-1]["lr"]
    lrs = [load_checkpoint(trained / mid / "best.pt")["history"][0]["lr"] for mid in IDS]
    assert lrs[0] == pytest.approx(2 * lrs[1]) and lrs[0] == lrs[2]
    starts = [load_checkpoint(trained / mid / "checkpoints/epoch-000.pt")["model"]
              for mid in IDS]
    assert not torch.equal(starts[0]["goal_head.mlp.net.0.weight"],
                           starts[2]["goal_head.mlp.net.0.weight"])


def test_batched_training_is_deterministic_and_independent_of_its_batch(
        tmp_path: Path, trained: Path, members: list) -> None:
    again = tmp_path / "AGAIN"
    train_ensemble(members, again, SERIAL)
    other_batch = tmp_path / "OTHER"
    train_ensemble(members[1:], other_batch, SERIAL)
    for mid in IDS:
        assert _bytes(again / mid) == _bytes(trained / mid), mid
    for mid in IDS[1:]:
        assert _same_weights(other_batch / mid / "best.pt", trained / mid / "best.pt"), mid


def test_killed_batched_run_resumes_to_the_same_bytes(tmp_path: Path, trained: Path,
                                                       members: list) -> None:
    ens = tmp_path / "ENS"
    shutil.copytree(trained, ens)
    # Killed while the last epoch's checkpoints were written: m00 wrote its, the others not.
    for mid in IDS[1:]:
        (ens / mid / "checkpoints/epoch-001.pt").unlink()
    summaries = train_ensemble(members, ens, SERIAL)
    assert [s.status for s in summaries] == ["skipped", "resumed", "resumed"]
    # Killed during the last epoch with m02 alone left: it trains beside a ghost of itself.
    (ens / IDS[2] / "checkpoints/epoch-001.pt").unlink()
    summaries = train_ensemble(members, ens, SERIAL)
    assert [s.status for s in summaries] == ["skipped", "skipped", "resumed"]
    assert "ghost" in (ens / IDS[2] / "train.log").read_text()
    for mid in IDS:
        assert _bytes(ens / mid) == _bytes(trained / mid), mid


def test_separate_members_are_within_reach_of_batched_ones(tmp_path: Path, trained: Path,
                                                           members: list) -> None:
    summaries = train_ensemble(members, tmp_path / "SEP", SERIAL, batched=False)
    assert [s.status for s in summaries] == ["trained"] * 3
    for mid in IDS:
        sep = load_checkpoint(tmp_path / "SEP" / mid / "checkpoints/epoch-000.pt")
        bat = load_checkpoint(trained / mid / "checkpoints/epoch-000.pt")
        # Same function, summed in another order: close after an epoch, not bit-equal.
        for key, value in bat["model"].items():
            torch.testing.assert_close(sep["model"][key], value, rtol=1e-2, atol=1e-3)
    # Runs started as separate jobs go on as separate jobs (not batched), to the same bytes.
    before = {mid: _bytes(tmp_path / "SEP" / mid) for mid in IDS}
    for mid in IDS[:2]:
        (tmp_path / "SEP" / mid / "checkpoints/epoch-001.pt").unlink()
    summaries = train_ensemble(members, tmp_path / "SEP", SERIAL)
    assert [s.status for s in summaries] == ["resumed", "resumed", "skipped"]
    assert all(_bytes(tmp_path / "SEP" / mid) == before[mid] for mid in IDS)


def test_batched_members_run_under_cpu_amp_close_to_float32(
        tmp_path: Path, trained: Path, base: dict, autocast_calls: list[bool],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: True)  # any CPU can run it
    amp_members = grid_members({**base, "amp": True}, [0, 1], [1e-3, 5e-4], 3)
    train_ensemble(amp_members, tmp_path / "AMP", SERIAL)
    assert autocast_calls and all(autocast_calls)  # bfloat16 autocast under torch.func.vmap
    for mid in IDS:
        assert not _same_weights(tmp_path / "AMP" / mid / "best.pt", trained / mid / "best.pt")
        amp_row = load_checkpoint(tmp_path / "AMP" / mid / "best.pt")["history"][-1]
        plain_row = load_checkpoint(trained / mid / "best.pt")["history"][-1]
        assert amp_row["train_total"] == pytest.approx(plain_row["train_total"], rel=0.02), mid


def test_a_temporal_ramp_trains_as_a_separate_job() -> None:
    from teachers.train.config import load_train_config

    ramp = load_train_config(None, ["loss.temporal=true", "loss.temporal_ramp_epochs=2"])
    assert "temporal_ramp_epochs" in (unbatchable_reason(ramp) or "")
    assert unbatchable_reason(load_train_config(None, ["loss.temporal=true"])) is None
