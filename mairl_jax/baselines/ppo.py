"""PPO in pure JAX, generic over the env interface (envs/base.py): the generator of GAIL, AIRL and GAN-GCL, and
the PPO of the CPU expert trainer (experiments/train_expert_cpu.py: its own numpy env loop and networks, this
module's `gae`, `ppo_objective` and `minibatch_epochs`).

The policy is the core's `Policy` (categorical over one-hot actions for discrete envs, through its
`log_prob`/`logits`; Gaussian, optionally tanh-squashed, for continuous ones); the value function is an MLP
on the normalised observation. One iteration: `collect` T steps of N envs (the env state carries over),
relabel the reward with any function of (obs, act, next_obs, term, logp) [T, N] (the adversarial methods
plug their frozen discriminator in there), GAE(lambda) advantages, then `epochs` passes of `minibatches`
clipped-surrogate Adam steps. Everything is jittable and depends on the PRNG key alone (vmappable over seeds).

GAE bootstraps from V(next_obs), the TRUE s_{t+1}: only a termination zeroes it, a time limit does not;
either one stops the advantage recursion.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs.base import Env, EnvState
from mairl_jax.config import Config
from mairl_jax.nets.networks import MLP
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.nets.policy import Policy
from mairl_jax.core.rollout import collect
from mairl_jax.types import Rollout

# reward_fn(obs [T, N, do], act [T, N, da], next_obs [T, N, do], term [T, N], logp [T, N]) -> [T, N]
RewardFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class PpoConfig:
    """PPO hyperparameters (static)."""

    num_envs: int = 64
    """N: parallel environments."""
    horizon: int = 20
    """T: steps per env per iteration."""
    gamma: float = 0.9
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """Clip range of the probability ratio."""
    epochs: int = 4
    """Passes over each batch of N*T transitions."""
    minibatches: int = 4
    """Minibatches per pass (N*T must be divisible by it)."""
    lr: float = 3e-4
    """Adam learning rate of policy and value function."""
    max_grad_norm: float = 0.5
    """Global-norm clip of each minibatch gradient."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    value_hidden: int = 64
    """Hidden units per layer of the value MLP."""
    value_depth: int = 2
    """Hidden layers of the value MLP."""
    normalize_adv: bool = True
    """Standardise advantages per minibatch."""


def ppo_config(cfg: Config, **overrides) -> PpoConfig:
    """PpoConfig from a run Config: N, T, gamma, policy lr and grad clip come from cfg; the rest from `overrides`."""
    t = cfg.train
    base = dict(num_envs=t.num_envs, horizon=t.horizon, gamma=t.gamma, lr=cfg.policy.lr, max_grad_norm=t.grad_clip)
    return PpoConfig(**{**base, **overrides})


@struct.dataclass
class PpoState:
    """Policy and value parameters, their Adam state, env states [N], normaliser, key and counters."""

    policy_params: Any
    value_params: Any
    opt: Any
    env_state: EnvState
    norm: Normalizer
    key: jax.Array
    iteration: jax.Array  # [] int32, PPO iterations done (collections)
    env_steps: jax.Array  # [] int32, env steps collected


class _ValueNet(nn.Module):
    hidden: int
    depth: int

    @nn.compact
    def __call__(self, obs_n):
        return MLP(self.hidden, self.depth, 1)(obs_n)[..., 0]


def gae(reward, value, next_value, term, trunc, gamma: float, lam: float):
    """(advantages, returns), all [T, N]. delta_t = r_t + gamma (1 - term_t) V(s'_t) - V(s_t);
    A_t = delta_t + gamma lam (1 - done_t) A_{t+1}, done = term or trunc; A_T = 0."""
    delta = reward + gamma * (1.0 - term) * next_value - value
    cont = 1.0 - jnp.maximum(term, trunc)

    def back(adv_next, x):
        d, c = x
        adv = d + gamma * lam * c * adv_next
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(reward[0]), (delta, cont), reverse=True)
    return adv, adv + value


def ppo_objective(logp, logp_old, adv, value, ret, ent, clip: float, vf_coef: float, ent_coef: float,
                  normalize_adv: bool = True):
    """PPO's loss on one minibatch: clipped surrogate + vf_coef * value MSE - ent_coef * entropy.

    logp, logp_old, adv, value, ret: [B] (log pi of the batch's actions now and at collection, advantages, V now,
    returns); ent: [] the policy's entropy estimate. Returns (loss [], metrics {pg_loss, value_loss, entropy,
    approx_kl, clip_frac}).
    """
    log_ratio = logp - logp_old
    ratio = jnp.exp(log_ratio)
    if normalize_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * adv))
    v_loss = 0.5 * jnp.mean((value - ret) ** 2)
    loss = pg + vf_coef * v_loss - ent_coef * ent
    metrics = {"pg_loss": pg, "value_loss": v_loss, "entropy": ent, "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
               "clip_frac": jnp.mean(jnp.abs(ratio - 1.0) > clip)}
    return loss, metrics


def minibatch_epochs(step: Callable, carry, batch: dict, key: jax.Array, epochs: int, minibatches: int):
    """`epochs` passes over `batch` (leaves [S, ...]), each in `minibatches` random minibatches of S / minibatches.

    step(carry, minibatch) -> (carry, metrics) (e.g. one Adam step). Returns (carry, metrics [epochs, minibatches]).
    """
    size = jax.tree.leaves(batch)[0].shape[0]
    if size % minibatches:
        raise ValueError(f"ppo: the batch ({size}) must be divisible by minibatches ({minibatches})")

    def epoch(carry, k):
        perm = jax.random.permutation(k, size)
        batches = jax.tree.map(lambda x: x[perm].reshape(minibatches, size // minibatches, *x.shape[1:]), batch)
        return jax.lax.scan(step, carry, batches)

    return jax.lax.scan(epoch, carry, jax.random.split(key, epochs))


def entropy(policy: Policy, params, obs_n, eps):
    """Per-sample entropy (discrete: exact; continuous: reparameterised -log pi of a = act(obs, eps)) [...]."""
    if policy.discrete:
        logits = jax.nn.log_softmax(policy.logits(params, obs_n))
        return -jnp.sum(jnp.exp(logits) * logits, -1)
    return -policy.act(params, obs_n, eps)[1]


def ppo_loss(params, policy: Policy, value_net: _ValueNet, cfg: PpoConfig, batch: dict):
    """Clipped surrogate + value MSE - entropy bonus on one minibatch (leaves [B, ...]). Returns (loss, metrics)."""
    obs_n = batch["obs_n"]
    logp = policy.log_prob(params["policy"], obs_n, batch["act"])
    v = value_net.apply(params["value"], obs_n)
    ent = jnp.mean(entropy(policy, params["policy"], obs_n, batch["eps"]))
    loss, m = ppo_objective(logp, batch["logp_old"], batch["adv"], v, batch["ret"], ent, cfg.clip, cfg.vf_coef,
                            cfg.ent_coef, cfg.normalize_adv)
    return loss, {f"ppo_{k}": x for k, x in m.items()}


@dataclasses.dataclass(frozen=True)
class Ppo:
    """PPO bound to its config, policy and env (static); state and data are arguments."""

    cfg: PpoConfig
    policy: Policy
    env: Env

    @property
    def value_net(self) -> _ValueNet:
        return _ValueNet(self.cfg.value_hidden, self.cfg.value_depth)

    @property
    def tx(self) -> optax.GradientTransformation:
        return optax.chain(optax.clip_by_global_norm(self.cfg.max_grad_norm), optax.adam(self.cfg.lr, eps=1e-5))

    def init(self, key: jax.Array, norm: Normalizer, expert_act: jax.Array | None = None) -> PpoState:
        """Fresh state from a PRNG key (norm: the expert normaliser, identity for one-hot envs; expert_act [M, da]:
        the expert's actions, for Policy.init)."""
        k_pol, k_val, k_env, key = jax.random.split(key, 4)
        obs_dim = self.env.spec.obs_dim
        pol = self.policy.init(k_pol, obs_dim, norm, expert_act)
        val = self.value_net.init(k_val, jnp.zeros((obs_dim,)))
        env_state = jax.vmap(self.env.reset)(jax.random.split(k_env, self.cfg.num_envs))
        zero = jnp.int32(0)
        return PpoState(policy_params=pol, value_params=val, opt=self.tx.init({"policy": pol, "value": val}),
                        env_state=env_state, norm=norm, key=key, iteration=zero, env_steps=zero)

    def collect(self, state: PpoState) -> tuple[PpoState, Rollout]:
        """T steps of N envs with the current policy (no gradient). Returns (state, Rollout [T, N])."""
        key, k_col = jax.random.split(state.key)
        env_state, rollout = collect(self.env, self.policy, state.norm, state.policy_params, state.env_state, k_col,
                                     self.cfg.horizon)
        return state.replace(env_state=env_state, key=key, env_steps=state.env_steps + rollout.reward.size), rollout

    def update(self, state: PpoState, rollout: Rollout, reward: jax.Array) -> tuple[PpoState, dict]:
        """PPO epochs on a rollout [T, N] with the given reward [T, N]. Returns (state, metrics of scalars)."""
        c, norm = self.cfg, state.norm
        t, n = reward.shape
        size = t * n
        obs_n, next_n = norm.obs(rollout.obs), norm.obs(rollout.next_obs)
        value = self.value_net.apply(state.value_params, obs_n)
        next_value = self.value_net.apply(state.value_params, next_n)
        adv, ret = gae(reward, value, next_value, rollout.term, rollout.trunc, c.gamma, c.gae_lambda)
        logp_old = self.policy.log_prob(state.policy_params, obs_n, rollout.act)  # consistent with ppo_loss
        flat = jax.tree.map(lambda x: x.reshape(size, *x.shape[2:]),
                            {"obs_n": obs_n, "act": rollout.act, "eps": rollout.eps, "logp_old": logp_old,
                             "adv": adv, "ret": ret})
        grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)

        def minibatch(carry, batch):
            params, opt = carry
            (_, m), grads = grad_fn(params, self.policy, self.value_net, c, batch)
            updates, opt = self.tx.update(grads, opt, params)
            return (optax.apply_updates(params, updates), opt), m

        key, k_ep = jax.random.split(state.key)
        params = {"policy": state.policy_params, "value": state.value_params}
        (params, opt), m = minibatch_epochs(minibatch, (params, state.opt), flat, k_ep, c.epochs, c.minibatches)
        state = state.replace(policy_params=params["policy"], value_params=params["value"], opt=opt, key=key,
                              iteration=state.iteration + 1)
        return state, {**jax.tree.map(jnp.mean, m), "ppo_reward": jnp.mean(reward)}

    def iterate(self, state: PpoState, reward_fn: Optional[RewardFn] = None) -> tuple[PpoState, dict]:
        """collect + relabel (reward_fn; None = the true env reward) + update. Returns (state, metrics)."""
        state, rollout = self.collect(state)
        reward = rollout.reward if reward_fn is None else reward_fn(
            rollout.obs, rollout.act, rollout.next_obs, rollout.term, rollout.logp)
        state, m = self.update(state, rollout, reward)
        return state, {**m, "true_reward": jnp.mean(rollout.reward)}

    def make_chunk(self, iters: int, reward_fn: Optional[RewardFn] = None):
        """jit(scan(iterate)) over `iters` iterations: state -> (state, metrics [iters])."""
        return jax.jit(lambda s: jax.lax.scan(lambda st, _: self.iterate(st, reward_fn), s, None, length=iters))
