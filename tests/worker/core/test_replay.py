"""HER replay: relabelling with future achieved goals keeps the contact penalty."""

import numpy as np

from worker.core.replay import Episode, HERBuffer

T = 5


def eq10_reward(ag: np.ndarray, g: np.ndarray, collision: np.ndarray) -> np.ndarray:
    """Reference eq. 10 with alpha1 = 1, alpha2 = 2, delta = 0.05."""
    d = np.linalg.norm(ag - g, axis=-1)
    return -1.0 * (d > 0.05) - 2.0 * collision


def make_episode(offset: float, collide_at: tuple[int, ...] = ()) -> Episode:
    ag = np.stack([np.full(3, offset + t, np.float32) for t in range(T + 1)])
    collision = np.zeros(T, bool)
    collision[list(collide_at)] = True
    return Episode(
        obs=np.arange((T + 1) * 2, dtype=np.float32).reshape(T + 1, 2) + offset,
        ag=ag,
        g=np.full((T, 3), 99.0, np.float32),
        u=np.full((T, 4), offset, np.float32),
        collision=collision,
    )


def test_future_relabelling_uses_goals_achieved_later_in_the_same_episode() -> None:
    buf = HERBuffer(100 * T, T, 2, 3, 4, her_k=4, reward_fn=eq10_reward)
    for i in range(3):
        buf.store(make_episode(100.0 * i))
    b = buf.sample(20_000, np.random.default_rng(0))
    relabelled = b["g"][:, 0] != 99.0
    # k = 4 -> future_p = 0.8
    assert abs(relabelled.mean() - 0.8) < 0.01
    ep = np.floor(b["u"][:, 0] / 100.0)
    t = b["o"][:, 0] - 100.0 * ep  # obs row t holds 2t in its first column
    t = t / 2
    g_step = b["g"][relabelled, 0] - 100.0 * ep[relabelled]
    assert np.all(g_step >= t[relabelled] + 1) and np.all(g_step <= T)
    # o2 is the next observation of the same episode.
    assert np.allclose(b["o2"] - b["o"], 2.0)


def test_relabelled_rewards_keep_the_contact_penalty() -> None:
    buf = HERBuffer(10 * T, T, 2, 3, 4, her_k=1_000_000, reward_fn=eq10_reward)  # ~always relabel
    buf.store(make_episode(0.0, collide_at=(0, 1, 2, 3, 4)))
    b = buf.sample(2000, np.random.default_rng(1))
    hit = np.linalg.norm(b["g"] - (b["o2"][:, :1] / 2), axis=-1) < 0.05  # goal == next ag
    # Reached the relabelled goal but collided: exactly -alpha2 (eq. 10), never 0.
    assert hit.any()
    assert np.all(b["r"][hit] == -2.0)
    assert np.all(b["r"] <= -2.0)


def test_ring_buffer_overwrites_oldest_and_round_trips() -> None:
    buf = HERBuffer(2 * T, T, 2, 3, 4, her_k=4, reward_fn=eq10_reward)
    for i in range(3):
        buf.store(make_episode(100.0 * i))
    assert buf.n_episodes == 2 and buf.obs[0, 0, 0] == 200.0
    other = HERBuffer(2 * T, T, 2, 3, 4, her_k=4, reward_fn=eq10_reward)
    other.load_state_dict(buf.state_dict())
    a = buf.sample(64, np.random.default_rng(5))
    b = other.sample(64, np.random.default_rng(5))
    assert all(np.array_equal(a[k], b[k]) for k in a)
