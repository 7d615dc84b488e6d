"""Evaluation: episode returns of a policy (stochastic or mean action) and GridWorld reward recovery."""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Env
from envs.gridworld import tabular_act_fn  # noqa: F401  (re-exported: the baselines score tabular policies)
from mairl_jax.run import metrics as M


def episode_returns(env: Env, act_fn: Callable, key: jax.Array, episodes: int) -> jax.Array:
    """True return of one full episode per env, from fresh resets: returns [episodes].

    act_fn(obs [E, do], key) -> action [E, da]. Steps after a termination are masked out.
    """
    key_reset, key_act = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(key_reset, episodes))

    def step(carry, k):
        states, alive, total = carry
        states, out = jax.vmap(env.step)(states, act_fn(states.obs, k))
        total = total + alive * out.reward
        return (states, alive * (1.0 - jnp.maximum(out.term, out.trunc)), total), None

    init = (states, jnp.ones(episodes), jnp.zeros(episodes))
    (_, _, total), _ = jax.lax.scan(step, init, jax.random.split(key_act, env.spec.episode_length))
    return total


def episode_returns_pair(env: Env, act_sampled: Callable, act_mean: Callable, key_sampled: jax.Array,
                         key_mean: jax.Array, episodes: int) -> tuple[jax.Array, jax.Array]:
    """episode_returns of two act_fns in ONE program: (sampled [episodes], mean [episodes]), each with the keys
    that episode_returns(env, act_fn, key, episodes) would use. On an accelerator an env step costs about the
    same for E or 2E envs, so both scores cost one evaluation's sequential steps."""
    keys = [jax.random.split(k) for k in (key_sampled, key_mean)]
    states = jax.vmap(env.reset)(jnp.concatenate([jax.random.split(k[0], episodes) for k in keys]))
    act_keys = jnp.stack([jax.random.split(k[1], env.spec.episode_length) for k in keys], 1)  # [T, 2, 2]

    def step(carry, k):
        states, alive, total = carry
        act = jnp.concatenate([act_sampled(states.obs[:episodes], k[0]), act_mean(states.obs[episodes:], k[1])])
        states, out = jax.vmap(env.step)(states, act)
        total = total + alive * out.reward
        return (states, alive * (1.0 - jnp.maximum(out.term, out.trunc)), total), None

    init = (states, jnp.ones(2 * episodes), jnp.zeros(2 * episodes))
    (_, _, total), _ = jax.lax.scan(step, init, act_keys)
    return total[:episodes], total[episodes:]


def policy_act_fn(policy, params, norm, deterministic: bool) -> Callable:
    """act_fn for episode_returns from a Policy: the mean/most likely action, or a sample."""
    if deterministic:
        return lambda obs, k: policy.mode(params, norm.obs(obs))
    return lambda obs, k: policy.act(params, norm.obs(obs), policy.noise(k, obs.shape[:1]))[0]


# Jitted evaluators, one per (env object, policy, episodes, mode): a sweep's per-seed finalize and every chunk
# of a run reuse one compiled program instead of retracing a closure over new parameters (minutes on MJX).
_EVALUATORS: dict = {}


def _cached(key: tuple, env: Env, make: Callable) -> Callable:
    if key not in _EVALUATORS:
        _EVALUATORS[key] = (env, jax.jit(make()))  # env kept alive so id(env) stays unique
    return _EVALUATORS[key][1]


def policy_returns(env: Env, policy, params, norm, key: jax.Array, episodes: int, deterministic: bool) -> jax.Array:
    """episode_returns [episodes] of a Policy with (params, norm); compiled once per env/policy/episodes/mode."""
    fn = _cached((id(env), policy, episodes, deterministic, "returns"), env, lambda: lambda p, n, k: episode_returns(
        env, policy_act_fn(policy, p, n, deterministic), k, episodes))
    return fn(params, norm, key)


def random_returns(env: Env, key: jax.Array, episodes: int) -> jax.Array:
    """episode_returns [episodes] of uniform random actions; compiled once per env and episodes."""
    fn = _cached((id(env), episodes, "random"), env, lambda: lambda k: episode_returns(
        env, random_act_fn(env.spec), k, episodes))
    return fn(key)


def policy_episode(env: Env, policy, params, norm, key: jax.Array):
    """record_episode of the mean-action policy: states stacked [episode_length, ...]; compiled once per env."""
    fn = _cached((id(env), policy, "episode"), env, lambda: lambda p, n, k: record_episode(
        env, policy_act_fn(policy, p, n, True), k))
    return fn(params, norm, key)


def random_act_fn(spec) -> Callable:
    """Uniform random actions: one-hot of a uniform index (discrete) or uniform in [-1, 1]."""
    if spec.discrete:
        return lambda obs, k: jax.nn.one_hot(jax.random.randint(k, obs.shape[:1], 0, spec.act_dim), spec.act_dim)
    return lambda obs, k: jax.random.uniform(k, (obs.shape[0], spec.act_dim), minval=-1.0, maxval=1.0)


def learned_state_reward(disc, disc_params, norm, num_states: int, num_actions: int) -> np.ndarray:
    """g on every one-hot (cell, action): [S, A] (constant over A for a state-only reward)."""
    cells = jnp.repeat(jnp.eye(num_states), num_actions, axis=0)
    acts = jnp.tile(jnp.eye(num_actions), (num_states, 1))
    g = disc.g(disc_params, norm.obs(cells), norm.act(acts))
    return np.asarray(g).reshape(num_states, num_actions)


def reward_recovery(true_s: np.ndarray, learned_sa: np.ndarray, gamma: float) -> dict:
    """Pearson of the action-averaged learned reward vs the true r(s) [S], and EPIC of R(s,a,s') tables."""
    num_s, num_a = learned_sa.shape
    true_sas = M.state_reward_to_sas(true_s, num_a)
    learned_sas = np.broadcast_to(learned_sa[:, :, None], (num_s, num_a, num_s))
    return {
        "reward_pearson": M.pearson(learned_sa.mean(1), true_s),
        "reward_epic": M.epic_distance(true_sas, learned_sas, gamma),
    }


def record_episode(env: Env, act_fn: Callable, key: jax.Array):
    """States of one episode of one env, stacked on a leading time axis [episode_length, ...] (for viewers)."""
    key_reset, key_act = jax.random.split(key)
    state = jax.tree.map(lambda x: x[None], env.reset(key_reset))

    def step(s, k):
        s, _ = jax.vmap(env.step)(s, act_fn(s.obs, k))
        return s, jax.tree.map(lambda x: x[0], s)

    _, states = jax.lax.scan(step, state, jax.random.split(key_act, env.spec.episode_length))
    return states
