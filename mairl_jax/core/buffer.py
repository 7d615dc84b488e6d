"""Fixed-size, time-major ring buffer of transitions: rows of N envs, [rows, N, ...].

Only filled rows are sampled (no pre-fill). Time-major rows keep each env's steps contiguous, so the GRU
model can be trained on sequences.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mairl_jax.types import Rollout, Transitions


@struct.dataclass
class ReplayBuffer:
    """data: Transitions with leaves [rows, N, ...]; done [rows, N]; ptr: next row to write; size: filled rows."""

    data: Transitions
    done: jax.Array
    ptr: jax.Array
    size: jax.Array

    @property
    def rows(self) -> int:
        return self.done.shape[0]


def init(capacity: int, num_envs: int, obs_dim: int, act_dim: int, dtype=jnp.float32) -> ReplayBuffer:
    """Empty buffer of capacity // num_envs rows (at least 1)."""
    rows = max(capacity // num_envs, 1)
    z = lambda *s: jnp.zeros((rows, num_envs, *s), dtype)
    data = Transitions(obs=z(obs_dim), act=z(act_dim), next_obs=z(obs_dim), term=z())
    return ReplayBuffer(data=data, done=z(), ptr=jnp.int32(0), size=jnp.int32(0))


def add(buf: ReplayBuffer, rollout: Rollout) -> ReplayBuffer:
    """Writes the T rows of a rollout [T, N, ...] at ptr, wrapping around."""
    t = rollout.obs.shape[0]
    idx = (buf.ptr + jnp.arange(t)) % buf.rows
    new = Transitions(obs=rollout.obs, act=rollout.act, next_obs=rollout.next_obs, term=rollout.term)
    data = jax.tree.map(lambda d, x: d.at[idx].set(x.astype(d.dtype)), buf.data, new)
    done = buf.done.at[idx].set(jnp.maximum(rollout.term, rollout.trunc).astype(buf.done.dtype))
    return ReplayBuffer(data=data, done=done, ptr=(buf.ptr + t) % buf.rows, size=jnp.minimum(buf.size + t, buf.rows))


def sample(buf: ReplayBuffer, key: jax.Array, batch: int, recent_rows: int = 0) -> Transitions:
    """Uniform transitions [batch, ...] from the filled rows, or from the newest `recent_rows` rows if > 0."""
    key_r, key_n = jax.random.split(key)
    span = jnp.minimum(buf.size, recent_rows) if recent_rows > 0 else buf.size
    row = (buf.ptr - 1 - jax.random.randint(key_r, (batch,), 0, jnp.maximum(span, 1))) % buf.rows
    env = jax.random.randint(key_n, (batch,), 0, buf.done.shape[1])
    return jax.tree.map(lambda d: d[row, env], buf.data)


def sample_sequences(buf: ReplayBuffer, key: jax.Array, batch: int, length: int) -> tuple[Transitions, jax.Array]:
    """Contiguous-in-time sequences ([length, batch, ...], done [length, batch]) in write order."""
    key_r, key_n = jax.random.split(key)
    oldest = jnp.where(buf.size < buf.rows, 0, buf.ptr)
    start = jax.random.randint(key_r, (batch,), 0, jnp.maximum(buf.size - length + 1, 1))
    rows = (oldest + start[None, :] + jnp.arange(length)[:, None]) % buf.rows
    env = jax.random.randint(key_n, (batch,), 0, buf.done.shape[1])
    return jax.tree.map(lambda d: d[rows, env[None, :]], buf.data), buf.done[rows, env[None, :]]
