"""The optional value function of the pathwise objective (critic.kind `td_lambda`; not in the paper).

V(s) estimates the discounted sum of r_hat = f - alpha log pi from s under the current policy. The pathwise
objective adds gamma * V(s_hat) where it cuts the state gradient (rollout.model_objective), so an action is
credited for what follows the cut, through F's Jacobian at the cut; V is fitted to TD(lambda) targets of each
iteration's rollout. The network outputs V in units of 1 / (1 - gamma): it fits (1 - gamma) * returns, values
of the order of one step's reward, whatever the discount.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from mairl_jax.config import CriticConfig
from mairl_jax.nets.networks import MLP


class _ValueNet(nn.Module):
    cfg: CriticConfig

    @nn.compact
    def __call__(self, obs_n: jax.Array) -> jax.Array:
        return MLP(self.cfg.hidden, self.cfg.depth, 1)(obs_n)[..., 0]


@dataclasses.dataclass(frozen=True)
class Critic:
    """Stateless value-function description; parameters are passed explicitly. Inputs are normalised obs."""

    cfg: CriticConfig
    gamma: float

    def init(self, key: jax.Array, obs_dim: int):
        """Parameters of V for obs [obs_dim]."""
        return _ValueNet(self.cfg).init(key, jnp.zeros((1, obs_dim)))

    def value(self, params, obs_n: jax.Array) -> jax.Array:
        """V(s): normalised obs [..., do] -> [...] in return units."""
        return _ValueNet(self.cfg).apply(params, obs_n) / (1.0 - self.gamma)

    def loss(self, params, obs_n: jax.Array, targets: jax.Array):
        """Mean squared error of (1 - gamma) V(s) against (1 - gamma) targets; obs_n [B, do], targets [B]."""
        scale = 1.0 - self.gamma
        err = scale * (self.value(params, obs_n) - targets)
        return jnp.mean(err**2)

    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.cfg.lr)

    def fit(self, params, opt_state, obs_n: jax.Array, targets: jax.Array):
        """cfg.updates_per_iter full-batch Adam steps on obs_n [B, do] -> targets [B].
        Returns (params, opt_state, loss before the first step [])."""
        tx = self.optimizer()

        def one(carry, _):
            p, o = carry
            loss, grads = jax.value_and_grad(self.loss)(p, obs_n, targets)
            updates, o = tx.update(grads, o, p)
            return (optax.apply_updates(p, updates), o), loss

        (params, opt_state), losses = jax.lax.scan(one, (params, opt_state), None, length=self.cfg.updates_per_iter)
        return params, opt_state, losses[0]


def lambda_returns(reward: jax.Array, next_value: jax.Array, term: jax.Array, done: jax.Array, gamma: float,
                   lam: float) -> jax.Array:
    """TD(lambda) targets G_t [T, N] of a rollout: reward, next_value V(s_{t+1}), term, done (term or time limit)
    all [T, N]. G_t = r_t + gamma (1 - term_t) (V(s_{t+1}) + lam c_t (G_{t+1} - V(s_{t+1}))), c_t = 0 where the
    episode ends at t or the rollout does (t = T - 1), else 1: a time limit and the rollout's end bootstrap."""
    cont = jnp.concatenate([1.0 - done[:-1], jnp.zeros_like(done[-1:])], 0)

    def back(g_next, x):
        r, v, te, c = x
        g = r + gamma * (1.0 - te) * (v + lam * c * (g_next - v))
        return g, g

    _, g = jax.lax.scan(back, next_value[-1], (reward, next_value, term, cont), reverse=True)
    return g
