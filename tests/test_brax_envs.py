"""BraxEnv (envs/brax_envs.py) on CPU: shapes, auto-reset semantics, cheap-reset equivalence, sim gradients.

MJX compiles take 15-40 s each on the 2-core CPU, so the compiled functions are built once per module and
shared; the batch is 2 envs. Slow tests (PPO smoke run of experiments.train_expert, ant termination, the sim gradient through a scan) run only
with MAIRL_SLOW_TESTS=1.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import SLOW

jax = pytest.importorskip("jax")
pytest.importorskip("brax")
import jax.numpy as jnp  # noqa: E402

from envs import registry  # noqa: E402
from envs.base import EnvState, StepOut  # noqa: E402
from envs.brax_envs import BraxEnv, to_html  # noqa: E402
from conftest import FAST_COMPILE  # noqa: E402

N = 2


class Compiled:
    """halfcheetah with episode_length=3 and its jitted, vmapped reset / step / raw brax step."""

    def __init__(self):
        self.env = BraxEnv("halfcheetah", episode_length=3)
        self.reset = jax.jit(jax.vmap(self.env.reset), compiler_options=FAST_COMPILE)
        self.step = jax.jit(jax.vmap(self.env.step), compiler_options=FAST_COMPILE)
        self.raw_step = jax.jit(jax.vmap(self.env.brax_env.step), compiler_options=FAST_COMPILE)
        self.keys = jax.random.split(jax.random.PRNGKey(0), N)
        self.actions = jnp.stack([0.5 * jnp.ones(6), -0.3 * jnp.ones(6)])
        # One 3-step episode, kept for several tests: states[i] is the state before step i, outs[i] its output.
        self.states, self.outs = [self.reset(self.keys)], []
        for _ in range(3):
            s, o = self.step(self.states[-1], self.actions)
            self.states.append(s)
            self.outs.append(o)


@pytest.fixture(scope="module")
def hc():
    return Compiled()


def test_registry_and_specs():
    env = registry.make("halfcheetah", episode_length=7)
    assert isinstance(env, BraxEnv)
    s = env.spec
    assert (s.name, s.obs_dim, s.act_dim, s.discrete, s.episode_length, s.differentiable) == (
        "halfcheetah", 17, 6, False, 7, False)
    a = registry.make("ant", differentiable=True).spec
    assert (a.name, a.obs_dim, a.act_dim, a.episode_length, a.differentiable) == ("ant", 27, 8, 1000, True)
    assert {"halfcheetah", "ant"} <= set(registry.names())
    with pytest.raises(ValueError):
        BraxEnv("swimmer")  # no mjx backend in brax
    with pytest.raises(ValueError):
        BraxEnv("ant", backend="generalized", reset_mode="cheap")
    assert BraxEnv("ant", backend="generalized").reset_mode == "full"


def test_differentiable_sets_one_solver_iteration():
    assert int(BraxEnv("halfcheetah", differentiable=True).sys.opt.iterations) == 1
    assert int(BraxEnv("halfcheetah").sys.opt.iterations) > 1  # untouched otherwise


def test_reset_and_step_shapes_dtypes(hc):
    s0 = hc.states[0]
    assert isinstance(s0, EnvState)
    assert s0.obs.shape == (N, 17) and s0.obs.dtype == jnp.float32
    assert s0.t.shape == (N,) and s0.t.dtype == jnp.int32
    np.testing.assert_array_equal(s0.t, 0)
    assert not np.array_equal(s0.obs[0], s0.obs[1])  # distinct random initial states
    s1, o1 = hc.states[1], hc.outs[0]
    assert isinstance(o1, StepOut)
    assert s1.obs.shape == (N, 17) and s1.obs.dtype == jnp.float32
    np.testing.assert_array_equal(s1.t, 1)
    for field in ("reward", "term", "trunc"):
        arr = getattr(o1, field)
        assert arr.shape == (N,) and arr.dtype == jnp.float32, field
    assert o1.next_obs.shape == (N, 17) and o1.next_obs.dtype == jnp.float32
    np.testing.assert_array_equal(o1.next_obs, s1.obs)  # no reset: next_obs is the new obs
    np.testing.assert_array_equal(o1.term, 0)
    np.testing.assert_array_equal(o1.trunc, 0)
    assert np.all(np.isfinite(o1.reward)) and np.all(o1.reward != 0)
    # The pytree of the state is unchanged by a step (what lax.scan needs).
    assert jax.tree_util.tree_structure(s0) == jax.tree_util.tree_structure(s1)


def test_truncation_keeps_pre_reset_obs(hc):
    s2, s3, o3 = hc.states[2], hc.states[3], hc.outs[2]
    np.testing.assert_array_equal(hc.outs[1].trunc, 0)
    np.testing.assert_array_equal(o3.trunc, 1)
    np.testing.assert_array_equal(o3.term, 0)
    np.testing.assert_array_equal(s3.t, 0)
    assert np.all(np.abs(o3.next_obs - s3.obs).max(axis=-1) > 1e-3)  # next_obs is not the reset obs
    # next_obs and reward are what the raw brax env gives from the state at t = 2.
    raw = hc.raw_step(s2.inner, hc.actions)
    np.testing.assert_allclose(o3.next_obs, raw.obs, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(o3.reward, raw.reward, rtol=1e-6, atol=1e-6)
    # The returned state is a fresh episode: the env's own reset drawn from a split of the key at t = 2.
    fresh = hc.reset(s2.key)
    np.testing.assert_array_equal(s3.obs, fresh.obs)
    assert not np.array_equal(s3.obs, hc.states[0].obs)
    assert not np.array_equal(np.asarray(s3.key), np.asarray(s2.key))


def test_cheap_reset_matches_full_reset(hc):
    """The cheap auto-reset state (kinematics only) equals brax's full reset where it matters, and stepping
    from either gives the same transition."""
    cheap, full = hc.states[3], hc.reset(hc.states[2].key)
    pc, pf = cheap.inner.pipeline_state, full.inner.pipeline_state
    for name, a, b in (("q", pc.q, pf.q), ("qd", pc.qd, pf.qd), ("x.pos", pc.x.pos, pf.x.pos),
                       ("x.rot", pc.x.rot, pf.x.rot), ("xd.vel", pc.xd.vel, pf.xd.vel),
                       ("xd.ang", pc.xd.ang, pf.xd.ang), ("qacc_warmstart", pc.qacc_warmstart, pf.qacc_warmstart),
                       ("time", pc.time, pf.time)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=name)
    (sc, oc), (sf, of) = hc.step(cheap, hc.actions), hc.step(full, hc.actions)
    np.testing.assert_allclose(oc.next_obs, of.next_obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(oc.reward, of.reward, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(sc.t, 1)
    np.testing.assert_array_equal(oc.trunc, 0)


def test_to_html(hc):
    states = [jax.tree_util.tree_map(lambda x: x[0], s) for s in hc.states[:3]]
    html = to_html(hc.env, states)
    assert isinstance(html, str) and "<html" in html.lower()
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)  # [T, ...], e.g. from lax.scan
    assert to_html(hc.env, stacked) == html
    with pytest.warns(UserWarning):
        assert to_html(hc.env, [hc.states[0]]) is None  # batched states: graceful None, not an exception


@SLOW  # ~175 CPU-s of compile; the fast suite has the same check inside MAIRL: test_mujoco_modes.py[ant-sim]
def test_sim_gradient_through_scan_is_finite_and_nonzero():
    env = BraxEnv("halfcheetah", differentiable=True, episode_length=1000)
    assert env.spec.differentiable
    state0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), N))

    def total_reward(params):
        def body(state, _):
            action = jnp.tanh(state.obs @ params["w"] + params["b"])
            state, out = jax.vmap(env.step)(state, action)
            return state, out.reward
        _, rewards = jax.lax.scan(body, state0, None, length=5)
        return rewards.sum()

    params = {"w": 0.1 * jax.random.normal(jax.random.PRNGKey(2), (17, 6)), "b": jnp.zeros(6)}
    value, grads = jax.jit(jax.value_and_grad(total_reward), compiler_options=FAST_COMPILE)(params)
    assert np.isfinite(value)
    flat = np.concatenate([np.ravel(g) for g in jax.tree_util.tree_leaves(grads)])
    assert np.all(np.isfinite(flat)) and np.linalg.norm(flat) > 0


@SLOW
def test_ant_termination_resets():
    # Healthy range above the initial torso height (0.75): the ant is "fallen" at once -> term on step 1.
    env = BraxEnv("ant", episode_length=1000, healthy_z_range=(0.9, 2.0))
    s0 = jax.jit(jax.vmap(env.reset), compiler_options=FAST_COMPILE)(jax.random.split(jax.random.PRNGKey(0), N))
    s1, o1 = jax.jit(jax.vmap(env.step), compiler_options=FAST_COMPILE)(s0, jnp.zeros((N, 8)))
    np.testing.assert_array_equal(o1.term, 1)
    np.testing.assert_array_equal(o1.trunc, 0)
    np.testing.assert_array_equal(s1.t, 0)
    assert np.all(np.abs(o1.next_obs - s1.obs).max(axis=-1) > 1e-4)
    np.testing.assert_array_equal(s1.inner.done, 0)


@SLOW
def test_train_expert_tiny(tmp_path):
    from experiments import train_expert

    assert train_expert.main(["--env", "halfcheetah", "--tiny", "--out-dir", str(tmp_path)]) == 0
    meta = json.loads((tmp_path / "halfcheetah_meta.json").read_text())
    assert meta["episodes"] == 2 and meta["episode_length"] == 20
    for k in ("expert_return", "random_return"):
        assert np.isfinite(meta[k]["mean"]) and np.isfinite(meta[k]["std"])
    assert meta["ppo"]["trained_steps"] >= meta["ppo"]["num_timesteps"] and not meta["ppo"]["stopped_early"]
    assert (tmp_path / "halfcheetah_expert.html").stat().st_size > 1000
    assert (tmp_path / "halfcheetah_ppo_params.pkl").exists()
    with np.load(tmp_path / "halfcheetah.npz", allow_pickle=False) as z:
        assert str(z["env"]) == "halfcheetah" and int(z["format_version"]) == 1
        np.testing.assert_array_equal(z["ep_len"], [20, 20])
        assert z["obs"].shape == (42, 17) and z["obs"].dtype == np.float32
        assert z["act"].shape == (40, 6) and z["act"].dtype == np.float32
        assert z["rew"].shape == (40,) and not z["terminated"].any()
