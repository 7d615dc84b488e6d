"""policy.lr_decay / disc.lr_decay: the learning rates fall linearly to 0 at train.iterations."""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from envs import registry
from mairl_jax.config import preset_config
from mairl_jax.core.trainer import Mairl


def _step_sizes(decay: str, which: int, steps: int):
    """Sizes of `steps` consecutive Adam updates of a constant unit gradient (Adam's step = lr then)."""
    cfg = preset_config("pointmass", "tiny")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, iterations=12, warmup_iters=2),
                              policy=dataclasses.replace(cfg.policy, lr_decay=decay, updates_per_iter=1),
                              disc=dataclasses.replace(cfg.disc, lr_decay=decay, updates_per_iter=1))
    tx = Mairl(cfg, registry.make("pointmass")).optimizers()[which]
    params, grads = jnp.zeros(1), jnp.full(1, 1e-3)  # under the policy's clip norm
    state, sizes = tx.init(params), []
    for _ in range(steps):
        upd, state = tx.update(grads, state, params)
        sizes.append(float(jnp.abs(upd[0])))
    return np.array(sizes), cfg


@pytest.mark.parametrize("which, lr_of, updates", [(0, lambda c: c.policy.lr, 10), (1, lambda c: c.disc.lr, 12)])
def test_linear_decay_reaches_zero_at_the_last_update(which, lr_of, updates):
    const, cfg = _step_sizes("none", which, updates + 2)
    decayed, _ = _step_sizes("linear", which, updates + 2)
    np.testing.assert_allclose(const, lr_of(cfg), rtol=1e-3)
    np.testing.assert_allclose(decayed[:updates], lr_of(cfg) * (1 - np.arange(updates) / updates), rtol=1e-3)
    assert np.all(decayed[updates:] == 0.0)
