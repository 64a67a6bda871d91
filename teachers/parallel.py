"""One way to fan work out: joblib, with its local, Dask and Ray backends.

Stages that run independent jobs (ensemble members, cluster shards) call :func:`run_parallel`
with a :class:`ParallelConfig`; the same code runs on a laptop (``loky`` processes, the
default), on a Dask cluster (``dask``, via ``dask.distributed.Client(scheduler)``) or on Ray
(``ray``, joblib's ray backend). Results come back in the order of the jobs, whatever order
they finish in, so outputs do not depend on the backend.
"""

from __future__ import annotations

import contextlib
import enum
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import joblib

from teachers.errors import ConfigError
from teachers.progress import track

R = TypeVar("R")


class Backend(enum.Enum):
    """Where jobs run."""

    SERIAL = "serial"
    LOKY = "loky"
    DASK = "dask"
    RAY = "ray"


@dataclass(frozen=True)
class ParallelConfig:
    """How to run independent jobs.

    Attributes:
        backend: serial (in this process), loky (local processes), dask or ray.
        n_jobs: Concurrent jobs for loky (-1: one per core); ignored by serial.
        scheduler: Address of a running Dask scheduler (``tcp://host:port``); empty for a
            local cluster started on demand (dask) or a local Ray instance (ray).
    """

    backend: Backend = Backend.LOKY
    n_jobs: int = 1
    scheduler: str = ""

    def __post_init__(self) -> None:
        if self.n_jobs == 0 or self.n_jobs < -1:
            raise ConfigError(f"n_jobs={self.n_jobs}: expected -1 or a positive count")
        if self.scheduler and self.backend is not Backend.DASK:
            raise ConfigError("a scheduler address needs backend dask")


@contextlib.contextmanager
def _backend(cfg: ParallelConfig) -> Iterator[None]:
    if cfg.backend is Backend.DASK:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as err:
            raise ConfigError("backend dask needs dask.distributed: pip install "
                              "'teachers[cluster]'") from err
        cluster = None if cfg.scheduler else LocalCluster(
            n_workers=cfg.n_jobs if cfg.n_jobs > 0 else os.cpu_count() or 1,
            threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cfg.scheduler or cluster)
        try:
            # parallel_config, not the older parallel_backend that joblib advises against.
            with joblib.parallel_config(backend="dask"):
                yield
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    elif cfg.backend is Backend.RAY:
        try:
            import ray
            from ray.util.joblib import register_ray
        except ImportError as err:
            raise ConfigError("backend ray needs ray: pip install 'teachers[cluster]'") from err
        register_ray()
        started = not ray.is_initialized()
        if started:
            ray.init(include_dashboard=False)
        try:
            with joblib.parallel_config(backend="ray"):
                yield
        finally:
            if started:
                ray.shutdown()
    else:
        yield


def run_parallel(fn: Callable[..., R], jobs: Sequence[tuple[Any, ...]],
                 cfg: ParallelConfig, description: str | None = None) -> list[R]:
    """Run ``fn(*job)`` for every job and return the results in job order.

    With ``description``, a progress bar counts finished jobs (serial and loky backends; on
    Dask and Ray their dashboards show progress).

    Errors raised by a job propagate (the first one, with its original type).
    """
    def shown(results: Iterable[R]) -> list[R]:
        if description is None:
            return list(results)
        return list(track(results, description, total=len(jobs)))

    if cfg.backend is Backend.SERIAL or len(jobs) <= 1 and cfg.backend is Backend.LOKY:
        return shown(fn(*job) for job in jobs)
    with _backend(cfg):
        if cfg.backend is Backend.LOKY:
            ordered = joblib.Parallel(n_jobs=cfg.n_jobs, backend="loky", return_as="generator")
            return shown(ordered(joblib.delayed(fn)(*job) for job in jobs))
        parallel = joblib.Parallel(n_jobs=-1)
        return list(parallel(joblib.delayed(fn)(*job) for job in jobs))
