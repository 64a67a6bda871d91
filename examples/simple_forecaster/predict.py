r"""A trained run's forecasts of a split, written for ``teachers predictions import``.

    python -m examples.simple_forecaster.predict --run runs/examples/sf/without-s0 \
        --shards runs/ablate-ngsim/data/train-full --out runs/examples/sf/train-s0.parquet
    teachers predictions import runs/examples/sf/train-s0.parquet --format plain \
        --shards runs/ablate-ngsim/data/train-full --out runs/examples/sf/pred --member-id s0

The file is docs/BYO.md's plain layout, one row per (scenario, mode), K = 6 modes::

    scenario_id   string
    mode          int32          0 .. K-1
    probability   float64        softmax of the scores; sums to 1 per scenario
    trajectory_x  list<float64>  T positions, metres
    trajectory_y  list<float64>
    frame         string         "world" (default: the scenario shards' frame, as any model
                                 would write it) or "focal" (the frame the model predicts in)

The model predicts in the focal frame of ``data.focal_frame``, which is the frame the import
stores, so ``--frame focal`` moves nothing and ``--frame world`` is moved back there by the
import. The file's metadata records what made it (``examples.simple_forecaster.key``: the
checkpoint's and the shard set's sha256, the frame, the inputs); a second call with the same
key leaves the file as it is.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from examples.simple_forecaster.data import InputConfig, load_inputs
from examples.simple_forecaster.model import ModelConfig, SimpleForecaster
from examples.simple_forecaster.train import predict
from teachers.data.formats.shards import atomic_write_parquet, file_sha256, set_digest
from teachers.data.view.features import to_source
from teachers.errors import InputFormatError, InvalidValueError

FRAMES = ("world", "focal")
#: Parquet metadata key of what made a file (see the module docstring).
KEY = b"examples.simple_forecaster.key"


def load_run(run: Path) -> tuple[SimpleForecaster, InputConfig]:
    """The model of a run directory (``best.pt``) and the inputs it was trained on.

    Raises:
        InputFormatError: ``run`` has no ``best.pt`` or ``result.json``.
    """
    for name in ("best.pt", "result.json"):
        if not (run / name).is_file():
            raise InputFormatError(f"{run}: no {name}; expected a finished run of "
                                   "examples.simple_forecaster.train")
    state = torch.load(run / "best.pt", weights_only=True)
    model = SimpleForecaster(ModelConfig(**state["model_config"]))
    model.load_state_dict(state["model"])
    inputs = json.loads((run / "result.json").read_text())["inputs"]
    return model, InputConfig(**inputs)


def focal_to_world(pred_xy_m: np.ndarray, origin_xy_m: np.ndarray,
                   rotation_rad: np.ndarray) -> np.ndarray:
    """Focal-frame forecasts ``[S, K, T, 2]`` into the world frame (same shape, float64).

    Args:
        pred_xy_m: ``[S, K, T, 2]`` metres, each scenario in its focal frame.
        origin_xy_m: ``[S, 2]`` the frames' origins, world frame, metres.
        rotation_rad: ``[S]`` the frames' rotations.
    """
    out = np.empty(pred_xy_m.shape, np.float64)
    for i in range(len(pred_xy_m)):
        out[i] = to_source(pred_xy_m[i].astype(np.float64), origin_xy_m[i],
                           float(rotation_rad[i]))
    return out


def plain_table(scenario_ids: list[str], pred_xy_m: np.ndarray, probs: np.ndarray,
                frame: str) -> pa.Table:
    """The plain layout of ``S`` scenarios' forecasts: ``S * K`` rows, scenario-major.

    Args:
        scenario_ids: ``S`` ids.
        pred_xy_m: ``[S, K, T, 2]`` metres, in ``frame``.
        probs: ``[S, K]`` mode probabilities.
        frame: ``"world"`` or ``"focal"``.

    Raises:
        InvalidValueError: An unknown frame, or shapes that do not agree.
    """
    if frame not in FRAMES:
        raise InvalidValueError(f"frame {frame!r}: expected one of {list(FRAMES)}")
    s, k, t, _ = pred_xy_m.shape
    if probs.shape != (s, k) or len(scenario_ids) != s:
        raise InvalidValueError(f"{len(scenario_ids)} ids, pred_xy {pred_xy_m.shape}, probs "
                                f"{probs.shape}: expected S ids, [S, K, T, 2] and [S, K]")
    flat = np.asarray(pred_xy_m, np.float64).reshape(s * k, t, 2)

    def steps(values: np.ndarray) -> pa.Array:
        return pa.ListArray.from_arrays(pa.array(np.arange(0, s * k * t + 1, t, dtype=np.int32)),
                                        pa.array(values.reshape(-1)))

    return pa.table({
        "scenario_id": pa.array(np.repeat(np.asarray(scenario_ids, dtype=object), k),
                                pa.string()),
        "mode": pa.array(np.tile(np.arange(k, dtype=np.int32), s)),
        "probability": pa.array(np.asarray(probs, np.float64).reshape(-1)),
        "trajectory_x": steps(flat[..., 0]),
        "trajectory_y": steps(flat[..., 1]),
        "frame": pa.array([frame] * (s * k), pa.string()),
    })


def dump_key(run: Path, shards: Path, frame: str, inputs: InputConfig) -> str:
    """What a dump is made from, as canonical JSON (the file's :data:`KEY` metadata)."""
    return json.dumps({"checkpoint_sha256": file_sha256(run / "best.pt"),
                       "shards_sha256": set_digest(shards), "frame": frame,
                       "inputs": asdict(inputs)}, sort_keys=True)


def dump_predictions(run: Path, shards: Path, out: Path, frame: str = "world",
                     cache_dir: Path | None = None) -> bool:
    """Write ``run``'s forecasts of every scenario of ``shards`` to ``out`` (plain layout).

    Args:
        run: A finished run directory of ``examples.simple_forecaster.train``.
        shards: The scenario shard set to forecast (every scenario, in shard order).
        out: The Parquet file to write (atomically).
        frame: ``"world"`` or ``"focal"`` (see the module docstring).
        cache_dir: Where ``data.load_inputs`` caches the built inputs, or None.

    Returns:
        True where the file was written now, False where it was there with the same key.
    """
    model, inputs_cfg = load_run(run)
    key = dump_key(run, shards, frame, inputs_cfg)
    if out.is_file():
        metadata = pq.read_schema(out).metadata or {}
        if metadata.get(KEY) == key.encode():
            return False
    torch.set_num_threads(1)
    inputs = load_inputs(shards, inputs_cfg, cache_dir)
    pred_xy, probs = predict(model, inputs)
    if frame == "world":
        pred_xy = focal_to_world(pred_xy, inputs.origin_xy_m, inputs.rotation_rad)
    table = plain_table(inputs.scenario_ids, pred_xy, probs, frame)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_parquet(out, table.replace_schema_metadata({KEY: key}))
    return True


def main(argv: list[str] | None = None) -> None:
    """Run :func:`dump_predictions` from the command line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a finished run directory")
    p.add_argument("--shards", type=Path, required=True, help="the scenario shard set")
    p.add_argument("--out", type=Path, required=True, help="the Parquet file to write")
    p.add_argument("--frame", choices=FRAMES, default="world")
    p.add_argument("--cache-dir", type=Path, default=Path("runs/examples/simple-forecaster/cache"))
    a = p.parse_args(argv)
    written = dump_predictions(a.run, a.shards, a.out, a.frame, a.cache_dir)
    print(f"{'wrote' if written else 'kept (same run, shards and frame)'} {a.out}")


if __name__ == "__main__":
    main()
