"""Forward models F(s, a) behind one interface: attention (MAIRL), MLP and GRU baselines.

Every model maps normalised (obs [..., do], act [..., da]) and a carry to (carry, out [..., do]): `out` is
the normalised state change s' - s (continuous) or logits over next cells (discrete). Only the GRU uses the
carry (its hidden state over a segment); the others pass an empty one.

The attention model gives one token per state dimension and one per action dimension. Queries are the state
tokens; keys/values are ALL tokens, so output i depends on every s_j and a_k; a per-token decoder gives delta_i.
`embedding='mlp'` (the paper's): token_i = [v_i, position_i] through separate two-layer ReLU nets for Q, K and V
(K and V separate for state and action tokens), O = Q + MHA(Q, K, V), two-layer decoder. `embedding='affine'`:
token_i = v_i * w + b + position_i, flax MHA's linear Q/K/V projections, residual MLP, one-layer decoder. (The paper's single query/key form is degenerate: a softmax over one key is 1. With
action-only keys, output i would only see s_i, which cannot express e.g. GridWorld moves.)
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from mairl_jax.config import DynamicsConfig
from mairl_jax.nets.networks import MLP, EmbeddedAttention, PositionTokens, ScalarTokens, TokenAttention
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.types import Transitions


class _AttentionNet(nn.Module):
    cfg: DynamicsConfig
    obs_dim: int
    act_dim: int

    @nn.compact
    def __call__(self, carry, obs_n, act_n):
        d = self.cfg.d_model
        if self.cfg.embedding == "mlp":  # the paper's: two-layer Q/K/V embeddings and decoder, no shared weights
            s_tok = PositionTokens(self.obs_dim, d, name="state_tokens")(obs_n)
            a_tok = PositionTokens(self.act_dim, d, name="action_tokens")(act_n)
            x = EmbeddedAttention(d, self.cfg.heads)(s_tok, (s_tok, a_tok))
            depth = 2
        else:  # affine tokens, flax MHA's linear Q/K/V projections, one-layer decoder
            s_tok = ScalarTokens(self.obs_dim, d, name="state_tokens")(obs_n)
            a_tok = ScalarTokens(self.act_dim, d, name="action_tokens")(act_n)
            x = TokenAttention(d, self.cfg.heads, self.cfg.hidden)(s_tok, jnp.concatenate([s_tok, a_tok], -2))
            depth = 1
        out = MLP(self.cfg.hidden, depth, 1, name="decoder")(x)[..., 0]
        return carry, out


class _MLPNet(nn.Module):
    cfg: DynamicsConfig
    obs_dim: int
    act_dim: int

    @nn.compact
    def __call__(self, carry, obs_n, act_n):
        return carry, MLP(self.cfg.hidden, 2, self.obs_dim)(jnp.concatenate([obs_n, act_n], -1))


class _GRUNet(nn.Module):
    cfg: DynamicsConfig
    obs_dim: int
    act_dim: int

    @nn.compact
    def __call__(self, carry, obs_n, act_n):
        carry, h = nn.GRUCell(self.cfg.hidden)(carry, jnp.concatenate([obs_n, act_n], -1))
        return carry, nn.Dense(self.obs_dim)(h)


_NETS = {"attention": _AttentionNet, "mlp": _MLPNet, "gru": _GRUNet}


class _WithLogSigma(nn.Module):
    inner: nn.Module
    obs_dim: int

    @nn.compact
    def __call__(self, carry, obs_n, act_n):
        log_sigma = self.param("log_sigma", nn.initializers.zeros, (self.obs_dim,))
        carry, out = self.inner(carry, obs_n, act_n)
        return carry, out, log_sigma


@dataclasses.dataclass(frozen=True)
class DynamicsModel:
    """Stateless forward model description."""

    cfg: DynamicsConfig
    obs_dim: int
    act_dim: int
    discrete: bool

    @property
    def net(self) -> nn.Module:
        inner = _NETS[self.cfg.kind](self.cfg, self.obs_dim, self.act_dim)
        return _WithLogSigma(inner, self.obs_dim)

    def initial_carry(self, batch_shape: tuple) -> jax.Array:
        """Carry [*batch_shape, hidden] (GRU) or [*batch_shape, 0]."""
        width = self.cfg.hidden if self.cfg.kind == "gru" else 0
        return jnp.zeros((*batch_shape, width))

    def init(self, key: jax.Array):
        """Parameters."""
        carry = self.initial_carry(())
        return self.net.init(key, carry, jnp.zeros((self.obs_dim,)), jnp.zeros((self.act_dim,)))

    def apply(self, params, carry, obs_n, act_n):
        """(carry, obs_n [..., do], act_n [..., da]) -> (carry, out [..., do], log_sigma [do])."""
        return self.net.apply(params, carry, obs_n, act_n)

    def predict_next(self, params, carry, obs, act, norm: Normalizer):
        """Raw next state: obs [..., do] + delta (continuous) or next-cell probabilities (discrete)."""
        carry, out, _ = self.apply(params, carry, norm.obs(obs), norm.act(act))
        nxt = jax.nn.softmax(out, -1) if self.discrete else obs + norm.undelta(out)
        return carry, nxt

    def step_loss(self, out, log_sigma, obs, next_obs, norm: Normalizer) -> jax.Array:
        """Per-transition loss [...]: CE over next cells, or Gaussian NLL / MSE of the normalised delta."""
        if self.discrete:
            return -jnp.sum(next_obs * jax.nn.log_softmax(out, -1), -1)
        err = norm.delta(next_obs - obs) - out
        if self.cfg.loss == "mse":
            return jnp.mean(err**2, -1)
        return jnp.mean(0.5 * (err * jnp.exp(-log_sigma)) ** 2 + log_sigma, -1)

    def loss(self, params, batch: Transitions, norm: Normalizer):
        """Mean one-step loss over a batch [B] (attention/MLP) -> (loss, metrics)."""
        carry = self.initial_carry(batch.obs.shape[:1])
        _, out, log_sigma = self.apply(params, carry, norm.obs(batch.obs), norm.act(batch.act))
        loss = jnp.mean(self.step_loss(out, log_sigma, batch.obs, batch.next_obs, norm))
        return loss, {"dyn_loss": loss}

    def sequence_loss(self, params, seq: Transitions, done: jax.Array, norm: Normalizer):
        """GRU: mean loss over sequences seq [L, B, ...]; the carry resets after done [L, B] -> (loss, metrics)."""
        def body(carry, xs):
            step, d = xs
            carry, out, log_sigma = self.apply(params, carry, norm.obs(step.obs), norm.act(step.act))
            loss = self.step_loss(out, log_sigma, step.obs, step.next_obs, norm)
            return carry * (1.0 - d[:, None]), loss

        _, losses = jax.lax.scan(body, self.initial_carry(seq.obs.shape[1:2]), (seq, done))
        loss = jnp.mean(losses)
        return loss, {"dyn_loss": loss}
