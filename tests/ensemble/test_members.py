import json
import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.ensemble.members import (
    ENSEMBLE_FILE,
    format_lr,
    grid_members,
    job_devices,
    list_members,
    load_base_values,
    load_member_list,
    read_ensemble,
    train_ensemble,
)
from teachers.errors import ConfigError, InputFormatError, StaleShardsError
from teachers.parallel import Backend, ParallelConfig
from teachers.train.checkpoint import load_checkpoint
from teachers.train.run_dir import LOG_NAME, epoch_checkpoints, is_finished
from tests.train.conftest import TINY, write_synthetic

SERIAL = ParallelConfig(Backend.SERIAL)


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("ens-data")
    return write_synthetic(root / "train", 24, 0), write_synthetic(root / "val", 8, 1)


@pytest.fixture(scope="module")
def base(shards: tuple[Path, Path]) -> dict:
    return load_base_values(None, [*TINY, f"data.train={shards[0]}", f"data.val={shards[1]}"])


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, base: dict) -> Path:
    ens = tmp_path_factory.mktemp("ens") / "ENS"
    train_ensemble(grid_members(base, [0, 1], [1e-3]), ens, SERIAL)
    return ens


@pytest.fixture(scope="module")
def trained_separate(tmp_path_factory: pytest.TempPathFactory, base: dict) -> Path:
    """The same members, each trained as a job of its own (``--separate``)."""
    ens = tmp_path_factory.mktemp("ens-separate") / "ENS"
    train_ensemble(grid_members(base, [0, 1], [1e-3]), ens, SERIAL, batched=False)
    return ens


def _same_weights(a: Path, b: Path) -> bool:
    sa, sb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _mtimes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != LOG_NAME}


@pytest.mark.parametrize(("lr", "token"), [(1e-3, "1e-03"), (5e-4, "5e-04"), (2.5e-4, "2.5e-04"),
                                           (0.01, "1e-02"), (1.5e-5, "1.5e-05"), (0.3, "3e-01")],
                         ids=["1e-3", "5e-4", "2.5e-4", "0.01", "1.5e-5", "0.3"])
def test_format_lr(lr: float, token: str) -> None:
    assert format_lr(lr) == token


@pytest.mark.parametrize(
    ("seeds", "lrs", "count", "expected"),
    [
        ([0, 1, 2], [1e-3, 5e-4], None,
         [(0, 1e-3), (0, 5e-4), (1, 1e-3), (1, 5e-4), (2, 1e-3), (2, 5e-4)]),
        ([0, 1, 2], [1e-3, 5e-4], 3, [(0, 1e-3), (0, 5e-4), (1, 1e-3)]),
        (None, None, 3, [(0, 1e-3), (1, 1e-3), (2, 1e-3)]),
        (None, [2e-3], None, [(0, 2e-3)]),
        ([7], None, None, [(7, 1e-3)]),
    ],
    ids=["full-grid", "first-3", "n-seeds-from-base", "one-lr", "one-seed"],
)
def test_grid_members_ids_and_configs(base: dict, seeds, lrs, count, expected) -> None:
    members = grid_members(base, seeds, lrs, count)
    assert [(m.config.seed, m.config.optim.lr) for m in members] == expected
    assert [m.member_id for m in members] == [
        f"m{i:02d}-seed{s}-lr{format_lr(lr)}" for i, (s, lr) in enumerate(expected)]
    assert all(m.overrides == {"seed": s, "optim.lr": lr}
               for m, (s, lr) in zip(members, expected, strict=True))
    # Everything else comes from the base config.
    assert {m.config.model.hidden_dim for m in members} == {16}
    assert grid_members(base, seeds, lrs, count) == members  # deterministic


def test_list_file_members(tmp_path: Path, base: dict) -> None:
    path = tmp_path / "members.yaml"
    path.write_text("- {seed: 0, optim.lr: 1e-3}\n"
                    "- seed: 1\n  optim: {lr: 5e-4, epochs: 1}\n  model: {backbone: vectornet}\n"
                    "  name: vectornet\n")
    members = list_members(base, load_member_list(path), where=str(path))
    assert [m.member_id for m in members] == ["m00-seed0-lr1e-03", "m01-seed1-lr5e-04-vectornet"]
    second = members[1]
    assert second.overrides == {"seed": 1, "optim.lr": 5e-4, "optim.epochs": 1,
                                "model.backbone": "vectornet"}
    assert second.config.model.backbone == "vectornet" and second.config.optim.epochs == 1
    assert [m.member_id for m in list_members(base, load_member_list(path), count=1)] == \
        ["m00-seed0-lr1e-03"]


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda b: grid_members(b, [0, 1], [1e-3], 3), "grid of 2 seeds x 1"),
        (lambda b: grid_members({**b, "loss": {"teacher": True}}, [0], [1e-3]), "loss.teacher"),
        (lambda b: list_members(b, [{"seed": 3}, {"seed": 3}]), "same config"),
        (lambda b: list_members(b, [{"seed": 0}, {"optim": {"lrr": 1.0}}]), "entry 1.*lrr"),
        (lambda b: list_members(b, [{"seed": 0, "name": "a b"}]), "name 'a b'"),
        (lambda b: list_members(b, [{"seed": 0}], count=2), "has 1 entries"),
    ],
    ids=["count-too-large", "teacher-on", "identical", "unknown-key", "bad-name",
         "list-too-short"],
)
def test_invalid_members_raise(base: dict, build, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        build(base)


@pytest.mark.parametrize("text", ["{seed: 0}\n", "[]\n", "- 3\n"], ids=["mapping", "empty",
                                                                        "not-a-dict"])
def test_bad_list_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="m.yaml"):
        load_member_list(path)


def test_run_dirs_and_ensemble_json(trained: Path) -> None:
    entries = read_ensemble(trained)
    assert [e["member_id"] for e in entries] == ["m00-seed0-lr1e-03", "m01-seed1-lr1e-03"]
    for entry in entries:
        run = trained / entry["member_id"]
        assert json.loads((run / "config.json").read_text()) == entry["config"]
        assert entry["config"]["seed"] == entry["overrides"]["seed"]
        assert [e for e, _ in epoch_checkpoints(run)] == [0, 1]
        assert (run / "best.pt").exists() and (run / "metrics.csv").exists()
        log = (run / LOG_NAME).read_text()
        assert "epoch 1:" in log and "finished" in log
    assert not _same_weights(trained / "m00-seed0-lr1e-03/best.pt",
                             trained / "m01-seed1-lr1e-03/best.pt")


def test_rerun_skips_finished_and_resumes_killed(tmp_path: Path, trained: Path,
                                                 base: dict) -> None:
    ens = tmp_path / "ENS"
    shutil.copytree(trained, ens)
    members = grid_members(base, [0, 1], [1e-3])
    before = _mtimes(ens)
    summaries = train_ensemble(members, ens, SERIAL)
    assert [s.status for s in summaries] == ["skipped", "skipped"]
    assert all(s.epochs == 2 and s.best_val_min_fde_6 > 0 for s in summaries)
    assert {k: v for k, v in _mtimes(ens).items() if k != ENSEMBLE_FILE} == \
        {k: v for k, v in before.items() if k != ENSEMBLE_FILE}

    # Kill m00 during its last epoch: its checkpoint never got written.
    killed = ens / "m00-seed0-lr1e-03"
    (killed / "checkpoints/epoch-001.pt").unlink()
    summaries = train_ensemble(members, ens, SERIAL)
    assert [s.status for s in summaries] == ["resumed", "skipped"]
    after = _mtimes(ens)
    assert after["m00-seed0-lr1e-03/checkpoints/epoch-000.pt"] == \
        before["m00-seed0-lr1e-03/checkpoints/epoch-000.pt"]
    assert all(after[k] == v for k, v in before.items() if k.startswith("m01"))
    assert _same_weights(killed / "checkpoints/epoch-001.pt",
                         trained / "m00-seed0-lr1e-03/checkpoints/epoch-001.pt")
    assert (killed / LOG_NAME).read_text().count("resuming") == 1


def test_member_with_other_config_is_refused(tmp_path: Path, trained: Path,
                                             base: dict) -> None:
    ens = tmp_path / "ENS"
    shutil.copytree(trained, ens)
    longer = load_base_values(None, [*TINY, "optim.epochs=3",
                                     f"data.train={base['data']['train']}"])
    with pytest.raises(StaleShardsError, match=r"m00-seed0-lr1e-03.*optim.epochs"):
        train_ensemble(grid_members(longer, [0], [1e-3]), ens, SERIAL)


def _drop_field(run_dir: Path, section: str, key: str) -> None:
    """Make ``run_dir`` look trained before ``section.key`` was added to TrainConfig."""
    path = run_dir / "config.json"
    values = json.loads(path.read_text())
    del values[section][key]
    path.write_text(json.dumps(values))


def test_run_of_an_older_config_is_not_finished(tmp_path: Path, trained: Path,
                                                base: dict) -> None:
    ens = tmp_path / "ENS"
    shutil.copytree(trained, ens)
    member = grid_members(base, [0], [1e-3])[0]
    run_dir = ens / member.member_id
    assert is_finished(run_dir, member.config)
    _drop_field(run_dir, "model", "mode_prior")  # a field with its default value
    assert not is_finished(run_dir, member.config)


def test_overwrite_retrains_a_member_of_an_older_config(tmp_path: Path, trained: Path,
                                                        trained_separate: Path,
                                                        base: dict) -> None:
    ens = tmp_path / "ENS"
    shutil.copytree(trained, ens)
    members = grid_members(base, [0, 1], [1e-3])
    stale = ens / members[0].member_id
    _drop_field(stale, "model", "mode_prior")
    (stale / "result.json").write_text("{}")  # an evaluation of the old run
    entries = json.loads((ens / ENSEMBLE_FILE).read_text())
    del entries["members"][0]["config"]["model"]["mode_prior"]
    (ens / ENSEMBLE_FILE).write_text(json.dumps(entries))
    with pytest.raises(StaleShardsError, match=r"m00-seed0-lr1e-03.*model.mode_prior"):
        train_ensemble(members, ens, SERIAL)
    summaries = train_ensemble(members, ens, SERIAL, overwrite=True)
    assert [s.status for s in summaries] == ["trained", "skipped"]
    assert not (stale / "result.json").exists()
    assert json.loads((stale / "config.json").read_text()) == members[0].config.to_dict()
    # Retrained alone, it is the member a separate run trains (batched ones differ in bits).
    assert _same_weights(stale / "best.pt", trained_separate / members[0].member_id / "best.pt")


@pytest.mark.parametrize("backend", [Backend.SERIAL, Backend.LOKY], ids=["serial", "loky"])
def test_failing_member_raises_named_error(tmp_path: Path, base: dict, backend: Backend) -> None:
    missing = load_base_values(None, [*TINY, f"data.train={tmp_path / 'nowhere'}"])
    members = grid_members(missing, [0, 1], [1e-3])
    with pytest.raises(InputFormatError, match=r"member m0[01]-seed[01]-lr1e-03: .*nowhere"):
        train_ensemble(members, tmp_path / "ENS", ParallelConfig(backend, n_jobs=2))


def test_cli_ensemble_train_loky(tmp_path: Path, shards: tuple[Path, Path],
                                 trained: Path) -> None:
    args = ["ensemble-train", "--train", str(shards[0]), "--val", str(shards[1]),
            "--seeds", "0,1", "--lrs", "1e-3", "--members", "2", "--jobs", "2",
            "--out", str(tmp_path / "ENS")]
    for item in TINY:
        args += ["--set", item]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["member", "status", "epochs", "best_val_minFDE6_m", "seconds"]
    assert [line.split()[:3] for line in lines[1:3]] == [
        ["m00-seed0-lr1e-03", "trained", "2"], ["m01-seed1-lr1e-03", "trained", "2"]]
    assert "2 trained, 0 resumed, 0 skipped" in lines[-1]
    # Loky workers train bit-identically to the serial fixture run.
    for mid in ("m00-seed0-lr1e-03", "m01-seed1-lr1e-03"):
        assert _same_weights(tmp_path / "ENS" / mid / "best.pt", trained / mid / "best.pt")
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert "0 trained, 0 resumed, 2 skipped" in again.output


def test_cli_member_index_trains_one_member_per_task(tmp_path: Path, shards: tuple[Path, Path],
                                                    trained_separate: Path) -> None:
    """As an Indexed Job runs it: one member per task, then one run that records them all.

    A task trains its member alone, as ``--separate`` does (not batched).
    """
    args = ["ensemble-train", "--train", str(shards[0]), "--val", str(shards[1]),
            "--seeds", "0,1", "--lrs", "1e-3", "--members", "2", "--out", str(tmp_path / "ENS")]
    for item in TINY:
        args += ["--set", item]
    one = CliRunner().invoke(cli, [*args, "--member-index", "1"], catch_exceptions=False)
    assert one.exit_code == 0, one.output
    assert "m01-seed1-lr1e-03" in one.output and "m00-seed0-lr1e-03" not in one.output
    assert not (tmp_path / "ENS" / "m00-seed0-lr1e-03").exists()
    assert _same_weights(tmp_path / "ENS" / "m01-seed1-lr1e-03" / "best.pt",
                         trained_separate / "m01-seed1-lr1e-03" / "best.pt")
    CliRunner().invoke(cli, [*args, "--member-index", "0"], catch_exceptions=False)
    final = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert "0 trained, 0 resumed, 2 skipped" in final.output
    entries = json.loads((tmp_path / "ENS" / "ensemble.json").read_text())["members"]
    assert [e["member_id"] for e in entries] == ["m00-seed0-lr1e-03", "m01-seed1-lr1e-03"]
    bad = CliRunner().invoke(cli, [*args, "--member-index", "2"])
    assert bad.exit_code != 0 and "the ensemble has 2 members" in bad.output
    twice = CliRunner().invoke(cli, [*args, "--member-index", "1", "--member-index", "1"])
    assert twice.exit_code != 0 and "an index given twice" in twice.output


def test_cli_member_indices_train_those_members_as_one_batch(tmp_path: Path,
                                                             shards: tuple[Path, Path]) -> None:
    args = ["ensemble-train", "--train", str(shards[0]), "--val", str(shards[1]),
            "--seeds", "0,1,2", "--lrs", "1e-3", "--members", "3", "--out", str(tmp_path / "E")]
    for item in TINY:
        args += ["--set", item]
    two = CliRunner().invoke(cli, [*args, "--member-index", "2", "--member-index", "0"],
                             catch_exceptions=False)
    assert two.exit_code == 0, two.output
    trained = sorted(p.name for p in (tmp_path / "E").iterdir() if p.is_dir())
    assert trained == ["m00-seed0-lr1e-03", "m02-seed2-lr1e-03"]
    log = (tmp_path / "E" / "m00-seed0-lr1e-03" / "train.log").read_text()
    assert "one batch of 2" in log


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--jobs", "0"], "expected -1"),
        (["--backend", "spark"], "'spark' is not one of"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --backend dask"),
        (["--backend", "dask", "--scheduler", "localhost"], "expected a scheduler address"),
        (["--lrs", "2"], "outside (0.0, 1.0)"),
        (["--seeds", "0,x"], "'x' is not a valid int"),
        (["--seeds", "0,0"], "repeats a value"),
        (["--members", "0"], "x>=1"),
    ],
    ids=["jobs-0", "bad-backend", "scheduler-without-dask", "bad-scheduler", "lr-range",
         "bad-seed", "repeated-seed", "members-0"],
)
def test_cli_rejects_bad_options(tmp_path: Path, extra: list[str], message: str) -> None:
    result = CliRunner().invoke(cli, ["ensemble-train", "--out", str(tmp_path / "E"), *extra])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not (tmp_path / "E").exists()


def test_cli_list_and_grid_are_exclusive(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("- {seed: 0}\n")
    result = CliRunner().invoke(cli, ["ensemble-train", "--out", str(tmp_path / "E"),
                                      "--list", str(path), "--seeds", "0,1"])
    assert result.exit_code == 2 and "exclusive" in result.output


@pytest.mark.parametrize("configured, cuda_count, expected", [
    (["cpu", "cpu"], 0, [None, None]),
    (["cuda", "cuda", "cuda"], 2, ["cuda:0", "cuda:1", "cuda:0"]),
    # Only plain "cuda" jobs are spread, counted among themselves.
    (["cuda", "cpu", "cuda:1", "cuda"], 2, ["cuda:0", None, None, "cuda:1"]),
    (["cuda"] * 4, 1, ["cuda:0"] * 4),
])
def test_job_devices_round_robin(configured, cuda_count, expected) -> None:
    assert job_devices(configured, cuda_count) == expected


def test_job_devices_without_a_gpu_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="no CUDA device is visible"):
        job_devices(["cuda"], 0)


def test_members_get_their_gpu_of_the_round_robin(monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path, base: dict) -> None:
    """Four separate members configured as ``cuda`` on two GPUs train on 0, 1, 0, 1."""
    import types

    import teachers.train.loop as loop

    got: dict[str, str | None] = {}

    def fake_train(cfg, run_dir, resume=False, overwrite=False, device=None):
        got[run_dir.name] = device  # nothing needs to train for this check
        return types.SimpleNamespace(best_checkpoint=run_dir / "best.pt")

    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(loop, "train", fake_train)
    on_gpu = load_base_values(None, [*TINY, "device=cuda", f"data.train={base['data']['train']}"])
    members = grid_members(on_gpu, [0, 1, 2, 3], [1e-3])
    train_ensemble(members, tmp_path / "ENS", SERIAL, batched=False)
    assert got == {m.member_id: d for m, d in
                   zip(members, ["cuda:0", "cuda:1", "cuda:0", "cuda:1"], strict=True)}
    # The device is the job's, not the config's: every member's config still says "cuda",
    # so a member resumes on whichever GPU its job gets next time.
    assert {e["config"]["device"] for e in read_ensemble(tmp_path / "ENS")} == {"cuda"}


def test_members_on_remade_shards_are_refused_then_retrained_with_overwrite(
        tmp_path: Path) -> None:
    from teachers.errors import CheckpointError

    train_dir = write_synthetic(tmp_path / "train", 16, 0)
    values = load_base_values(None, [*TINY, "optim.epochs=1", f"data.train={train_dir}",
                                     f"data.val={write_synthetic(tmp_path / 'val', 8, 1)}"])
    members = grid_members(values, [0, 1], [1e-3])
    ens = tmp_path / "ENS"
    train_ensemble(members, ens, SERIAL)
    assert all(is_finished(ens / m.member_id, m.config) for m in members)
    shutil.rmtree(train_dir)
    write_synthetic(train_dir, 16, 7)  # the same path, other scenarios
    assert not any(is_finished(ens / m.member_id, m.config) for m in members)
    with pytest.raises(CheckpointError, match=r"m0[01]-seed[01]-lr1e-03.*inputs remade"):
        train_ensemble(members, ens, SERIAL)
    summaries = train_ensemble(members, ens, SERIAL, overwrite=True)
    assert [s.status for s in summaries] == ["trained", "trained"]
    fresh = tmp_path / "FRESH"
    train_ensemble(members, fresh, SERIAL)
    for m in members:
        assert _same_weights(ens / m.member_id / "best.pt", fresh / m.member_id / "best.pt")
