"""Where models run: members spread over the visible GPUs, and CUDA mixed precision.

``device="cuda"`` (no index) means every visible GPU: members (or batched groups of members)
take ``cuda:0 .. cuda:n-1`` round robin, in member order, instead of all landing on
``cuda:0``. An explicit ``cuda:N`` or ``cpu`` puts every member there. Mixed precision is an
option for CUDA only (bfloat16 autocast, no loss scaling needed); on the CPU it is a no-op, so
CPU numerics never change.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from teachers.errors import ConfigError

__all__ = ["autocast", "member_devices"]


def member_devices(device: str, count: int, cuda_count: int | None = None) -> list[str]:
    """The device of each of ``count`` members (or batched groups), in order.

    Args:
        device: ``cpu``, ``cuda`` (every visible GPU, round robin) or ``cuda:N``.
        count: Members (or groups) to place.
        cuda_count: Visible GPUs; None asks :func:`torch.cuda.device_count` (tests pass it).

    Returns:
        ``count`` device strings: ``cuda:i`` for ``i = member % cuda_count`` when ``device`` is
        ``cuda``, else ``device`` for every member.

    Raises:
        ConfigError: A CUDA device is asked for and none is visible, or ``cuda:N`` names a GPU
            that is not there.
    """
    if not device.startswith("cuda"):
        return [device] * count
    visible = torch.cuda.device_count() if cuda_count is None else cuda_count
    if visible < 1:
        raise ConfigError(f"device {device!r} requested but no CUDA device is visible")
    if device == "cuda":
        return [f"cuda:{i % visible}" for i in range(count)]
    index = device.partition(":")[2]
    if not index.isdigit() or int(index) >= visible:
        raise ConfigError(f"device {device!r}: expected cuda or cuda:N with N < {visible} "
                          "(the visible GPUs)")
    return [device] * count


@contextlib.contextmanager
def autocast(device: torch.device | str, enabled: bool) -> Iterator[None]:
    """bfloat16 autocast on a CUDA ``device`` when ``enabled``; nothing otherwise (the CPU).

    Callers cast what leaves the region (trajectories, scores) back to float32.
    """
    if enabled and torch.device(device).type == "cuda":
        with torch.autocast("cuda", dtype=torch.bfloat16):
            yield
    else:
        yield
