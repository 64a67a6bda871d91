import dataclasses
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from teachers.config import (
    OMIT_AT_DEFAULT,
    apply_overrides,
    build_dataclass,
    dataclass_to_dict,
    load_config_file,
)
from teachers.errors import ConfigError
from teachers.train.config import Matching, load_train_config, train_config_from_dict


def test_defaults_and_overrides() -> None:
    cfg = load_train_config(None, ["loss.temporal=true", "loss.matching=hungarian",
                                   "features.history_steps=10", "optim.lr=0.01"])
    assert cfg.loss.temporal and cfg.loss.matching is Matching.HUNGARIAN
    assert cfg.model.history_steps == 10 and cfg.features.history_steps == 10
    assert cfg.optim.lr == 0.01
    assert train_config_from_dict(cfg.to_dict()) == cfg


def test_matching_choices_are_the_losses_and_winner_parses() -> None:
    from teachers.losses.consistency import LOSS_MATCHINGS

    assert sorted(m.value for m in Matching) == sorted(LOSS_MATCHINGS)
    cfg = load_train_config(None, ["loss.temporal=true", "loss.matching=winner"])
    assert cfg.loss.matching is Matching.WINNER
    assert train_config_from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["loss.bogus=1"], "loss.bogus"),
        (["optim.lr=2.0"], "optim.lr"),
        (["optim.epochs=0"], "epochs"),
        (["loss.matching=sideways"], "sideways"),
        (["loss.temporal=yes please"], "true/false"),
        (["model.hidden_dim=4"], "hidden_dim"),
        (["device=tpu"], "tpu"),
        (["loss.temporal=true", "features.shift_steps=0"], "shift_steps"),
        (["no-equals-sign"], "key.sub=value"),
        (["loss.teacher_conf_scores=true"], "teacher_assignment=hungarian"),
        (["loss.temporal_beta_m=0"], "temporal_beta_m"),
        (["select_from_fraction=1.0"], r"select_from_fraction=1\.0: expected a number in \[0, 1\)"),
        (["select_from_fraction=-0.1"], "select_from_fraction"),
        (["loss.temporal_ramp_epochs=-1"], r"temporal_ramp_epochs=-1\.0: expected a finite"),
        (["loss.temporal_ramp_epochs=inf"], "temporal_ramp_epochs"),
    ],
    ids=["unknown-key", "lr-range", "epochs", "enum", "bool-type", "model-range", "device",
         "temporal-without-shift", "bad-override", "conf-scores-without-hungarian",
         "temporal-beta-zero", "select-from-one", "select-from-negative", "ramp-negative",
         "ramp-inf"],
)
def test_bad_configs_are_named(overrides: list[str], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        load_train_config(None, overrides)


@pytest.mark.parametrize("suffix", [".yaml", ".toml", ".json"])
def test_config_files(tmp_path: Path, suffix: str) -> None:
    text = {".yaml": "seed: 3\nloss:\n  spatial: true\n",
            ".toml": "seed = 3\n[loss]\nspatial = true\n",
            ".json": '{"seed": 3, "loss": {"spatial": true}}'}[suffix]
    path = tmp_path / f"c{suffix}"
    path.write_text(text)
    cfg = load_train_config(path, [])
    assert cfg.seed == 3 and cfg.loss.spatial


def test_bad_config_file(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config_file(path)
    (tmp_path / "c.ini").write_text("x")
    with pytest.raises(ConfigError, match="extension"):
        load_config_file(tmp_path / "c.ini")
    assert apply_overrides({"a": {"b": 1}}, ["a.b=2"]) == {"a": {"b": 2}}


@pytest.mark.parametrize("old, new, expected", [
    ({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 2}}, []),
    ({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 3}}, ["b.c"]),
    # a field added since (the run's config lacks it) and one removed
    ({"model": {"x": 1}}, {"model": {"x": 1, "kinematic_prior_m": 0.0}},
     ["model.kinematic_prior_m"]),
    ({"z": 1, "a": {"q": 0}}, {"a": {"q": 0}}, ["z"]),
])
def test_differing_keys_hand_worked(old, new, expected) -> None:
    from teachers.config import differing_keys

    assert differing_keys(old, new) == expected


@dataclasses.dataclass(frozen=True)
class _Inner:
    old: int = 1
    added: float = dataclasses.field(default=2.0, metadata=OMIT_AT_DEFAULT)


@dataclasses.dataclass(frozen=True)
class _Outer:
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    flag: bool = dataclasses.field(default=False, metadata=OMIT_AT_DEFAULT)


@pytest.mark.parametrize(("values", "expected"), [
    ({}, {"inner": {"old": 1}}),
    ({"flag": True}, {"inner": {"old": 1}, "flag": True}),
    ({"inner": {"added": 3.0}}, {"inner": {"old": 1, "added": 3.0}}),
    ({"inner": {"old": 5, "added": 2.0}}, {"inner": {"old": 5}}),
], ids=["defaults", "flag-set", "nested-set", "set-to-its-default"])
def test_fields_marked_omit_at_default_leave_the_dict_at_their_default(values, expected) -> None:
    # a field added later leaves the dict (and so the config hash) of older configs as it was
    cfg = build_dataclass(_Outer, values)
    assert dataclass_to_dict(cfg) == expected
    assert build_dataclass(_Outer, dataclass_to_dict(cfg)) == cfg


def test_teacher_assignment_leaves_the_dict_at_its_default() -> None:
    """Runs trained before ``loss.teacher_assignment`` existed keep their config dict."""
    default = load_train_config(None, [])
    assert default.loss.teacher_assignment.value == "wta"
    assert "teacher_assignment" not in default.to_dict()["loss"]
    assert "teacher_conf_scores" not in default.to_dict()["loss"]
    assert "temporal_beta_m" not in default.to_dict()["loss"]
    assert "temporal_ramp_epochs" not in default.to_dict()["loss"]
    ramp = load_train_config(None, ["loss.temporal=true", "loss.temporal_ramp_epochs=6"])
    assert ramp.to_dict()["loss"]["temporal_ramp_epochs"] == 6.0
    assert train_config_from_dict(ramp.to_dict()) == ramp
    small = load_train_config(None, ["loss.temporal=true", "loss.temporal_beta_m=0.1"])
    assert small.to_dict()["loss"]["temporal_beta_m"] == 0.1
    assert train_config_from_dict(small.to_dict()) == small
    hung = load_train_config(None, ["loss.teacher_assignment=hungarian"])
    assert hung.to_dict()["loss"]["teacher_assignment"] == "hungarian"
    assert train_config_from_dict(hung.to_dict()) == hung


@pytest.mark.parametrize(("fraction", "epochs", "first"),
                         [(0.0, 7, 0), (0.5, 24, 12), (0.5, 5, 2), (0.9, 10, 9), (0.25, 3, 0)])
def test_first_selectable_epoch_by_hand(fraction: float, epochs: int, first: int) -> None:
    cfg = load_train_config(None, [f"select_from_fraction={fraction}", f"optim.epochs={epochs}"])
    assert cfg.first_selectable_epoch == first


def test_select_from_fraction_leaves_the_dict_at_its_default() -> None:
    assert "select_from_fraction" not in load_train_config(None, []).to_dict()
    late = load_train_config(None, ["select_from_fraction=0.5"])
    assert late.to_dict()["select_from_fraction"] == 0.5
    assert train_config_from_dict(late.to_dict()) == late


@pytest.mark.parametrize(
    ("progress", "ramp", "want"),
    [(0.0, 0.0, 1.0), (3.0, 0.0, 1.0), (0.0, 6.0, 0.0), (1.5, 6.0, 0.25), (6.0, 6.0, 1.0),
     (20.0, 6.0, 1.0), (0.5, 0.5, 1.0), (-1.0, 2.0, 0.0)],
)
def test_consistency_ramp_table(progress: float, ramp: float, want: float) -> None:
    from teachers.train.config import consistency_ramp

    assert consistency_ramp(progress, ramp) == pytest.approx(want, abs=1e-12)


@given(st.floats(0, 100), st.floats(0, 100), st.floats(0, 100))
def test_consistency_ramp_is_monotone_and_in_unit_range(a: float, b: float, ramp: float) -> None:
    from teachers.train.config import consistency_ramp

    lo, hi = sorted((a, b))
    assert 0.0 <= consistency_ramp(lo, ramp) <= consistency_ramp(hi, ramp) <= 1.0
