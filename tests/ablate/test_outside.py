"""Outside rows (another model's prediction sets) and the fit check (teachers.ablate.jobs)."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from teachers.ablate import AblationConfig, DataSpec, EnsembleSpec, plan_runs
from teachers.ablate.jobs import (
    fit_check_job,
    outside_eval_job,
    run_job,
    split_scenario_ids,
    subset_shards,
)
from teachers.ablate.stages import ablation_pipeline, diagnosis_stages
from teachers.cli.main import cli
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import write_prediction_shard
from teachers.data.formats.shards import (
    MANIFEST_NAME,
    ShardSetSpec,
    atomic_write_json,
    file_sha256,
    load_scenarios,
    write_scenario_shards,
)
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig
from teachers.errors import ConfigError, PredictionShardError
from teachers.metrics.names import (
    BRIER_MIN_FDE_6,
    MIN_FDE_1,
    MIN_FDE_6,
    MODE_SPREAD,
    MODE_SPREAD_LATERAL,
)

from ..train.conftest import write_synthetic

FEATURES = {"history_steps": 20, "future_steps": 30, "shift_steps": 1, "max_agents": 4,
            "max_lanes": 8}
#: Mode k ends ``OFFSETS_M[k]`` metres ahead of the ground truth (along the focal heading),
#: every step; the first mode is the most probable.
OFFSETS_M = (3.0, 1.0, 2.0, 4.0, 5.0, 6.0)
PROBS = (0.5, 0.1, 0.1, 0.1, 0.1, 0.1)


def _scenarios(out: Path, prefix: str, count: int) -> Path:
    scenarios = [straight_road_scenario(f"{prefix}/{i}", num_agents=2, speed_mps=4.0 + i,
                                        heading_rad=0.3 * i, seed=i) for i in range(count)]
    write_scenario_shards(scenarios, out, ShardSetSpec("scenarios", {"prefix": prefix}, {}, 3))
    return out


def _prediction_set(out: Path, shards: Path, scale: float = 1.0,
                    ids: list[str] | None = None) -> Path:
    """A prediction set of ``shards``: ground truth + ``scale * OFFSETS_M`` along x."""
    store = build_feature_store(load_scenarios(shards), FeatureConfig(**FEATURES))
    gt = store.arrays["future_xy_m"].astype(np.float64)
    offsets = np.zeros((len(OFFSETS_M), 1, 2))
    offsets[:, 0, 0] = np.asarray(OFFSETS_M) * scale
    xy = gt[:, None] + offsets[None]
    origin, rotation = store.arrays["origin_xy_m"], store.arrays["rotation_rad"]
    keep = list(store.scenario_ids)
    if ids is not None:  # other scenario ids: the first windows' forecasts under new names
        xy, origin, rotation = xy[:len(ids)], origin[:len(ids)], rotation[:len(ids)]
        keep = ids
    pred = Predictions("outside", keep, xy.astype(np.float32),
                       np.tile(np.asarray(PROBS, np.float32), (len(keep), 1)),
                       np.asarray(origin, np.float64), np.asarray(rotation, np.float64))
    shard = out / "shard-00000.parquet"
    write_prediction_shard(shard, pred)
    spec = ShardSetSpec("predictions", {"member_id": "outside", "scale": scale}, {}, 1000)
    atomic_write_json(out / MANIFEST_NAME, {
        **spec.header(), "num_modes": len(OFFSETS_M), "future_steps": 30,
        "shards": [{"name": shard.name, "num_rows": len(keep) * len(OFFSETS_M),
                    "sha256": file_sha256(shard)}]})
    return out


@pytest.fixture(scope="module")
def splits(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("outside")
    return {"val": _scenarios(root / "val", "v", 4), "train": _scenarios(root / "train", "t", 7)}


def test_an_outside_row_scores_its_known_errors(splits: dict[str, Path], tmp_path: Path
                                                ) -> None:
    pred = _prediction_set(tmp_path / "pred", splits["val"])
    result = outside_eval_job(str(tmp_path / "out"), [("val", str(splits["val"]), 0)],
                              {"val": str(pred)}, FEATURES)
    val = result["splits"]["val"]
    # top-1 is the 3 m mode, the best the 1 m one (p = 0.1: brier adds (1 - 0.1)^2 = 0.81);
    # the six end points lie on a line 1..6 m apart in steps of 1: 35 m over 15 pairs
    expected = {MIN_FDE_1: 3.0, MIN_FDE_6: 1.0, BRIER_MIN_FDE_6: 1.81}
    for key, value in expected.items():
        assert val["metrics"][key] == pytest.approx(value, abs=1e-4), key
    assert val["windows"][MIN_FDE_1] == pytest.approx([3.0] * 4, abs=1e-4)
    assert val["windows"][MIN_FDE_6] == pytest.approx([1.0] * 4, abs=1e-4)
    assert val["mode_spread"][MODE_SPREAD] == pytest.approx(35 / 15, abs=1e-4)
    assert val["mode_spread"][MODE_SPREAD_LATERAL] == pytest.approx(0.0, abs=1e-4)
    assert result["predictions"] == {"val": str(pred)}
    saved = json.loads((tmp_path / "out" / "result.json").read_text())
    assert saved["splits"]["val"]["metrics"] == val["metrics"]


def test_outside_results_are_kept_until_their_predictions_change(splits: dict[str, Path],
                                                                 tmp_path: Path) -> None:
    pred = _prediction_set(tmp_path / "pred", splits["val"])
    args = (str(tmp_path / "out"), [("val", str(splits["val"]), 0)], {"val": str(pred)},
            FEATURES)
    outside_eval_job(*args)
    path = tmp_path / "out" / "result.json"
    before = path.stat().st_mtime_ns
    outside_eval_job(*args)
    assert path.stat().st_mtime_ns == before
    _prediction_set(pred, splits["val"], scale=2.0)  # the same path, other forecasts
    again = outside_eval_job(*args)
    assert path.stat().st_mtime_ns != before
    assert again["splits"]["val"]["metrics"][MIN_FDE_6] == pytest.approx(2.0, abs=1e-4)


@pytest.mark.parametrize(("ids", "message"), [
    (["v/0", "v/1", "v/2"], r"predicts 3 scenarios, the val split has 4: 1 of its "
                            r"scenarios missing, e\.g\. v/3"),
    (["v/0", "v/1", "v/2", "v/9"], r"1 of its scenarios missing, e\.g\. v/3; 1 not in it, "
                                   r"e\.g\. v/9"),
    (["t/0", "t/1", "t/2", "t/3"], r"4 of its scenarios missing, e\.g\. v/0; 4 not in it"),
], ids=["one-missing", "one-foreign", "another-split"])
def test_a_prediction_set_of_other_scenarios_is_a_named_error(
        splits: dict[str, Path], tmp_path: Path, ids: list[str], message: str) -> None:
    pred = _prediction_set(tmp_path / "pred", splits["val"], ids=ids)
    with pytest.raises(PredictionShardError, match=message) as err:
        outside_eval_job(str(tmp_path / "out"), [("val", str(splits["val"]), 0)],
                         {"val": str(pred)}, FEATURES)
    assert str(pred) in str(err.value) and "expected exactly the val split's" in str(err.value)
    assert not (tmp_path / "out" / "result.json").exists()


def test_a_train_entry_is_checked_against_the_split_and_scored_on_the_fit_windows(
        splits: dict[str, Path], tmp_path: Path) -> None:
    fit = subset_shards(splits["train"], tmp_path / "fit", 3)
    # evenly spaced: windows 0, 3 and 6 of the seven
    assert split_scenario_ids(fit) == ["t/0", "t/3", "t/6"]
    pred = _prediction_set(tmp_path / "pred", splits["train"])
    result = outside_eval_job(str(tmp_path / "out"), [("train", str(fit), 0)],
                              {"train": str(pred)}, FEATURES, {"train": str(splits["train"])})
    assert result["splits"]["train"]["num_scenarios"] == 3
    assert result["splits"]["train"]["metrics"][MIN_FDE_6] == pytest.approx(1.0, abs=1e-4)
    # forecasts of the fit windows alone are not the train split's
    only_fit = _prediction_set(tmp_path / "only", fit)
    with pytest.raises(PredictionShardError, match="the train split has 7: 4 of its"):
        outside_eval_job(str(tmp_path / "out2"), [("train", str(fit), 0)],
                         {"train": str(only_fit)}, FEATURES, {"train": str(splits["train"])})


def _config(**fields: object) -> AblationConfig:
    return AblationConfig(**{"data": DataSpec(train="t", val="v"), "seeds": (0,),
                             "ensemble": EnsembleSpec(seeds=(0, 1), lrs=(1e-3,), members=2),
                             "member_numbers": (1, 2), "other_backbone": "", **fields})


@pytest.mark.parametrize(("rows", "message"), [
    ({"mlp": {"test": ["a"], "val": ["b"]}}, r"unknown split\(s\) \['test'\]"),
    ({"mlp": {"val": []}}, "expected a non-empty list"),
    ({"mlp": {"val": "a"}}, "expected a non-empty list"),
    ({"mlp": {"train": ["a"]}}, "no val entry"),
    ({"mlp": {"val": ["a", "b"], "train": ["c"]}}, "one per seed"),
    ({"mlp": {}}, "expected a row label"),
    ({"MLP!": {"val": ["a"]}, "mlp": {"val": ["b"]}}, "share the directory name 'mlp'"),
], ids=["test-without-test-split", "empty", "not-a-list", "no-val", "unequal-seeds",
        "no-splits", "same-directory"])
def test_outside_rows_config_errors(rows: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _config(outside_rows=rows)


def test_outside_rows_and_fit_check_config() -> None:
    cfg = _config(outside_rows={"MLP (x)": {"val": ["a", "b"], "train": ["c", "d"]}},
                  fit_check_scenarios=5)
    assert cfg.outside_rows == {"MLP (x)": {"val": ("a", "b"), "train": ("c", "d")}}
    assert _config().outside_rows == {} and _config().fit_check_scenarios == 0
    with pytest.raises(ConfigError, match="fit_check_scenarios=-1"):
        _config(fit_check_scenarios=-1)


def test_the_default_study_has_no_diagnosis_stages(tmp_path: Path) -> None:
    cfg = _config()
    text = ablation_pipeline(cfg, tmp_path).read_text()
    assert "diagnosis-" not in text and "fit-check" not in text and "outside" not in text
    assert diagnosis_stages(cfg, tmp_path, ["t3-baseline-s0"]) == []


def test_diagnosis_stages_of_outside_rows_and_the_fit_check(tmp_path: Path) -> None:
    cfg = _config(outside_rows={"MLP": {"val": ["pv0"], "train": ["pt0"]}},
                  fit_check_scenarios=5)
    stages = diagnosis_stages(cfg, tmp_path, ["t3-baseline-s0", "t3-goal-s0"])
    names = [s["name"] for s in stages]
    assert names == ["diagnosis-subset-train", "diagnosis-outside-mlp-s0",
                     "diagnosis-fit-baselines", "diagnosis-fit-{run}"]
    fit = str(tmp_path / "fit-check" / "train-5")
    assert stages[0]["run"][-3:] == ["5", "--out", fit]
    run = stages[1]["run"]
    assert run[run.index("--split", 5) + 1] == f"val={Path('v').resolve()}"
    assert f"train={fit}" in run and "train=pt0" in run
    assert run[-2:] == ["--ids-from", f"train={Path('t').resolve()}"]
    # only the diagnosis rows' runs (+ goal is none of them)
    assert stages[3]["sweep"] == {"run": ["t3-baseline-s0"]}


# ---------------------------------------------------------------------------------------------
# The fit check on a trained run, and `teachers ablate diagnose` end to end

TINY_BASE = {"num_threads": 1, "features": FEATURES,
             "model": {"backbone": "vectornet", "hidden_dim": 16, "num_heads": 2},
             "optim": {"epochs": 1, "batch_size": 8, "lr": 0.002}}


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[AblationConfig, Path, Path]:
    """A study whose one diagnosis run (baseline, seed 0) is trained (a tiny model, seconds)."""
    root = tmp_path_factory.mktemp("study")
    train = write_synthetic(root / "train", 32, 0)
    val = write_synthetic(root / "val", 12, 1)
    cfg = _config(data=DataSpec(train=str(train), val=str(val)), base=TINY_BASE)
    work = root / "work"
    runs, index = plan_runs(cfg, work, train.resolve(), val.resolve())
    run = next(r for r in runs if r.run_id == index[("t3-baseline", 0)])
    run_job(str(work / "runs" / run.run_id), run.values, 0, 0, [("val", str(val), 0)])
    return cfg, work, work / "runs" / run.run_id


def test_the_fit_check_scores_the_runs_checkpoint_on_the_fit_windows(
        study: tuple[AblationConfig, Path, Path], tmp_path: Path) -> None:
    cfg, _, run = study
    train, val = cfg.data.train, cfg.data.val
    fit = subset_shards(Path(train), tmp_path / "fit", 8)
    weights = (run / "best.pt").stat().st_mtime_ns
    out = tmp_path / "fit.json"
    result = fit_check_job(str(run), str(out), [("val", val, 0), ("train", str(fit), 0)])
    assert (run / "best.pt").stat().st_mtime_ns == weights  # nothing trained
    recorded = json.loads((run / "result.json").read_text())
    assert result["config_hash"] == recorded["config_hash"]
    assert result["splits"]["val"]["metrics"] == recorded["splits"]["val"]["metrics"]
    # the train windows are the 8 evenly spaced ones of 32: their errors on the whole split
    every = fit_check_job(str(run), str(tmp_path / "all.json"), [("val", val, 0),
                                                                  ("train", train, 0)])
    picked = np.linspace(0, 31, 8).round().astype(int)
    assert result["splits"]["train"]["num_scenarios"] == 8
    for key in (MIN_FDE_1, MIN_FDE_6):
        assert result["splits"]["train"]["windows"][key] == pytest.approx(
            np.asarray(every["splits"]["train"]["windows"][key])[picked].tolist())
    assert MODE_SPREAD in result["splits"]["train"]["mode_spread"]
    before = out.stat().st_mtime_ns
    fit_check_job(str(run), str(out), [("val", val, 0), ("train", str(fit), 0)])
    assert out.stat().st_mtime_ns == before  # kept: the same checkpoint and windows


def test_diagnose_evaluates_a_finished_study_and_trains_nothing(
        study: tuple[AblationConfig, Path, Path], tmp_path: Path) -> None:
    cfg, work, run = study
    train, val = Path(cfg.data.train), Path(cfg.data.val)
    pred_val = _prediction_set(tmp_path / "pred-val", val)
    pred_train = _prediction_set(tmp_path / "pred-train", train, scale=0.5)
    config = tmp_path / "study.yaml"
    config.write_text(yaml.safe_dump({
        "data": {"train": str(train), "val": str(val)}, "seeds": [0], "other_backbone": "",
        "ensemble": {"seeds": [0, 1], "lrs": [0.001], "members": 2}, "member_numbers": [1, 2],
        "base": TINY_BASE, "fit_check_scenarios": 8,
        "outside_rows": {"MLP": {"val": [str(pred_val)], "train": [str(pred_train)]}}}))
    weights = (run / "best.pt").stat().st_mtime_ns
    report = tmp_path / "RESULTS.md"
    args = ["ablate", "diagnose", str(config), "--workdir", str(work), "--jobs", "1",
            "--report", str(report), "--figure", str(tmp_path / "fig4.png")]
    done = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert done.exit_code == 0, done.output
    assert (run / "best.pt").stat().st_mtime_ns == weights
    assert "run-one" not in done.output and "ensemble-train" not in done.output
    text = report.read_text()
    assert "### Fit check: train against val" in text and "### Mode spread on val" in text
    fit_lines = text[text.index("### Fit check"):].splitlines()
    # the outside row: 0.5 m on train, 1 m on val (gap 0.5 m); 1.5 / 3 m at K=1
    assert "| MLP (outside: predictions) | 0.500 | 1.000 | 0.500 | 1.500 | 3.000 | 1.500 | 1 |" \
        in fit_lines
    assert any(line.startswith("| baseline | ") for line in fit_lines)
    assert any(line.startswith("| constant velocity | — | — | — | ") for line in fit_lines)
    assert "| MLP (outside: predictions) | 2.333 | 0.000 | 1 |" in text
    assert "Rows marked (outside: predictions)" in text
    # the report split is val here (no test split): the outside row is in Table 3
    table3 = text[text.index("## Table 3"):text.index("### Table 3")]
    assert "| MLP (outside: predictions) |" in table3
    again = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert again.exit_code == 0 and "up to date" in again.output
    assert "teachers ablate fit-check" not in again.output
