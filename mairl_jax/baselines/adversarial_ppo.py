"""The adversarial-PPO harness: a PPO generator (baselines/ppo.py) against a discriminator, for GAIL and AIRL
(algos `gail`, `airl`) and, with its own critic, GAN-GCL (gan_gcl.py).

One iteration: PPO collects T steps of N envs -> K_D discriminator minibatch updates on B policy transitions
(from this iteration's rollout) and B expert transitions -> PPO update on the reward of the updated, frozen
discriminator. During the first train.warmup_iters iterations only D trains. A discriminator enters through an
`AdversarialCritic` (init, loss, reward, learned_reward):

- GAIL (`GailCritic`): gail_discriminator.GailDiscriminator; reward softplus(l) (or l), minus alpha log pi
  (GAIL's causal-entropy term, alpha = train.entropy_weight; 0 disables it). No reward recovery is reported.
- AIRL (`AirlCritic`): the core's AirlDiscriminator (g(s) or g(s, a) by --reward-input, shaping h) trained with the
  core's trainer.disc_loss; reward = discriminator.generator_reward(f, log pi, alpha = train.entropy_weight);
  the reported reward is g of the moving average of D's parameters (disc.ema), as for MAIRL.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs.base import Env
from mairl_jax.run import evaluate
from mairl_jax.nets import normalizer
from mairl_jax.baselines.dispatch import Harness, bind_data, run_loop, start
from mairl_jax.run.loop import Program
from mairl_jax.baselines.ppo import Ppo, PpoState, ppo_config
from mairl_jax.baselines.gail_discriminator import GailDiscriminator, gail_loss
from mairl_jax.config import Config, env_family
from mairl_jax.data.demos import sample as sample_expert
from mairl_jax.nets.discriminator import AirlDiscriminator, below_max_accuracy, generator_reward
from mairl_jax.core.optim import guarded_step
from mairl_jax.nets.policy import Policy
from mairl_jax.core.trainer import disc_loss as airl_disc_loss
from mairl_jax.types import Rollout, Transitions

sg = jax.lax.stop_gradient

# GridWorld: 200 iterations of 64 envs x 20 steps (256k env steps), K_D = 2 minibatches of 256, PPO lr 3e-4.
# The tiny preset only evaluates on fewer episodes: the cost of a run is compiling it, not its iterations.
_GRID = {"train": {"iterations": 200, "iters_per_chunk": 10, "warmup_iters": 2},
         "disc": {"updates_per_iter": 2, "batch": 256, "ema": 0.05}, "policy": {"lr": 3e-4}}
_TINY = {"eval_episodes": 200, "num_envs": 64}  # MAIRL's tiny preset has 16 envs


def _preset(base: dict, **train) -> dict:
    return {**base, "train": {**base["train"], **train}}


PRESETS = {
    # GAIL: alpha = 0.2 (reward softplus(l) - alpha log pi); at 0.1 the policy oscillates more around the expert,
    # at 1.0 it stays near uniform (normalized return ~0.7).
    ("gail", "gridworld", "paper"): _preset(_GRID, entropy_weight=0.2),
    ("gail", "gridworld", "tiny"): _preset(_GRID, entropy_weight=0.2, **_TINY),
    # AIRL: alpha = train.entropy_weight = 1 (the GridWorld preset's AIRL optimum).
    ("airl", "gridworld", "paper"): _GRID,
    ("airl", "gridworld", "tiny"): _preset(_GRID, **_TINY),
    # Continuous control (measured on pointmass, docs/DESIGN.md): GAIL's softplus(l) reward saturates (every policy
    # sample gets ~0, normalized return -1.1 whatever alpha, D regularisation or D learning rate); the logit
    # log D - log(1 - D) keeps the ranking (0.90). GAIL's D has no log pi, so alpha = 1 (AIRL's optimum) swamps
    # it (-1.1): GAIL keeps a small causal-entropy weight.
    ("gail", "continuous", "*"): {"train": {"entropy_weight": 0.1}, "disc": {"gail_reward": "logit"}},
}
# PPO settings that are not Config fields, per (algo, env family); anything else takes PpoConfig's defaults.
PPO_SETTINGS = {
    ("gail", "gridworld"): dict(ent_coef=0.01, epochs=4, minibatches=4),
    ("airl", "gridworld"): dict(ent_coef=0.0, epochs=4, minibatches=4),  # the entropy is in the reward (alpha)
}


def disc_batches(key: jax.Array, rollout: Rollout, expert: Transitions, batch: int):
    """(policy [batch], expert [batch]) transitions for one D step."""
    k_pol, k_exp, _, _ = jax.random.split(key, 4)  # 4: the streams of runs made when D's inputs could be noised
    return sample_rollout(k_pol, rollout, batch), sample_expert(k_exp, expert, batch)


def sample_rollout(key: jax.Array, rollout: Rollout, n: int) -> Transitions:
    """n transitions drawn uniformly (with replacement) from a rollout [T, N]: leaves [n, ...]."""
    t, num = rollout.term.shape
    k_t, k_n = jax.random.split(key)
    i, j = jax.random.randint(k_t, (n,), 0, t), jax.random.randint(k_n, (n,), 0, num)
    return Transitions(obs=rollout.obs[i, j], act=rollout.act[i, j], next_obs=rollout.next_obs[i, j],
                       term=rollout.term[i, j])


class AdversarialCritic(Protocol):
    """What the adversarial-PPO loop needs from a discriminator (parameters explicit, jittable)."""

    recovers_reward: bool  # learned_reward is defined (GridWorld reward recovery is reported)

    def init(self, key, obs_dim: int, act_dim: int): ...

    def loss(self, params, policy_params, norm, rollout: Rollout, expert, key) -> tuple[jax.Array, dict]:
        """D's loss on policy samples from rollout [T, N] and expert samples; returns (loss, metrics)."""

    def reward(self, params, norm, obs, act, next_obs, term, logp) -> jax.Array:
        """The generator's reward [T, N] (PPO's reward_fn with D's parameters bound)."""

    def learned_reward(self, params, norm, num_states: int, num_actions: int):
        """GridWorld: the recovered reward [S, A], or None."""


@dataclasses.dataclass(frozen=True)
class GailCritic:
    disc: GailDiscriminator
    batch: int
    entropy_weight: float = 0.0  # optional causal-entropy term: reward softplus(l) - alpha log pi
    recovers_reward = False

    def init(self, key, obs_dim, act_dim):
        return self.disc.init(key, obs_dim, act_dim)

    def loss(self, params, policy_params, norm, rollout, expert, key):
        return gail_loss(params, self.disc, norm, *disc_batches(key, rollout, expert, self.batch))

    def reward(self, params, norm, obs, act, next_obs, term, logp):
        return self.disc.reward(params, norm.obs(obs), norm.act(act)) - self.entropy_weight * logp

    def learned_reward(self, params, norm, num_states, num_actions):
        return None


@dataclasses.dataclass(frozen=True)
class AirlCritic:
    disc: AirlDiscriminator
    policy: Policy
    batch: int
    entropy_weight: float
    recovers_reward = True

    def init(self, key, obs_dim, act_dim):
        return self.disc.init(key, obs_dim, act_dim)

    def loss(self, params, policy_params, norm, rollout, expert, key):
        return airl_disc_loss(params, self.disc, self.policy, policy_params, norm,
                              *disc_batches(key, rollout, expert, self.batch))

    def reward(self, params, norm, obs, act, next_obs, term, logp):
        f = self.disc.f(params, norm.obs(obs), norm.act(act), norm.obs(next_obs), term)
        return generator_reward(f, logp, self.entropy_weight)

    def learned_reward(self, params, norm, num_states, num_actions):
        return evaluate.learned_state_reward(self.disc, params, norm, num_states, num_actions)


# --- the adversarial-PPO loop -------------------------------------------------------------------------------
@struct.dataclass
class AdvState:
    """PPO's state, D's parameters, Adam state and moving average, counters."""

    ppo: PpoState
    disc_params: Any
    disc_opt: Any
    disc_ema: Any
    iteration: jax.Array  # [] int32
    key: jax.Array

    @property
    def env_steps(self) -> jax.Array:
        return self.ppo.env_steps


@dataclasses.dataclass(frozen=True)
class AdversarialPpo:
    """collect -> K_D updates of D -> PPO on D's reward (after the warm-up). Static; state is an argument."""

    cfg: Config
    ppo: Ppo
    critic: Any  # AdversarialCritic

    @property
    def tx(self):
        return optax.adam(self.cfg.disc.lr)

    @property
    def env(self) -> Env:
        """The training env (what the sweep's program owner names)."""
        return self.ppo.env

    def init(self, key: jax.Array, expert: Transitions) -> AdvState:
        k_ppo, k_disc, key = jax.random.split(key, 3)
        spec = self.ppo.env.spec
        norm = normalizer.fit(expert.obs, expert.act, expert.next_obs, enabled=not spec.discrete)
        params = self.critic.init(k_disc, spec.obs_dim, spec.act_dim)
        return AdvState(ppo=self.ppo.init(k_ppo, norm, expert.act), disc_params=params, disc_opt=self.tx.init(params),
                        disc_ema=params, iteration=jnp.int32(0), key=key)

    def update_disc(self, state: AdvState, rollout: Rollout, expert, key: jax.Array):
        c = self.cfg.disc
        pp, norm = state.ppo.policy_params, state.ppo.norm

        def one(carry, k):
            params, opt = carry
            (_, m), grads = jax.value_and_grad(self.critic.loss, has_aux=True)(params, pp, norm, rollout, expert, k)
            gate = below_max_accuracy(m, c.max_accuracy)
            params, opt, _ = guarded_step(self.tx, params, opt, grads, gate)
            return (params, opt), {**m, "disc_updated": gate.astype(jnp.float32)}

        keys = jax.random.split(key, c.updates_per_iter)
        (params, opt), m = jax.lax.scan(one, (state.disc_params, state.disc_opt), keys)
        ema = optax.incremental_update(params, state.disc_ema, c.ema)
        return state.replace(disc_params=params, disc_opt=opt, disc_ema=ema), jax.tree.map(jnp.mean, m)

    def update(self, state: AdvState, expert):
        """One iteration. Returns (state, metrics of scalars)."""
        key, k_disc = jax.random.split(state.key)
        ppo_state, rollout = self.ppo.collect(state.ppo)
        state, m_disc = self.update_disc(state.replace(ppo=ppo_state, key=key), rollout, expert, k_disc)
        reward = self.critic.reward(sg(state.disc_params), ppo_state.norm, rollout.obs, rollout.act,
                                    rollout.next_obs, rollout.term, rollout.logp)
        new_ppo, m_ppo = self.ppo.update(ppo_state, rollout, reward)
        active = state.iteration >= self.cfg.train.warmup_iters
        ppo_state = jax.tree.map(lambda a, b: jnp.where(active, a, b), new_ppo, ppo_state)
        state = state.replace(ppo=ppo_state, iteration=state.iteration + 1)
        return state, {**m_disc, **m_ppo, "true_reward": jnp.mean(rollout.reward)}

    def make_chunk(self):
        def chunk(state, expert):
            return jax.lax.scan(lambda s, _: self.update(s, expert), state, None, length=self.cfg.train.iters_per_chunk)
        return jax.jit(chunk)


def adversarial_harness(cfg: Config, env: Env, expert: Transitions, critic, title: str, ppo_settings: dict,
                        disc_data=None) -> Harness:
    """Harness of an adversarial-PPO method (GAIL, AIRL, GAN-GCL) for the host loop (loop.train).

    expert: transitions [M] (the normaliser); disc_data: what critic.loss takes as expert data (default: expert).
    """
    policy = Policy.for_env(cfg.policy, env)
    algo = AdversarialPpo(cfg, Ppo(ppo_config(cfg, **ppo_settings), policy, env), critic)
    spec = env.spec
    learned = None
    if critic.recovers_reward:
        import numpy as np  # float64 [S, A], as the reward recovery has always been computed for the baselines

        learned = lambda s: np.asarray(critic.learned_reward(s.disc_ema, s.ppo.norm, spec.obs_dim, spec.act_dim),
                                       np.float64)
    data = expert if disc_data is None else disc_data
    unbound = algo.make_chunk()
    return Harness(
        title=title, init=jax.jit(lambda k: algo.init(k, expert)), chunk=bind_data(unbound, data),
        act_fn=lambda s, det: evaluate.policy_act_fn(policy, s.ppo.policy_params, s.ppo.norm, det),
        learned_reward=learned, curve_keys=("return_mean", "disc_loss", "ppo_reward", "ppo_entropy"),
        program=Program(lambda k, _: algo.init(k, expert), unbound, data, owner=algo))


def harness(cfg: Config, env: Env, expert: Transitions) -> Harness:
    """GAIL or AIRL (by cfg.algo) for the host loop (loop.train)."""
    settings = PPO_SETTINGS.get((cfg.algo, env_family(cfg.env)), {})
    policy = Policy.for_env(cfg.policy, env)
    if cfg.algo == "gail":
        critic = GailCritic(GailDiscriminator(cfg.disc), cfg.disc.batch, cfg.train.entropy_weight)
        return adversarial_harness(cfg, env, expert, critic, "GAIL", settings)
    disc = AirlDiscriminator(cfg.disc, cfg.reward_input == "s", cfg.train.gamma)
    critic = AirlCritic(disc, policy, cfg.disc.batch, cfg.train.entropy_weight)
    return adversarial_harness(cfg, env, expert, critic, f"AIRL({cfg.reward_input})", settings)


def run(cfg: Config) -> dict:
    """Trains GAIL or AIRL (cfg.algo) with a PPO generator and writes the run directory. Returns the summary."""
    cfg, env, demos, expert = start(cfg)
    return run_loop(cfg, env, demos, harness(cfg, env, expert))
