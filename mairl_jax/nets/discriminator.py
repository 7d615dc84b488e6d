"""AIRL discriminator f(s, a, s') = g(s[, a]) + gamma (1 - term) h(s') - h(s), its logit, and THE reward.

D = sigmoid(f - log pi). The generator reward lives in exactly one function, `generator_reward`.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from mairl_jax.config import DiscConfig
from mairl_jax.nets.networks import MLP


class _AirlNets(nn.Module):
    cfg: DiscConfig
    state_only: bool

    @nn.compact
    def __call__(self, obs_n, act_n, next_obs_n):
        g_in = obs_n if self.state_only else jnp.concatenate([obs_n, act_n], -1)
        g = MLP(self.cfg.hidden, self.cfg.depth, 1, name="g")(g_in)[..., 0]
        h_net = MLP(self.cfg.hidden, self.cfg.depth, 1, name="h")
        return g, h_net(obs_n)[..., 0], h_net(next_obs_n)[..., 0]


@dataclasses.dataclass(frozen=True)
class AirlDiscriminator:
    """Stateless AIRL discriminator; inputs are normalised obs [..., do] and actions [..., da]."""

    cfg: DiscConfig
    state_only: bool
    gamma: float

    @property
    def net(self) -> _AirlNets:
        return _AirlNets(self.cfg, self.state_only)

    def init(self, key: jax.Array, obs_dim: int, act_dim: int):
        """Parameters for the given sizes."""
        return self.net.init(key, jnp.zeros((obs_dim,)), jnp.zeros((act_dim,)), jnp.zeros((obs_dim,)))

    def f(self, params, obs_n, act_n, next_obs_n, term) -> jax.Array:
        """Shaped reward f [...]: g + gamma (1 - term) h(s') - h(s). term [...] float."""
        g, h, h_next = self.net.apply(params, obs_n, act_n, next_obs_n)
        return g + self.gamma * (1.0 - term) * h_next - h

    def g(self, params, obs_n, act_n) -> jax.Array:
        """The disentangled reward estimate g(s[, a]) [...]."""
        return self.net.apply(params, obs_n, act_n, obs_n)[0]

    def h(self, params, obs_n) -> jax.Array:
        """The shaping potential h(s) [...]."""
        return self.net.apply(params, obs_n, jnp.zeros((*obs_n.shape[:-1], self._act_dim(params))), obs_n)[1]

    def _act_dim(self, params) -> int:
        if self.state_only:
            return 1  # g ignores the action
        return params["params"]["g"]["Dense_0"]["kernel"].shape[0] - params["params"]["h"]["Dense_0"]["kernel"].shape[0]


def logit(f: jax.Array, logp: jax.Array) -> jax.Array:
    """D's logit: l = f - log pi(a|s) (weight 1 on log pi always)."""
    return f - logp


def generator_reward(f: jax.Array, logp: jax.Array, entropy_weight: float) -> jax.Array:
    """THE policy reward r_hat = f - alpha log pi; alpha = 1 gives log D - log(1 - D), AIRL's optimum."""
    return f - entropy_weight * logp


def batch_f(disc, disc_params, norm, batch) -> jax.Array:
    """D's f [...] of transitions [...] (a Transitions or Rollout: obs, act, next_obs, term) in normalised units."""
    return disc.f(disc_params, norm.obs(batch.obs), norm.act(batch.act), norm.obs(batch.next_obs), batch.term)


def rollout_rewards(disc, disc_params, norm, rollout, entropy_weight: float) -> tuple[jax.Array, jax.Array]:
    """(f, r_hat) [T, N] of a collected rollout [T, N] under D's current parameters and the rollout's log pi."""
    f = batch_f(disc, disc_params, norm, rollout)
    return f, generator_reward(f, rollout.logp, entropy_weight)


def bce_loss(expert_logits: jax.Array, policy_logits: jax.Array) -> jax.Array:
    """Sigmoid binary cross-entropy, expert label 1, policy label 0; mean over both batches [B]."""
    return 0.5 * (jnp.mean(jax.nn.softplus(-expert_logits)) + jnp.mean(jax.nn.softplus(policy_logits)))


def below_max_accuracy(metrics: dict, max_accuracy: float) -> jax.Array:
    """[] bool: D's mean accuracy over its expert and policy minibatches (from disc_metrics) is <= max_accuracy."""
    return 0.5 * (metrics["disc_acc_expert"] + metrics["disc_acc_policy"]) <= max_accuracy


def disc_metrics(loss, l_exp: jax.Array, l_pol: jax.Array) -> dict:
    """D's loss, accuracy on each side and mean logit of each side (logits [B])."""
    return {"disc_loss": loss, "disc_acc_expert": jnp.mean(l_exp > 0), "disc_acc_policy": jnp.mean(l_pol < 0),
            "disc_logit_expert": jnp.mean(l_exp), "disc_logit_policy": jnp.mean(l_pol)}
