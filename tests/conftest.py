"""Shared fixtures: paths of the real data in ../shared/data (never copied into the repo)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")


@pytest.fixture(autouse=True, scope="session")
def _private_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Caches the tests write (the CommonRoad file analysis) go to a temporary directory."""
    os.environ["TEACHERS_CACHE_DIR"] = str(tmp_path_factory.mktemp("teachers-cache"))



@pytest.fixture(autouse=True)
def _store_cache_off() -> Any:
    """A study job run in-process turns the store cache on: off again after every test."""
    from teachers.data.view import store_cache

    yield
    store_cache.enable(False)


REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO_ROOT / ".." / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The ../shared/data directory beside the repository."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"{SHARED_DATA} is missing: the real-data fixtures live in ../shared/data")
    return SHARED_DATA


@pytest.fixture(scope="session")
def av2_sample_dir(shared_data: Path) -> Path:
    """The one-scenario Argoverse 2 sample (scenario parquet + log map JSON)."""
    return shared_data / "av2-sample"


@pytest.fixture(scope="session")
def ngsim_dir(shared_data: Path) -> Path:
    """The NGSIM recordings converted to CommonRoad XML 2018b."""
    return shared_data / "ngsim-commonroad"


@pytest.fixture(scope="session")
def pipeline_inputs(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The tiny pipeline of :func:`tests.faults.conftest.build_pipeline_inputs`, once a session."""
    from tests.faults.conftest import build_pipeline_inputs

    return build_pipeline_inputs(tmp_path_factory)


@pytest.fixture
def autocast_calls(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """``enabled`` of every :func:`autocast` region the training objective enters, in order.

    Wraps (does not replace) ``teachers.train.objective.autocast``, so numerics are unchanged.
    """
    import contextlib  # noqa: PLC0415 - only this fixture needs it

    import teachers.train.objective as objective_module  # noqa: PLC0415

    calls: list[bool] = []
    real = objective_module.autocast

    @contextlib.contextmanager
    def recording(device: Any, enabled: bool) -> Any:
        calls.append(enabled)
        with real(device, enabled):
            yield

    monkeypatch.setattr(objective_module, "autocast", recording)
    return calls
