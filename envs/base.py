"""The functional environment interface every env of the project implements.

One env instance describes ONE environment; rollouts vmap over N of them. Everything is pure JAX so that
`reset` and `step` run inside jit/vmap/lax.scan. `step` auto-resets: after a done, `EnvState.obs` is the
first observation of a new episode, while `StepOut.next_obs` keeps the TRUE s_{t+1} (pre-reset), which the
AIRL shaping term and the dynamics model's targets need.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Protocol, Sequence

import jax
import numpy as np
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


@dataclasses.dataclass(frozen=True, eq=False)  # eq=False: == on numpy fields would be ambiguous
class Episodes:
    """Episodes of an env's built-in expert (`generate_demos`), concatenated as in a demonstration file.

    The layout of mairl_jax.data.format (whose `Demonstrations` is the validated file object that mairl_jax.data
    builds from this one, `data.from_expert`); envs only produce the arrays and never import the file format.
    env: env name. obs: float32 [sum(ep_len) + E, obs_dim], s_0..s_L of each episode, concatenated.
    act: float32 [sum(ep_len), act_dim]. rew: float32 [sum(ep_len)]. ep_len: int64 [E]. terminated: bool [E].
    """

    env: str
    obs: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    ep_len: np.ndarray
    terminated: np.ndarray

    @classmethod
    def concat(cls, env: str, episodes: Sequence[tuple]) -> "Episodes":
        """From a list of (obs [L+1, obs_dim], act [L, act_dim], rew [L], terminated: bool)."""
        obs, act, rew, terminated = zip(*episodes)
        return cls(env=env, obs=np.concatenate(obs).astype(np.float32), act=np.concatenate(act).astype(np.float32),
                   rew=np.concatenate(rew).astype(np.float32),
                   ep_len=np.array([np.shape(a)[0] for a in act], dtype=np.int64),
                   terminated=np.array(terminated, dtype=bool))

    @property
    def num_episodes(self) -> int:
        """E."""
        return int(self.ep_len.shape[0])

    @property
    def num_steps(self) -> int:
        """sum(ep_len): the number of transitions."""
        return int(self.ep_len.sum())

    def returns(self) -> np.ndarray:
        """[E] float64: undiscounted sum of rew over each episode."""
        starts = np.concatenate([[0], np.cumsum(self.ep_len)[:-1]]).astype(np.int64)
        return np.add.reduceat(self.rew.astype(np.float64), starts)


class Env(Protocol):
    spec: EnvSpec

    def reset(self, key: jax.Array) -> EnvState:
        """New episode from PRNG key. Returns EnvState with obs [obs_dim]."""

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """Advance one step with action [act_dim] (one-hot if discrete); auto-resets on term or trunc."""
