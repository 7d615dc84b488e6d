"""The functional environment interface every env of the project implements.

One env instance describes ONE environment; rollouts vmap over N of them. Everything is pure JAX so that
`reset` and `step` run inside jit/vmap/lax.scan. `step` auto-resets: after a done, `EnvState.obs` is the
first observation of a new episode, while `StepOut.next_obs` keeps the TRUE s_{t+1} (pre-reset), which the
AIRL shaping term and the dynamics model's targets need.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax
from flax import struct


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Static description of an environment."""

    name: str
    obs_dim: int  # length of the observation vector
    act_dim: int  # continuous: action vector length; discrete: number of actions (actions are one-hot)
    discrete: bool  # True: the env takes a one-hot action of length act_dim
    episode_length: int  # time limit; reaching it is a truncation, not a termination
    differentiable: bool = False  # True if step() is differentiable in (state, action) (sim gradient mode)
    binary_actions: tuple = ()  # continuous only: action indices the env reads as on (> 0) / off, e.g. a suction cup


@struct.dataclass
class EnvState:
    """State of one environment.

    obs: [obs_dim] float32 observation the policy sees now (after any auto-reset).
    t: [] int32 steps taken in the current episode.
    key: PRNG key used for resets.
    inner: env-specific pytree (e.g. the grid cell, or a brax/MJX state).
    """

    obs: jax.Array
    t: jax.Array
    key: jax.Array
    inner: Any


@struct.dataclass
class StepOut:
    """What one env step reports besides the new state.

    next_obs: [obs_dim] the true s_{t+1} before auto-reset.
    reward: [] true environment reward of (s_t, a_t).
    term: [] float32 1.0 if the episode terminated (the next-state potential must be zeroed).
    trunc: [] float32 1.0 if the episode hit the time limit (not a termination).
    """

    next_obs: jax.Array
    reward: jax.Array
    term: jax.Array
    trunc: jax.Array


class Env(Protocol):
    spec: EnvSpec

    def reset(self, key: jax.Array) -> EnvState:
        """New episode from PRNG key. Returns EnvState with obs [obs_dim]."""

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """Advance one step with action [act_dim] (one-hot if discrete); auto-resets on term or trunc."""
