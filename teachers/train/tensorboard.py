"""TensorBoard event files of a training run (``log_tensorboard: true``).

One scalar per metrics row key (``train_*``, ``val_*``, ``lr``) per finished epoch, step = the
epoch, written by ``tensorboardX`` (protobuf-only; TensorBoard's own package would need a
protobuf that commonroad-io's pin excludes) to ``RUN/tensorboard/``. Event files carry wall
times and host names, so unlike ``metrics.csv`` they differ between runs of the same seed; a
resumed run appends a new event file. View with ``tensorboard --logdir RUN/tensorboard``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from teachers.errors import ConfigError

#: Sub-directory of the run directory holding the event files.
TENSORBOARD_DIR = "tensorboard"


class EpochScalars:
    """Writes each finished epoch's numeric metrics as TensorBoard scalars."""

    def __init__(self, run_dir: Path) -> None:
        try:
            from tensorboardX import SummaryWriter
        except ImportError as err:
            raise ConfigError("log_tensorboard is on but tensorboardX is not installed: pip "
                              "install 'teachers[tensorboard]' (or tensorboardX)") from err
        self._writer = SummaryWriter(str(run_dir / TENSORBOARD_DIR))

    def add(self, row: dict[str, Any]) -> None:
        """Add one metrics row (``epoch`` is the step; non-numeric values are skipped)."""
        epoch = int(row["epoch"])
        for key, value in row.items():
            if key != "epoch" and isinstance(value, int | float):
                self._writer.add_scalar(key, float(value), epoch)
        self._writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self._writer.close()
