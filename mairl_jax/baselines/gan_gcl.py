"""GAN-GCL (Finn, Christiano, Abbeel, Levine 2016): a trajectory-level energy discriminator, PPO generator.

The cost c(s) is an MLP on the (normalised) state; a trajectory segment tau = (s_0, a_0, ..., s_{T-1}, a_{T-1})
has energy E(tau) = sum_t c(s_t), i.e. the learned state reward is r(s) = -c(s). With the policy's density
q(tau) = prod_t pi(a_t | s_t) (the dynamics factors cancel) and the partition function estimated by
importance sampling from the policy's own segments,
    log Z = log (1/M) sum_j exp(-E(tau_j)) / q(tau_j),
the discriminator is D(tau) = exp(-E)/Z / (exp(-E)/Z + q), i.e. logit(tau) = -E(tau) - log Z - log q(tau),
trained by BCE on expert segments (label 1) vs policy segments (label 0); log q of both under the current
policy, without gradient. The generator maximises E_q[-E(tau)] + alpha H(q): PPO on the per-step reward
r(s_t) - alpha log pi(a_t|s_t), alpha = train.entropy_weight.

Segments are the N columns of each T-step rollout and windows of length T of the expert episodes. With
T = the episode length and all envs started together (GridWorld's defaults: T = 20) they are whole episodes.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import Env
from mairl_jax.baselines.dispatch import Harness, run_loop, start
from mairl_jax.baselines.adversarial_ppo import PRESETS as _GAIL_PRESETS
from mairl_jax.baselines.adversarial_ppo import adversarial_harness
from mairl_jax.config import Config, DiscConfig, env_family
from mairl_jax.data.format import Demonstrations
from mairl_jax.nets.discriminator import bce_loss, disc_metrics, generator_reward
from mairl_jax.nets.networks import MLP
from mairl_jax.nets.policy import Policy
from mairl_jax.run.loop import RunError
from mairl_jax.types import Rollout

sg = jax.lax.stop_gradient

# As AIRL's, with alpha = 0.5: at alpha = 1 the learned per-step cost is too flat (policy entropy stays near
# uniform, normalized return ~0.55); at 0.3 the policy overshoots the expert (~1.25).
PRESETS = {
    (("gan_gcl",) + k[1:]): {**v, "train": {**v["train"], "entropy_weight": 0.5}}
    for k, v in _GAIL_PRESETS.items() if k[0] == "airl"
}
PPO_SETTINGS = {("gan_gcl", "gridworld"): dict(ent_coef=0.0, epochs=4, minibatches=4)}


@struct.dataclass
class ExpertSegments:
    """Expert episodes of equal length L: obs [E, L, do] (s_0..s_{L-1}), act [E, L, da]."""

    obs: jax.Array
    act: jax.Array


def expert_segments(demos: Demonstrations) -> ExpertSegments:
    """Episodes of the demonstrations, cut to the shortest episode's length."""
    length = int(demos.ep_len.min())
    obs, act = [], []
    for i in range(demos.num_episodes):
        o, a, _ = demos.episode(i)
        obs.append(o[:length])
        act.append(a[:length])
    return ExpertSegments(obs=jnp.asarray(np.stack(obs)), act=jnp.asarray(np.stack(act)))


class _CostNet(nn.Module):
    cfg: DiscConfig

    @nn.compact
    def __call__(self, obs_n):
        return MLP(self.cfg.hidden, self.cfg.depth, 1)(obs_n)[..., 0]


@dataclasses.dataclass(frozen=True)
class GanGclCritic:
    """The trajectory-level discriminator as an AdversarialCritic of adversarial_ppo.AdversarialPpo."""

    cfg: DiscConfig
    policy: Policy
    horizon: int  # T: steps per segment
    num_segments: int  # expert segments per minibatch (the policy side uses the rollout's N columns)
    entropy_weight: float
    recovers_reward = True

    @property
    def net(self) -> _CostNet:
        return _CostNet(self.cfg)

    def init(self, key, obs_dim, act_dim):
        return self.net.init(key, jnp.zeros((obs_dim,)))

    def state_reward(self, params, obs_n) -> jax.Array:
        """r(s) = -c(s) [...]."""
        return -self.net.apply(params, obs_n)

    def segment_logits(self, params, policy_params, norm, obs, act, log_z=None):
        """obs [T, M, do], act [T, M, da] -> (logits [M], log_z []); log_z from these segments if not given."""
        obs_n = norm.obs(obs)
        neg_energy = jnp.sum(self.state_reward(params, obs_n), 0)
        log_q = jnp.sum(sg(self.policy.log_prob(policy_params, obs_n, act)), 0)
        if log_z is None:
            log_z = jax.nn.logsumexp(neg_energy - log_q) - jnp.log(neg_energy.shape[0])
        return neg_energy - log_z - log_q, log_z

    def loss(self, params, policy_params, norm, rollout: Rollout, expert: ExpertSegments, key):
        """BCE of D(tau) on the rollout's N policy segments and num_segments expert windows."""
        t = self.horizon
        n_eps, length = expert.obs.shape[:2]
        if length < t:
            raise RunError(f"gan_gcl: expert episodes ({length} steps) are shorter than train.horizon ({t})")
        k_ep, k_start = jax.random.split(key)
        ep = jax.random.randint(k_ep, (self.num_segments,), 0, n_eps)
        t0 = jax.random.randint(k_start, (self.num_segments,), 0, length - t + 1)
        idx = t0[None, :] + jnp.arange(t)[:, None]  # [T, M]
        e_obs, e_act = expert.obs[ep[None, :], idx], expert.act[ep[None, :], idx]
        l_pol, log_z = self.segment_logits(params, policy_params, norm, rollout.obs, rollout.act)
        l_exp, _ = self.segment_logits(params, policy_params, norm, e_obs, e_act, log_z)
        loss = bce_loss(l_exp, l_pol)
        return loss, {**disc_metrics(loss, l_exp, l_pol), "log_z": log_z}

    def reward(self, params, norm, obs, act, next_obs, term, logp):
        return generator_reward(self.state_reward(params, norm.obs(obs)), logp, self.entropy_weight)

    def learned_reward(self, params, norm, num_states, num_actions):
        r = self.state_reward(params, norm.obs(jnp.eye(num_states)))
        return jnp.broadcast_to(r[:, None], (num_states, num_actions))


def harness(cfg: Config, env: Env, demos: Demonstrations, expert) -> Harness:
    policy = Policy.for_env(cfg.policy, env)
    critic = GanGclCritic(cfg.disc, policy, cfg.train.horizon, cfg.train.num_envs, cfg.train.entropy_weight)
    return adversarial_harness(cfg, env, expert, critic, "GAN-GCL", PPO_SETTINGS.get((cfg.algo, env_family(cfg.env)), {}),
                               disc_data=expert_segments(demos))


def run(cfg: Config) -> dict:
    """Trains GAN-GCL (state-only cost) with a PPO generator and writes the run directory. Returns the summary."""
    if cfg.reward_input != "s":
        raise RunError("gan_gcl learns a state-only cost: use --reward-input s")
    cfg, env, demos, expert = start(cfg)
    return run_loop(cfg, env, demos, harness(cfg, env, demos, expert))
