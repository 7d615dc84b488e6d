"""The trained policy of a run as pure JAX act functions (no training code needed to roll it out).

    pi = actor.load("runs/pointmass-mairl-s0")
    a = pi.act(obs, key)     # a sample: obs [..., do], one PRNG key -> action [..., da]
    a = pi.mode(obs)         # deterministic: the mean action (clipped / squashed as in training) or the argmax
                             # one-hot action (discrete envs); what a run's `return_mean_action` evaluates

Works for every algorithm with a policy network (mairl, mgail, gail, airl, gan_gcl, bc). Observations are
raw: the run's expert normaliser is applied inside. Discrete actions are one-hot rows.
"""
from __future__ import annotations

from typing import Any

import jax
from flax import struct

from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.nets.policy import Policy
from mairl_jax.reuse.saved_run import SavedRun, open_run


@struct.dataclass
class LoadedPolicy:
    """A run's policy network with its parameters and normaliser (a pytree: pass it into jit as an argument)."""

    params: Any
    norm: Normalizer
    policy: Policy = struct.field(pytree_node=False)

    def act(self, obs: jax.Array, key: jax.Array) -> jax.Array:
        """A sampled action [..., da] for obs [..., do] (Gaussian as in training, or Gumbel-max if discrete)."""
        eps = self.policy.noise(key, obs.shape[:-1])
        return self.policy.act(self.params, self.norm.obs(obs), eps)[0]

    def mode(self, obs: jax.Array) -> jax.Array:
        """The deterministic action [..., da] for obs [..., do]."""
        return self.policy.mode(self.params, self.norm.obs(obs))

    def log_prob(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """log pi(action | obs) [...] (the same density the run trained with)."""
        return self.policy.log_prob(self.params, self.norm.obs(obs), action)


def from_run(run: SavedRun) -> LoadedPolicy:
    """The LoadedPolicy of an opened run."""
    return LoadedPolicy(params=run.policy_params, norm=run.norm, policy=Policy.for_env(run.cfg.policy, run.env))


def load(run_dir) -> LoadedPolicy:
    """The policy of the newest good checkpoint in run_dir (see the module docstring)."""
    return from_run(open_run(run_dir))
