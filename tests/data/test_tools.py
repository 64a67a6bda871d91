from pathlib import Path

import numpy as np
from click.testing import CliRunner
from matplotlib.image import imread

from teachers.cli.main import cli
from teachers.data.formats.predictions import Predictions
from teachers.data.formats.predictions_arrow import write_prediction_shard
from teachers.data.formats.shards import ShardSetSpec, load_scenarios, write_scenario_shards
from teachers.data.formats.targets import TeacherTargets
from teachers.data.formats.targets_arrow import write_targets
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig


def _shards(tmp_path: Path) -> Path:
    scenarios = [straight_road_scenario(f"s/{i}", num_agents=3, seed=i) for i in range(3)]
    write_scenario_shards(scenarios, tmp_path / "set", ShardSetSpec("scenarios", {}, {}, 10))
    return tmp_path / "set"


def _non_trivial_png(path: Path) -> None:
    image = imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 300
    assert image[..., :3].std() > 0.05  # not a blank canvas
    assert len(np.unique(image[..., :3].reshape(-1, 3), axis=0)) > 20


def test_inspect_prints_counts(tmp_path: Path) -> None:
    shards = _shards(tmp_path)
    result = CliRunner().invoke(cli, ["data", "inspect", str(shards)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "3 scenarios" in result.output and "agents_per_scenario" in result.output
    result = CliRunner().invoke(cli, ["data", "inspect", str(shards), "--json"])
    assert '"num_scenarios": 3' in result.output


def test_plots_are_produced_and_non_trivial(tmp_path: Path) -> None:
    shards = _shards(tmp_path)
    out = tmp_path / "scenario.png"
    result = CliRunner().invoke(cli, ["data", "plot", "s/1", "--shards", str(shards), "--out",
                                      str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    _non_trivial_png(out)

    scenarios = load_scenarios(shards)
    store = build_feature_store(scenarios, FeatureConfig())
    ids = store.scenario_ids
    rng = np.random.default_rng(0)
    future = store.arrays["future_xy_m"]
    for member in ("m0", "m1"):
        pred = future[:, None] + rng.normal(scale=1.0, size=(3, 6, 30, 2))
        probs = np.full((3, 6), 1 / 6)
        write_prediction_shard(tmp_path / "pred" / member / "shard-00000.parquet",
                               Predictions(member, ids, pred.astype(np.float32), probs,
                                                 store.arrays["origin_xy_m"],
                                                 store.arrays["rotation_rad"]))
        spec = ShardSetSpec("predictions", {"m": member}, {}, 10)
        from teachers.data.formats.shards import atomic_write_json
        atomic_write_json(tmp_path / "pred" / member / "manifest.json",
                          {**spec.header(), "shards": [{"name": "shard-00000.parquet",
                                                          "num_rows": 3 * 6}]})
    conf = np.array([[0.5, 0.3, 0.2]] * 3)
    write_targets(tmp_path / "targets.parquet",
                  TeacherTargets(ids, future[:, None].repeat(3, 1), conf, np.ones((3, 3), bool)))
    out = tmp_path / "teachers.png"
    result = CliRunner().invoke(cli, ["plot", "s/1", "--shards", str(shards), "--predictions",
                                      str(tmp_path / "pred"), "--targets",
                                      str(tmp_path / "targets.parquet"), "--out", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    _non_trivial_png(out)
