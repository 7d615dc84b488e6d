"""PointMass: a small differentiable continuous-control env with a real (PD-controller) expert, for CI tests.

A 2-D point mass with linear velocity damping must reach a goal. State: pos [2], vel [2], goal [2].
Reset: pos ~ U[-1, 1]^2, goal ~ U[-1, 1]^2, vel = 0. Step (the env clips the action to [-1, 1] itself, so a
policy may output unclipped actions):

    a    = clip(action, -1, 1)
    vel' = (1 - DAMPING) * vel + DT * ACCEL_SCALE * a
    pos' = pos + DT * vel'                                   (no walls)
    r(s, a, s') = -||goal - pos'|| - CONTROL_COST * ||a||^2

Observation: [pos, vel, goal - pos] (6, float32). Episodes are truncated after `episode_length` steps (never
terminated); `step` auto-resets like every env of the project (envs/base.py): `StepOut.next_obs` is the true
pre-reset s_{t+1}, and after a truncation the returned EnvState is a fresh episode drawn from state.key.
With these constants the expert goes from corner (-1, -1) to a goal at (1, 1) with 22 steps of saturated thrust
(accelerating, then braking), and the mass keeps its speed (damping 0.1 per step), so a controller that ignores
velocity overshoots.

The expert is a PD controller, `clip(KP * (goal - pos) - KD * vel, -1, 1)`, whose gains were chosen by a grid
search maximising the mean return (see `expert_action`); like a clipped-Gaussian-mean MuJoCo expert, many of
its action components are exactly +-1.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import Episodes, EnvSpec, EnvState, StepOut

OBS_DIM = 6
ACT_DIM = 2
DT = 0.1
DAMPING = 0.1
ACCEL_SCALE = 1.25
CONTROL_COST = 0.01
# PD gains of the expert: the argmax of the mean return (2 x 1000 episodes) over KP in {10, 12, 16, 20, 24, 28, 32,
# 40} x KD in {3, 3.5, 4, 4.5, 5, 6, 7, 8, 10}. The optimum is a flat ridge KP/KD ~ 4 (16/4 is within 0.001).
# Mean return -9.84; the best P-only controller (KD = 0, KP = 12) gets -13.8 and overshoots the goal by 0.32
# from the far corner (PD: 0.03). About 21% of the expert's action components are exactly +-1.
KP = 20.0
KD = 5.0


@struct.dataclass
class PointMassInner:
    """pos [2], vel [2], goal [2] float32."""

    pos: jax.Array
    vel: jax.Array
    goal: jax.Array


def _obs(inner: PointMassInner) -> jax.Array:
    return jnp.concatenate([inner.pos, inner.vel, inner.goal - inner.pos]).astype(jnp.float32)


def _norm(x: jax.Array) -> jax.Array:
    """||x|| over the last axis with a finite (zero) gradient at x = 0 (jnp.linalg.norm's is NaN there)."""
    sq = jnp.sum(x * x, axis=-1)
    safe = jnp.where(sq > 0, sq, 1.0)
    return jnp.where(sq > 0, jnp.sqrt(safe), 0.0)


@dataclasses.dataclass(frozen=True)
class PointMass:
    """Functional PointMass env (see module docstring)."""

    episode_length: int = 50

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec("pointmass", OBS_DIM, ACT_DIM, discrete=False, episode_length=self.episode_length,
                       differentiable=True)

    def reset(self, key: jax.Array) -> EnvState:
        """Uniform pos and goal in [-1, 1]^2, zero velocity. Returns EnvState with obs [6]."""
        key, key_pos, key_goal = jax.random.split(key, 3)
        inner = PointMassInner(
            pos=jax.random.uniform(key_pos, (2,), jnp.float32, -1.0, 1.0),
            vel=jnp.zeros(2, jnp.float32),
            goal=jax.random.uniform(key_goal, (2,), jnp.float32, -1.0, 1.0),
        )
        return EnvState(obs=_obs(inner), t=jnp.int32(0), key=key, inner=inner)

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """action: [2], clipped to [-1, 1] here. Auto-resets after the time limit."""
        s = state.inner
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        vel = (1.0 - DAMPING) * s.vel + DT * ACCEL_SCALE * a
        pos = s.pos + DT * vel
        nxt = PointMassInner(pos=pos, vel=vel, goal=s.goal)
        reward = -_norm(s.goal - pos) - CONTROL_COST * jnp.sum(a * a)
        t = state.t + 1
        trunc = (t >= self.episode_length).astype(jnp.float32)
        fresh = self.reset(state.key)
        done = trunc > 0
        new_inner = jax.tree.map(lambda f, n: jnp.where(done, f, n), fresh.inner, nxt)
        new_state = EnvState(obs=_obs(new_inner), t=jnp.where(done, 0, t).astype(jnp.int32), key=fresh.key,
                             inner=new_inner)
        out = StepOut(next_obs=_obs(nxt), reward=reward, term=jnp.float32(0.0), trunc=trunc)
        return new_state, out

    # The built-in expert (a capability the harness looks for: demos are generated, not shipped).
    def generate_demos(self, seed: int, episodes: int) -> Episodes:
        """`episodes` expert episodes, deterministic given seed (see expert_demos)."""
        return expert_demos(self, seed, episodes)

    def expert_act_fn(self):
        """The expert's act_fn(obs [E, 6], key) -> action [E, 2] for evaluate.episode_returns."""
        return expert_act_fn()


def make(episode_length: int = 50, backend: str | None = None, differentiable: bool = True) -> PointMass:
    """Registry factory (envs.registry): pure JAX, so always differentiable and `backend` (a physics engine
    choice) is moot."""
    return PointMass(episode_length)


def expert_action(obs: jax.Array, kp: float = KP, kd: float = KD) -> jax.Array:
    """The expert's deterministic action clip(kp * (goal - pos) - kd * vel, -1, 1): obs [..., 6] -> [..., 2]."""
    obs = jnp.asarray(obs, jnp.float32)
    return jnp.clip(kp * obs[..., 4:6] - kd * obs[..., 2:4], -1.0, 1.0)


def expert_act_fn(kp: float = KP, kd: float = KD):
    """act_fn for evaluate.episode_returns: act_fn(obs [E, 6], key) -> expert action [E, 2] (key unused)."""
    return lambda obs, key: expert_action(obs, kp, kd)


def _rollout(env: PointMass, key: jax.Array, episodes: int, kp: float, kd: float):
    """One full episode per env from fresh resets through env.step, with the expert's action.

    Returns (obs0 [E, 6], act [L, E, 2], next_obs [L, E, 6], rew [L, E]).
    """
    states = jax.vmap(env.reset)(jax.random.split(key, episodes))

    def step(states, _):
        act = expert_action(states.obs, kp, kd)
        states, out = jax.vmap(env.step)(states, act)
        return states, (act, out.next_obs, out.reward)

    _, (act, next_obs, rew) = jax.lax.scan(step, states, None, length=env.spec.episode_length)
    return states.obs, act, next_obs, rew


_ROLLOUTS: dict = {}


def expert_demos(env: PointMass, seed: int, episodes: int, kp: float = KP, kd: float = KD) -> Episodes:
    """`episodes` full expert episodes (episode_length steps each); deterministic given seed (mairl_jax.data's
    from_expert makes them a validated Demonstrations).

    Recorded through env.step, so each episode's last observation is the true pre-reset s_L; actions are the
    clipped deterministic expert action; every episode is truncated (terminated=False).
    """
    fn_key = (env, episodes, kp, kd)
    if fn_key not in _ROLLOUTS:
        _ROLLOUTS[fn_key] = jax.jit(lambda k: _rollout(env, k, episodes, kp, kd))
    obs0, act, next_obs, rew = (np.asarray(x) for x in _ROLLOUTS[fn_key](jax.random.PRNGKey(seed)))
    eps = []
    for i in range(episodes):
        obs = np.concatenate([obs0[i][None], next_obs[:, i]], axis=0).astype(np.float32)
        eps.append((obs, act[:, i].astype(np.float32), rew[:, i].astype(np.float32), False))
    return Episodes.concat("pointmass", eps)


def saturated_fraction(act: np.ndarray) -> float:
    """Fraction of action components exactly at +-1."""
    return float(np.mean(np.abs(np.asarray(act)) == 1.0))
