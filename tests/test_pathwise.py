"""jax.grad through the model-mode scan equals the explicit SVG(inf) backward recursion (with dr/ds')."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from mairl_jax.config import DiscConfig, DynamicsConfig, PolicyConfig
from mairl_jax.nets.discriminator import AirlDiscriminator
from mairl_jax.nets.dynamics import DynamicsModel
from mairl_jax.nets.normalizer import fit
from mairl_jax.nets.policy import Policy
from mairl_jax.core.rollout import PathwiseSpec, model_objective, network_fns
from mairl_jax.types import Rollout

T, N, DO, DA, GAMMA, ALPHA = 5, 3, 3, 2, 0.9, 0.1


def _setup(entropy_estimator="closed_form"):
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    policy = Policy(PolicyConfig(hidden=8, entropy_estimator=entropy_estimator), DA, discrete=False)
    dyn = DynamicsModel(DynamicsConfig(kind="mlp", hidden=8), DO, DA, discrete=False)
    disc = AirlDiscriminator(DiscConfig(hidden=8), state_only=False, gamma=GAMMA)
    pp, dp, cp = policy.init(keys[0], DO), dyn.init(keys[1]), disc.init(keys[2], DO, DA)
    # Perturb the policy so that its output is far from its near-zero init.
    pp = jax.tree.map(lambda x, k: x + 0.3 * jax.random.normal(k, x.shape), pp,
                      jax.tree.unflatten(jax.tree.structure(pp), list(jax.random.split(keys[3], len(jax.tree.leaves(pp))))))
    eps = jax.random.normal(keys[4], (T, N, DA))
    true_step = lambda s, a: jnp.tanh(s @ jnp.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.3], [0.2, 0.0, 0.7]])
                                      + a @ jnp.array([[0.5, -0.2, 0.1], [0.0, 0.4, -0.3]]))
    norm = fit(jax.random.normal(keys[5], (50, DO)), jax.random.normal(keys[6], (50, DA)),
               jax.random.normal(keys[7], (50, DO)))
    obs, acts, nexts, logps = [], [], [], []
    s = jax.random.normal(keys[5], (N, DO))
    for t in range(T):
        a, lp = policy.act(pp, norm.obs(s), eps[t])
        s2 = true_step(s, a)
        obs.append(s); acts.append(a); nexts.append(s2); logps.append(lp)
        s = s2
    z = jnp.zeros((T, N))
    rollout = Rollout(obs=jnp.stack(obs), act=jnp.stack(acts), eps=eps, logp=jnp.stack(logps),
                      next_obs=jnp.stack(nexts), reward=z, term=z, trunc=z)
    return policy, dyn, disc, pp, dp, cp, norm, rollout


def _scan_grad(policy, dyn, disc, pp, dp, cp, norm, rollout, truncation=0, value=None):
    spec = PathwiseSpec(gamma=GAMMA, entropy_weight=ALPHA, truncation=truncation)
    carry0 = dyn.initial_carry((N,))

    def loss(p):
        fns = dataclasses.replace(network_fns(p, dp, cp, norm, policy, dyn, disc), value=value)
        return model_objective(fns, rollout, norm, carry0, spec)[0]

    return jax.grad(loss)(pp)


def _recursion_grad(policy, dyn, disc, pp, dp, cp, norm, rollout, keep_ds_next=True, truncation=0, value=None):
    """Explicit backward recursion for one env at a time, with local Jacobians at the real values. With
    `truncation` k, dJ/ds is zeroed where the state is reset to the real one (t = k, 2k, ...); with `value`
    (raw s [do] -> []), gamma^(t+1) V(s_{t+1}) is added after the last step of each segment."""
    theta, unravel = ravel_pytree(pp)
    carry = dyn.initial_carry(())
    pi = lambda s, th, e: policy.act(unravel(th), norm.obs(s), e)[0]
    logp = lambda s, th, e: policy.act_terms(unravel(th), norm.obs(s), e)[2]  # the objective's log pi
    model = lambda s, a: dyn.predict_next(dp, carry, s, a, norm)[1]
    reward = lambda s, a, s2: disc.f(cp, norm.obs(s), norm.act(a), norm.obs(s2), 0.0)
    total = jnp.zeros_like(theta)
    for n in range(N):
        lam_next = jnp.zeros(DO)  # dJ/ds_{t+1} through the future
        grad = jnp.zeros_like(theta)
        for t in reversed(range(T)):
            segment_end = t == T - 1 or (truncation > 0 and (t + 1) % truncation == 0)
            if segment_end:  # s_{t+1} is the real state again: nothing flows back from the next segment
                lam_next = jnp.zeros(DO)
            s, e, s2 = rollout.obs[t, n], rollout.eps[t, n], rollout.next_obs[t, n]
            a = pi(s, theta, e)
            w = GAMMA**t
            pi_s, pi_th = jax.jacobian(pi, (0, 1))(s, theta, e)
            lp_s, lp_th = jax.grad(logp, (0, 1))(s, theta, e)
            f_s, f_a = jax.jacobian(model, (0, 1))(s, a)
            r_s, r_a, r_s2 = jax.grad(reward, (0, 1, 2))(s, a, s2)
            if not keep_ds_next:
                r_s2 = jnp.zeros_like(r_s2)
            if value is not None and segment_end:  # the bootstrap: d(gamma V(s_{t+1})) / d s_{t+1}
                r_s2 = r_s2 + GAMMA * jax.grad(value)(s2)
            m = f_s + f_a @ pi_s  # d s_{t+1} / d s_t
            grad = grad + w * (r_a @ pi_th + r_s2 @ f_a @ pi_th - ALPHA * lp_th) + lam_next @ f_a @ pi_th
            lam_next = w * (r_s + r_a @ pi_s + r_s2 @ m - ALPHA * lp_s) + lam_next @ m
        total = total + grad
    return total / N


@pytest.mark.parametrize("entropy_estimator", ["closed_form", "pathwise"])
def test_scan_gradient_equals_explicit_recursion(entropy_estimator):
    args = _setup(entropy_estimator)
    scan = ravel_pytree(_scan_grad(*args))[0]
    rec = _recursion_grad(*args)
    np.testing.assert_allclose(scan, rec, rtol=2e-3, atol=2e-5)
    assert float(jnp.linalg.norm(scan)) > 1e-3


def _value_fn():
    """A smooth nonlinear V(s) of raw states (batched [N, do] -> [N] and single [do] -> [])."""
    w = jnp.array([0.7, -1.1, 0.4])
    return lambda s: 3.0 * jnp.tanh(s @ w) + jnp.sum(s**2, -1)


@pytest.mark.parametrize("truncation", [0, 2])
def test_scan_gradient_with_the_critic_equals_explicit_recursion(truncation):
    # the bootstrap gamma V(s_hat) at each segment end, differentiated through F into that segment's actions
    args = _setup()
    scan = ravel_pytree(_scan_grad(*args, truncation=truncation, value=_value_fn()))[0]
    rec = _recursion_grad(*args, truncation=truncation, value=_value_fn())
    without = ravel_pytree(_scan_grad(*args, truncation=truncation))[0]
    np.testing.assert_allclose(scan, rec, rtol=2e-3, atol=2e-5)
    assert float(jnp.linalg.norm(scan - without)) > 0.05 * float(jnp.linalg.norm(without))


def test_dropping_the_next_state_reward_term_changes_the_gradient():
    # The paper's written recursion omits dr/ds' (F_s + F_a pi_s); our scan keeps it, and it matters.
    args = _setup()
    scan = ravel_pytree(_scan_grad(*args))[0]
    without = _recursion_grad(*args, keep_ds_next=False)
    assert float(jnp.linalg.norm(scan - without)) > 0.05 * float(jnp.linalg.norm(scan))


def test_model_mode_values_are_the_real_states():
    # s_hat carries F's Jacobian but the real value: J must not depend on F's parameters' values.
    policy, dyn, disc, pp, dp, cp, norm, rollout = _setup()
    spec = PathwiseSpec(gamma=GAMMA, entropy_weight=ALPHA)
    carry0 = dyn.initial_carry((N,))
    j = lambda d: model_objective(network_fns(pp, d, cp, norm, policy, dyn, disc), rollout, norm, carry0, spec)[0]
    other = dyn.init(jax.random.PRNGKey(42))
    np.testing.assert_allclose(j(dp), j(other), rtol=1e-5)


def test_imagined_mode_keeps_the_gradient_where_the_state_is_clipped():
    """Imagined states are clipped to the expert range in value only: with every prediction outside that range,
    a reward of s' alone still gives the policy a gradient (a plain clip would make it exactly zero)."""
    from mairl_jax.core.rollout import ReplayFns

    policy, dyn, disc, pp, dp, cp, norm, rollout = _setup()
    narrow = norm.replace(obs_lo=jnp.full((DO,), 50.0), obs_hi=jnp.full((DO,), 51.0))  # nothing lies inside
    spec = PathwiseSpec(gamma=GAMMA, entropy_weight=0.0, imagined=True, truncation=T)

    def objective(p):
        base = network_fns(p, dp, cp, narrow, policy, dyn, disc)
        fns = ReplayFns(act=base.act, next=base.next, f=lambda s, a, s2, term: jnp.sum(s2, -1))
        return model_objective(fns, rollout, narrow, dyn.initial_carry((N,)), spec)[0]

    grad = ravel_pytree(jax.grad(objective)(pp))[0]
    assert float(jnp.abs(grad).max()) > 1e-6


def _discount_rollout():
    """T = 7, N = 2, random real states; env 1's episode ends at t = 3 (a time limit)."""
    keys = jax.random.split(jax.random.PRNGKey(9), 3)
    t, n = 7, 2
    trunc = jnp.zeros((t, n)).at[3, 1].set(1.0)
    return Rollout(obs=jax.random.normal(keys[0], (t, n, DO)), act=jnp.zeros((t, n, DA)),
                   eps=jax.random.normal(keys[1], (t, n, DA)), logp=jnp.zeros((t, n)),
                   next_obs=jax.random.normal(keys[2], (t, n, DO)), reward=jnp.zeros((t, n)), term=jnp.zeros((t, n)),
                   trunc=trunc)


@pytest.mark.parametrize("discount_restart", ["episode", "block"])
def test_discount_restart_weights(discount_restart):
    """model_objective = the hand sum of gamma^k r_t, k counted from the last episode start (`episode`) or the
    last start or cut of the state gradient (`block`, truncation 3: the first step of each block weighs 1)."""
    from mairl_jax.core.rollout import ReplayFns

    class UnitNorm:
        delta_std = 1.0

    rollout = _discount_rollout()
    fns = ReplayFns(act=lambda s, e: (e, jnp.zeros(s.shape[0])), next=lambda c, s, a: (c, s + a.sum(-1, keepdims=True)),
                    f=lambda s, a, s2, term: jnp.sum(s2, -1))  # model mode: r_t = sum of the REAL s_{t+1}
    spec = PathwiseSpec(gamma=GAMMA, entropy_weight=0.0, truncation=3, discount_restart=discount_restart)
    j = model_objective(fns, rollout, UnitNorm(), jnp.zeros((2, 1)), spec)[0]
    starts = {"episode": [{0}, {0, 4}], "block": [{0, 3, 6}, {0, 3, 4, 6}]}[discount_restart]
    r = np.asarray(rollout.next_obs).sum(-1)
    total = 0.0
    for n in range(2):
        k = 0
        for t in range(7):
            k = 0 if t in starts[n] else k + 1
            total += GAMMA**k * r[t, n]
    np.testing.assert_allclose(float(j), total / 2, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("discount_restart", ["episode", "block"])
def test_sim_objective_discount_restart(discount_restart):
    """sim mode on pointmass (alpha = 0): J = the hand sum of gamma^k f_t over the returned rollout, k restarting at
    episode ends and, with `block`, every `truncation` steps."""
    from envs import pointmass as pm
    from mairl_jax.nets.discriminator import batch_f
    from mairl_jax.core.rollout import sim_objective

    env = pm.PointMass(episode_length=4)
    do, da = env.spec.obs_dim, env.spec.act_dim
    policy = Policy(PolicyConfig(hidden=8), da, discrete=False)
    disc = AirlDiscriminator(DiscConfig(hidden=8), state_only=False, gamma=GAMMA)
    keys = jax.random.split(jax.random.PRNGKey(4), 4)
    pp, cp = policy.init(keys[0], do), disc.init(keys[1], do, da)
    n, horizon = 3, 9
    state = jax.vmap(env.reset)(jax.random.split(keys[2], n))
    norm = fit(jax.random.normal(keys[3], (50, do)), jax.random.normal(keys[3], (50, da)),
               jax.random.normal(keys[3], (50, do)))
    spec = PathwiseSpec(gamma=GAMMA, entropy_weight=0.0, truncation=3, discount_restart=discount_restart)
    j, (_, rollout, _) = sim_objective(pp, cp, env, state, keys[3], horizon, norm, policy, disc, spec)
    f = np.asarray(batch_f(disc, cp, norm, rollout))
    done = np.asarray(jnp.maximum(rollout.term, rollout.trunc))
    assert done[:-1].any()
    total = 0.0
    for i in range(n):
        w = 1.0
        for t in range(horizon):
            if discount_restart == "block" and t % 3 == 0:
                w = 1.0
            total += w * f[t, i]
            w = 1.0 if done[t, i] else w * GAMMA
    np.testing.assert_allclose(float(j), total / n, rtol=1e-4, atol=1e-5)
