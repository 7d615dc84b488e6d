"""Brax envs on MuJoCo's C engine: `NativeEnv`, the envs.base.Env protocol inside jit / vmap / lax.scan.

    env = NativeEnv("halfcheetah", episode_length=1000)        # or registry.make(name, backend="native")
    states = jax.vmap(env.reset)(keys); states, out = jax.jit(jax.vmap(env.step))(states, actions)

Why: MJX on a CPU runs ~200 (16 envs) .. ~1,000 (64 envs) halfcheetah env steps/s, MuJoCo's C engine ~27,000
per core on the very same MjModel.

Design (generic: every brax env with an mjx backend, no per-env reward/obs code). The brax env's OWN `reset` and
`step` run in JAX (same RNG use, reset noise, rewards, termination, metrics, observations) on a shallow copy of the
env whose physics is replaced: `pipeline_step` (n_frames mjx.step substeps) becomes one `jax.pure_callback` that
steps the whole vmapped batch in a `mujoco.batch.Batch` (vmap_method='broadcast_all': one host call per vmapped
step, nested vmaps flattened), and `pipeline_init` (mjx.forward) becomes a callback that runs mj_forward up to the
velocity stage, only for the envs whose mask (the done flag of the auto-reset) is set. The pipeline state the
env's code reads is a `NativePipelineState`: q, qd, and x, xd built from the engine's xpos / xquat / cvel /
subtree_com with brax's own formulas (brax.mjx.pipeline), which is all that brax's locomotion envs read
(checked for halfcheetah, ant, hopper, walker2d, humanoid, humanoidstandup, reacher, inverted_pendulum,
inverted_double_pendulum, pusher). As after mjx.step (and mj_step), x / xd describe the state before the last
substep.

Purity. `NativePipelineState.sim` is the simulator's WHOLE integration state (mjSTATE_INTEGRATION: time, qpos,
qvel, act, history, qacc_warmstart, ctrl, applied forces, mocap, eq_active, userdata, plugin state; float64,
carried bit-exactly as uint32 pairs so that it needs no jax_enable_x64). Each call loads every row from its
input, so the callbacks are pure functions: identical inputs give bitwise identical outputs at any thread
count (mujoco.batch's guarantee), and a run restored from a checkpoint of the EnvState continues bit-identically.
The warmstart matters: brax's ant / humanoid use 1 Newton iteration, whose result depends strongly on it.
Resets zero time, act, ctrl and warmstart (the model's defaults, as mjx.make_data); quaternions in qpos are
normalised (mjx.forward writes them back normalised, mj_forward does not).

Semantics are BraxEnv's (envs/brax_envs.py; what the two engines share is envs/brax_base.py): `step` reports
term = brax's done, trunc = time limit and not term, StepOut.next_obs = the true pre-reset s_{t+1}; on term or
trunc the state is a fresh episode drawn from a split of state.key with the env's own reset distribution
(bit-identical obs to BraxEnv.reset for the same key). No gradients (pure_callback has no JVP): the `sim`
gradient mode keeps MJX; `differentiable=True` is refused.

The solver options are those of the brax System (brax's mjx ant / humanoid set Newton, 1 iteration, 4
line-search steps, no Euler damping with sys.tree_replace, which does not touch System.mj_model; `native_model`
copies them onto the MjModel). Native float64 vs MJX float64: identical to rounding (tests/test_native_mujoco.py);
vs MJX float32 the chaotic dynamics separate after ~10-30 steps (see experiments/train_expert_cpu.py).

`NativeVecEnv` is a numpy-facing batch of N such envs (one jitted vmapped step per call) for host-side loops
(experiments/train_expert_cpu.py's PPO).
"""
from __future__ import annotations

import copy
import threading
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.base import EnvSpec, EnvState, StepOut
from envs.brax_base import VARIANTS, canonical, scale_masses, wrap_state

# mjx Model options that brax's env constructors override with sys.tree_replace: that changes the System (an
# mjx.Model) but not System.mj_model (a static field), so they are copied onto the native model by hand.
_OPT_FIELDS = ("timestep", "solver", "iterations", "ls_iterations", "disableflags", "enableflags", "integrator",
               "cone", "jacobian", "tolerance", "ls_tolerance", "impratio")


def brax_env(name: str, mass_scale=(), **env_kwargs):
    """The raw brax env (mjx backend: its System carries the MjModel and the solver options); mass_scale: ((body,
    factor), ...), envs.brax_base.scale_masses (the native engine then steps the changed System.mj_model)."""
    from brax import envs as brax_envs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = brax_envs.get_environment(name, backend="mjx", **env_kwargs)
    if mass_scale:
        env.sys = scale_masses(env.sys, mass_scale)
    return env


def native_model(env):
    """A copy of the brax env's MuJoCo model (System.mj_model) with the System's solver options applied."""
    m = copy.copy(env.sys.mj_model)  # MjModel's copy is a deep copy
    for f in _OPT_FIELDS:
        v = np.asarray(getattr(env.sys.opt, f))
        cur = getattr(m.opt, f)
        setattr(m.opt, f, type(cur)(v.item()) if np.ndim(cur) == 0 else v)
    if not np.allclose(m.opt.timestep, np.asarray(env.sys.opt.timestep)):
        raise AssertionError("timestep not copied")
    return m


# ==================================================================================================
# The engine side: pure numpy functions of (state rows, inputs), over cached mujoco.batch.Batch objects
# ==================================================================================================
DERIVED = ("xpos", "xquat", "cvel", "subtree_com")  # what brax's x / xd are built from


class NativeSim:
    """MuJoCo C engine for one MjModel: `step_rows` / `init_rows` are pure functions of their arguments.

    rows: [n, nstate] float64 mjSTATE_INTEGRATION states. One Batch per batch size n is kept (the state of a
    Batch between calls is never read: every call overwrites the rows it uses)."""

    def __init__(self, model, n_frames: int, nthread: int = 1):
        import mujoco

        self._mj = mujoco
        self.model = model
        self.n_frames = int(n_frames)
        self.nthread = int(nthread)
        self.spec = int(mujoco.mjtState.mjSTATE_INTEGRATION)
        self.nstate = int(mujoco.mj_stateSize(model, self.spec))
        d = mujoco.MjData(model)
        self.default_row = np.zeros(self.nstate)
        mujoco.mj_getState(model, d, self.default_row, self.spec)
        self._batches: dict[int, Any] = {}
        self._lock = threading.Lock()
        b = self._batch(1)
        self.off = {f: b._component(getattr(mujoco.mjtState, "mjSTATE_" + c))
                    for f, c in (("time", "TIME"), ("qpos", "QPOS"), ("qvel", "QVEL"), ("act", "ACT"),
                                 ("qacc_warmstart", "WARMSTART"), ("ctrl", "CTRL"))}
        jt, adr = model.jnt_type, model.jnt_qposadr
        free, ball = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)
        self.quat_adr = [int(adr[j]) + (3 if int(jt[j]) == free else 0) for j in range(model.njnt)
                         if int(jt[j]) in (free, ball)]
        self.warned = False

    def _batch(self, n: int):
        if n not in self._batches:
            from mujoco.batch import Batch

            b = Batch(self.model, n, nthread=min(self.nthread, n))
            b.derived = {f: b.bind(f) for f in DERIVED}
            self._batches[n] = b
        return self._batches[n]

    def _cols(self, field: str) -> slice:
        o, s = self.off[field]
        return slice(o, o + s)

    def _run(self, b, fn) -> None:
        from mujoco.batch import SimulationError

        try:
            fn()
        except SimulationError as e:  # those sims keep their pre-call state; a pure callback must not raise
            if not self.warned:
                warnings.warn(f"MuJoCo: {e}")
                self.warned = True

    def step_rows(self, rows: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, dict]:
        """n_frames mj_step substeps with ctrl held: (new rows, derived fields of the state before the last
        substep, as mj_step / mjx.step leave them)."""
        n = rows.shape[0]
        with self._lock:
            b = self._batch(n)
            b.state[:] = rows
            b.state[:, self._cols("ctrl")] = ctrl
            self._run(b, lambda: b.step(nstep=self.n_frames))
            return b.state.copy(), {f: v.copy() for f, v in b.derived.items()}

    def init_rows(self, qpos: np.ndarray, qvel: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, dict]:
        """Fresh episodes at (qpos, qvel) where mask (the model's defaults otherwise: time, act, ctrl, warmstart
        zero; quaternions normalised), then mj_forward to the velocity stage. Rows and derived fields are zero
        where not mask."""
        n = qpos.shape[0]
        ids = np.flatnonzero(mask)
        rows = np.zeros((n, self.nstate))
        derived = {f: np.zeros((n, *v.shape[1:])) for f, v in self._batch(1).derived.items()}
        if ids.size == 0:
            return rows, derived
        q = np.array(qpos[ids], np.float64)
        for a in self.quat_adr:
            q[:, a:a + 4] /= np.linalg.norm(q[:, a:a + 4], axis=1, keepdims=True)
        with self._lock:
            b = self._batch(n)
            b.state[ids] = self.default_row
            b.state[ids, self._cols("qpos")] = q
            b.state[ids, self._cols("qvel")] = qvel[ids]
            self._run(b, lambda: b.forward(ids, stage=self._mj.mjtStage.mjSTAGE_VEL.value))
            rows[ids] = b.state[ids]
            for f, v in b.derived.items():
                derived[f][ids] = v[ids]
        return rows, derived


def _bits(rows: np.ndarray) -> np.ndarray:
    """float64 [..., S] -> uint32 [..., 2S] (exact)."""
    return np.ascontiguousarray(rows, np.float64).view(np.uint32)


def _unbits(bits: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(bits, np.uint32).view(np.float64)


# ==================================================================================================
# The JAX side
# ==================================================================================================
@struct.dataclass
class NativePipelineState:
    """What brax's env code reads of a pipeline state (q, qd, x, xd), plus the engine state `sim`.

    q [nq], qd [nv]: float (float32 unless jax_enable_x64); x: brax Transform of the bodies (world excluded), xd:
    brax Motion; sim: uint32 [2 * nstate], the float64 mjSTATE_INTEGRATION row bit-exactly."""

    q: jax.Array
    qd: jax.Array
    x: Any
    xd: Any
    sim: jax.Array

    @property
    def qpos(self):
        return self.q

    @property
    def qvel(self):
        return self.qd


def _float():
    return jnp.zeros(()).dtype  # float64 under jax_enable_x64


class NativeEnv:
    """One brax env (any with an mjx backend) stepped by MuJoCo's C engine; implements envs.base.Env.

    name: brax env name; episode_length: time limit (a truncation); sim_threads: threads of the engine's batch
    (results are identical at any count); env_kwargs: passed to brax.envs.get_environment."""

    def __init__(self, name: str, episode_length: int = 1000, differentiable: bool = False, sim_threads: int = 1,
                 **env_kwargs: Any):
        if differentiable:
            raise ValueError("backend 'native' has no gradients (MuJoCo C through jax.pure_callback); "
                             "use backend 'mjx' for the 'sim' gradient mode")
        if episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        env = brax_env(name, **env_kwargs)
        if getattr(env, "_n_frames", None) is None or not hasattr(env.sys, "mj_model"):
            raise ValueError(f"brax env '{name}' is not a PipelineEnv with an MjModel")
        self._env = env
        self.backend = "native"
        self.model = native_model(env)
        self.sim = NativeSim(self.model, env._n_frames, nthread=sim_threads)
        m = self.model
        self._root = np.asarray(m.body_rootid)[1:]
        obs_shape = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape
        if len(obs_shape) != 1:
            raise ValueError(f"expected a flat observation, got shape {obs_shape}")
        self.spec = EnvSpec(name=name, obs_dim=int(obs_shape[0]), act_dim=int(env.action_size), discrete=False,
                            episode_length=int(episode_length), differentiable=False,
                            binary_actions=tuple(getattr(env, "binary_actions", ())))

    @property
    def brax_env(self):
        """The raw brax env (its `sys` is what brax.io.html needs)."""
        return self._env

    @property
    def sys(self):
        return self._env.sys

    # -- physics through callbacks ------------------------------------------------------------------
    def _shapes(self):
        m, f = self.model, _float()
        return (jax.ShapeDtypeStruct((2 * self.sim.nstate,), jnp.uint32),
                {"qpos": jax.ShapeDtypeStruct((m.nq,), f), "qvel": jax.ShapeDtypeStruct((m.nv,), f),
                 "xpos": jax.ShapeDtypeStruct((m.nbody, 3), f), "xquat": jax.ShapeDtypeStruct((m.nbody, 4), f),
                 "cvel": jax.ShapeDtypeStruct((m.nbody, 6), f), "subtree_com": jax.ShapeDtypeStruct((m.nbody, 3), f)})

    def _host_step(self, bits, ctrl):
        lead = bits.shape[:-1]
        rows, der = self.sim.step_rows(_unbits(bits).reshape(-1, self.sim.nstate),
                                       np.asarray(ctrl, np.float64).reshape(-1, self.model.nu))
        return self._host_out(lead, rows, der)

    def _host_init(self, q, qd, mask):
        lead = q.shape[:-1]
        rows, der = self.sim.init_rows(np.asarray(q, np.float64).reshape(-1, self.model.nq),
                                       np.asarray(qd, np.float64).reshape(-1, self.model.nv),
                                       np.asarray(mask).reshape(-1))
        return self._host_out(lead, rows, der)

    def _host_out(self, lead, rows, der):
        f = np.dtype(_float())
        der = dict(der, qpos=rows[:, self.sim._cols("qpos")], qvel=rows[:, self.sim._cols("qvel")])
        return (_bits(rows).reshape(*lead, -1),
                {k: v.astype(f).reshape(*lead, *v.shape[1:]) for k, v in der.items()})

    def _pipeline_state(self, bits, der) -> NativePipelineState:
        """brax.mjx.pipeline's q, qd, x, xd from the engine's outputs."""
        from brax.base import Motion, Transform

        x = Transform(pos=der["xpos"][1:], rot=der["xquat"][1:])
        cvel = Motion(vel=der["cvel"][1:, 3:], ang=der["cvel"][1:, :3])
        offset = Transform.create(pos=der["xpos"][1:, :] - der["subtree_com"][self._root])
        xd = offset.vmap().do(cvel)
        return NativePipelineState(q=der["qpos"], qd=der["qvel"], x=x, xd=xd, sim=bits)

    def _native_step(self, ps: NativePipelineState, action: jax.Array) -> NativePipelineState:
        bits, der = jax.pure_callback(self._host_step, self._shapes(), ps.sim, action.astype(_float()),
                                      vmap_method="broadcast_all")
        return self._pipeline_state(bits, der)

    def _native_init(self, q, qd, mask) -> NativePipelineState:
        bits, der = jax.pure_callback(self._host_init, self._shapes(), q.astype(_float()), qd.astype(_float()),
                                      jnp.asarray(mask, jnp.bool_), vmap_method="broadcast_all")
        return self._pipeline_state(bits, der)

    def _physics_env(self, mask=True, at=None):
        """A shallow copy of the brax env whose physics is the native engine (made at trace time). at: (qpos,
        qvel) to start from instead of the sampled reset state."""
        env = copy.copy(self._env)

        def init(q, qd, act=None, ctrl=None):
            if act is not None or ctrl is not None:
                raise NotImplementedError("NativeEnv: pipeline_init with act / ctrl")
            if at is not None:
                q, qd = at
            return self._native_init(q, qd, mask)

        env.pipeline_init = init
        env.pipeline_step = self._native_step
        return env

    # -- the Env protocol -----------------------------------------------------------------------------
    def reset(self, key: jax.Array, mask=True) -> EnvState:
        """New episode from PRNG key (as BraxEnv.reset: same key split, same sampled state, same obs)."""
        key, key_init = jax.random.split(key)
        return wrap_state(key, self._physics_env(mask).reset(key_init))

    def state_at(self, key: jax.Array, qpos: jax.Array, qvel: jax.Array) -> EnvState:
        """A fresh episode (t = 0) at (qpos, qvel), otherwise as reset(key) (metrics, info, obs by brax's code)."""
        key, key_init = jax.random.split(key)
        return wrap_state(key, self._physics_env(True, at=(qpos, qvel)).reset(key_init))

    def physics_step(self, state: EnvState, action: jax.Array):
        """The brax env's step alone (no time limit, no auto-reset): (EnvState with t + 1, next_obs, reward, term)."""
        inner = state.inner
        inner = inner.replace(metrics=dict(inner.metrics), info=dict(inner.info))  # brax updates them in place
        nxt = canonical(self._physics_env().step(inner, action))
        next_obs = nxt.obs.astype(jnp.float32)
        term = (nxt.done > 0).astype(jnp.float32)
        return EnvState(obs=next_obs, t=state.t + 1, key=state.key, inner=nxt), next_obs, \
            nxt.reward.astype(jnp.float32), term

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        """Advance one step with action [act_dim]; auto-resets on term or trunc (see the module docstring)."""
        stepped, next_obs, reward, term = self.physics_step(state, action)
        trunc = jnp.logical_and(stepped.t >= self.spec.episode_length, term == 0).astype(jnp.float32)
        done = jnp.logical_or(term > 0, trunc > 0)
        new_state = self._auto_reset(done, state.key, stepped)
        return new_state, StepOut(next_obs=next_obs, reward=reward, term=term, trunc=trunc)

    # -- auto-reset that costs nothing on steps where no env of the batch is done ----------------------
    @property
    def _auto_reset(self):
        """(done, key, stepped) -> stepped, or reset(key) where done. Unbatched: a lax.cond. Under vmap (a
        custom_vmap rule), one lax.cond on any(done) over the WHOLE batch (nested vmaps flattened into one
        batch), whose true branch resets every env with mask = done and selects: the brax reset code (RNG,
        observation) and the engine call run only on steps where some env is done. A plain lax.cond under vmap
        would be a select computing the reset of every env on every step (+80% per step for 16 halfcheetahs)."""
        if getattr(self, "_auto_reset_fn", None) is None:
            self._auto_reset_fn = _make_auto_reset(self.reset)
        return self._auto_reset_fn


def _tree_where(mask, a, b):
    def sel(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
        return jnp.where(m, x, y)
    return jax.tree_util.tree_map(sel, a, b)


def _make_auto_reset(reset):
    from jax.custom_batching import custom_vmap

    def _bcast(axis_size, in_batched, args):
        return tuple(jax.tree_util.tree_map(
            lambda b, x: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)), tuple(in_batched), args))

    @custom_vmap
    def batch_reset(done, key, stepped):
        """done [n], key [n, ...], stepped [n, ...]: one batch, flat."""
        return jax.lax.cond(jnp.any(done), lambda: _tree_where(done, jax.vmap(reset)(key, done), stepped),
                            lambda: stepped)

    @batch_reset.def_vmap
    def _batch_rule(axis_size, in_batched, done, key, stepped):  # a vmap around a vmap: flatten the two axes
        done, key, stepped = _bcast(axis_size, in_batched, (done, key, stepped))
        n = done.shape[1]
        flat = jax.tree_util.tree_map(lambda x: x.reshape((axis_size * n,) + x.shape[2:]), (done, key, stepped))
        out = batch_reset(*flat)
        out = jax.tree_util.tree_map(lambda x: x.reshape((axis_size, n) + x.shape[1:]), out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    @custom_vmap
    def auto_reset(done, key, stepped):
        return jax.lax.cond(done, lambda: reset(key), lambda: stepped)

    @auto_reset.def_vmap
    def _rule(axis_size, in_batched, done, key, stepped):
        out = batch_reset(*_bcast(axis_size, in_batched, (done, key, stepped)))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return auto_reset


# ==================================================================================================
# numpy-facing batch for host loops
# ==================================================================================================
_ENV_CACHE: dict = {}


def cached_env(name: str, episode_length: int = 1000) -> NativeEnv:
    """One NativeEnv per (name, episode_length) per process, so that its jitted functions are compiled once; name:
    a brax env or a variant of envs.brax_base.VARIANTS (so experiments/train_expert_cpu.py trains on it too)."""
    k = (name, int(episode_length))
    if k not in _ENV_CACHE:  # a registered changed-dynamics variant is its base env with its mass_scale
        base, scale = VARIANTS.get(name, (name, ()))
        _ENV_CACHE[k] = NativeEnv(base, episode_length=episode_length, mass_scale=scale)
    return _ENV_CACHE[k]


class NativeVecEnv:
    """N NativeEnv's as one numpy-facing batch (a jitted vmapped step per call; BraxEnv's time limit and
    auto-reset). Resets draw from PRNGKey(seed) (reset_all folds in a counter), then from each env's own key.

    step(action [N, act_dim]) -> (obs, reward, term, trunc, next_obs): obs is the post-reset observation for envs
    that ended, next_obs the true s_{t+1}. physics_step(action) -> (next_obs, reward, term): the brax env's step
    alone (no time limit, no reset, t unchanged). set_state(ids, qpos, qvel): fresh episodes at given states."""

    def __init__(self, env_name: str, num_envs: int, episode_length: int = 1000, seed: int = 0, nthread: int = 1,
                 env: NativeEnv | None = None):
        self.env = env if env is not None else cached_env(env_name, episode_length)
        if self.env.spec.episode_length != episode_length:
            raise ValueError(f"env episode_length {self.env.spec.episode_length} != {episode_length}")
        if int(nthread) != self.env.sim.nthread:  # batches keep no state between calls: rebuilding them is safe
            self.env.sim.nthread, self.env.sim._batches = int(nthread), {}
        self.name = env_name
        self.model = self.env.model
        self.n_frames = self.env.sim.n_frames
        self.dt = float(np.asarray(self.env.brax_env.dt))
        self.num_envs, self.episode_length = num_envs, episode_length
        self.obs_dim, self.act_dim = self.env.spec.obs_dim, self.env.spec.act_dim
        self._key = jax.random.PRNGKey(seed)
        self._resets = 0
        fns = self.env.__dict__.setdefault("_vec_fns", {})
        if not fns:
            e = self.env
            fns["reset"] = jax.jit(jax.vmap(e.reset))
            fns["step"] = jax.jit(jax.vmap(e.step))

            def physics(s, a):
                stepped, next_obs, reward, term = e.physics_step(s, a)
                return stepped.replace(t=s.t), (next_obs, reward, term)

            fns["physics"] = jax.jit(jax.vmap(physics))
            fns["state_at"] = jax.jit(jax.vmap(e.state_at))
            fns["set"] = jax.jit(lambda s, ids, new: jax.tree_util.tree_map(lambda x, y: x.at[ids].set(y), s, new))
        self._fns = fns
        self.reset_all()

    def _keys(self, n: int):
        self._resets += 1
        return jax.random.split(jax.random.fold_in(self._key, self._resets), n)

    # -- state ---------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        return np.asarray(self.state.obs)

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self.state.t)

    def _rows(self) -> np.ndarray:
        return _unbits(np.asarray(self.state.inner.pipeline_state.sim))

    @property
    def _qpos(self) -> np.ndarray:
        """[N, nq] float64 qpos of the engine state."""
        return self._rows()[:, self.env.sim._cols("qpos")]

    @property
    def _qvel(self) -> np.ndarray:
        return self._rows()[:, self.env.sim._cols("qvel")]

    def sample_init(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n states from the env's reset distribution: (qpos [n, nq], qvel [n, nv]) float64."""
        s = self._fns["reset"](self._keys(n))
        rows = _unbits(np.asarray(s.inner.pipeline_state.sim))
        return rows[:, self.env.sim._cols("qpos")], rows[:, self.env.sim._cols("qvel")]

    def set_state(self, ids, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Fresh episodes (t = 0) at (qpos, qvel) for envs ids (in the default float dtype: float32 unless
        jax_enable_x64; quaternions normalised)."""
        ids = np.asarray(ids, np.int32)
        new = self._fns["state_at"](self._keys(ids.size), jnp.asarray(qpos), jnp.asarray(qvel))
        self.state = new if ids.size == self.num_envs and (ids == np.arange(self.num_envs)).all() else \
            self._fns["set"](self.state, jnp.asarray(ids), new)

    def reset_all(self) -> np.ndarray:
        self.state = self._fns["reset"](self._keys(self.num_envs))
        return self._obs()

    # -- step ----------------------------------------------------------------------------------------
    def physics_step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.state, out = self._fns["physics"](self.state, jnp.asarray(action, jnp.float32))
        next_obs, reward, term = jax.device_get(out)
        return next_obs, reward, term > 0

    def step(self, action: np.ndarray):
        self.state, out = self._fns["step"](self.state, jnp.asarray(action, jnp.float32))
        obs, next_obs, reward, term, trunc = jax.device_get(
            (self.state.obs, out.next_obs, out.reward, out.term, out.trunc))
        return obs, reward, term > 0, trunc > 0, next_obs


# ==================================================================================================
# Native vs MJX on the same states and actions
# ==================================================================================================
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def match_mjx(name: str, steps: int = 10, num_envs: int = 4, seed: int = 0, solver_iterations: int | None = None,
              **env_kwargs) -> dict:
    """Roll NativeEnv.step and BraxEnv(mjx).step from the same reset keys (hence the same initial states) with
    the same uniform random actions; episode_length > steps, so only terminations reset, on both sides. Max abs
    differences per step of next_obs and reward, and the number of steps whose term flags differ. MJX runs in
    float64 under JAX_ENABLE_X64=1. solver_iterations: override opt.iterations (and ls_iterations = 50) on both
    sides (brax's ant uses 1 Newton iteration, where MJX's and MuJoCo C's partial solves differ)."""
    import time

    from envs.brax_envs import BraxEnv  # the reference engine (it never imports this module)

    nat = NativeEnv(name, episode_length=steps + 1, **env_kwargs)
    mjx = BraxEnv(name, episode_length=steps + 1, **env_kwargs)
    if solver_iterations is not None:
        opts = {"opt.iterations": int(solver_iterations), "opt.ls_iterations": 50}
        for e in (nat, mjx):
            e._env.sys = e._env.sys.tree_replace(opts)
        nat.model = native_model(nat._env)
        nat.sim = NativeSim(nat.model, nat._env._n_frames)
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    acts = jax.random.uniform(jax.random.PRNGKey(seed + 1), (steps, num_envs, nat.spec.act_dim), minval=-1, maxval=1)

    def roll(env, compiler_options=None):
        def f(keys, acts):
            s = jax.vmap(env.reset)(keys)

            def body(s, a):
                s, o = jax.vmap(env.step)(s, a)
                return s, (o.next_obs, o.reward, o.term)

            return s.obs, jax.lax.scan(body, s, acts)[1]
        return jax.device_get(jax.jit(f, compiler_options=compiler_options)(keys, acts))

    t0 = time.perf_counter()
    n_obs0, (n_obs, n_rew, n_term) = roll(nat)
    t1 = time.perf_counter()
    m_obs0, (m_obs, m_rew, m_term) = roll(mjx, FAST_COMPILE)
    t2 = time.perf_counter()
    return dict(env=name, x64=bool(_float() == jnp.float64), steps=steps, num_envs=num_envs,
                solver_iterations=int(np.asarray(nat.sys.opt.iterations)),
                obs0_err=float(np.abs(n_obs0 - m_obs0).max()),
                obs_err=np.abs(n_obs - m_obs).reshape(steps, -1).max(1).tolist(),
                rew_err=np.abs(n_rew - m_rew).reshape(steps, -1).max(1).tolist(),
                term_mismatch=int(((n_term > 0) != (m_term > 0)).sum()), terms=int((n_term > 0).sum()),
                obs_abs_max=float(np.abs(n_obs).max()), rew_abs_max=float(np.abs(n_rew).max()),
                native_s=round(t1 - t0, 1), mjx_s=round(t2 - t1, 1))


if __name__ == "__main__":
    import argparse
    import json

    p = argparse.ArgumentParser(description="native MuJoCo vs MJX (JSON per env; float64 with JAX_ENABLE_X64=1)")
    p.add_argument("--env", nargs="+", default=["halfcheetah"])
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--iterations", type=int, default=None, help="solver iterations on both sides")
    p.add_argument("--kwargs", default="{}", help="brax env kwargs as JSON, e.g. '{\"healthy_z_range\": [0.5, 1]}'")
    a = p.parse_args()
    warnings.filterwarnings("ignore")
    kw = json.loads(a.kwargs)
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
    for env_name in a.env:
        print(json.dumps(match_mjx(env_name, a.steps, a.num_envs, solver_iterations=a.iterations, **kw)), flush=True)
