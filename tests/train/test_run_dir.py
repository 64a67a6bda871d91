"""The run directory: checkpoint names, resume points, the best checkpoint, log routing."""

import logging
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.errors import CheckpointError
from teachers.train.run_dir import (
    BEST_NAME,
    best_checkpoint,
    epoch_checkpoint,
    epoch_checkpoints,
    resume_point,
    run_logs,
)


def _run(root: Path, name: str, epochs: list[int], best: bool = False) -> Path:
    """A run directory holding (empty) checkpoints of ``epochs``."""
    run = root / name
    (run / "checkpoints").mkdir(parents=True)
    for epoch in epochs:
        epoch_checkpoint(run, epoch).write_bytes(b"")
    if best:
        (run / BEST_NAME).write_bytes(b"")
    return run


@pytest.mark.parametrize(("epoch", "name"), [(0, "epoch-000.pt"), (7, "epoch-007.pt"),
                                             (123, "epoch-123.pt"), (1234, "epoch-1234.pt")],
                         ids=["zero", "one-digit", "three-digits", "four-digits"])
def test_epoch_checkpoint_names(tmp_path: Path, epoch: int, name: str) -> None:
    assert epoch_checkpoint(tmp_path, epoch) == tmp_path / "checkpoints" / name


def test_epoch_checkpoints_are_in_epoch_order_and_skip_other_files(tmp_path: Path) -> None:
    run = _run(tmp_path, "run", [10, 2, 1000, 0])
    (run / "checkpoints" / "epoch-1.pt").write_bytes(b"")  # fewer than three digits
    (run / "checkpoints" / ".epoch-003.pt.x.tmp").write_bytes(b"")
    assert epoch_checkpoints(run) == [(e, epoch_checkpoint(run, e)) for e in (0, 2, 10, 1000)]


# (epochs finished per run, expected start epoch, expected epoch each run loads or None)
RESUME_CASES = {
    "fresh": ([[]], 0, [None]),
    "one-run": ([[0, 1, 2]], 3, [2]),
    "one-run-with-a-gap": ([[0, 2]], 3, [2]),
    "two-runs-in-step": ([[0, 1], [0, 1]], 2, [1, 1]),
    "one-member-behind": ([[0, 1], [0]], 1, [0, 0]),
    "one-member-not-started": ([[0, 1], []], 0, [None, None]),
}


@pytest.mark.parametrize(("finished", "start", "loads"), RESUME_CASES.values(),
                         ids=RESUME_CASES.keys())
def test_resume_point(tmp_path: Path, finished: list[list[int]], start: int,
                      loads: list[int | None]) -> None:
    runs = [_run(tmp_path, f"r{i}", epochs) for i, epochs in enumerate(finished)]
    got_start, paths = resume_point(runs)
    assert got_start == start
    assert paths == [None if e is None else epoch_checkpoint(r, e)
                     for r, e in zip(runs, loads, strict=True)]


def test_resume_point_refuses_a_member_without_the_common_epoch(tmp_path: Path) -> None:
    runs = [_run(tmp_path, "a", [0, 2]), _run(tmp_path, "b", [0, 1])]
    with pytest.raises(CheckpointError, match=r"a: no checkpoint of epoch 1"):
        resume_point(runs)


@pytest.mark.parametrize(("epochs", "best", "expected"), [
    ([0, 1], True, BEST_NAME), ([0, 1], False, "checkpoints/epoch-001.pt"),
    ([], True, BEST_NAME), ([], False, None)], ids=["best", "last-epoch", "best-only", "none"])
def test_best_checkpoint(tmp_path: Path, epochs: list[int], best: bool,
                         expected: str | None) -> None:
    run = _run(tmp_path, "run", epochs, best)
    if expected is None:
        with pytest.raises(CheckpointError, match="without a checkpoint"):
            best_checkpoint(run)
    else:
        assert best_checkpoint(run) == run / expected


ROUTING = [
    # (message, member tag, which files get it)
    ("m0: epoch 0: total=1", None, {"m0"}),
    ("m1: epoch 0: total=1", None, {"m1"}),
    ("members m0, m1: finished", None, {"m0", "m1"}),
    ("resuming", "m1", {"m1"}),
    ("m2: not a member here", None, {"m0", "m1"}),
]


def test_run_logs_route_each_record_to_its_run(tmp_path: Path) -> None:
    logs = {"m0": tmp_path / "m0" / "train.log", "m1": tmp_path / "m1" / "train.log"}
    log = logging.getLogger("teachers.tests.run_logs")
    with run_logs(logs):
        for message, tag, _ in ROUTING:
            log.info(message, extra={"member": tag} if tag else None)
    for name, path in logs.items():
        lines = path.read_text().splitlines()
        assert [m for m, _, to in ROUTING if name in to] == \
            [line.split(": ", 1)[1] for line in lines]


@settings(max_examples=25, deadline=None)
@given(message=st.text(st.characters(codec="ascii", exclude_categories=("Cc",)), max_size=30))
def test_one_run_log_gets_every_untagged_record(tmp_path_factory: pytest.TempPathFactory,
                                                message: str) -> None:
    """One run's log takes every untagged record (what the ensemble's one-member log did)."""
    path = tmp_path_factory.mktemp("one") / "train.log"
    with run_logs({"m0": path}, capture_output=True):
        logging.getLogger("teachers.tests.run_logs").info("%s", message)
        print("printed")
    assert path.read_text().splitlines()[0].endswith(f": {message}")
    assert path.read_text().splitlines()[1] == "printed"


def test_run_logs_capture_output_needs_one_run(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="one run"):
        with run_logs({"a": tmp_path / "a.log", "b": tmp_path / "b.log"}, capture_output=True):
            pass
