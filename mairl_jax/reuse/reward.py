"""The learned reward of a run as a reusable, pure JAX function, and env wrappers that train on it.

    r = reward.load("runs/pointmass-mairl-s0")        # LearnedReward: r(obs, act, next_obs[, term]) -> [...]
    env = reward.relabel(registry.make("pointmass"), r)  # our Env interface, reward replaced by r
    benv = reward.brax_relabel(brax_env, r)              # a brax Env (e.g. for brax's PPO), reward replaced by r

Which reward (kind, params):
- MAIRL / AIRL (the AIRL discriminator f = g + gamma (1 - term) h(s') - h(s)): kind "g" (default) is the
  disentangled reward g(s) or g(s, a) (state-only runs ignore act); kind "f" is the shaped f, the quantity the
  policy was trained on (the policy's objective adds -alpha log pi; that entropy term is not part of r).
- GAIL / MGAIL: the generator reward of the discriminator, softplus(l) or the logit l (disc.gail_reward);
  GAN-GCL: the state reward -c(s). Neither has a shaping term: "g" and "f" are the same function.
- params "ema" (default) is the moving average of D's parameters, the reward the run reports (GridWorld's
  reward_pearson); "current" is D as the policy last saw it.
Every network input goes through the run's expert normaliser inside r: callers pass raw observations/actions.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Literal

import jax
import jax.numpy as jnp
from flax import struct

from envs.base import EnvState, StepOut
from mairl_jax import algos
from mairl_jax.config import Config
from mairl_jax.nets.normalizer import Normalizer
from mairl_jax.reuse.saved_run import RunDirError, SavedRun, open_run


def _airl_score(cfg: Config, kind: str) -> tuple[Callable, bool]:
    from mairl_jax.nets.discriminator import AirlDiscriminator

    disc = AirlDiscriminator(cfg.disc, cfg.reward_input == "s", cfg.train.gamma)
    if kind == "g":  # g(s) of a state-only run ignores the action; the shaped f never does
        return (lambda p, o, a, o2, term: disc.g(p, o, a)), cfg.reward_input == "s"
    return (lambda p, o, a, o2, term: disc.f(p, o, a, o2, term)), False


def _gail_score(cfg: Config, kind: str) -> tuple[Callable, bool]:
    from mairl_jax.baselines.gail_discriminator import GailDiscriminator

    disc = GailDiscriminator(cfg.disc)
    return (lambda p, o, a, o2, term: disc.reward(p, o, a)), False


def _gan_gcl_score(cfg: Config, kind: str) -> tuple[Callable, bool]:
    from mairl_jax.baselines.gan_gcl import GanGclCritic

    critic = GanGclCritic(cfg.disc, None, cfg.train.horizon, cfg.train.num_envs, cfg.train.entropy_weight)
    return (lambda p, o, a, o2, term: critic.state_reward(p, o)), True


# AlgoInfo.reward -> (cfg, kind) -> (score, state_only); score(params, obs_n, act_n, next_obs_n, term)
SCORERS = {"airl": _airl_score, "gail": _gail_score, "gan_gcl": _gan_gcl_score}


@struct.dataclass
class LearnedReward:
    """r(obs [..., do], act [..., da], next_obs [..., do], term [...] = 0) -> reward [...], raw (unnormalised)
    inputs. A pytree: pass it into jit as an argument (its parameters stay arrays, not constants)."""

    params: Any
    norm: Normalizer
    score: Callable = struct.field(pytree_node=False)
    kind: str = struct.field(pytree_node=False, default="g")
    state_only: bool = struct.field(pytree_node=False, default=True)

    def __call__(self, obs: jax.Array, act: jax.Array, next_obs: jax.Array, term: jax.Array | float = 0.0):
        n = self.norm
        term = jnp.broadcast_to(jnp.asarray(term, jnp.float32), obs.shape[:-1])
        return self.score(self.params, n.obs(obs), n.act(act), n.obs(next_obs), term)


def from_run(run: SavedRun, kind: Literal["g", "f"] = "g", params: Literal["ema", "current"] = "ema") -> LearnedReward:
    """The LearnedReward of an opened run (see the module docstring for kind and params)."""
    algo = run.cfg.algo
    info = algos.REGISTRY.get(algo)
    if info is None or info.reward is None:
        raise RunDirError(f"error: {algo} learns no reward (run dir {run.run_dir}); choose a run of "
                          f"{', '.join(algos.names(lambda i: i.reward is not None))}")
    if kind not in ("g", "f") or params not in ("ema", "current"):
        raise RunDirError(f"error: kind must be 'g' or 'f' and params 'ema' or 'current' (got {kind!r}, {params!r})")
    disc_params = run.state.disc_ema if params == "ema" else run.state.disc_params
    score, state_only = SCORERS[info.reward](run.cfg, kind)
    return LearnedReward(params=disc_params, norm=run.norm, score=score, kind=kind, state_only=state_only)


def load(run_dir, kind: Literal["g", "f"] = "g", params: Literal["ema", "current"] = "ema") -> LearnedReward:
    """The learned reward of the newest good checkpoint in run_dir: r(obs, act, next_obs[, term]) -> [...].

    Default: g of the moving-average discriminator, with the run's normaliser inside (module docstring).
    """
    return from_run(open_run(run_dir), kind, params)


# --- env wrappers ----------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RelabeledEnv:
    """An env of our interface (envs/base.py) whose StepOut.reward is reward(obs, act, next_obs, term).

    `inner` keeps the original env: score a policy trained here by its true return on `inner`."""

    inner: Any
    reward: LearnedReward

    @property
    def spec(self):
        return self.inner.spec

    def reset(self, key: jax.Array) -> EnvState:
        return self.inner.reset(key)

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """As inner.step; the reward [] is the learned one of (s_t, a_t, true s_{t+1}, term)."""
        new_state, out = self.inner.step(state, action)
        r = self.reward(state.obs, action, out.next_obs, out.term)
        return new_state, out.replace(reward=r.astype(out.reward.dtype))


def relabel(env, reward: LearnedReward) -> RelabeledEnv:
    """env (our interface) with its reward replaced by `reward` (see RelabeledEnv)."""
    return RelabeledEnv(env, reward)


def brax_relabel(env, reward: LearnedReward):
    """A brax `Env` (brax.envs.base.Env, unwrapped: brax's trainers add their episode/auto-reset wrappers
    around it) whose state.reward is the learned reward; the true reward is kept in state.info['true_reward']."""
    from brax.envs.base import Wrapper

    class _Relabeled(Wrapper):
        def reset(self, rng):
            state = self.env.reset(rng)
            return state.replace(info={**state.info, "true_reward": jnp.zeros_like(state.reward)})

        def step(self, state, action):
            nxt = self.env.step(state, action)
            r = reward(state.obs, action, nxt.obs, nxt.done).astype(nxt.reward.dtype)
            return nxt.replace(reward=r, info={**nxt.info, "true_reward": nxt.reward})

    return _Relabeled(env)
