"""Behavioural cloning of a Policy: the expert-action likelihood (BC's loss) and a jitted warm start with it.

Used by the BC baseline (one Adam step per iteration) and by `policy.bc_init_steps` (trainer.Mairl.init: the
policy starts from a clone of the expert instead of the expert's action marginal).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from mairl_jax.data.demos import sample as sample_expert
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.nets.policy import Policy
from mairl_jax.types import Transitions


def bc_loss(params, policy: Policy, norm: Normalizer, batch: Transitions):
    """Mean negative log-likelihood of expert actions [B]. Returns (loss, metrics)."""
    nll = -jnp.mean(policy.log_prob(params, norm.obs(batch.obs), batch.act))
    return nll, {"bc_nll": nll}


def clone_expert(policy: Policy, params, norm: Normalizer, expert: Transitions, key: jax.Array, steps: int,
                 batch: int, tx: optax.GradientTransformation):
    """params after `steps` (static) steps of tx on bc_loss, each on `batch` expert transitions [M] drawn with
    replacement; (params, final NLL []). A fresh optimiser state: the caller's own starts after this."""
    def step(carry, k):
        p, opt = carry
        (nll, _), grads = jax.value_and_grad(bc_loss, has_aux=True)(p, policy, norm, sample_expert(k, expert, batch))
        updates, opt = tx.update(grads, opt, p)
        return (optax.apply_updates(p, updates), opt), nll

    (params, _), nll = jax.lax.scan(step, (params, tx.init(params)), jax.random.split(key, steps))
    return params, nll[-1]
