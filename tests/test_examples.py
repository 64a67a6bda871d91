"""The example forecaster (examples/simple_forecaster): its frame, its loss, its training.

Tiny synthetic shard sets; seconds. The NGSIM study itself is docs/BYO.md's
"Example: a non-MISC student".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from examples.simple_forecaster.data import (
    InputConfig,
    load_inputs,
    load_teacher_arrays,
    scenario_inputs,
)
from examples.simple_forecaster.loss import wta_loss
from examples.simple_forecaster.model import ModelConfig, SimpleForecaster
from examples.simple_forecaster.study import compare
from examples.simple_forecaster.train import (
    MODEL_INPUTS,
    TrainConfig,
    arrays_of,
    batch_of,
    loss_terms,
    train_run,
)
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import write_targets
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.features import FeatureConfig, scenario_features
from teachers.losses.teacher import teacher_target_loss
from tests.train.conftest import write_synthetic

TINY: dict[str, Any] = {"epochs": 4, "batch_size": 8, "hidden_dim": 16, "lr": 3e-3}


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("example")
    return write_synthetic(root / "train", 32, 0), write_synthetic(root / "val", 12, 1)


def _targets(train: Path, out: Path, world: bool = False) -> Path:
    """J = 3 targets per scenario: the true future and two laterally shifted copies.

    ``world``: record them in the world frame (origin 0, rotation 0) instead of the focal one.
    """
    inputs = load_inputs(train, InputConfig())
    fut = inputs.future_xy_m.astype(np.float64)
    xy = np.stack([fut, fut + [0.0, 3.0], fut - [0.0, 3.0]], axis=1)  # [S, 3, T, 2] focal
    origin, rotation = inputs.origin_xy_m, inputs.rotation_rad
    if world:
        c, s = np.cos(rotation)[:, None, None], np.sin(rotation)[:, None, None]
        xy = np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)
        xy = xy + origin[:, None, None]
        origin, rotation = np.zeros_like(origin), np.zeros_like(rotation)
    s = len(inputs)
    targets = TeacherTargets(inputs.scenario_ids, xy.astype(np.float32),
                             np.tile(np.array([0.6, 0.2, 0.2], np.float32), (s, 1)),
                             np.ones((s, 3), bool), origin, rotation)
    write_targets(out, targets, sample_rate_hz=10.0)
    return out


@pytest.mark.parametrize("heading_rad", [0.0, 1.2, -2.8], ids=["east", "north-west", "west"])
def test_inputs_are_in_the_features_frame(heading_rad: float) -> None:
    sc = straight_road_scenario(heading_rad=heading_rad, seed=3)
    mine = scenario_inputs(sc, InputConfig())
    ref = scenario_features(sc, FeatureConfig(max_agents=4))
    np.testing.assert_allclose(mine["origin_xy_m"], ref["origin_xy_m"])
    np.testing.assert_allclose(mine["rotation_rad"], ref["rotation_rad"])
    np.testing.assert_allclose(mine["hist_xy_m"], ref["agent_xy_m"][0], atol=1e-4)
    np.testing.assert_allclose(mine["future_xy_m"], ref["future_xy_m"], atol=1e-4)
    # the focal agent drives along +x of its frame
    assert mine["hist_vel_mps"][-1, 0] > 5 and abs(mine["hist_vel_mps"][-1, 1]) < 0.5


def _random_case(seed: int, j: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    pred = torch.randn(5, 6, 30, 2, generator=g) * 3
    scores = torch.randn(5, 6, generator=g)
    gt = torch.randn(5, 30, 2, generator=g) * 3
    valid = torch.ones(5, 30, dtype=torch.bool)
    valid[1, 20:] = False
    teacher = torch.randn(5, j, 30, 2, generator=g) * 3
    conf = torch.softmax(torch.randn(5, j, generator=g), dim=1)
    return pred, scores, gt, valid, teacher, conf, torch.ones(5, j, dtype=torch.bool)


def test_own_loss_is_the_package_loss_without_teachers() -> None:
    pred, scores, gt, valid, *_ = _random_case(0, 0)
    mine = wta_loss(pred, scores, gt, valid, temperature_m=2.0)
    ref = teacher_target_loss(pred, scores, gt, valid, torch.zeros(5, 0, 30, 2),
                              torch.zeros(5, 0), torch.zeros(5, 0, dtype=torch.bool),
                              temperature_m=2.0, cls_form="cross_entropy")
    torch.testing.assert_close(mine["reg"], ref["reg"])
    torch.testing.assert_close(mine["cls"], ref["cls"])


def test_own_loss_plus_teacher_terms_is_the_paper_sum() -> None:
    pred, scores, gt, valid, teacher, conf, mask = _random_case(1, 4)
    own = wta_loss(pred, scores, gt, valid)
    alone = teacher_target_loss(pred, scores, gt, torch.zeros_like(valid), teacher, conf, mask,
                                cls_form="cross_entropy")
    full = teacher_target_loss(pred, scores, gt, valid, teacher, conf, mask,
                               cls_form="cross_entropy")
    torch.testing.assert_close(own["reg"] + alone["reg"], full["reg"])
    torch.testing.assert_close(own["cls"] + alone["cls"], full["cls"])


def test_targets_recorded_in_another_frame_arrive_in_the_focal_frame(
        shards: tuple[Path, Path], tmp_path: Path) -> None:
    inputs = load_inputs(shards[0], InputConfig())
    arrays = load_teacher_arrays(_targets(shards[0], tmp_path / "t.parquet", world=True), inputs)
    np.testing.assert_allclose(arrays["teacher_xy_m"][:, 0], inputs.future_xy_m, atol=1e-3)
    np.testing.assert_allclose(arrays["teacher_xy_m"][:, 1], inputs.future_xy_m + [0, 3],
                               atol=1e-3)


def test_teacher_terms_reach_the_gradient(shards: tuple[Path, Path], tmp_path: Path) -> None:
    inputs = load_inputs(shards[0], InputConfig())
    arrays = {**arrays_of(inputs), **load_teacher_arrays(
        _targets(shards[0], tmp_path / "t.parquet"), inputs)}
    torch.manual_seed(0)
    model = SimpleForecaster(ModelConfig(hidden_dim=16))
    batch = batch_of(arrays, np.arange(8))
    with_t = loss_terms(model, batch)
    without = loss_terms(model, {k: v for k, v in batch.items() if not k.startswith("teacher")})
    assert set(with_t) - set(without) == {"teacher_reg", "teacher_cls"}
    assert float(with_t["total"].detach()) > float(without["total"].detach())
    (with_t["total"] - without["total"]).backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 0


@pytest.mark.parametrize("with_targets", [False, True], ids=["without", "with-targets"])
def test_trains_and_picks_an_epoch_on_val(shards: tuple[Path, Path], tmp_path: Path,
                                          with_targets: bool) -> None:
    train, val = shards
    targets = _targets(train, tmp_path / "t.parquet") if with_targets else None
    result = train_run(TrainConfig(train=train, val=val, test=val, targets=targets,
                                   out=tmp_path / "run", **TINY))
    epochs = result["epochs"]
    assert isinstance(epochs, list) and len(epochs) == TINY["epochs"]
    losses = [row["train_total"] for row in epochs]
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]
    assert ("train_teacher_reg" in epochs[0]) == with_targets
    assert isinstance(result["test"], dict) and np.isfinite(result["test"]["min_fde_6"])
    best = min(epochs, key=lambda r: r["val_brier_min_fde_6"])
    assert result["best_epoch"] == best["epoch"]
    assert (tmp_path / "run" / "best.pt").is_file() and (tmp_path / "run" / "metrics.csv").is_file()


@pytest.mark.parametrize(
    ("without", "with_", "verdict"),
    [
        ([2.0, 2.1, 1.9], [1.5, 1.6, 1.4], "better"),
        ([2.0, 2.1, 1.9], [2.5, 2.6, 2.4], "worse"),
        ([2.0, 2.4, 1.6], [1.9, 2.3, 1.5], "within noise"),
    ],
    ids=["better", "worse", "noise"],
)
def test_verdict_needs_twice_the_standard_error(without: list[float], with_: list[float],
                                                verdict: str) -> None:
    assert compare(without, with_)["verdict"] == verdict


def _run_row(variant: str, seed: int, val_brier: float, test_brier: float) -> dict:
    metrics = {"min_ade_6": 1.0, "min_fde_6": 1.0, "min_fde_1": 2.0, "mr_6": 0.1}
    return {"variant": variant, "seed": seed, "best_epoch": 3, "wall_s": 1.0, "dir": "d",
            "val": {**metrics, "brier_min_fde_6": val_brier},
            "test": {**metrics, "brier_min_fde_6": test_brier, "num_scenarios": 5}}


@pytest.mark.parametrize(
    ("val_briers", "chosen"),
    [
        ({"with targets": [1.6, 1.7], "with targets, weight 0.5": [1.5, 1.6]},
         "with targets, weight 0.5"),
        ({"with targets": [1.5, 1.6], "with targets, weight 0.5": [1.55, 1.55]},
         "with targets"),  # a tie of means: the first listed
        ({"with targets": [1.9, 1.1], "with targets, weight 0.25": [1.6, 1.6]},
         "with targets"),  # the mean decides, not the best seed
    ],
    ids=["lower-mean", "tie-first", "mean-not-min"],
)
def test_study_chooses_the_teacher_weight_on_val_and_reads_test_for_it_alone(
        val_briers: dict[str, list[float]], chosen: str) -> None:
    from examples.simple_forecaster.study import choose_on_val, markdown

    runs = [_run_row("without", s, 1.0, 1.0) for s in range(2)]
    for variant, values in val_briers.items():
        # test prefers the variant val did not choose: the choice must not look at it
        runs += [_run_row(variant, s, v, 0.5 if variant != chosen else 2.0)
                 for s, v in enumerate(values)]
    variants = ["without", *val_briers]
    assert choose_on_val(runs, list(val_briers)) == chosen
    summary = {"runs": runs, "seeds": [0, 1], "variants": variants, "chosen": chosen,
               "val": "V", "test": "T", "num_test": 5, "select_metric": "brier_min_fde_6",
               "comparison": {k: compare([1.0, 1.0], [2.0, 2.0]) for k in
                              ("min_ade_6", "min_fde_6", "min_fde_1", "mr_6",
                               "brier_min_fde_6")}}
    text = markdown(summary)
    val_part, test_part = text.split("Test split")
    assert all(f"| {v} |" in val_part for v in variants)
    assert f"| {chosen} |" in test_part and f"| {chosen} − without" in test_part
    assert not any(f"| {v} |" in test_part for v in val_briers if v != chosen)


# --- self-distillation: the forecaster's own ensemble as its teacher -------------------------


@pytest.mark.parametrize("frame", ["world", "focal"])
def test_a_dump_imports_as_the_runs_own_forecasts(shards: tuple[Path, Path], tmp_path: Path,
                                                  frame: str) -> None:
    from examples.simple_forecaster.predict import dump_predictions, load_run
    from examples.simple_forecaster.train import predict
    from teachers.data.formats.predictions_arrow import read_prediction_shard
    from teachers.data.formats.shards import shard_paths
    from teachers.data.tools.import_predictions import ImportFormat, import_predictions

    train, val = shards
    run = tmp_path / "run"
    train_run(TrainConfig(train=train, val=val, out=run, **{**TINY, "epochs": 1}))
    dump = tmp_path / "dump.parquet"
    assert dump_predictions(run, train, dump, frame)
    assert not dump_predictions(run, train, dump, frame)  # same run and shards: kept
    summary = import_predictions(dump, ImportFormat.PLAIN, train, tmp_path / "pred", "m")
    assert (summary.num_scenarios, summary.num_modes, summary.future_steps) == (32, 6, 30)
    model, cfg = load_run(run)
    inputs = load_inputs(train, cfg)
    want_xy, want_probs = predict(model, inputs)
    got = [read_prediction_shard(p, 30) for p in shard_paths(summary.member_dir)]
    assert [sid for g in got for sid in g.scenario_ids] == inputs.scenario_ids
    np.testing.assert_allclose(np.concatenate([g.pred_xy_m for g in got]), want_xy, atol=1e-3)
    np.testing.assert_allclose(np.concatenate([g.probs for g in got]), want_probs, atol=1e-6)


@pytest.mark.parametrize(
    ("student", "baseline", "verdict", "has_p"),
    [
        ([1.0, 1.1, 0.9], [2.0, 2.1, 1.9], "better", True),
        ([2.0, 2.1, 1.9], [1.0, 1.1, 0.9], "worse", True),
        ([1.0, 2.0, 0.5], [1.1, 1.9, 0.6], "within noise", True),
        ([1.0], [2.0, 2.1], "within noise", False),  # one seed: no test
    ],
    ids=["better", "worse", "noise", "one-seed"],
)
def test_student_against_baseline_is_welch_over_seeds(student: list[float],
                                                      baseline: list[float], verdict: str,
                                                      has_p: bool) -> None:
    from examples.simple_forecaster.self_distill import compare_seeds

    c = compare_seeds(student, baseline)
    assert c["verdict"] == verdict
    assert np.isfinite(c["p"]) == has_p
    assert c["diff"] == pytest.approx(np.mean(student) - np.mean(baseline))
    if verdict != "within noise":
        assert c["p"] < 0.05


def test_self_distillation_end_to_end(shards: tuple[Path, Path], tmp_path: Path) -> None:
    import json

    from examples.simple_forecaster.self_distill import (
        BASELINE,
        CV_ROWS,
        ENSEMBLE_ROW,
        STUDENT,
        SelfDistillConfig,
        ensemble_targets,
        member_name,
        run_study,
    )
    from teachers.data.formats.predictions_arrow import read_prediction_shard
    from teachers.data.formats.shards import read_manifest, set_digest, shard_paths
    from teachers.data.formats.targets_arrow import load_targets
    from teachers.errors import InvalidValueError

    train, val = shards
    test = write_synthetic(tmp_path / "test", 10, 2)
    cfg = SelfDistillConfig(train=train, val=val, test=test, out=tmp_path / "sd",
                            member_seeds=(0, 1), member_lrs=(3e-3,), student_seeds=(0, 1),
                            student_lr=3e-3, epochs=1, batch_size=8, hidden_dim=16)
    summary = run_study(cfg)
    members = [member_name(s, 3e-3) for s in (0, 1)]

    # the targets: clustered from the two members' imported forecasts of the train split
    targets = cfg.out / "targets" / "train"
    manifest = read_manifest(targets)
    assert manifest is not None and manifest["members"] == members
    pred = {m: [read_prediction_shard(p, 30) for p in shard_paths(cfg.out / "pred/train" / m)]
            for m in members}
    ids = [sid for p in pred[members[0]] for sid in p.scenario_ids]
    assert ids == load_inputs(train, InputConfig()).scenario_ids
    pooled = np.concatenate([np.concatenate([p.pred_xy_m for p in pred[m]]) for m in members],
                            axis=1)  # [S, 2K, T, 2]
    loaded = load_targets(targets, ids, 30, 6)
    assert loaded.teacher_mask.any(axis=1).all()
    np.testing.assert_allclose(np.where(loaded.teacher_mask, loaded.teacher_conf, 0).sum(1), 1,
                               atol=1e-5)
    # each target is a confidence-weighted mean of member trajectories: inside their box
    lo, hi = pooled.min(axis=1)[:, None], pooled.max(axis=1)[:, None]
    xy = loaded.teacher_xy_m
    inside = (xy >= lo - 1e-3) & (xy <= hi + 1e-3)
    assert inside[loaded.teacher_mask].all()

    # the rows: baselines are the members (same recipe), students trained on these targets
    written = json.loads((cfg.out / "results.json").read_text())
    assert written["runs"] == json.loads(json.dumps(summary["runs"]))
    rows = {(r["variant"], r["seed"]): r for r in summary["runs"]}
    assert set(rows) == {(v, s) for v in (BASELINE, STUDENT) for s in (0, 1)}
    assert rows[(BASELINE, 1)]["dir"] == str(cfg.out / "members" / members[1])
    assert not (cfg.out / "baselines").exists()
    student = json.loads((cfg.out / "students/s0/result.json").read_text())
    assert student["targets_manifest_sha256"] == set_digest(targets)
    assert "train_teacher_reg" in student["epochs"][0]
    for split in ("val", "test"):
        for key in ("min_fde_6", "brier_min_fde_6"):
            c = summary["comparison"][split][key]
            assert (c["n_student"], c["n_baseline"]) == (2, 2) and 0 < c["p"] <= 1
        assert list(summary["evaluation"][split]["rows"]) == [*CV_ROWS, ENSEMBLE_ROW]
        assert (cfg.out / "targets" / split / "manifest.json").is_file()
    table = (cfg.out / "results.md").read_text()
    assert "Val split" in table and "Test split" in table and "| student − baseline |" in table

    # resumable: a second call trains, dumps and clusters nothing again
    stamps = {p: p.stat().st_mtime_ns for p in cfg.out.rglob("*") if p.is_file()
              and p.name != "results.json" and p.name != "results.md"}
    again = run_study(cfg)
    assert again["runs"] == summary["runs"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps

    # a member of another grid left in PRED would be pooled: refused
    (cfg.out / "pred/train/s9-lr0.1").mkdir()
    with pytest.raises(InvalidValueError, match="s9-lr0.1"):
        ensemble_targets(cfg, "train", members)


# history [M=3 steps of (x, y)], validity, T -> the constant-velocity path, by hand:
# (t + 1) * (h[-1] - h[-2]), zero unless both of the last two steps are observed
CV_CASES = [
    pytest.param([[-4, 0], [-2, 1], [0, 0]], [1, 1, 1], 2, [[2, -1], [4, -2]], id="moving"),
    pytest.param([[-4, 0], [0, 0], [0, 0]], [1, 0, 1], 2, [[0, 0], [0, 0]], id="gap-before-last"),
    pytest.param([[-1, 0], [0, 0], [0, 0]], [1, 1, 0], 1, [[0, 0]], id="last-unobserved"),
]


@pytest.mark.parametrize(("hist", "valid", "steps", "want"), CV_CASES)
def test_constant_velocity_path_by_hand(hist: list[list[float]], valid: list[int], steps: int,
                                        want: list[list[float]]) -> None:
    from examples.simple_forecaster.model import constant_velocity_path
    got = constant_velocity_path(torch.tensor(hist, dtype=torch.float64)[None],
                                 torch.tensor(valid, dtype=torch.bool)[None], steps)
    torch.testing.assert_close(got[0], torch.tensor(want, dtype=torch.float64))


def test_cv_offsets_add_the_path_to_the_same_weights(shards: tuple[Path, Path]) -> None:
    from examples.simple_forecaster.model import constant_velocity_path
    inputs = load_inputs(shards[0], InputConfig())
    batch = batch_of({name: getattr(inputs, name) for name in MODEL_INPUTS}, np.arange(4))
    torch.manual_seed(0)
    plain = SimpleForecaster(ModelConfig(hidden_dim=16))
    offset = SimpleForecaster(ModelConfig(hidden_dim=16, cv_offsets=True))
    offset.load_state_dict(plain.state_dict())
    args = [batch[name] for name in MODEL_INPUTS]
    (xy_plain, s_plain), (xy_offset, s_offset) = plain(*args), offset(*args)
    cv = constant_velocity_path(batch["hist_xy_m"], batch["hist_valid"], 30)
    assert cv.abs().max() > 1.0  # the synthetic focal agents move
    torch.testing.assert_close(xy_offset, xy_plain + cv[:, None])
    torch.testing.assert_close(s_offset, s_plain)


def test_cv_offsets_are_recorded_only_when_set(shards: tuple[Path, Path]) -> None:
    from examples.simple_forecaster.train import config_record
    train, val = shards
    assert "cv_offsets" not in config_record(TrainConfig(train=train, val=val, cv_offsets=False))
    assert config_record(TrainConfig(train=train, val=val))["cv_offsets"]  # the default
