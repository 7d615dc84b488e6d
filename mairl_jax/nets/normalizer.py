"""Input normalisation, applied at the input of policy, D and F (and to F's targets, the state changes).

The centre is the expert's mean. The scale is the expert's std, floored per dimension at FLOOR_FRACTION of the
std of an EXPLORATION reference: transitions of uniform random actions in the action box from the env's own
reset distribution (`exploration`, `fit(..., floor=...)`). Why: D and F are trained on the policy's transitions
as well as the expert's, and a slow, smooth expert can have a tiny spread (UR5: joint actions std 0.01-0.04,
joint-velocity changes 0.002-0.02, 1-7% of random exploration's) that puts an exploring policy's transitions
tens to hundreds of expert stds out (measured on ur5_reach: normalised actions 10-35, velocity changes
30-250), where F's fit and D's logits blow up. With the floor such a transition is at most ~1 / FLOOR_FRACTION
stds out. Why a fraction and not the full exploration std: an expert legitimately spreads less than random
actions (pointmass: 0.44 of exploration's in its least-spread dimension, HalfCheetah 0.77); below that the
floor leaves the expert's statistics exactly as they were. std == 0 in every source -> 1.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mairl_jax.types import Transitions

FLOOR_FRACTION = 0.25  # of the exploration std: below every well-spread expert measured (0.44 pointmass, 0.77 HC)


@struct.dataclass
class Normalizer:
    """Per-dimension statistics. obs_*: [obs_dim]; act_*: [act_dim]; delta_*: [obs_dim] of s' - s."""

    obs_mean: jax.Array
    obs_std: jax.Array
    act_mean: jax.Array
    act_std: jax.Array
    delta_mean: jax.Array
    delta_std: jax.Array
    obs_lo: jax.Array  # [obs_dim] expert minimum (imagined rollouts are clipped to [obs_lo, obs_hi])
    obs_hi: jax.Array

    def obs(self, x: jax.Array) -> jax.Array:
        """[..., obs_dim] -> normalised."""
        return (x - self.obs_mean) / self.obs_std

    def act(self, a: jax.Array) -> jax.Array:
        """[..., act_dim] -> normalised."""
        return (a - self.act_mean) / self.act_std

    def delta(self, d: jax.Array) -> jax.Array:
        """[..., obs_dim] state change -> normalised."""
        return (d - self.delta_mean) / self.delta_std

    def undelta(self, d_n: jax.Array) -> jax.Array:
        """Normalised state change [..., obs_dim] -> raw units."""
        return d_n * self.delta_std + self.delta_mean


def _std(x: jax.Array, floor: jax.Array | None = None) -> jax.Array:
    """Per-dimension std of x [M, d], at least `floor` [d] if given; 1 where it is still (near) zero."""
    s = jnp.std(x, axis=0)
    if floor is not None:
        s = jnp.maximum(s, floor)
    return jnp.where(s < 1e-6, 1.0, s)


def fit(obs: jax.Array, act: jax.Array, next_obs: jax.Array, enabled: bool = True,
        floor: "Normalizer | None" = None) -> Normalizer:
    """Statistics of expert transitions obs [M, do], act [M, da], next_obs [M, do].

    floor: a Normalizer (e.g. `fit` of `exploration` transitions) whose stds lower-bound these, per dimension;
    None keeps the expert's own. enabled=False gives the identity (used for one-hot GridWorld inputs, where 1/std
    of rare cells explodes).
    """
    if not enabled:
        do, da = obs.shape[-1], act.shape[-1]
        zo, oo, za, oa = jnp.zeros(do), jnp.ones(do), jnp.zeros(da), jnp.ones(da)
        return Normalizer(zo, oo, za, oa, zo, oo, obs.min(0), obs.max(0))
    delta = next_obs - obs
    fl = (lambda name: None) if floor is None else (lambda name: getattr(floor, name))
    return Normalizer(obs.mean(0), _std(obs, fl("obs_std")), act.mean(0), _std(act, fl("act_std")), delta.mean(0),
                      _std(delta, fl("delta_std")), obs.min(0), obs.max(0))


def exploration(env, key: jax.Array, num_envs: int, steps: int) -> Transitions:
    """Transitions [num_envs * steps] of uniform random actions in [-1, 1]^da (continuous envs) from fresh env
    resets: the scale an exploring policy's data can have, for `fit(..., floor=fit(*exploration(...)))`.
    No gradient; the env auto-resets at episode ends, and next_obs is the true pre-reset s'."""
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
    da = env.spec.act_dim

    def step(s, k):
        a = jax.random.uniform(k, (num_envs, da), minval=-1.0, maxval=1.0)
        s2, out = jax.vmap(env.step)(s, a)
        return s2, Transitions(obs=s.obs, act=a, next_obs=out.next_obs, term=out.term)

    _, tr = jax.lax.scan(step, state, jax.random.split(k_act, steps))
    return jax.tree.map(lambda x: x.reshape(num_envs * steps, *x.shape[2:]), tr)


def fit_with_exploration(env, key: jax.Array, expert: Transitions, num_envs: int, steps: int) -> Normalizer:
    """The default continuous normaliser: expert statistics with stds floored at FLOOR_FRACTION of those of
    `exploration` (num_envs x steps random-action transitions drawn with `key`). Discrete envs: the identity."""
    if env.spec.discrete:
        return fit(expert.obs, expert.act, expert.next_obs, enabled=False)
    ref = fit(*(lambda r: (r.obs, r.act, r.next_obs))(exploration(env, key, num_envs, steps)))
    floor = ref.replace(obs_std=FLOOR_FRACTION * ref.obs_std, act_std=FLOOR_FRACTION * ref.act_std,
                        delta_std=FLOOR_FRACTION * ref.delta_std)
    return fit(expert.obs, expert.act, expert.next_obs, floor=floor)
