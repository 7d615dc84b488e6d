"""GAIL's discriminator: D(s, a) = sigmoid(l(s, a)), an MLP on the normalised [s, a], trained by BCE with expert
label 1 (`gail_loss`). Its generator reward is -log(1 - D) = softplus(l), or the logit l (`disc.gail_reward`).

Used by GAIL (adversarial_ppo.GailCritic) and MGAIL (mgail.Mgail). D's output is no reward estimate (at the
optimum D = 1/2 everywhere): no reward recovery is reported for either.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from mairl_jax.config import DiscConfig
from mairl_jax.nets.discriminator import bce_loss, disc_metrics
from mairl_jax.nets.networks import MLP
from mairl_jax.types import Transitions


class _GailNet(nn.Module):
    cfg: DiscConfig

    @nn.compact
    def __call__(self, obs_n, act_n):
        return MLP(self.cfg.hidden, self.cfg.depth, 1)(jnp.concatenate([obs_n, act_n], -1))[..., 0]


@dataclasses.dataclass(frozen=True)
class GailDiscriminator:
    """D(s, a) = sigmoid(logit(s, a)) (probability of the expert); inputs normalised [..., do], [..., da].

    Also exposes the core's discriminator interface (f, g, h, gamma) with f = g = the GAIL reward and h = 0, so
    that rollout.network_fns / tabular_fns replay it unchanged (MGAIL).
    """

    cfg: DiscConfig
    gamma: float = 0.0  # unused: no shaping term

    @property
    def net(self) -> _GailNet:
        return _GailNet(self.cfg)

    def init(self, key: jax.Array, obs_dim: int, act_dim: int):
        return self.net.init(key, jnp.zeros((obs_dim,)), jnp.zeros((act_dim,)))

    def logit(self, params, obs_n, act_n) -> jax.Array:
        """[...]: log D - log(1 - D)."""
        return self.net.apply(params, obs_n, act_n)

    def reward(self, params, obs_n, act_n) -> jax.Array:
        """The generator reward [...]: -log(1 - D) = softplus(logit) (GAIL's), or the logit (cfg.gail_reward)."""
        l = self.logit(params, obs_n, act_n)
        return jax.nn.softplus(l) if self.cfg.gail_reward == "softplus" else l

    def f(self, params, obs_n, act_n, next_obs_n, term) -> jax.Array:
        return self.reward(params, obs_n, act_n)

    def g(self, params, obs_n, act_n) -> jax.Array:
        return self.reward(params, obs_n, act_n)

    def h(self, params, obs_n) -> jax.Array:
        return jnp.zeros(obs_n.shape[:-1])


def gail_loss(params, disc: GailDiscriminator, norm, pol: Transitions, exp: Transitions):
    """BCE of D on B policy [B] and B expert [B] transitions (expert label 1). Returns (loss, metrics)."""
    logit_fn = lambda o, a: disc.logit(params, o, a)
    l_exp = logit_fn(norm.obs(exp.obs), norm.act(exp.act))
    l_pol = logit_fn(norm.obs(pol.obs), norm.act(pol.act))
    loss = bce_loss(l_exp, l_pol)
    return loss, disc_metrics(loss, l_exp, l_pol)
