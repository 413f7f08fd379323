"""Running mean/std normalisation of observations and goals."""

import numpy as np

from worker.core.normalizer import Normalizer


def test_normalizer_matches_numpy_and_clips() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, (1000, 4))
    n = Normalizer(4, clip=5.0)
    n.update(x[:500])
    n.update(x[500:])
    assert np.allclose(n.mean, x.mean(0), atol=1e-5)
    assert np.allclose(n.std, x.std(0), atol=1e-4)
    assert np.all(np.abs(n(np.full(4, 1e6))) <= 5.0)
    m = Normalizer(4)
    m.load_state_dict(n.state_dict())
    assert np.array_equal(m(x[:3]), n(x[:3]))
