"""Brax/MJX continuous-control envs (halfcheetah, ant, hopper, walker2d, humanoid, ...: SUPPORTED) behind the
project's functional Env interface. `registry.make(name, backend='native')` gives the same env on MuJoCo's C
engine instead (envs/native_mujoco.py, ~10-30x faster on a CPU, no gradients); envs/engines.py picks the engine,
and what both engines share (names, variants, mass scaling, the state dtype fix, html) is envs/brax_base.py.

`BraxEnv(name, backend='mjx', episode_length=1000, differentiable=False, reset_mode='auto', **env_kwargs)`
(or `BraxEnv(name, env=<a built brax PipelineEnv>, ...)` for an env brax does not know by name, e.g. UR5's)
steps the RAW brax env (no EpisodeWrapper / AutoResetWrapper) and does its own time limit and auto-reset:

- `reset(key) -> EnvState(obs [obs_dim] f32, t=0 i32, key, inner=brax.envs.State)`.
- `step(state, action [act_dim]) -> (EnvState, StepOut)`: `term` = brax `done` (ant falling; halfcheetah never
  terminates), `trunc` = (t + 1 >= episode_length) and not term, `StepOut.next_obs` = the TRUE pre-reset s_{t+1}.
  On term or trunc the returned EnvState is a fresh episode: a new random initial state drawn from a split of
  `state.key` (the env's own reset distribution), t = 0.

`EnvState.inner` is the brax `State` (fields pipeline_state, obs, reward, done, metrics, info); for the mjx
backend `inner.pipeline_state` is a `brax.mjx.base.State` (an `mjx.Data` plus q, qd, x, xd).

Auto-reset cost. Under jax.vmap a `lax.cond` on a per-env predicate becomes a select that computes both
branches, so whatever the reset computes is paid on EVERY step by every env. A full brax reset runs
`mjx.forward` (collision + constraint solve) plus a select over the whole mjx.Data: +48% (halfcheetah) and
+62% (ant) per step, measured below. The `cheap` reset (default for mjx, `reset_mode='auto'`) runs the env's own `reset` (same RNG use, same noise, same obs and
metrics) with `pipeline_init` swapped for: take the stepped pipeline state, set qpos/qvel to the sampled ones,
zero time/act/ctrl/qacc_warmstart (as mjx.make_data does), and recompute only kinematics + com_pos + com_vel, so
`x`, `xd`, `q`, `qd` (all that the rewards, observations and the html viewer read) are exact. The remaining
derived mjx fields (contacts, constraint rows, qacc, ...) are stale in the reset state only, and `mjx.step`
recomputes all of them from qpos/qvel before using them; tests check that a step from a cheap reset equals a
step from a full reset. Non-mjx backends use the full reset. Outside vmap the lax.cond really branches and the
reset is only computed on done steps.

Measured on the 2-core CPU dev machine (jax 0.10.2, brax 0.14.2, mujoco-mjx 3.17), 8 envs, jit(vmap(step))
in a lax.scan of 200 steps (ms per vmapped step of all 8 envs), best of 10 interleaved rounds after compile
(`python -m envs.brax_envs` reproduces it). Other jobs shared the two cores (load 6-9), so the process CPU time per step is the reliable
column; wall clock was up to 2x that:

                        halfcheetah                     ant
  CPU ms per step       none 2.36  full 3.48  cheap 2.47   none 0.86  full 1.40  cheap 1.05
  overhead vs none           -     +48%       +5%              -      +62%       +21%
  env steps/s (8 envs)  ~3400 / ~2300 / ~3200             ~9300 / ~5700 / ~7700  (CPU-time based)
  compile of the scan   33 s / 55 s / 59 s (load ~9)      26 s / 56 s / 42 s
  jit of vmapped reset  20-35 s under the same load

('none' is the raw brax step with no auto-reset logic at all; 'full' auto-resets with brax's reset.)

`differentiable=True` sets the MJX constraint solver to one iteration (`opt.iterations = 1`): reverse-mode
AD through MJX's solver while_loop fails otherwise (brax's ant already uses 1 iteration on mjx).

`to_html(env, states)` renders a rollout with brax.io.html (the viewer only needs each pipeline state's `x`).
"""
from __future__ import annotations

import copy
import time
from typing import Any

import jax
import jax.numpy as jnp

from envs.base import EnvSpec, EnvState, StepOut
from envs.brax_base import (BACKENDS, FACTORY_BACKENDS, SUPPORTED, VARIANTS, MassScale,  # noqa: F401  (re-exported)
                            canonical, save_html, scale_masses, to_html, wrap_state)


class BraxEnv:
    """One brax env (any of SUPPORTED, or one given as `env`) implementing envs.base.Env; vmap it for N envs."""

    def __init__(
        self,
        name: str,
        backend: str = "mjx",
        episode_length: int = 1000,
        differentiable: bool = False,
        reset_mode: str = "auto",
        mass_scale: MassScale = (),
        *,
        env: Any = None,
        **env_kwargs: Any,
    ):
        """name: brax env name; backend: mjx | generalized | positional | spring; episode_length: time limit
        (a truncation); differentiable: make step reverse-mode differentiable (mjx: solver iterations = 1);
        reset_mode: 'auto' (cheap for mjx, full otherwise) | 'cheap' (mjx only) | 'full'; mass_scale: ((body,
        factor), ...) changed dynamics (scale_masses; mjx and generalized only); env: a brax env built already
        (any PipelineEnv on `backend`, e.g. envs.ur5_reach.Ur5Reach) to wrap under `name` instead of brax's env
        `name`; env_kwargs: passed to brax.envs.get_environment (e.g. reset_noise_scale, ctrl_cost_weight)."""
        if env is None and name not in SUPPORTED:
            raise ValueError(f"BraxEnv supports {SUPPORTED}, got '{name}'")
        if env is not None and env_kwargs:
            raise ValueError(f"BraxEnv: env options {sorted(env_kwargs)} go to the brax env's constructor, not here")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got '{backend}'")
        if episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        if reset_mode == "auto":
            reset_mode = "cheap" if backend == "mjx" else "full"
        if reset_mode not in ("cheap", "full"):
            raise ValueError(f"reset_mode must be 'auto', 'cheap' or 'full', got {reset_mode!r}")
        if reset_mode == "cheap" and backend != "mjx":
            raise ValueError(f"reset_mode 'cheap' needs backend 'mjx', got backend '{backend}'")

        if env is None:
            from brax import envs as brax_envs

            env = brax_envs.get_environment(name, backend=backend, **env_kwargs)
        if mass_scale:
            if backend not in ("mjx", "generalized"):  # spring / positional rebuild their System by hand
                raise ValueError(f"mass_scale needs backend 'mjx', 'generalized' or 'native', got '{backend}'")
            env.sys = scale_masses(env.sys, mass_scale)
        if differentiable and backend == "mjx":
            env.sys = env.sys.tree_replace({"opt.iterations": 1})
        self._env = env
        self.backend = backend
        self.reset_mode = reset_mode
        # brax's env.observation_size runs reset op by op (over a minute for MJX on CPU); trace it instead.
        obs_shape = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape
        if len(obs_shape) != 1:
            raise ValueError(f"expected a flat observation, got shape {obs_shape}")
        obs_dim = obs_shape[0]
        self.spec = EnvSpec(
            name=name,
            obs_dim=int(obs_dim),
            act_dim=int(env.action_size),
            discrete=False,
            episode_length=int(episode_length),
            differentiable=bool(differentiable),
            binary_actions=tuple(getattr(env, "binary_actions", ())),
        )

    # ----------------------------------------------------------------------------------------------
    @property
    def brax_env(self):
        """The raw brax env (its `sys` is what brax.io.html and PPO need)."""
        return self._env

    @property
    def sys(self):
        return self._env.sys

    def reset(self, key: jax.Array) -> EnvState:
        """New episode from PRNG key: EnvState(obs [obs_dim] f32, t=0, key, inner=brax State)."""
        key, key_init = jax.random.split(key)
        return wrap_state(key, self._env.reset(key_init))

    def _reset_like(self, key: jax.Array, template) -> EnvState:
        """Same distribution (and bit-identical obs) as reset(key), using the cheap init when enabled."""
        if self.reset_mode != "cheap":
            return self.reset(key)
        key, key_init = jax.random.split(key)
        # A shallow copy of the env (made at trace time, so it sees the current sys) whose pipeline_init is
        # the kinematics-only init: its reset() is the env's own (same RNG splits, noise, obs, metrics).
        cheap = copy.copy(self._env)
        sys = cheap.sys
        cheap.pipeline_init = lambda q, qd, act=None, ctrl=None: _cheap_mjx_init(sys, template, q, qd)
        return wrap_state(key, cheap.reset(key_init))

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """Advance one step with action [act_dim]; auto-resets on term or trunc (see module docstring)."""
        inner = state.inner
        # brax envs update state.metrics in place: give them a fresh dict so the caller's state is untouched.
        inner = inner.replace(metrics=dict(inner.metrics), info=dict(inner.info))
        nxt = self._env.step(inner, action)
        nxt = canonical(nxt)
        next_obs = nxt.obs.astype(jnp.float32)
        term = (nxt.done > 0).astype(jnp.float32)
        t1 = state.t + 1
        trunc = jnp.logical_and(t1 >= self.spec.episode_length, term == 0).astype(jnp.float32)
        done = jnp.logical_or(term > 0, trunc > 0)
        stepped = EnvState(obs=next_obs, t=t1, key=state.key, inner=nxt)
        new_state = jax.lax.cond(
            done,
            lambda: self._reset_like(state.key, nxt.pipeline_state),
            lambda: stepped,
        )
        out = StepOut(
            next_obs=next_obs,
            reward=nxt.reward.astype(jnp.float32),
            term=term,
            trunc=trunc,
        )
        return new_state, out


def _cheap_mjx_init(sys, template, q: jax.Array, qd: jax.Array):
    """A brax mjx pipeline State at (q, qd) without mjx.forward: inputs as in mjx.make_data, then kinematics,
    com_pos and com_vel (enough for x, xd). Every other derived field is recomputed by the next mjx.step."""
    from brax.base import Motion, Transform
    from mujoco import mjx

    d = template.replace(
        qpos=q,
        qvel=qd,
        time=jnp.zeros_like(template.time),
        act=jnp.zeros_like(template.act),
        ctrl=jnp.zeros_like(template.ctrl),
        qacc_warmstart=jnp.zeros_like(template.qacc_warmstart),
    )
    d = mjx.kinematics(sys, d)
    d = mjx.com_pos(sys, d)
    d = mjx.com_vel(sys, d)
    x = Transform(pos=d.xpos[1:], rot=d.xquat[1:])
    cvel = Motion(vel=d.cvel[1:, 3:], ang=d.cvel[1:, :3])
    offset = Transform.create(pos=d.xpos[1:, :] - d.subtree_com[sys.body_rootid[1:]])
    xd = offset.vmap().do(cvel)
    return d.replace(q=d.qpos, qd=d.qvel, x=x, xd=xd)


# --------------------------------------------------------------------------------------------------
def benchmark(name: str, n_envs: int = 8, steps: int = 200, rounds: int = 10) -> list[dict]:
    """Steady-state ms per vmapped env step of a jitted lax.scan rollout, for three step variants:
    'none' (the raw brax step, no auto-reset logic), 'full' (auto-reset with brax's reset) and 'cheap' (the
    default for mjx). episode_length = steps + 1, so no reset happens but the vmapped select is paid, as it
    is on every step. Variants are timed interleaved (best of `rounds`) so that a busy machine biases none;
    cpu_ms_per_step (process CPU time, all threads) is the robust number when other jobs share the cores."""
    variants = {}
    for mode in ("none", "full", "cheap"):
        env = BraxEnv(name, episode_length=steps + 1, reset_mode="full" if mode == "none" else mode)
        keys = jax.random.split(jax.random.PRNGKey(0), n_envs)
        t0 = time.perf_counter()
        state = jax.block_until_ready(jax.jit(jax.vmap(env.reset))(keys))
        t_reset = time.perf_counter() - t0
        act = 0.3 * jnp.ones((n_envs, env.spec.act_dim))

        if mode == "none":
            def body(s, _, env=env, act=act):
                inner = jax.vmap(env.brax_env.step)(s.inner, act)
                return s.replace(inner=inner, obs=inner.obs), inner.reward
        else:
            def body(s, _, env=env, act=act):
                s, out = jax.vmap(env.step)(s, act)
                return s, out.reward

        run = jax.jit(lambda s, body=body: jax.lax.scan(body, s, None, length=steps))
        t0 = time.perf_counter()
        compiled = run.lower(state).compile()
        t_compile = time.perf_counter() - t0
        jax.block_until_ready(compiled(state))
        variants[mode] = dict(fn=compiled, state=state, compile_s=t_compile, reset_jit_s=t_reset,
                              wall=float("inf"), cpu=float("inf"))
    for _ in range(rounds):
        for v in variants.values():
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(v["fn"](v["state"]))
            v["wall"] = min(v["wall"], time.perf_counter() - t0)
            v["cpu"] = min(v["cpu"], time.process_time() - c0)
    rows = []
    for mode, v in variants.items():
        ms = 1e3 * v["wall"] / steps
        rows.append(dict(env=name, mode=mode, ms_per_step=round(ms, 3), env_steps_per_s=round(n_envs * 1e3 / ms),
                         cpu_ms_per_step=round(1e3 * v["cpu"] / steps, 3),
                         compile_s=round(v["compile_s"], 1), reset_jit_s=round(v["reset_jit_s"], 1)))
    return rows


if __name__ == "__main__":
    import sys as _sys

    for env_name in _sys.argv[1:] or ("halfcheetah", "ant"):
        for row in benchmark(env_name):
            print(row, flush=True)
