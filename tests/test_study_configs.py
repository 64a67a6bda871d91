"""The study base files equal the NGSIM ablation's rows they stand for, field by field.

``model.constant_velocity_offsets``, ``model.constant_velocity_steps`` and
``select_from_fraction`` are options a study sets on its runs itself where it needs them
(pipelines/studies/cv-offsets.yaml, tc-weight.yaml, cv-steps.yaml), so they are taken from the
ablation's row here.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from teachers.ablate.config import load_ablation_config
from teachers.ablate.plan import plan_runs
from teachers.train.config import load_train_config, train_config_from_dict

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ["model.use_goal=false", "model.use_refinement=false",
            "model.goal_anchored_completion=false"]


def _without_run_fields(values: dict) -> dict:
    values = copy.deepcopy(values)
    values.pop("seed")
    values.pop("data")
    return values


@pytest.mark.parametrize(("recipe", "overrides"), [("t3-goal-ref", []),
                                                    ("t3-baseline", BASELINE),
                                                    # pipelines/studies/tc-weight.yaml at
                                                    # weight 1
                                                    ("t3-temporal", ["loss.temporal=true"])])
def test_e24_base_is_the_ablation_row(recipe: str, overrides: list[str]) -> None:
    cfg = load_ablation_config(ROOT / "pipelines/ablations/ngsim.yaml")
    runs, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    row = next(r for r in runs if r.run_id == index[(recipe, 0)])
    want = train_config_from_dict(copy.deepcopy(row.values)).to_dict()
    # the options the studies set on every run themselves (pipelines/studies/cv-offsets.yaml,
    # cv-steps.yaml, lane-points.yaml; the checkpoint-selection window), taken from the row
    offsets = want["model"].get("constant_velocity_offsets", False)
    steps = want["model"].get("constant_velocity_steps", 1)
    window = want.get("select_from_fraction", 0.0)
    points = want["model"]["lane_points"]
    assert want["features"]["lane_points"] == points
    got = load_train_config(ROOT / "pipelines/studies/ngsim-e24-goal-ref.yaml",
                            [*overrides, f"model.constant_velocity_offsets={str(offsets).lower()}",
                             f"model.constant_velocity_steps={steps}",
                             f"select_from_fraction={window}", f"model.lane_points={points}",
                             f"features.lane_points={points}"]).to_dict()
    assert _without_run_fields(got) == _without_run_fields(want)
