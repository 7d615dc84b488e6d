"""Shared Flax building blocks: the MLP and the multi-head attention block."""
from __future__ import annotations

import flax.linen as nn
import jax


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
