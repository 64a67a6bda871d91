import copy
import json
import math
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from teachers.ablate import (
    AblationConfig,
    DataSpec,
    EnsembleSpec,
    Outcome,
    load_ablation_config,
    plan_runs,
    render_report,
    tables,
)
from teachers.ablate.plan import run_order
from teachers.cli.main import cli
from teachers.errors import ConfigError

from .train.conftest import write_synthetic

ROOT = Path(__file__).resolve().parents[1]
TINY_CONFIG = ROOT / "pipelines" / "ablations" / "tiny.yaml"
SECTIONS = ("## Setup", "## Table 3: components", "## Table 4: matching strategy",
            "## Teacher number J", "## Ensemble size N", "## Table 5: plug-ins",
            "## Ensemble vs its best member vs the student", "## Fig. 4: temporal inconsistency",
            "## Where the paper's effects reproduce")


def _small() -> AblationConfig:
    return AblationConfig(data=DataSpec(train="t", val="v"), seeds=(0, 1, 2),
                          ensemble=EnsembleSpec(seeds=(0, 1), lrs=(1e-3,), members=2),
                          member_numbers=(1, 2), base={"model": {"backbone": "vectornet"}})


def test_tiny_ablation_writes_every_section(tmp_path: Path) -> None:
    train = write_synthetic(tmp_path / "train", 32, 0)
    val = write_synthetic(tmp_path / "val", 12, 1)
    test = write_synthetic(tmp_path / "test", 10, 2)
    report, figure = tmp_path / "RESULTS.md", tmp_path / "fig4.png"
    args = ["ablate", str(TINY_CONFIG), "--workdir", str(tmp_path / "work"), "--jobs", "2",
            "--train", str(train), "--val", str(val), "--test", str(test),
            "--report", str(report), "--figure", str(figure)]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    text = report.read_text()
    if os.environ.get("TEACHERS_KEEP_REPORT"):
        Path(os.environ["TEACHERS_KEEP_REPORT"]).write_text(text)
    for section in SECTIONS:
        assert section in text, section
    assert "| not finished" not in text
    assert "| full MISC |" in text and "| bidirectional | FDE |" in text and "| forward |" in text
    assert "| J=6 |" in text and "| 3 |" in text and "| tpcn + TTC |" in text
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "training_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Every row of Tables 3, 4 and J is repeated over both seeds of the tiny config.
    assert "| baseline |" in text and "2/2" in text and "| forward | FDE |" in text
    # Tables are on the test split; the choices were made on val.
    assert "every table is on the test split" in text
    # the trivial baselines head every table, each learned row is compared with them paired,
    # and every Δ carries its p
    assert text.count("| constant velocity |") >= 6
    assert "| vs CV minFDE1 | vs CV fan minFDE6 |" in text
    assert "Student (full MISC) vs its teachers" in text and "paired bootstrap" in text
    # ... Fig. 4's table too: constant velocity's inconsistency on the test windows
    cv = json.loads((tmp_path / "work" / "baselines" / "cv" / "result.json").read_text())
    assert cv["inconsistency_split"] == "test" and cv["inconsistency"]
    fig4 = [ln for ln in text[text.index("## Fig. 4"):].splitlines()
            if ln.startswith("| ") and not ln.startswith("| row")]
    assert fig4[0].startswith("| constant velocity | ")
    assert "Make-up of each split" in text and "train: 32 windows" in text
    # the diagnosis on val: every row by focal-speed bin and manoeuvre
    assert "## Diagnosis on val" in text and "| row | < 2 m/s | 2-8 m/s | ≥ 8 m/s |" in text
    assert "(p = " in text or "(p < 0.001)" in text
    for path in (tmp_path / "work" / "runs").glob("*/result.json"):
        result = json.loads(path.read_text())
        assert set(result["splits"]) == {"val", "test"}
        assert result["splits"]["test"]["num_scenarios"] == 10
        assert result["inconsistency_split"] == "test"
        assert 0 <= result["best_epoch"] < 1 and result["select_metric"] == "brier_min_fde_6"
    members = sorted((tmp_path / "work" / "ensemble").glob("m*/result.json"))
    assert members and all(set(json.loads(p.read_text())["splits"]) == {"val", "test"}
                           for p in members)
    # the N study: N=1 in its draws (rotated members), N=3 (all members) once
    assert len(list((tmp_path / "work" / "targets").glob("test-N1-J6*.result.json"))) == 3
    assert len(list((tmp_path / "work" / "targets").glob("test-N3-J6*.result.json"))) == 1
    # The study is a pipeline file the runner ran; a second invocation runs no stage (the
    # runner's records say every one is up to date) and rewrites the report.
    assert (tmp_path / "work" / "ablate" / "pipeline.yaml").exists()
    results = sorted((tmp_path / "work" / "runs").glob("*/result.json"))
    before = [p.stat().st_mtime_ns for p in results]
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert again.exit_code == 0, again.output
    assert "teachers ablate run-one" not in again.output and "up to date" in again.output
    assert [p.stat().st_mtime_ns for p in results] == before
    only = CliRunner().invoke(cli, [*args, "--report-only"], catch_exceptions=False)
    assert only.exit_code == 0, only.output
    assert [p.stat().st_mtime_ns for p in results] == before
    for path in results:
        assert math.isfinite(json.loads(path.read_text())["splits"]["test"]["metrics"]
                             ["min_fde_6"])
    # A finished run whose recorded config no longer matches the plan is named, not hidden.
    assert "no longer matches" not in only.output
    stale = results[0]
    record = json.loads(stale.read_text())
    stale.write_text(json.dumps({**record, "config_hash": "0" * 64}))
    flagged = CliRunner().invoke(cli, [*args, "--report-only"], catch_exceptions=False)
    assert f"1 finished runs were trained with a config that no longer matches the plan " \
        f"({stale.parent.name})" in flagged.output
    # A run trained before a TrainConfig field existed is trained again, not re-evaluated.
    # Its stage reads the full resolved config (every field), so a new field changes the
    # stage's fingerprint; its record here stands for one made before the field existed.
    old = next(p.parent for p in results if p.parent.name.startswith("t3-baseline"))
    resolved = tmp_path / "work" / "ablate" / "resolved" / f"run-{old.name}.json"
    assert json.loads(resolved.read_text()) == json.loads((old / "config.json").read_text())
    values = json.loads((old / "config.json").read_text())
    del values["model"]["mode_prior"]
    (old / "config.json").write_text(json.dumps(values))
    record = tmp_path / "work" / ".pipeline" / f"run-{old.name}.json"
    record.write_text(json.dumps({**json.loads(record.read_text()), "key": "before"}))
    old_weights = (old / "best.pt").stat().st_mtime_ns
    # (the result tampered with above is evaluated again, its checkpoints kept)
    others = [p.stat().st_mtime_ns for p in results if p.parent not in (old, stale.parent)]
    rerun = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert rerun.exit_code == 0, rerun.output
    assert (old / "best.pt").stat().st_mtime_ns != old_weights
    assert "mode_prior" in json.loads((old / "config.json").read_text())["model"]
    assert [p.stat().st_mtime_ns for p in results
            if p.parent not in (old, stale.parent)] == others
    assert "no longer matches" not in rerun.output
    # Teacher targets remade at the same path with other content: the rows trained on them
    # are trained again (their inputs.json names the old manifest), the others are kept.
    ttc = [p.parent for p in results if json.loads((p.parent / "config.json").read_text())
           ["data"]["targets"]]
    assert ttc
    manifest = Path(json.loads((ttc[0] / "config.json").read_text())["data"]["targets"]) / \
        "manifest.json"
    remade = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**remade, "remade": True}))
    on_it = [d for d in ttc if json.loads((d / "config.json").read_text())["data"]["targets"]
             == str(manifest.parent)]
    weights = {d: (d / "best.pt").stat().st_mtime_ns for d in (p.parent for p in results)}
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert again.exit_code == 0, again.output
    for d, before in weights.items():
        assert ((d / "best.pt").stat().st_mtime_ns != before) == (d in on_it), d.name


def test_plan_shares_runs_with_equal_configs() -> None:
    cfg = _small()
    runs, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    # Table 4's bidirectional/FDE is Table 3's "+ spatial"; J=max is Table 3's TTC alone.
    assert index[("t4-bidirectional-fde", 0)] == index[("t3-spatial", 0)]
    assert index[("j6-ttc", 0)] == index[("t3-ttc", 0)]
    assert len({r.run_id for r in runs}) == len(runs)
    seeded = {r.recipe for r in runs if r.seed == 2}
    # every row of Tables 3, 4 and J over every seed; Table 5 at the first seed only
    assert {"t3-baseline", "t3-goal", "t3-goal-ref", "t3-temporal", "t3-spatial", "t3-ttc",
            "t3-misc", "t4-forward-ade", "j1-ttc"} <= seeded
    assert not any(r.startswith("t5-") for r in seeded)
    assert any(r.recipe.startswith("t5-") for r in runs)
    no_t5 = AblationConfig(**{**cfg.__dict__, "other_backbone": ""})
    assert not any(r.recipe.startswith("t5-") for r in plan_runs(no_t5, Path("w"), Path("t"),
                                                                  Path("v"))[0])
    assert "## Table 5" not in render_report(no_t5, Outcome({}, {}, {}, {}, {}), None,
                                             Path("RESULTS.md"))


def test_goal_anchored_base_keeps_the_no_goal_baseline_valid() -> None:
    from teachers.train.config import train_config_from_dict
    base = {"model": {"backbone": "mlp", "goal_anchored_completion": True}}
    cfg = AblationConfig(**{**_small().__dict__, "base": base})
    runs, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    models = {r.run_id: train_config_from_dict(copy.deepcopy(r.values)).model for r in runs}
    # the baseline has no goal, so no anchor; every row with a goal keeps it
    assert not models[index[("t3-baseline", 0)]].goal_anchored_completion
    assert all(m.goal_anchored_completion for i, m in models.items() if m.use_goal)
    # without the anchor in the base, the baseline's config is what it was (default omitted)
    plain, plain_index = plan_runs(_small(), Path("w"), Path("t"), Path("v"))
    before = next(r for r in plain if r.run_id == plain_index[("t3-baseline", 0)])
    assert "goal_anchored_completion" not in \
        train_config_from_dict(copy.deepcopy(before.values)).to_dict()["model"]


def test_ttc_overrides_reach_the_rows_with_teachers_only() -> None:
    cfg = AblationConfig(**{**_small().__dict__, "ttc_overrides": {"loss.teacher_weight": 0.25}})
    runs, _ = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    plain, _ = plan_runs(_small(), Path("w"), Path("t"), Path("v"))
    weights = {r.run_id: r.values.get("loss", {}).get("teacher_weight") for r in runs}
    with_targets = {r.run_id for r in runs if r.targets_j}
    assert with_targets and all(weights[i] == 0.25 for i in with_targets)
    assert all(weights[i] is None for i in weights if i not in with_targets)
    # the rows without teachers keep exactly their configs (nothing of theirs is retrained)
    assert {r.run_id: r.values for r in runs if not r.targets_j} == \
        {r.run_id: r.values for r in plain if not r.targets_j}


def test_report_marks_missing_rows() -> None:
    cfg = _small()
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    text = render_report(cfg, Outcome({}, index, {}, {}, {}), None, Path("RESULTS.md"))
    for section in SECTIONS:
        assert section in text
    rows = sum(len(rows) for rows in tables(cfg).values())
    assert text.count("| not finished") >= rows
    assert "**not measured** (runs missing)" in text


@pytest.mark.parametrize(("yaml_text", "message"), [
    ("data: {}", "give commonroad"),
    ("data: {train: a, val: b}\nseeds: []", "seeds"),
    ("data: {train: a, val: b}\nmember_numbers: [20]", "member_numbers"),
    ("data: {train: a, val: b}\nmatchings: [sideways]", "sideways"),
    ("data: {train: a, val: b}\nbase: {model: {hidden_dim: 3}}", "hidden_dim"),
    ("data: {train: a, val: b}\nbogus: 1", "bogus"),
    ("data: {train: a, val: b}\nttc_overrides: {loss.teacher_wieght: 0.5}",
     "ttc_overrides.*teacher_wieght"),
], ids=["no-data", "no-seeds", "too-many-members", "bad-matching", "bad-base", "unknown-key",
        "bad-ttc-override"])
def test_config_errors(tmp_path: Path, yaml_text: str, message: str) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ConfigError, match=message):
        load_ablation_config(path)


def test_shipped_configs_load() -> None:
    for path in sorted((ROOT / "pipelines" / "ablations").glob("*.yaml")):
        # a test split too: a config may name outside rows on it (ngsim.yaml's MLP rows)
        load_ablation_config(path, data={"train": "t", "val": "v", "test": "x"})


def test_teacher_targets_are_augmented_with_the_scene(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    from teachers.ablate import augment_teacher_targets
    from teachers.data.view import dataset

    monkeypatch.setattr(dataset, "XY_KEYS", dataset.XY_KEYS)  # restored after the test
    augment_teacher_targets()
    assert not augment_teacher_targets()  # idempotent
    future = torch.randn(8, 30, 2)
    batch = {"agent_xy_m": torch.randn(8, 4, 20, 2), "future_xy_m": future,
             "teacher_xy_m": future[:, None].repeat(1, 6, 1, 1)}
    out = dataset.augment_batch(batch, torch.Generator().manual_seed(0), 1.0, (0.8, 1.25))
    # A teacher equal to the ground truth stays equal to it after the flip and scaling.
    assert torch.allclose(out["teacher_xy_m"], out["future_xy_m"][:, None].expand(-1, 6, -1, -1))
    assert not torch.allclose(out["future_xy_m"], future)


def test_member_offsets() -> None:
    cfg = AblationConfig(data=DataSpec(train="t", val="v"),
                         ensemble=EnsembleSpec(members=10), member_numbers=(1, 3, 5, 10))
    assert cfg.member_offsets(10) == [0]
    assert cfg.member_offsets(3) == [0, 3, 6]
    assert cfg.report_split == "val"
    with_test = AblationConfig(data=DataSpec(train="t", val="v", test="x"))
    assert with_test.report_split == "test"
    assert AblationConfig(data=DataSpec(commonroad="c", test_fraction=0.2)).report_split == \
        "test"


def test_step_intervals_come_from_the_current_stage_records(tmp_path: Path) -> None:
    """Each step's stages' (start, end), from the records of the current outputs (by hand)."""
    from teachers.ablate.results import busy_seconds, current_step_intervals

    records = tmp_path / ".pipeline"
    records.mkdir()
    for name, started, seconds in [("ensemble-member-0", 100.0, 50.0),
                                   ("ensemble-member-1", 120.0, 60.0),  # ends at 180
                                   ("run-t3-baseline-s0", 200.0, 30.0),
                                   ("run-t3-goal-s0", 5000.0, 10.0),  # a later session
                                   ("eval-member-m00", 190.0, 5.0),
                                   ("train-batch-t3-ttc-s0", 220.0, 100.0),  # to 320
                                   ("diagnosis-fit-t3-ttc-s0", 400.0, 2.0),
                                   ("something-else", 0.0, 1000.0)]:  # not a report step
        (records / f"{name}.json").write_text(json.dumps({"started": started,
                                                          "seconds": seconds}))
    (records / "run-broken.json").write_text("{}")  # no times: skipped
    got = current_step_intervals(tmp_path)
    assert got == {"ensemble": [(100.0, 150.0), (120.0, 180.0)],
                   "ensemble-eval": [(190.0, 195.0)],
                   "runs": [(200.0, 230.0), (5000.0, 5010.0), (220.0, 320.0)],  # by file name
                   "diagnosis": [(400.0, 402.0)]}
    # busy time: overlaps once, the gap between sessions not at all
    assert busy_seconds(got["ensemble"]) == 80.0
    assert busy_seconds(got["runs"]) == 120.0 + 10.0
    assert busy_seconds([s for v in got.values() for s in v]) == 80.0 + 5.0 + 130.0 + 2.0
    assert current_step_intervals(tmp_path / "missing") == {}


@pytest.mark.parametrize(("intervals", "want"), [
    ([], 0.0),
    ([(0.0, 10.0)], 10.0),
    ([(0.0, 10.0), (2.0, 3.0)], 10.0),              # inside another
    ([(5.0, 20.0), (0.0, 10.0), (30.0, 40.0)], 30.0),  # unsorted, overlapping, a gap
    ([(0.0, 1.0), (1.0, 2.0)], 2.0),                # touching
])
def test_busy_seconds_by_hand(intervals: list[tuple[float, float]], want: float) -> None:
    from teachers.ablate.results import busy_seconds

    assert busy_seconds(intervals) == want


def test_a_claim_with_one_run_a_side_is_untested_not_within_noise() -> None:
    cfg = AblationConfig(data=DataSpec(train="t", val="v"), seeds=(0,),
                         ensemble=EnsembleSpec(seeds=(0, 1), lrs=(1e-3,), members=2),
                         member_numbers=(1, 2), base={"model": {"backbone": "vectornet"}})
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    result = {"metrics": {"min_fde_6": 1.0, "min_fde_1": 2.0}}
    better = {"metrics": {"min_fde_6": 0.5, "min_fde_1": 1.0}}
    runs = {index[("t3-baseline", 0)]: result, index[("t3-goal", 0)]: better}
    text = render_report(cfg, Outcome(runs, index, {}, {}, {}), None, Path("RESULTS.md"))
    line = next(ln for ln in text.splitlines() if ln.startswith("- Goal prediction helps"))
    assert "**untested**" in line and "within noise" not in line


def test_run_order_finishes_table3_one_seed_at_a_time() -> None:
    cfg = AblationConfig(**{**_small().__dict__, "headline_seeds": (3, 4)})
    runs, _ = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    table3 = {row.recipe for row in tables(cfg)["table3"]}
    ordered = run_order(runs, cfg)
    assert sorted(r.run_id for r in ordered) == sorted(r.run_id for r in runs)
    kinds = [r.recipe in table3 for r in ordered]
    # every Table 3 run before any other table's run
    assert kinds == sorted(kinds, reverse=True)
    layers = [(0, 1, 2, 3, 4).index(r.seed) for r in ordered if r.recipe in table3]
    assert layers == sorted(layers)
    assert set(layers) == {0, 1, 2, 3, 4}
    others = [r.seed for r in ordered if r.recipe not in table3]
    assert others == sorted(others)


def test_tiny_ablation_with_batched_seeds(tmp_path: Path) -> None:
    # batch_seeds: the members train as one batch and each row's two seeds as one (Hungarian
    # temporal matching included); Table 5's one-seed rows train alone, as before.
    import yaml

    from teachers.train.checkpoint import load_checkpoint

    text = TINY_CONFIG.read_text().replace("matchings: [forward, bidirectional]",
                                           "matchings: [forward, hungarian]")
    config = tmp_path / "tiny-batched.yaml"
    config.write_text(text + "\nbatch_seeds: true\n")
    train = write_synthetic(tmp_path / "train", 24, 0)
    val = write_synthetic(tmp_path / "val", 8, 1)
    test = write_synthetic(tmp_path / "test", 8, 2)
    work = tmp_path / "work"
    args = ["ablate", str(config), "--workdir", str(work), "--jobs", "2", "--train", str(train),
            "--val", str(val), "--test", str(test), "--report", str(tmp_path / "RESULTS.md"),
            "--figure", str(tmp_path / "fig4.png")]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    stages = yaml.safe_load((work / "ablate" / "pipeline.yaml").read_text())["stages"]
    names = [s.get("name", "") for s in stages]
    assert "ensemble-members-0" in names and "ensemble-member-{index}" not in names
    batches = [s for s in stages if s.get("name", "").startswith("train-batch-")]
    in_batches = {Path(p).parent.name for s in batches for p in s["outputs"]}
    assert batches and all(len(s["outputs"]) == 2 for s in batches)
    assert any("hungarian" in Path(p).parent.name for s in batches for p in s["outputs"])
    runs = {p.parent.name: json.loads(p.read_text()) for p in (work / "runs").glob("*/result.json")}
    assert in_batches < set(runs)
    # Each batched run's evaluation waits for its batch (it reads the run's best.pt), and no
    # stage keeps a placeholder unsubstituted.
    from teachers.pipeline.spec import dependencies, load_pipeline

    spec = load_pipeline(work / "ablate" / "pipeline.yaml")
    deps = dependencies(spec.stages)
    writer = {Path(p).parent.name: s["name"] for s in batches for p in s["outputs"]}
    for name in in_batches:
        assert writer[name] in deps[f"run-{name}"], name
    assert not any("{workdir}" in part for s in spec.stages
                   for part in (*s.run, *s.inputs, *s.outputs))
    for name, record in runs.items():
        assert record["batched"] == (name in in_batches), name
        timing = json.loads((work / "runs" / name / "ablate-timing.json").read_text())
        assert timing.get("batched_with", 1) == (2 if name in in_batches else 1)
        assert timing["train_s"] > 0
    assert all(load_checkpoint(p)["batched"] for p in (work / "ensemble").glob("m*/best.pt"))
    report = (tmp_path / "RESULTS.md").read_text()
    assert "| not finished" not in report
    assert (f"- Batched seeds (`batch_seeds: true`): {len(in_batches)} of {len(runs)} finished "
            "runs trained beside the other seeds") in report
    before = {name: (work / "runs" / name / "best.pt").stat().st_mtime_ns for name in runs}
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert again.exit_code == 0, again.output
    assert "teachers ablate train-batch" not in again.output and "up to date" in again.output
    assert {name: (work / "runs" / name / "best.pt").stat().st_mtime_ns for name in runs} == before
