from pathlib import Path

import numpy as np
import pytest

from teachers.data.formats.shards import ShardSetSpec, write_scenario_shards
from teachers.data.sources.synthetic import straight_road_scenario

TINY = [
    "model.hidden_dim=16", "model.num_heads=2", "model.grid_channels=8",
    "model.grid_extent_m=16.0", "model.voxel_size_m=4.0", "features.max_agents=4",
    "features.max_lanes=8", "optim.batch_size=8", "optim.epochs=2", "num_threads=1",
]


def write_synthetic(out: Path, count: int, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    scenarios = [
        straight_road_scenario(f"syn{seed}/{i}", num_agents=int(rng.integers(1, 4)),
                               speed_mps=float(rng.uniform(3, 15)),
                               heading_rad=float(rng.uniform(-3, 3)), seed=seed * 1000 + i)
        for i in range(count)
    ]
    write_scenario_shards(scenarios, out, ShardSetSpec("scenarios", {"seed": seed}, {}, 16))
    return out


@pytest.fixture(scope="session")
def synthetic_shards(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("synthetic")
    return write_synthetic(root / "train", 32, 0), write_synthetic(root / "val", 12, 1)
