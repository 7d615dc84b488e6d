"""Learning diagnostics computed inside the jitted iteration (pure functions of the networks and one rollout).

They answer "why is this run not learning?": does D separate expert from policy (accuracies, mean logits), does
the policy's reward r_hat track the true reward on the policy's own batch, how wrong is F one step and k steps
ahead, how much exploration noise is left.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from mairl_jax.nets.discriminator import rollout_rewards
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.types import Rollout


def pearson(x: jax.Array, y: jax.Array) -> jax.Array:
    """Pearson correlation of two same-shaped arrays (flattened) []; 0 where either is constant. The jittable
    twin of metrics.pearson, which is host-side float64 with size checks (reward recovery, EPIC)."""
    x, y = x.reshape(-1) - jnp.mean(x), y.reshape(-1) - jnp.mean(y)
    den = jnp.sqrt(jnp.sum(x**2) * jnp.sum(y**2))
    return jnp.where(den > 1e-12, jnp.sum(x * y) / jnp.maximum(den, 1e-12), 0.0)


def reward_tracking(disc, disc_params, norm: Normalizer, rollout: Rollout, entropy_weight: float) -> dict:
    """Correlation with the true env reward [T, N] of r_hat (what the policy maximises) and of D's f alone."""
    f, r_hat = rollout_rewards(disc, disc_params, norm, rollout, entropy_weight)
    return {"r_hat_corr": pearson(r_hat, rollout.reward), "f_corr": pearson(f, rollout.reward),
            "policy_entropy": -jnp.mean(rollout.logp)}


def model_errors(dynamics, dyn_params, norm: Normalizer, rollout: Rollout, k: int) -> dict:
    """F's normalised RMS error on the rollout [T, N]: one step from every real state, and k steps open loop
    (F fed its own predictions and the collected actions) from t = 0, over envs whose episode runs k steps."""
    err = lambda pred, true: jnp.sqrt(jnp.mean(((true - pred) / norm.delta_std) ** 2, -1))
    n = rollout.obs.shape[1]
    _, one = dynamics.predict_next(dyn_params, dynamics.initial_carry((rollout.obs.shape[0], n)), rollout.obs,
                                   rollout.act, norm)

    def step(carry, x):
        c, s = carry
        c, s = dynamics.predict_next(dyn_params, c, s, x, norm)
        return (c, s), None

    k = min(k, rollout.obs.shape[0])
    (_, s_k), _ = jax.lax.scan(step, (dynamics.initial_carry((n,)), rollout.obs[0]), rollout.act[:k])
    done = jnp.maximum(rollout.term, rollout.trunc)[: k - 1]
    intact = jnp.all(done == 0, axis=0) if k > 1 else jnp.ones((n,), bool)
    e_k = err(s_k, rollout.next_obs[k - 1])
    return {"model_err_1": jnp.mean(err(one, rollout.next_obs)),
            "model_err_k": jnp.sum(jnp.where(intact, e_k, 0.0)) / jnp.maximum(jnp.sum(intact), 1)}
