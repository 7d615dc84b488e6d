"""Input normalisation with expert statistics (std == 0 -> 1), applied at the input of policy, D and F."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Normalizer:
    """Per-dimension statistics. obs_*: [obs_dim]; act_*: [act_dim]; delta_*: [obs_dim] of s' - s."""

    obs_mean: jax.Array
    obs_std: jax.Array
    act_mean: jax.Array
    act_std: jax.Array
    delta_mean: jax.Array
    delta_std: jax.Array
    obs_lo: jax.Array  # [obs_dim] expert minimum (imagined rollouts are clipped to [obs_lo, obs_hi])
    obs_hi: jax.Array

    def obs(self, x: jax.Array) -> jax.Array:
        """[..., obs_dim] -> normalised."""
        return (x - self.obs_mean) / self.obs_std

    def act(self, a: jax.Array) -> jax.Array:
        """[..., act_dim] -> normalised."""
        return (a - self.act_mean) / self.act_std

    def delta(self, d: jax.Array) -> jax.Array:
        """[..., obs_dim] state change -> normalised."""
        return (d - self.delta_mean) / self.delta_std

    def undelta(self, d_n: jax.Array) -> jax.Array:
        """Normalised state change [..., obs_dim] -> raw units."""
        return d_n * self.delta_std + self.delta_mean


def _std(x: jax.Array) -> jax.Array:
    s = jnp.std(x, axis=0)
    return jnp.where(s < 1e-6, 1.0, s)


def fit(obs: jax.Array, act: jax.Array, next_obs: jax.Array, enabled: bool = True) -> Normalizer:
    """Statistics of expert transitions obs [M, do], act [M, da], next_obs [M, do].

    enabled=False gives the identity (used for one-hot GridWorld inputs, where 1/std of rare cells explodes).
    """
    if not enabled:
        do, da = obs.shape[-1], act.shape[-1]
        zo, oo, za, oa = jnp.zeros(do), jnp.ones(do), jnp.zeros(da), jnp.ones(da)
        return Normalizer(zo, oo, za, oa, zo, oo, obs.min(0), obs.max(0))
    delta = next_obs - obs
    return Normalizer(obs.mean(0), _std(obs), act.mean(0), _std(act), delta.mean(0), _std(delta),
                      obs.min(0), obs.max(0))
