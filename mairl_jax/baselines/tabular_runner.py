"""Runs the tabular GridWorld IRL baselines (algos `maxent_irl`, `lp_irl`) in the shared harness.

The reward r [S] comes from baselines.tabular (MaxEnt IRL by soft value iteration, or Ng & Russell's LP);
the evaluated policy is the soft-optimal policy of r under the expert's own model (soft value iteration,
gamma = train.gamma, temperature 1); the mean-action return is that of its greedy (argmax) policy.
Known dynamics, no env interaction: env_steps = 0. Tabular envs only (registry.EnvInfo.tabular: GridWorld).
"""
from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import gridworld as gw
from envs import registry
from mairl_jax.run import evaluate
from mairl_jax.baselines import tabular
from mairl_jax.baselines.dispatch import start
from mairl_jax.config import Config
from mairl_jax.run.logging import JsonlSink
from mairl_jax.run.loop import Harness, RunError, finalize

MAXENT_ITERS = 200  # tabular.maxent_irl's default number of Adam steps


@struct.dataclass
class TabularState:
    reward: jax.Array  # [S] learned state reward
    pi: jax.Array  # [S, A] soft-optimal policy of `reward`
    iteration: jax.Array
    env_steps: jax.Array


def _act_fn(state: TabularState, deterministic: bool):
    if deterministic:
        return lambda obs, k: jax.nn.one_hot(jnp.argmax(obs @ state.pi, -1), state.pi.shape[1])
    return evaluate.tabular_act_fn(state.pi)


def run(cfg: Config) -> dict:
    """Fits the reward from the demonstrations, evaluates its soft-optimal policy, writes the run directory."""
    if not registry.info(cfg.env).tabular:
        tabular_envs = [n for n in registry.names() if registry.info(n).tabular]
        raise ValueError(f"--algo {cfg.algo}: a tabular method, for tabular envs ({', '.join(tabular_envs)}); "
                         f"got --env {cfg.env}")
    cfg, env, demos, _ = start(cfg)
    episodes = [(*demos.episode(i), bool(demos.terminated[i])) for i in range(demos.num_episodes)]
    t0 = time.time()
    if cfg.algo == "maxent_irl":
        reward, iters = tabular.maxent_irl(episodes, gamma=cfg.train.gamma, iters=MAXENT_ITERS), MAXENT_ITERS
    elif cfg.algo == "lp_irl":
        reward, iters = tabular.lp_irl(episodes, gamma=cfg.train.gamma), 1
    else:
        raise RunError(f"tabular_runner: unknown algo {cfg.algo!r}")
    pi, _, _ = gw.soft_value_iteration(reward, cfg.train.gamma)
    state = TabularState(reward=jnp.asarray(reward, jnp.float32), pi=jnp.asarray(pi, jnp.float32),
                         iteration=jnp.int32(iters), env_steps=jnp.int32(0))
    wall = time.time() - t0
    key_eval = jax.random.split(jax.random.PRNGKey(cfg.seed))[1]
    returns = evaluate.episode_returns(env, _act_fn(state, False), jax.random.fold_in(key_eval, iters),
                                       cfg.train.eval_episodes)
    sink = JsonlSink(Path(cfg.run_dir) / "metrics.jsonl", None)
    sink.write({"iteration": iters, "env_steps": 0, "wall_s": wall, "return_mean": float(np.mean(returns))})
    num_a = env.spec.act_dim
    h = Harness(title=cfg.algo, init=None, chunk=None, act_fn=_act_fn,
                learned_reward=lambda s: np.broadcast_to(np.asarray(s.reward, np.float64)[:, None], (s.reward.shape[0], num_a)))
    return finalize(cfg, env, demos, state, h, sink.rows, key_eval)
