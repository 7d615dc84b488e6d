"""Behavioural cloning: maximum likelihood of the expert's actions under the core's Policy networks.

One iteration = one Adam step (lr = policy.lr) on the mean NLL of policy.bc_batch expert transitions drawn with
replacement. No env interaction (env_steps stays 0); no learned reward.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs.base import Env
from mairl_jax.run import evaluate
from mairl_jax.nets import normalizer
from mairl_jax.baselines.dispatch import Harness, bind_data, run_loop, start
from mairl_jax.core.cloning import bc_loss
from mairl_jax.config import Config
from mairl_jax.data.demos import sample as sample_expert
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.core.optim import guarded_step
from mairl_jax.nets.policy import Policy
from mairl_jax.types import Transitions

# (algo, env or family, preset) -> {section: {field: value}} (see dispatch.with_preset)
_CONTINUOUS_TRAIN = {"iterations": 5000, "iters_per_chunk": 500}
PRESETS = {
    ("bc", "gridworld", "paper"): {"train": {"iterations": 2000, "iters_per_chunk": 200},
                                   "policy": {"bc_batch": 256}},
    ("bc", "gridworld", "tiny"): {"train": {"iterations": 600, "iters_per_chunk": 200, "eval_episodes": 200},
                                  "policy": {"bc_batch": 256}},
    ("bc", "continuous", "tiny"): {"train": _CONTINUOUS_TRAIN, "policy": {"bc_batch": 32}},
    ("bc", "continuous", "*"): {"train": _CONTINUOUS_TRAIN},
}


@struct.dataclass
class BcState:
    policy_params: Any
    opt: Any
    norm: Normalizer
    key: jax.Array
    iteration: jax.Array  # [] int32, gradient steps done
    env_steps: jax.Array  # [] int32, always 0


@dataclasses.dataclass(frozen=True)
class Bc:
    cfg: Config
    env: Env

    @property
    def policy(self) -> Policy:
        return Policy.for_env(self.cfg.policy, self.env)

    @property
    def tx(self):
        return optax.chain(optax.clip_by_global_norm(self.cfg.train.grad_clip), optax.adam(self.cfg.policy.lr))

    def init(self, key: jax.Array, expert: Transitions) -> BcState:
        k_pol, key = jax.random.split(key)
        norm = normalizer.fit(expert.obs, expert.act, expert.next_obs, enabled=not self.env.spec.discrete)
        params = self.policy.init(k_pol, self.env.spec.obs_dim, norm, expert.act)
        return BcState(policy_params=params, opt=self.tx.init(params), norm=norm, key=key,
                       iteration=jnp.int32(0), env_steps=jnp.int32(0))

    def update(self, state: BcState, expert: Transitions):
        """One Adam step on B expert transitions. Returns (state, metrics)."""
        key, k = jax.random.split(state.key)
        batch = sample_expert(k, expert, self.cfg.policy.bc_batch)
        (_, m), grads = jax.value_and_grad(bc_loss, has_aux=True)(state.policy_params, self.policy, state.norm, batch)
        params, opt, _ = guarded_step(self.tx, state.policy_params, state.opt, grads)
        return state.replace(policy_params=params, opt=opt, key=key, iteration=state.iteration + 1), m

    def make_chunk(self):
        def chunk(state, expert):
            return jax.lax.scan(lambda s, _: self.update(s, expert), state, None, length=self.cfg.train.iters_per_chunk)
        return jax.jit(chunk)


def harness(cfg: Config, env: Env, expert: Transitions) -> Harness:
    algo = Bc(cfg, env)
    return Harness(
        title="BC", init=jax.jit(lambda k: algo.init(k, expert)), chunk=bind_data(algo.make_chunk(), expert),
        act_fn=lambda s, det: evaluate.policy_act_fn(algo.policy, s.policy_params, s.norm, det),
        curve_keys=("return_mean", "bc_nll"))


def run(cfg: Config) -> dict:
    """Trains BC on the expert demonstrations of cfg and writes the run directory. Returns the summary."""
    cfg, env, demos, expert = start(cfg)
    return run_loop(cfg, env, demos, harness(cfg, env, expert))
