"""Cluster backends for real: a Dask scheduler and two workers on loopback, and Ray if installed.

Both come with the ``cluster`` extra that ``make test`` (and so CI) installs; the Ray test
still skips itself where ray is missing (an environment installed without the extra).
"""

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.ensemble.members import grid_members, load_base_values, train_ensemble
from teachers.parallel import Backend, ParallelConfig
from teachers.train.checkpoint import load_checkpoint
from teachers.train.run_dir import epoch_checkpoints
from tests.train.conftest import TINY, write_synthetic

MEMBERS = ["m00-seed0-lr1e-03", "m01-seed0-lr5e-04"]
START_TIMEOUT_S = 90


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """Two tiny members trained serially, and the base overrides that made them.

    One job per member (``batched=False``), as the Dask and Ray backends always train them.
    """
    root = tmp_path_factory.mktemp("cluster")
    train_dir, val_dir = write_synthetic(root / "train", 16, 0), write_synthetic(root / "val",
                                                                                 6, 1)
    overrides = [*TINY, f"data.train={train_dir}", f"data.val={val_dir}"]
    base = load_base_values(None, overrides)
    train_ensemble(grid_members(base, [0], [1e-3, 5e-4]), root / "SERIAL",
                   ParallelConfig(Backend.SERIAL), batched=False)
    return root / "SERIAL", overrides


def _assert_same_members(ens: Path, serial: Path) -> None:
    for mid in MEMBERS:
        assert [e for e, _ in epoch_checkpoints(ens / mid)] == [0, 1], mid
        for name in ("best.pt", "checkpoints/epoch-001.pt"):
            got, want = load_checkpoint(ens / mid / name), load_checkpoint(serial / mid / name)
            assert got["epoch"] == want["epoch"]
            assert all(torch.equal(got["model"][k], want["model"][k]) for k in want["model"])
    assert json.loads((ens / "ensemble.json").read_text())["members"] == \
        json.loads((serial / "ensemble.json").read_text())["members"]


@pytest.fixture
def dask_scheduler(tmp_path: Path) -> Iterator[str]:
    """A scheduler and two one-thread workers as subprocesses; yields the scheduler address."""
    from dask.distributed import Client

    dask = str(Path(sys.executable).parent / "dask")
    scheduler_file = tmp_path / "scheduler.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TEACHERS_NO_PROGRESS": "1"}
    logs = (tmp_path / "dask.log").open("w")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--scheduler-file", str(scheduler_file), "--no-dashboard"],
                              stdout=logs, stderr=subprocess.STDOUT, env=env, cwd=tmp_path)]
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert procs[0].poll() is None, (tmp_path / "dask.log").read_text()
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.2)
        for _ in range(2):
            # Workers run in their own directory: member jobs must not rely on the cwd.
            procs.append(subprocess.Popen(
                [dask, "worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1",
                 "--no-dashboard", "--no-nanny", "--host", "127.0.0.1"],
                stdout=logs, stderr=subprocess.STDOUT, env=env, cwd=tmp_path))
        with Client(scheduler_file=str(scheduler_file), timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
            address = client.scheduler.address
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        logs.close()


def test_ensemble_train_on_a_dask_cluster(tmp_path: Path, dask_scheduler: str,
                                          reference: tuple[Path, list[str]]) -> None:
    serial, overrides = reference
    args = ["ensemble-train", "--seeds", "0", "--lrs", "1e-3,5e-4", "--backend", "dask",
            "--scheduler", dask_scheduler, "--out", str(tmp_path / "ENS")]
    for item in overrides:
        args += ["--set", item]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert [line.split()[:2] for line in result.output.splitlines()[1:3]] == \
        [[m, "trained"] for m in MEMBERS]
    _assert_same_members(tmp_path / "ENS", serial)


def test_ensemble_train_on_ray(tmp_path: Path, reference: tuple[Path, list[str]]) -> None:
    pytest.importorskip("ray", reason="ray is not installed (the cluster extra was left out)")
    serial, overrides = reference
    base = load_base_values(None, overrides)
    summaries = train_ensemble(grid_members(base, [0], [1e-3, 5e-4]), tmp_path / "ENS",
                               ParallelConfig(Backend.RAY))
    assert [(s.member_id, s.status) for s in summaries] == [(m, "trained") for m in MEMBERS]
    _assert_same_members(tmp_path / "ENS", serial)
