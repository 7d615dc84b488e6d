"""disc.max_accuracy: a D minibatch update is skipped while D's accuracy on it is above the threshold."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import registry
from mairl_jax import data
from mairl_jax.config import preset_config
from mairl_jax.nets.discriminator import below_max_accuracy
from mairl_jax.core import buffer as rb
from mairl_jax.core.rollout import collect
from mairl_jax.core.trainer import Mairl


def test_gate_compares_the_mean_of_both_sides():
    m = {"disc_acc_expert": jnp.array(1.0), "disc_acc_policy": jnp.array(0.6)}  # mean 0.8
    assert bool(below_max_accuracy(m, 0.8)) and not bool(below_max_accuracy(m, 0.79))


def _expert(spec, steps=20, seed=0):
    rng = np.random.default_rng(seed)
    eps = [(rng.normal(size=(steps + 1, spec.obs_dim)).astype(np.float32),
            rng.uniform(-0.9, 0.9, size=(steps, spec.act_dim)).astype(np.float32),
            np.zeros(steps, np.float32), False) for _ in range(2)]
    return data.to_transitions(data.from_episodes(spec.name, eps))


def _disc_change(max_accuracy: float):
    """(|D params after 2 D updates - before|, mean disc_updated) on tiny pointmass. Only Mairl.update_disc is
    compiled (the gate lives there), on a replay buffer filled by one collection: a fraction of update's compile."""
    cfg = preset_config("pointmass", "tiny")
    cfg = dataclasses.replace(cfg, disc=dataclasses.replace(cfg.disc, max_accuracy=max_accuracy, updates_per_iter=2),
                              train=dataclasses.replace(cfg.train, warmup_iters=0, horizon=4))
    env = registry.make("pointmass")
    expert = _expert(env.spec)
    algo = Mairl(cfg, env)
    state0 = algo.init(jax.random.PRNGKey(0), expert)
    _, rollout = collect(env, algo.policy, state0.norm, state0.policy_params, state0.env_state,
                         jax.random.PRNGKey(1), cfg.train.horizon)
    state0 = state0.replace(buffer=rb.add(state0.buffer, rollout))
    update = jax.jit(algo.update_disc)
    state, m1 = update(state0, jax.random.PRNGKey(2), expert)
    state, m2 = update(state, jax.random.PRNGKey(3), expert)
    diff = sum(float(jnp.sum(jnp.abs(a - b))) for a, b in
               zip(jax.tree.leaves(state.disc_params), jax.tree.leaves(state0.disc_params)))
    return diff, 0.5 * (float(m1["disc_updated"]) + float(m2["disc_updated"]))


@pytest.mark.parametrize("max_accuracy, moves", [(0.0, False), (1.0, True)])
def test_disc_params_move_only_when_the_gate_opens(max_accuracy, moves):
    # the initial D classifies some of these random transitions right (accuracy > 0), so 0.0 skips every step
    diff, updated = _disc_change(max_accuracy)
    assert (diff > 0, updated) == ((True, 1.0) if moves else (False, 0.0))
