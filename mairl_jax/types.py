"""Data containers (no logic)."""
from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Transitions:
    """A flat batch of transitions. obs, next_obs: [B, do]; act: [B, da]; term: [B] float32 (1 = terminated)."""

    obs: jax.Array
    act: jax.Array
    next_obs: jax.Array
    term: jax.Array


@struct.dataclass
class Rollout:
    """T steps of N envs, time-major, as collected with the current policy (no gradient).

    obs: [T, N, do] s_t the policy saw; act: [T, N, da]; eps: [T, N, da] the sampling noise;
    logp: [T, N] log pi(a_t|s_t); next_obs: [T, N, do] the TRUE s_{t+1} (pre-reset);
    reward: [T, N] true env reward; term, trunc: [T, N] float32 (termination vs time limit).
    """

    obs: jax.Array
    act: jax.Array
    eps: jax.Array
    logp: jax.Array
    next_obs: jax.Array
    reward: jax.Array
    term: jax.Array
    trunc: jax.Array
