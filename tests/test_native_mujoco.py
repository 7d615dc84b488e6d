"""envs/native_mujoco.py: brax envs on MuJoCo's C engine behind the Env protocol (jit / vmap / scan).

The native-vs-MJX comparison runs in a float64 subprocess (JAX_ENABLE_X64=1, so that this process keeps
float32): from the same reset keys with the same actions the two engines then agree to float rounding (measured:
exactly, after the float32 cast of the observations), so any modelling slip (substeps, stale body positions after
the step, obs, reward, reset distribution, solver options) shows. Ant uses a converged solver on both sides
(brax's 1-iteration Newton solve differs between MJX and MuJoCo C) and a lowered healthy z range (0.3, 0.6)
so that it terminates (and auto-resets) often.
In float32 MJX the chaotic dynamics separate after ~10-30 steps (experiments/train_expert_cpu.py).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

jax = pytest.importorskip("jax")
pytest.importorskip("brax")
pytest.importorskip("mujoco")
import jax.numpy as jnp  # noqa: E402

from conftest import ROOT, cli_env  # noqa: E402
from envs import registry  # noqa: E402
from envs.native_mujoco import NativeEnv, _unbits  # noqa: E402

TOL_X64 = 1e-5


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.fixture(scope="module")
def hc():
    return registry.make("halfcheetah", backend="native", episode_length=3)


@pytest.fixture(scope="module")
def hc_step(hc):
    return jax.jit(jax.vmap(hc.step))


def test_matches_mjx_float64():
    cmd = [sys.executable, "-m", "envs.native_mujoco", "--steps", "8", "--num-envs", "3", "--env", "halfcheetah"]
    ant = [sys.executable, "-m", "envs.native_mujoco", "--steps", "12", "--num-envs", "4", "--env", "ant",
           "--iterations", "50", "--kwargs", json.dumps({"healthy_z_range": [0.3, 0.6]})]
    env = dict(cli_env(), JAX_ENABLE_X64="1")
    procs = [subprocess.Popen(c, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in (cmd, ant)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    hc_res, ant_res = (json.loads(out.strip().splitlines()[-1]) for out, _ in outs)
    for res in (hc_res, ant_res):
        assert res["x64"] and res["obs0_err"] == 0.0  # identical reset states (brax's own reset code)
        assert max(res["obs_err"]) < TOL_X64 and max(res["rew_err"]) < TOL_X64, res
        assert res["term_mismatch"] == 0 and res["rew_abs_max"] > 0.1 and res["obs_abs_max"] > 1.0
    assert hc_res["terms"] == 0 and ant_res["terms"] >= 10, ant_res  # terminations compared, and reset alike


def test_spec_and_registry(hc):
    s = hc.spec
    assert (s.name, s.obs_dim, s.act_dim, s.discrete, s.episode_length, s.differentiable) == (
        "halfcheetah", 17, 6, False, 3, False)
    assert hc.model.opt.iterations == 4 and hc.sim.n_frames == 5
    with pytest.raises(ValueError, match="no gradients"):
        registry.make("halfcheetah", backend="native", differentiable=True)


def test_auto_reset_semantics(hc, hc_step):
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    s = jax.jit(jax.vmap(hc.reset))(keys)
    a = jnp.full((2, 6), 0.5)
    for t in range(3):
        prev = s
        s, out = hc_step(s, a)
        assert not out.term.any() and out.reward.dtype == jnp.float32
        if t < 2:
            assert not out.trunc.any() and np.array_equal(s.obs, out.next_obs) and (s.t == t + 1).all()
    assert out.trunc.all() and (s.t == 0).all()  # time limit: a truncation, then fresh episodes
    assert not np.allclose(s.obs, out.next_obs)  # next_obs is the true pre-reset s_{t+1}
    fresh = jax.jit(jax.vmap(hc.reset))(prev.key)  # the env's reset distribution, from a split of state.key
    assert _leaves_equal(fresh, s)
    rows, before = (_unbits(np.asarray(x.inner.pipeline_state.sim)) for x in (s, prev))
    for f in ("time", "qacc_warmstart", "ctrl"):  # the engine state carried in the EnvState; zeroed on reset
        assert (rows[:, hc.sim._cols(f)] == 0).all() and np.abs(before[:, hc.sim._cols(f)]).max() > 0, f


def test_jit_vmap_scan_determinism_and_resume(hc, hc_step):
    roll = jax.jit(lambda s, acts: jax.lax.scan(lambda s, a: jax.vmap(hc.step)(s, a), s, acts))
    s0 = jax.jit(jax.vmap(hc.reset))(jax.random.split(jax.random.PRNGKey(1), 2))
    acts = jax.random.uniform(jax.random.PRNGKey(2), (2, 3, 2, 6), minval=-1, maxval=1)
    s_a, out_a = roll(s0, acts[0])
    s_b, out_b = roll(s0, acts[0])
    assert _leaves_equal((s_a, out_a), (s_b, out_b))  # same inputs -> bitwise same outputs
    assert out_a.trunc[2].all() and not out_a.trunc[:2].any()  # an auto-reset happened inside the scan
    # Resume from a host copy of the state (as a checkpoint restores it): bit-identical continuation.
    s_h = jax.tree_util.tree_map(lambda x: jnp.asarray(np.array(x)), s_a)
    assert _leaves_equal(roll(s_h, acts[1]), roll(s_a, acts[1]))
    # The scan equals step by step, and a nested vmap (e.g. seeds x envs) one flat batch (one engine call).
    s1, out1 = hc_step(s0, acts[0, 0])
    s2 = jax.tree_util.tree_map(lambda x: x.reshape((2, 1) + x.shape[1:]), s0)
    s2, out2 = jax.jit(jax.vmap(jax.vmap(hc.step)))(s2, acts[0, 0][:, None])
    assert _leaves_equal(jax.tree_util.tree_map(lambda x: x.reshape(x.shape[:1] + x.shape[2:]), (s2, out2)),
                         (s1, out1))
    np.testing.assert_array_equal(out1.next_obs, out_a.next_obs[0])


def test_hopper_builds_and_steps_with_terminations():
    env = registry.make("hopper", backend="native", episode_length=1000)
    assert (env.spec.obs_dim, env.spec.act_dim) == (11, 3) and env.sim.n_frames == 4
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    acts = jax.random.uniform(jax.random.PRNGKey(1), (60, 4, 3), minval=-1, maxval=1)
    s, out = jax.jit(lambda s, a: jax.lax.scan(lambda s, a: jax.vmap(env.step)(s, a), s, a))(s, acts)
    assert np.isfinite(np.asarray(out.next_obs)).all() and np.isfinite(np.asarray(out.reward)).all()
    assert out.term.sum() >= 1 and not out.trunc.any()  # a random hopper falls within 60 steps
    t_end = np.asarray(s.t)
    assert (t_end < 60).any()  # and was reset
