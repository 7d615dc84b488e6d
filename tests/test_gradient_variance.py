"""experiments/gradient_variance.py: per-env gradients average to the batch gradient for every estimator, and the
pathwise variance on a linear-Gaussian toy equals the hand computation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import registry
from experiments import gradient_variance as gv
from mairl_jax import data
from mairl_jax.config import preset_config
from mairl_jax.core.rollout import PathwiseSpec, ReplayFns, model_objective
from mairl_jax.core.trainer import Mairl
from mairl_jax.types import Rollout

# jitted once per objective: op-by-op vmap(grad(scan)) is many times slower than its compile
per_env_grads = jax.jit(gv.per_env_grads, static_argnums=(0, 3))
batch_grad = jax.jit(gv.batch_grad, static_argnums=0)


def toy_rollout(s: jax.Array, eps: jax.Array, w: float, sigma: float) -> Rollout:
    """H = 1 of the linear-Gaussian toy: a = w s + sigma eps, s' = s + a; obs [1, N, 1]."""
    a = w * s + sigma * eps
    z = jnp.zeros(s.shape[:2])
    return Rollout(obs=s, act=a, eps=eps, logp=z, next_obs=s + a, reward=z, term=z, trunc=z)


class _UnitNorm:
    delta_std = 1.0  # model_objective reads it for its error metric only


def toy_objective(sigma: float):
    """J(w, rollout) of model_objective with exact linear maps and r = -s'^2 (alpha = 0)."""
    spec = PathwiseSpec(gamma=0.9, entropy_weight=0.0)

    def objective(w, rollout):
        fns = ReplayFns(act=lambda s, e: (w * s + sigma * e, jnp.zeros(s.shape[0])),
                        next=lambda c, s, a: (c, s + a), f=lambda s, a, s2, term: -jnp.sum(s2**2, -1))
        carry0 = jnp.zeros((rollout.obs.shape[1], 0))
        return model_objective(fns, rollout, _UnitNorm(), carry0, spec)[0]
    return objective


def test_pathwise_variance_matches_hand_computation():
    n, w, sigma = 20000, 0.3, 0.7
    eps = jax.random.normal(jax.random.PRNGKey(0), (1, n, 1))
    s = jnp.ones((1, n, 1))
    rollout = toy_rollout(s, eps, w, sigma)
    grads = per_env_grads(toy_objective(sigma), jnp.float32(w), rollout, 1)
    # dJ_n/dw = -2 s' s = -2 ((1 + w) + sigma eps_n) for s = 1
    np.testing.assert_allclose(np.asarray(grads[:, 0]), np.asarray(-2 * ((1 + w) + sigma * eps[0, :, 0])), rtol=1e-5,
                               atol=1e-5)
    stats = gv.gradient_stats(grads, jnp.array([-2 * (1 + w)]))
    np.testing.assert_allclose(stats["trace_cov"], 4 * sigma**2 * float(jnp.var(eps, ddof=1)), rtol=1e-4)
    assert abs(stats["trace_cov"] / (4 * sigma**2) - 1) < 0.05  # the population value 4 sigma^2
    np.testing.assert_allclose(stats["rel_var"], 4 * sigma**2 / (2 * (1 + w)) ** 2, rtol=0.06)


def test_gradient_stats_by_hand():
    grads = jnp.array([[1.0, 0.0], [3.0, 0.0], [2.0, 3.0]])
    st = gv.gradient_stats(grads, jnp.array([1.0, 0.0]))
    np.testing.assert_allclose(st["trace_cov"], 1.0 + 3.0, rtol=1e-6)  # var([1,3,2]) + var([0,0,3]), ddof 1
    np.testing.assert_allclose(st["rel_var"], 4.0 / (4.0 + 1.0), rtol=1e-6)
    np.testing.assert_allclose(st["cos_batch"], 2.0 / np.sqrt(5.0), rtol=1e-6)
    np.testing.assert_allclose(st["cos_single"], (1 + 1 + 2 / np.sqrt(13)) / 3, rtol=1e-6)


@pytest.fixture(scope="module")
def study():
    cfg = preset_config("pointmass", "tiny", reward_input="s")
    env = registry.make("pointmass")
    expert = data.to_transitions(env.generate_demos(0, 2))
    algo = Mairl(cfg, env)
    return gv.Study(algo, jax.jit(algo.init)(jax.random.PRNGKey(0), expert), env)


@pytest.mark.parametrize("name", ["model", "imagined", "reinforce", "ppo"])
def test_per_env_gradients_average_to_the_batch_gradient(study, name):
    objective, batch, axis = gv.estimator_inputs(study, name, 5, jax.random.PRNGKey(1), 6)
    p = study.state.policy_params
    per_env = per_env_grads(objective, p, batch, axis)
    full = batch_grad(objective, p, batch)
    assert per_env.shape == (6, full.size) and float(jnp.linalg.norm(full)) > 0
    np.testing.assert_allclose(np.asarray(per_env.mean(0)), np.asarray(full), rtol=2e-4, atol=1e-6)
    assert float(jnp.max(jnp.std(per_env, 0))) > 0  # the envs do differ


def test_sim_estimator_gives_finite_per_env_gradients(study):
    objective, batch, axis = gv.estimator_inputs(study, "sim", 3, jax.random.PRNGKey(2), 4)
    g = per_env_grads(objective, study.state.policy_params, batch, axis)
    assert g.shape[0] == 4 and bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.std(g, 0))) > 0
