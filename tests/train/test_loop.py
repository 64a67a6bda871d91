import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.errors import CheckpointError, ConfigError
from teachers.models import devices
from teachers.train.checkpoint import load_checkpoint
from teachers.train.config import load_train_config
from teachers.train.loop import train
from teachers.train.run_dir import epoch_checkpoints

from .conftest import TINY


def _cfg(shards: tuple[Path, Path], *extra: str):
    train_dir, val_dir = shards
    return load_train_config(None, [*TINY, f"data.train={train_dir}", f"data.val={val_dir}",
                                    *extra])


def _same_weights(a: Path, b: Path) -> bool:
    sa, sb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    return all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.parametrize(
    "extra",
    [
        [],
        ["loss.temporal=true", "loss.spatial=true"],
        ["model.backbone=vectornet", "loss.temporal=true", "loss.matching=hungarian",
         "loss.temporal_stop_grad=false", "loss.temporal_beta_m=0.1"],
        ["model.use_goal=false", "model.use_refinement=false", "loss.spatial=true"],
        ["loss.cls_loss=cross_entropy"],
    ],
    ids=["baseline", "dual-consistency", "vectornet-hungarian", "no-heads", "cross-entropy-cls"],
)
def test_train_writes_checkpoints_metrics_and_best(
        tmp_path: Path, synthetic_shards: tuple[Path, Path], extra: list[str]) -> None:
    result = train(_cfg(synthetic_shards, *extra), tmp_path / "run")
    assert [e for e, _ in epoch_checkpoints(result.run_dir)] == [0, 1]
    assert result.best_checkpoint.exists()
    rows = list(csv.DictReader((result.run_dir / "metrics.csv").open()))
    assert len(rows) == 2 and float(rows[-1]["val_min_fde_6"]) > 0
    if "loss.temporal=true" in extra:
        assert float(rows[0]["train_temporal"]) >= 0
    if "loss.cls_loss=cross_entropy" in extra:  # at least the entropy of the soft target
        assert float(rows[0]["train_cls"]) > 0


def test_same_seed_same_weights_and_resume_matches(
        tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    cfg = _cfg(synthetic_shards, "loss.temporal=true", "loss.spatial=true")
    full = train(cfg, tmp_path / "full")
    again = train(cfg, tmp_path / "again")
    assert _same_weights(full.run_dir / "checkpoints/epoch-001.pt",
                         again.run_dir / "checkpoints/epoch-001.pt")
    # Simulate a crash after epoch 0: drop epoch 1's outputs, then resume.
    (again.run_dir / "checkpoints/epoch-001.pt").unlink()
    with pytest.raises(CheckpointError, match="--resume"):
        train(cfg, again.run_dir)
    resumed = train(cfg, again.run_dir, resume=True)
    assert _same_weights(full.run_dir / "checkpoints/epoch-001.pt",
                         resumed.run_dir / "checkpoints/epoch-001.pt")
    assert [r["val_min_fde_6"] for r in resumed.history] == \
        [r["val_min_fde_6"] for r in full.history]


def test_cli_train_then_evaluate(tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    train_dir, val_dir = synthetic_shards
    runner = CliRunner()
    args = ["train", "--train", str(train_dir), "--val", str(val_dir), "--out",
            str(tmp_path / "run"), "--epochs", "1"]
    for item in TINY:
        args += ["--set", item]
    result = runner.invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "best checkpoint" in result.output
    result = runner.invoke(cli, ["evaluate", "--checkpoint", str(tmp_path / "run/best.pt"),
                                 "--shards", str(val_dir), "--out", str(tmp_path / "eval"),
                                 "--max-shift", "2"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "min_fde_6" in result.output and "inconsistency_s2" in result.output
    assert (tmp_path / "eval/metrics.json").exists()


def test_ddp_two_processes(tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    train_dir, val_dir = synthetic_shards
    torchrun = Path(sys.executable).parent / "torchrun"
    cmd = [str(torchrun), "--nproc-per-node", "2", "--master-port", "29517", "-m",
           "teachers", "train", "--train", str(train_dir), "--val", str(val_dir),
           "--out", str(tmp_path / "ddp"), "--epochs", "1"]
    for item in TINY:
        cmd += ["--set", item]
    env = {**os.environ, "TEACHERS_NO_PROGRESS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    state = load_checkpoint(tmp_path / "ddp/checkpoints/epoch-000.pt")
    assert state["history"][0]["val_min_fde_6"] > 0


def test_same_seed_gives_identical_checkpoint_and_metrics_bytes(
        tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    cfg = _cfg(synthetic_shards, "optim.epochs=1", "loss.temporal=true")
    a, b = train(cfg, tmp_path / "a"), train(cfg, tmp_path / "b")
    for name in ["checkpoints/epoch-000.pt", "metrics.csv", "best.pt"]:
        assert (a.run_dir / name).read_bytes() == (b.run_dir / name).read_bytes(), name
    assert (a.run_dir / "timing.csv").exists()


@pytest.mark.parametrize("metric", ["brier_min_fde_6", "min_fde_1", "min_fde_6"])
def test_best_checkpoint_is_the_epoch_with_the_lowest_select_metric(
        tmp_path: Path, synthetic_shards: tuple[Path, Path], metric: str) -> None:
    cfg = _cfg(synthetic_shards, f"select_metric={metric}", "optim.epochs=3")
    result = train(cfg, tmp_path / "run")
    rows = list(csv.DictReader((result.run_dir / "metrics.csv").open()))
    values = [float(r[f"val_{metric}"]) for r in rows]
    first_lowest = values.index(min(values))
    assert load_checkpoint(result.best_checkpoint)["epoch"] == first_lowest


def test_select_metric_is_checked() -> None:
    from teachers.errors import ConfigError

    assert load_train_config(None, []).select_metric.value == "brier_min_fde_6"
    with pytest.raises(ConfigError, match="select_metric"):
        load_train_config(None, ["select_metric=val_loss"])
    with pytest.raises(ConfigError, match="needs K >= 6"):
        load_train_config(None, ["model.num_modes=3"])
    assert load_train_config(None, ["model.num_modes=3", "select_metric=min_fde_1"])


def test_checkpoint_without_scorer_key_loads_as_linear(
        tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    from teachers.models.scorer import ScorerKind
    from teachers.train.checkpoint import model_from_checkpoint, save_checkpoint

    result = train(_cfg(synthetic_shards, "model.scorer=linear", "optim.epochs=1"),
                   tmp_path / "run")
    state = load_checkpoint(result.best_checkpoint)
    del state["config"]["model"]["scorer"]  # as written before the key existed
    old = tmp_path / "old.pt"
    save_checkpoint(old, state)
    model, cfg = model_from_checkpoint(old)
    assert cfg.model.scorer is ScorerKind.LINEAR
    assert all(torch.equal(v, state["model"][k]) for k, v in model.state_dict().items())


def _events(path: Path) -> list[tuple[int, str, float]]:
    """(step, tag, value) of every scalar in a TensorBoard event file (TFRecord framing)."""
    import struct

    from tensorboardX.proto import event_pb2

    data, at, found = path.read_bytes(), 0, []
    while at < len(data):
        (length,) = struct.unpack("<Q", data[at:at + 8])
        event = event_pb2.Event()
        event.ParseFromString(data[at + 12:at + 12 + length])
        at += 12 + length + 4
        found += [(event.step, v.tag, v.simple_value) for v in event.summary.value]
    return found


def test_tensorboard_event_files_hold_every_epoch_metric(
        tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    result = train(_cfg(synthetic_shards, "log_tensorboard=true"), tmp_path / "run")
    files = sorted((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))
    assert len(files) == 1
    scalars = {(step, tag): value for step, tag, value in _events(files[0])}
    assert len(result.history) == 2
    for row in result.history:
        for key, value in row.items():
            if key != "epoch":
                assert scalars[(row["epoch"], key)] == pytest.approx(value, rel=1e-6), key
    assert {tag for _, tag in scalars} >= {"train_total", "val_min_fde_6", "lr"}
    # Off by default: no event files.
    train(_cfg(synthetic_shards), tmp_path / "plain")
    assert not (tmp_path / "plain" / "tensorboard").exists()


def test_amp_trains_under_cpu_autocast_deterministically_close_to_float32(
        tmp_path: Path, synthetic_shards: tuple[Path, Path], autocast_calls: list[bool],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: True)  # any CPU can run it
    plain = train(_cfg(synthetic_shards, "optim.epochs=1"), tmp_path / "plain")
    assert not any(autocast_calls)
    autocast_calls.clear()
    amp = train(_cfg(synthetic_shards, "optim.epochs=1", "amp=true"), tmp_path / "amp")
    assert autocast_calls and all(autocast_calls)
    again = train(_cfg(synthetic_shards, "optim.epochs=1", "amp=true"), tmp_path / "again")
    assert _same_weights(amp.run_dir / "best.pt", again.run_dir / "best.pt")
    assert (amp.run_dir / "metrics.csv").read_bytes() == \
        (again.run_dir / "metrics.csv").read_bytes()
    assert not _same_weights(plain.run_dir / "best.pt", amp.run_dir / "best.pt")
    a, b = (load_checkpoint(r.run_dir / "best.pt")["history"][0] for r in (plain, amp))
    assert b["train_total"] == pytest.approx(a["train_total"], rel=0.02)
    assert b["val_min_fde_6"] == pytest.approx(a["val_min_fde_6"], rel=0.02)


def test_amp_is_refused_on_a_cpu_without_native_bfloat16_before_anything_is_written(
        tmp_path: Path, synthetic_shards: tuple[Path, Path],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: False)
    with pytest.raises(ConfigError, match="needs native bfloat16"):
        train(_cfg(synthetic_shards, "optim.epochs=1", "amp=true"), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_the_temporal_ramp_reaches_every_step(tmp_path: Path, synthetic_shards: tuple[Path, Path],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """Over a 1-epoch ramp the steps of epoch 0 see step / steps_per_epoch, epoch 1 sees 1."""
    from teachers.train.objective import MISCObjective

    seen: list[float] = []
    forward = MISCObjective.forward

    def recording(self, batch, generator=None, spatial_draws=None, temporal_scale=1.0):
        seen.append(temporal_scale)
        return forward(self, batch, generator, spatial_draws, temporal_scale)

    monkeypatch.setattr(MISCObjective, "forward", recording)
    cfg = _cfg(synthetic_shards, "loss.temporal=true", "loss.temporal_ramp_epochs=1")
    train(cfg, tmp_path / "run")
    steps = len(seen) // 2
    assert steps >= 2 and len(seen) == 2 * steps
    assert seen[:steps] == pytest.approx([i / steps for i in range(steps)])
    assert seen[steps:] == [1.0] * steps


@pytest.mark.parametrize("threads", [1, 2])
def test_the_multi_tensor_adamw_gives_the_single_tensor_weights_bit_for_bit(
        synthetic_shards: tuple[Path, Path], threads: int) -> None:
    """new_optimizer's foreach AdamW against torch's single-tensor one: 6 steps, same bytes."""
    import numpy as np  # noqa: PLC0415 - only this test builds batches by hand

    from teachers.data.formats.shards import load_scenarios  # noqa: PLC0415
    from teachers.data.view.dataset import build_feature_store, collate_indices  # noqa: PLC0415
    from teachers.train.loop import init_model, new_optimizer  # noqa: PLC0415
    from teachers.train.objective import MISCObjective  # noqa: PLC0415

    cfg = load_train_config(None, [*TINY, "optim.weight_decay=0.01"])
    store = build_feature_store(load_scenarios(synthetic_shards[0])[:24], cfg.features)
    batches = [collate_indices(store, np.arange(i, i + 8)) for i in (0, 8, 16)] * 2
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        weights = []
        for multi in (True, False):
            model = init_model(cfg)
            optimizer = (new_optimizer(model, cfg) if multi else torch.optim.AdamW(
                model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay,
                foreach=False))
            objective = MISCObjective(model, cfg.loss, cfg.features.shift_steps)
            for batch in batches:
                optimizer.zero_grad(set_to_none=True)
                objective(batch, generator=torch.Generator().manual_seed(0))["total"].backward()
                optimizer.step()
            weights.append([p.detach().clone() for p in model.parameters()])
    finally:
        torch.set_num_threads(before)
    assert optimizer.defaults["foreach"] is False
    assert new_optimizer(model, cfg).defaults["foreach"] is True
    multi_weights, single_weights = weights
    initial = [p.detach() for p in init_model(cfg).parameters()]
    assert any(not torch.equal(p, q) for p, q in zip(multi_weights, initial, strict=True))
    for multi_tensor, single_tensor in zip(multi_weights, single_weights, strict=True):
        assert torch.equal(multi_tensor, single_tensor)
