"""Behavioural cloning of a Policy: the expert-action likelihood, BC's loss (the BC baseline, one Adam step per
iteration) and the `policy.bc_weight` term of MAIRL's policy loss."""
from __future__ import annotations

import jax.numpy as jnp

from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.nets.policy import Policy
from mairl_jax.types import Transitions


def bc_loss(params, policy: Policy, norm: Normalizer, batch: Transitions):
    """Mean negative log-likelihood of expert actions [B]. Returns (loss, metrics)."""
    nll = -jnp.mean(policy.log_prob(params, norm.obs(batch.obs), batch.act))
    return nll, {"bc_nll": nll}
