import pytest
import torch

from teachers.errors import ConfigError
from teachers.models.config import ModelConfig
from teachers.models.devices import autocast, member_devices
from teachers.models.misc import MISCModel
from teachers.models.testing import make_synthetic_batch
from teachers.train.config import LossConfig
from teachers.train.objective import MISCObjective


@pytest.mark.parametrize(
    ("device", "count", "visible", "expected"),
    [
        ("cpu", 3, 0, ["cpu"] * 3),
        ("cuda", 5, 2, ["cuda:0", "cuda:1", "cuda:0", "cuda:1", "cuda:0"]),
        ("cuda", 2, 4, ["cuda:0", "cuda:1"]),
        ("cuda", 3, 1, ["cuda:0"] * 3),
        ("cuda:1", 2, 2, ["cuda:1", "cuda:1"]),
    ],
    ids=["cpu", "round-robin", "fewer-members", "one-gpu", "pinned"],
)
def test_member_devices(device: str, count: int, visible: int, expected: list[str]) -> None:
    assert member_devices(device, count, cuda_count=visible) == expected


@pytest.mark.parametrize(("device", "visible", "match"),
                         [("cuda", 0, "no CUDA device"), ("cuda:2", 2, "N < 2"),
                          ("cuda:x", 1, "cuda:N")], ids=["none", "past-the-end", "malformed"])
def test_member_devices_refuses(device: str, visible: int, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        member_devices(device, 1, cuda_count=visible)


def test_member_devices_asks_torch_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 3)
    assert member_devices("cuda", 4) == ["cuda:0", "cuda:1", "cuda:2", "cuda:0"]


def test_amp_is_a_no_op_on_the_cpu() -> None:
    with autocast("cpu", True):
        assert not torch.is_autocast_enabled("cpu")
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32
    cfg = ModelConfig(hidden_dim=16, num_heads=2, grid_channels=8)
    torch.manual_seed(0)
    model = MISCModel(cfg)
    batch = make_synthetic_batch(3, 4, 5, cfg.history_steps, cfg.future_steps, cfg.lane_points,
                                 seed=0)
    loss = LossConfig(temporal=True, spatial=True)
    plain = MISCObjective(model, loss, 1)(batch, generator=torch.Generator().manual_seed(1))
    amp = MISCObjective(model, loss, 1, amp=True)(batch,
                                                  generator=torch.Generator().manual_seed(1))
    assert plain.keys() == amp.keys()
    for key in plain:
        assert torch.equal(plain[key], amp[key]), key
