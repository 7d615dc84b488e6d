"""PointMass: functional env protocol (jit/vmap/scan, auto-reset, action clipping, gradients) and its PD expert."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import pointmass as pm
from envs import registry
from mairl_jax import data
from mairl_jax.run import evaluate

L = 10  # short episodes keep the tests fast; the protocol does not depend on the length


def _batched_rollout(env, key, n, steps, act_fn):
    """jit(vmap(step)) inside lax.scan: (final states, StepOut stacked [steps, n, ...], obs [steps, n, 6])."""
    states = jax.vmap(env.reset)(jax.random.split(key, n))

    @jax.jit
    def run(states):
        def body(s, _):
            obs = s.obs
            s, out = jax.vmap(env.step)(s, act_fn(obs))
            return s, (out, obs)
        return jax.lax.scan(body, states, None, length=steps)

    final, (outs, obs) = run(states)
    return final, outs, obs


def test_spec_and_registration():
    env = pm.PointMass()
    assert env.spec.name == "pointmass" and env.spec.obs_dim == 6 and env.spec.act_dim == 2
    assert not env.spec.discrete and env.spec.differentiable and env.spec.episode_length == 50
    made = registry.make("pointmass", backend="native", differentiable=False)  # the harness passes these; moot here
    assert isinstance(made, pm.PointMass) and made.spec == env.spec
    s = env.reset(jax.random.PRNGKey(0))
    assert s.obs.shape == (6,) and s.obs.dtype == jnp.float32 and int(s.t) == 0
    np.testing.assert_array_equal(s.obs[2:4], 0.0)  # vel = 0
    np.testing.assert_allclose(s.obs[4:6], s.inner.goal - s.inner.pos)


def test_scan_vmap_and_auto_reset():
    env = pm.PointMass(episode_length=L)
    final, outs, obs = _batched_rollout(env, jax.random.PRNGKey(1), 8, 2 * L + 3, pm.expert_action)
    assert outs.reward.shape == (2 * L + 3, 8) and np.isfinite(np.asarray(outs.reward)).all()
    trunc = np.asarray(outs.trunc)
    np.testing.assert_array_equal(trunc[:, 0], [(t + 1) % L == 0 for t in range(2 * L + 3)])
    np.testing.assert_array_equal(np.asarray(outs.term), 0.0)
    nxt, obs = np.asarray(outs.next_obs), np.asarray(obs)
    for t in range(2 * L + 2):
        if trunc[t, 0]:
            # next_obs is the true s_L (continues the trajectory: same goal, pos moved by dt * vel) ...
            np.testing.assert_allclose(nxt[t, :, :2], obs[t, :, :2] + pm.DT * nxt[t, :, 2:4], atol=1e-6)
            np.testing.assert_allclose(nxt[t, :, :2] + nxt[t, :, 4:], obs[t, :, :2] + obs[t, :, 4:], atol=1e-6)
            # ... while the next state is a fresh episode: zero velocity, a new goal, t = 0
            np.testing.assert_array_equal(obs[t + 1, :, 2:4], 0.0)
            assert not np.allclose(obs[t + 1], nxt[t])
            assert not np.allclose(obs[t + 1, :, :2] + obs[t + 1, :, 4:], nxt[t, :, :2] + nxt[t, :, 4:])
        else:
            np.testing.assert_array_equal(obs[t + 1], nxt[t])
    assert int(final.t[0]) == 3
    # fresh episodes differ between envs and between successive resets
    assert len({tuple(np.round(obs[L, i], 5)) for i in range(8)}) == 8
    assert not np.allclose(obs[0], obs[L]) and not np.allclose(obs[L], obs[2 * L])


def test_actions_beyond_bounds_act_clipped():
    env = pm.PointMass()
    s = env.reset(jax.random.PRNGKey(2))
    big = jnp.array([7.5, -3.0])
    s_big, o_big = env.step(s, big)
    s_clip, o_clip = env.step(s, jnp.clip(big, -1.0, 1.0))
    for a, b in zip(jax.tree.leaves((s_big, o_big)), jax.tree.leaves((s_clip, o_clip))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # and within bounds the action does matter
    _, o_half = env.step(s, jnp.array([0.5, -0.5]))
    assert not np.allclose(o_half.next_obs, o_clip.next_obs)


def test_expert_beats_random_and_zero():
    env = pm.PointMass()
    fns = {"expert": pm.expert_act_fn(), "random": evaluate.random_act_fn(env.spec),
           "zero": lambda o, k: jnp.zeros((o.shape[0], 2)),
           # velocity matters: the best P-only controller of a KD = 0 grid (KP = 12) is clearly worse
           "p_only": pm.expert_act_fn(12.0, 0.0)}
    returns = jax.jit(lambda key: {n: evaluate.episode_returns(env, f, key, 200).mean() for n, f in fns.items()})
    r = {n: float(v) for n, v in returns(jax.random.PRNGKey(3)).items()}
    expert, rand, zero, p_only = r["expert"], r["random"], r["zero"], r["p_only"]
    # measured over 1000 episodes: expert ~ -9.9, random ~ -54.4, zero ~ -51.7
    assert expert > -13.0 and rand < -45.0
    assert (expert - rand) / abs(rand) > 0.7  # normalized margin
    assert expert > zero and p_only < expert - 2.0


def test_demos_roundtrip_and_saturation(tmp_path):
    env = pm.PointMass()
    demos = pm.expert_demos(env, seed=0, episodes=20)
    again = pm.expert_demos(env, seed=0, episodes=20)
    other = pm.expert_demos(env, seed=1, episodes=20)
    np.testing.assert_array_equal(demos.obs, again.obs)
    assert not np.allclose(demos.obs[0], other.obs[0])
    assert demos.num_episodes == 20 and (demos.ep_len == 50).all() and not demos.terminated.any()
    path = tmp_path / "pointmass.npz"
    data.save(path, demos)
    loaded = data.load(path, obs_dim=6, act_dim=2, env="pointmass")
    np.testing.assert_array_equal(loaded.obs, demos.obs)
    np.testing.assert_array_equal(loaded.act, demos.act)
    # actions are the clipped deterministic expert action of each s_t; many components exactly +-1
    for i in (0, 19):
        obs, act, rew = loaded.episode(i)
        np.testing.assert_array_equal(act, np.asarray(pm.expert_action(obs[:-1])))
        assert np.abs(act).max() <= 1.0
        # the last obs is the true pre-reset s_L: it continues the episode (same goal as s_0)
        np.testing.assert_allclose(obs[-1, :2] + obs[-1, 4:], obs[0, :2] + obs[0, 4:], atol=1e-5)
        np.testing.assert_allclose(obs[-1, :2], obs[-2, :2] + pm.DT * obs[-1, 2:4], atol=1e-6)
        np.testing.assert_allclose(rew, -np.linalg.norm(obs[1:, 4:], axis=1) - pm.CONTROL_COST * (act ** 2).sum(1),
                                   atol=1e-5)
    sat = pm.saturated_fraction(loaded.act)
    assert 0.15 <= sat <= 0.5, sat  # ~0.19 here, 0.21 over 1000 episodes
    assert float(demos.returns().mean()) > -13.0
    t = data.to_transitions(loaded)
    assert t.obs.shape == (1000, 6) and float(t.term.sum()) == 0.0


def test_rollout_return_gradient_wrt_actions():
    env = pm.PointMass(episode_length=L)
    s0 = env.reset(jax.random.PRNGKey(4))

    def ret(actions):
        def body(s, a):
            s, out = env.step(s, a)
            return s, out.reward
        _, r = jax.lax.scan(body, s0, actions)
        return r.sum()

    actions = 0.3 * jax.random.normal(jax.random.PRNGKey(5), (L - 2, 2))
    g = jax.jit(jax.grad(ret))(actions)
    assert np.isfinite(np.asarray(g)).all() and float(jnp.abs(g).max()) > 1e-3
    # matches a finite difference in the first action
    eps = 1e-2
    fd = (ret(actions.at[0, 0].add(eps)) - ret(actions.at[0, 0].add(-eps))) / (2 * eps)
    np.testing.assert_allclose(float(g[0, 0]), float(fd), rtol=2e-2, atol=1e-3)
    # differentiable in the state too, and finite exactly at the goal (pos' = goal: the safe norm's kink)
    def reward_from(pos):
        s = s0.replace(inner=s0.inner.replace(pos=pos))
        return env.step(s, jnp.zeros(2))[1].reward
    grad_pos = jax.grad(reward_from)(s0.inner.goal)
    assert np.isfinite(np.asarray(grad_pos)).all()

if __name__ == "__main__":
    pytest.main([__file__, "-q"])
