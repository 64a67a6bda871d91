from __future__ import annotations

import pytest

from teachers.errors import ConfigError
from teachers.parallel import Backend, ParallelConfig, run_parallel


def _square(x: int) -> int:
    if x < 0:
        raise ConfigError(f"job {x}: negative")
    return x * x


@pytest.mark.parametrize("backend", [Backend.SERIAL, Backend.LOKY])
@pytest.mark.parametrize("description", [None, "squares"])
def test_results_in_job_order(backend: Backend, description: str | None) -> None:
    jobs = [(x,) for x in (3, 1, 4, 1, 5)]
    got = run_parallel(_square, jobs, ParallelConfig(backend, n_jobs=2), description)
    assert got == [9, 1, 16, 1, 25]


@pytest.mark.parametrize("backend", [Backend.SERIAL, Backend.LOKY])
def test_a_job_error_keeps_its_type(backend: Backend) -> None:
    with pytest.raises(ConfigError, match="job -2: negative"):
        run_parallel(_square, [(1,), (-2,), (3,)], ParallelConfig(backend, n_jobs=2), "squares")
