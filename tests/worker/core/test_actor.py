"""The actor: a plain MLP with a tanh output scaled to the maximum action."""

from __future__ import annotations

import torch
from torch import nn

from worker.contract.config import TrainConfig
from worker.core.actor import Actor, make_actor

H, L = 32, 3


def test_actor() -> None:
    cfg = TrainConfig(hidden=H, layers=L)
    a = make_actor(cfg, 13, 4)
    assert isinstance(a, Actor)
    assert sum(isinstance(m, nn.Linear) for m in a.modules()) == L + 1
    x = 100 * torch.randn(64, 13)
    act = a(x)
    assert act.shape == (64, 4) and act.abs().max() <= 1.0
    half = Actor(13, 4, H, L, max_action=0.5)
    out = half(x)
    assert out.abs().max() <= 0.5
    out.sum().backward()
    assert all(p.grad is not None for p in half.parameters())
