"""The in-process cache of scenarios and feature stores that a study's workers keep."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from teachers.ablate.jobs import _evaluate_model, split_scenarios, split_store
from teachers.data.view import store_cache
from teachers.data.view.features import FeatureConfig
from teachers.train.config import load_train_config
from teachers.train.loop import load_store, train
from tests.train.conftest import TINY, write_synthetic


def test_off_builds_every_time_and_on_keeps_one_object() -> None:
    calls = []

    def build() -> list[int]:
        calls.append(1)
        return [len(calls)]

    assert store_cache.cached("k", build) == [1] and store_cache.cached("k", build) == [2]
    store_cache.enable()
    first = store_cache.cached("k", build)
    assert store_cache.cached("k", build) is first and len(calls) == 3
    assert store_cache.cached("other", build) == [4]
    store_cache.enable(False)
    assert not store_cache.enabled() and store_cache.cached("k", build) == [5]


def test_least_recently_used_entries_go_first() -> None:
    store_cache.enable()
    for i in range(store_cache.MAX_ENTRIES):
        store_cache.cached(i, lambda i=i: [i])
    store_cache.cached(0, lambda: ["rebuilt"])  # a hit: 0 is now the most recent
    store_cache.cached("new", lambda: [])  # evicts 1, the least recent
    assert store_cache.cached(0, lambda: ["rebuilt"]) == [0]
    assert store_cache.cached(1, lambda: ["rebuilt"]) == ["rebuilt"]


def test_cached_stores_and_scenarios_are_read_only(tmp_path: Path) -> None:
    shards = write_synthetic(tmp_path / "s", 6, 0)
    store_cache.enable()
    scenarios = split_scenarios(str(shards), 0)
    store = split_store(str(shards), 0, FeatureConfig(), scenarios)
    with pytest.raises(ValueError, match="read-only"):
        store.arrays["agent_xy_m"][0, 0, 0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        scenarios[0].xy_m[0, 0, 0] = 1.0
    assert split_scenarios(str(shards), 0) is scenarios
    assert split_store(str(shards), 0, FeatureConfig(), scenarios) is store
    # another limit, another feature config: other objects
    assert split_scenarios(str(shards), 3) is not scenarios
    assert split_store(str(shards), 0, FeatureConfig(shift_steps=2), scenarios) is not store


def test_a_set_remade_at_the_same_path_is_read_again(tmp_path: Path) -> None:
    cfg = load_train_config(None, TINY)
    path = tmp_path / "s"
    write_synthetic(path, 6, 0)
    store_cache.enable()
    first = load_store(str(path), cfg, 0)
    assert load_store(str(path), cfg, 0) is first
    shutil.rmtree(path)
    write_synthetic(path, 5, 1)  # other scenarios: another manifest digest
    again = load_store(str(path), cfg, 0)
    assert again is not first and len(again.scenario_ids) == 5


def test_evaluation_and_training_give_the_same_bytes_with_the_cache(tmp_path: Path) -> None:
    train_dir = write_synthetic(tmp_path / "train", 16, 0)
    val_dir = write_synthetic(tmp_path / "val", 8, 1)
    test_dir = write_synthetic(tmp_path / "test", 8, 2)
    runs = {}
    for on in (False, True, True):  # the second cached pass reads what the first kept
        store_cache.enable(on)
        out = tmp_path / f"run-{len(runs)}"
        cfg = load_train_config(None, [*TINY, "optim.epochs=1", f"data.train={train_dir}",
                                       f"data.val={val_dir}"])
        train(cfg, out)
        splits = [("val", str(val_dir), 0), ("test", str(test_dir), 0)]
        result = _evaluate_model(out / "best.pt", splits, 2, 4, "val")
        runs[len(runs)] = ((out / "best.pt").read_bytes()[-4096:],
                           (out / "metrics.csv").read_text(), json.dumps(result, sort_keys=True))
    assert runs[0][1:] == runs[1][1:] == runs[2][1:]
    assert np.isfinite(json.loads(runs[0][2])["inconsistency"]["1"])


def test_the_byte_cap_drops_the_oldest_and_keeps_nothing_larger(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(store_cache, "MAX_BYTES", 1000)
    store_cache.enable()
    a = store_cache.cached("a", lambda: np.zeros(60))  # 480 bytes
    store_cache.cached("b", lambda: [np.zeros(60)])
    assert store_cache.cached("a", lambda: np.ones(1)) is a  # 960 bytes kept: both
    store_cache.cached("c", lambda: {"x": np.zeros(60)})  # 1440: "b", the least recent, goes
    assert store_cache.cached("b", lambda: "rebuilt") == "rebuilt"
    big = store_cache.cached("big", lambda: np.zeros(200))
    assert not big.flags.writeable
    assert store_cache.cached("big", lambda: "rebuilt") == "rebuilt"


@pytest.mark.parametrize("before", [None, "0"])
def test_the_study_starts_its_workers_with_the_cache_on_and_restores_the_environment(
        monkeypatch: pytest.MonkeyPatch, before: str | None) -> None:
    from teachers.ablate.stages import _store_cache_in_workers  # noqa: PLC0415

    if before is None:
        monkeypatch.delenv(store_cache.ENV_VAR, raising=False)
    else:
        monkeypatch.setenv(store_cache.ENV_VAR, before)
    with _store_cache_in_workers():
        assert os.environ[store_cache.ENV_VAR] == "1"
    assert os.environ.get(store_cache.ENV_VAR) == before
