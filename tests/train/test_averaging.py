"""Checkpoint averaging: hand-worked means, properties, and a tiny run averaged end to end."""

from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.cli.main import cli
from teachers.errors import CheckpointError
from teachers.train.averaging import average_run, average_weights, averaged_name
from teachers.train.checkpoint import load_checkpoint, model_from_checkpoint
from teachers.train.config import load_train_config
from teachers.train.loop import train
from teachers.train.run_dir import epoch_checkpoint

from .conftest import TINY

T = torch.tensor


@pytest.mark.parametrize(
    ("sets", "expected"),
    [
        ([{"w": T([1.0, 2.0])}, {"w": T([3.0, 4.0])}], {"w": T([2.0, 3.0])}),
        ([{"w": T([[1.0, -1.0]])}], {"w": T([[1.0, -1.0]])}),
        ([{"w": T([0.0])}, {"w": T([1.0])}, {"w": T([5.0])}], {"w": T([2.0])}),
        # a non-floating tensor equal in every set is kept as it is
        ([{"w": T([1.0]), "n": T([7])}, {"w": T([2.0]), "n": T([7])}],
         {"w": T([1.5]), "n": T([7])}),
        ([{"w": T([1.0], dtype=torch.float64)}, {"w": T([2.0], dtype=torch.float64)}],
         {"w": T([1.5], dtype=torch.float64)}),
    ],
    ids=["two", "one-set", "three", "int-kept", "float64"],
)
def test_average_weights_hand_worked(sets: list, expected: dict) -> None:
    out = average_weights(sets)
    assert set(out) == set(expected)
    for key, value in expected.items():
        assert out[key].dtype == value.dtype and torch.equal(out[key], value), key


@pytest.mark.parametrize(
    ("sets", "match"),
    [
        ([], "at least one"),
        ([{"w": T([1.0])}, {"v": T([1.0])}], "other keys"),
        ([{"w": T([1.0])}, {"w": T([1.0, 2.0])}], "w: set 1"),
        ([{"w": T([1.0])}, {"w": T([1.0], dtype=torch.float64)}], "w: set 1"),
        ([{"n": T([1])}, {"n": T([2])}], "non-floating"),
    ],
    ids=["none", "keys", "shape", "dtype", "int-differs"],
)
def test_average_weights_refuses(sets: list, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        average_weights(sets)


@settings(max_examples=40, deadline=None)
@given(values=st.lists(st.lists(st.floats(-1e3, 1e3, width=32), min_size=3, max_size=3),
                       min_size=1, max_size=6),
       copies=st.integers(1, 7))
def test_average_properties(values: list[list[float]], copies: int) -> None:
    sets = [{"w": torch.tensor(v, dtype=torch.float32)} for v in values]
    stacked = torch.stack([s["w"] for s in sets])
    mean = average_weights(sets)["w"]
    # between the smallest and the largest value of each element
    assert bool((mean >= stacked.min(0).values).all() and (mean <= stacked.max(0).values).all())
    # copies of one set average to that set exactly; the order of the sets does not matter
    assert torch.equal(average_weights([sets[0]] * copies)["w"], sets[0]["w"])
    torch.testing.assert_close(average_weights(sets[::-1])["w"], mean, rtol=0, atol=1e-4)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory,
             synthetic_shards: tuple[Path, Path]) -> Path:
    train_dir, val_dir = synthetic_shards
    cfg = load_train_config(None, [*TINY, "optim.epochs=3", f"data.train={train_dir}",
                                   f"data.val={val_dir}"])
    return train(cfg, tmp_path_factory.mktemp("avg") / "run").run_dir


def _weights(path: Path) -> dict:
    return load_checkpoint(path)["model"]


def test_average_of_the_last_epochs(tiny_run: Path, tmp_path: Path) -> None:
    last1 = average_run(tiny_run, 1, tmp_path / "a1.pt")
    assert all(torch.equal(v, _weights(epoch_checkpoint(tiny_run, 2))[k])
               for k, v in _weights(last1).items())
    last2 = average_run(tiny_run, 2)
    assert last2 == tiny_run / averaged_name(2)
    e1, e2 = _weights(epoch_checkpoint(tiny_run, 1)), _weights(epoch_checkpoint(tiny_run, 2))
    for key, value in _weights(last2).items():
        torch.testing.assert_close(value, (e1[key] + e2[key]) / 2, rtol=0, atol=1e-6)
    state = load_checkpoint(last2)
    assert state["averaged_epochs"] == [1, 2] and state["source"] == str(tiny_run)
    # the same epochs give the same bytes (a re-run after a crash rewrites the same file)
    again = average_run(tiny_run, 2, tmp_path / "again.pt")
    assert again.read_bytes() == last2.read_bytes()
    model, cfg = model_from_checkpoint(last2)
    assert cfg.optim.epochs == 3 and not model.training


def test_cli_average_then_evaluate(tiny_run: Path, tmp_path: Path,
                                   synthetic_shards: tuple[Path, Path]) -> None:
    out = tmp_path / "avg.pt"
    runner = CliRunner()
    result = runner.invoke(cli, ["average", str(tiny_run), "--last", "3", "--out", str(out)],
                           catch_exceptions=False)
    assert result.exit_code == 0 and f"wrote {out}" in result.output
    result = runner.invoke(cli, ["evaluate", "--checkpoint", str(out), "--shards",
                                 str(synthetic_shards[1]), "--out", str(tmp_path / "eval"),
                                 "--max-shift", "1"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "min_fde_6" in result.output


def test_average_run_refuses(tiny_run: Path, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="schedule has 3"):
        average_run(tiny_run, 4, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="at least 1"):
        average_run(tiny_run, 0, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="no epoch checkpoints"):
        average_run(tmp_path, 1)
    partial = tmp_path / "partial"
    (partial / "checkpoints").mkdir(parents=True)
    for epoch in (0, 2):
        epoch_checkpoint(partial, epoch).write_bytes(epoch_checkpoint(tiny_run, epoch)
                                                     .read_bytes())
    with pytest.raises(CheckpointError, match=r"\[1\].*--resume"):
        average_run(partial, 2)
    assert not (tmp_path / "x.pt").exists()
