"""Shared Flax building blocks: the MLP and the multi-head attention blocks (affine-token and the paper's)."""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """ReLU MLP: [..., in] -> [..., out]. `depth` hidden layers of `hidden` units."""

    hidden: int
    depth: int
    out: int
    out_scale: float = 1.0  # scale of the last layer's init (small for policy heads)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(self.depth):
            x = nn.relu(nn.Dense(self.hidden)(x))
        init = nn.initializers.variance_scaling(self.out_scale, "fan_avg", "uniform")
        return nn.Dense(self.out, kernel_init=init)(x)


class TokenAttention(nn.Module):
    """One cross-attention block: queries [..., Tq, d] attend over keys/values [..., Tk, d].

    Residual O = Q + MHA(Q, K, V), then a residual per-token MLP. Returns [..., Tq, d].
    """

    d_model: int
    heads: int
    hidden: int

    @nn.compact
    def __call__(self, queries: jax.Array, tokens: jax.Array) -> jax.Array:
        attended = nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.d_model)(queries, tokens)
        x = queries + attended
        return x + MLP(self.hidden, 1, self.d_model)(x)



class ScalarTokens(nn.Module):
    """Tokens of a vector: [..., n] -> [..., n, d_model], token_i = Dense([v_i]) + embedding_i."""

    n: int
    d_model: int

    @nn.compact
    def __call__(self, values: jax.Array) -> jax.Array:
        emb = self.param("position", nn.initializers.normal(1.0), (self.n, self.d_model))
        return nn.Dense(self.d_model)(values[..., None]) + emb


class PositionTokens(nn.Module):
    """Per-dimension token inputs: [..., n] -> [..., n, 1 + width], token_i = [v_i, embedding_i] (learned)."""

    n: int
    width: int

    @nn.compact
    def __call__(self, values: jax.Array) -> jax.Array:
        emb = self.param("position", nn.initializers.normal(1.0), (self.n, self.width))
        emb = jnp.broadcast_to(emb, (*values.shape, self.width))
        return jnp.concatenate([values[..., None], emb], -1)


class EmbeddedAttention(nn.Module):
    """The paper's attention block: separate two-layer ReLU embeddings Q(q_tokens), K(kv_tokens), V(kv_tokens)
    (no weight shared between Q, K and V, nor between the two kv token groups), `heads`-head scaled dot-product
    attention, output projection, residual O = Q + MHA(Q, K, V).

    q_tokens [..., Tq, dq]; kv_groups: tuple of [..., Tk_g, dk] token groups, each with its own K and V nets.
    Returns [..., Tq, d_model].
    """

    d_model: int
    heads: int

    @nn.compact
    def __call__(self, q_tokens: jax.Array, kv_groups: tuple) -> jax.Array:
        embed = lambda name: MLP(self.d_model, 1, self.d_model, name=name)  # Dense-ReLU-Dense: two layers
        q = embed("query")(q_tokens)
        k = jnp.concatenate([embed(f"key_{g}")(x) for g, x in enumerate(kv_groups)], -2)
        v = jnp.concatenate([embed(f"value_{g}")(x) for g, x in enumerate(kv_groups)], -2)
        split = lambda x: x.reshape(*x.shape[:-1], self.heads, self.d_model // self.heads)
        attended = nn.dot_product_attention(split(q), split(k), split(v))  # [..., Tq, heads, d_k]
        attended = nn.Dense(self.d_model, name="out")(attended.reshape(*q.shape))
        return q + attended
