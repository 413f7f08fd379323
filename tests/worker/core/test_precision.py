"""learner_precision='bfloat16': bfloat16 hidden GEMMs in the update, float32 everywhere else."""

import copy

import pytest
import torch
from pydantic import ValidationError

from worker.contract.config import TrainConfig
from worker.core.actor import Actor
from worker.core.critics import (
    ConcreteDropoutCritic,
    Critic,
    EnsembleCritic,
    MCDropoutCritic,
    NNCritic,
)
from worker.core.ddpg import DDPG, Dims
from worker.core.precision import flush_denormals, full_precision, learner_autocast, resolve
from worker.core.replay import HERBuffer, synthetic_buffer

IN, H, L, B = 17, 256, 3, 64
DIMS = Dims(obs=10, goal=3, act=4)
T = 50


def critics() -> list[Critic]:
    torch.manual_seed(0)
    return [
        NNCritic(IN, H, L),
        MCDropoutCritic(IN, H, L, p=0.2, input_dropout=False),
        MCDropoutCritic(IN, H, L, p=0.2, input_dropout=True),
        ConcreteDropoutCritic(IN, H, L, p=0.2),
        EnsembleCritic(IN, H, L, members=3),
    ]


def test_full_precision_outside_autocast_is_the_op_itself() -> None:
    x, w = torch.randn(4, 3, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64)
    out = full_precision(torch.nn.functional.linear, x, w)
    assert out.dtype == torch.float64
    assert torch.equal(out, torch.nn.functional.linear(x, w))


@pytest.mark.parametrize("critic", critics(), ids=lambda c: type(c).__name__)
@torch.no_grad()
def test_bfloat16_forward_keeps_q_float32_and_close(critic: Critic) -> None:
    x = torch.randn(B, IN, generator=torch.Generator().manual_seed(1))
    noise = critic.sample_noise(2, B, torch.Generator().manual_seed(2))
    q32 = critic(x, 2, noise=noise)
    with learner_autocast("bfloat16"):
        q16 = critic(x, 2, noise=noise)
    # Q is a float32 sum (the output layer runs outside autocast) ...
    assert q16.dtype == torch.float32
    # ... of bfloat16 hidden activations: close to float32, but not the same numbers.
    assert not torch.equal(q16, q32)
    torch.testing.assert_close(q16, q32, rtol=0.0, atol=0.03 * float(q32.abs().max()))


@torch.no_grad()
def test_bfloat16_actor_actions_are_float32_and_close() -> None:
    torch.manual_seed(0)
    actor = Actor(13, 4, H, L)
    x = torch.randn(B, 13)
    with learner_autocast("bfloat16"):
        a16 = actor(x)
    a32 = actor(x)
    assert a16.dtype == torch.float32 and not torch.equal(a16, a32)
    torch.testing.assert_close(a16, a32, rtol=0.0, atol=0.02)


def filled_buffer() -> HERBuffer:
    return synthetic_buffer(20, T, DIMS.obs, DIMS.goal, DIMS.act, goal_scale=0.05)


def flat(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in module.parameters()])


@pytest.mark.slow
@pytest.mark.parametrize("critic", ["nn", "mc_dropout", "ensemble"])
def test_bfloat16_update_follows_the_float32_update(critic: str) -> None:
    """Same state, same batch: the parameter steps point the same way, losses agree."""
    torch.manual_seed(0)
    cfg = TrainConfig(critic=critic, batch_size=B)
    ref = DDPG(cfg, DIMS, reward_max=1.0, seed=0)
    low = copy.deepcopy(ref)
    ref.precision, low.precision = "float32", "bfloat16"
    buf = filled_buffer()
    before = flat(ref.critic), flat(ref.actor)
    (b32,), (b16,) = ref.batches(buf, 1), low.batches(buf, 1)
    m32, m16 = ref.update(b32), low.update(b16)
    for net, start in zip(("critic", "actor"), before, strict=True):
        d32 = flat(getattr(ref, net)) - start
        d16 = flat(getattr(low, net)) - start
        assert all(p.dtype == torch.float32 for p in getattr(low, net).parameters())
        assert float(torch.nn.functional.cosine_similarity(d32, d16, dim=0)) > 0.95, net
    for key in ("critic_loss", "actor_loss", "q_mean"):
        assert m16[key] == pytest.approx(m32[key], rel=0.05, abs=1e-3), key


def test_flush_denormals_is_scoped_to_the_block() -> None:
    tiny = torch.tensor([1e-39])  # a float32 denormal
    with flush_denormals():
        assert float(tiny * 1.0) == 0.0
    assert float(tiny * 1.0) != 0.0


def test_learner_precision_is_validated() -> None:
    with pytest.raises(ValidationError) as err:
        TrainConfig(learner_precision="float16")
    assert err.value.errors()[0]["loc"] == ("learner_precision",)


def test_auto_precision_follows_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    for amx, avx in ((True, False), (False, True)):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx: v)
        assert resolve("auto") == "bfloat16"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    assert resolve("auto") == "float32"
    assert resolve("bfloat16") == "bfloat16" and resolve("float32") == "float32"
    cfg = TrainConfig(hidden=16, layers=1)
    assert cfg.learner_precision == "auto"
    assert DDPG(cfg, DIMS, reward_max=1.0, seed=0).precision == "float32"


def test_eq11_sigma_in_the_td_error_stays_float32() -> None:
    torch.manual_seed(0)
    cfg = TrainConfig(critic="mc_dropout", ucb_rho=1.0, hidden=64)
    a32 = DDPG(cfg, DIMS, reward_max=1.0, seed=0)
    a16 = copy.deepcopy(a32)
    xa = torch.randn(B, DIMS.obs + DIMS.goal + DIMS.act)[None]
    p32, s32 = a32.critic_prediction(xa)
    with learner_autocast("bfloat16"):
        p16, s16 = a16.critic_prediction(xa)
    assert s32 is not None and s16 is not None
    assert torch.equal(p16, p32) and torch.equal(s16, s32)
