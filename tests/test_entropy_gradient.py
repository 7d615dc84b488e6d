"""The entropy term of the pathwise objective under the clipped action support (policy.entropy_estimator).

a = clip(mu + sigma eps, -1, 1) has the censored-Gaussian log pi (density inside, tail mass at +-1), which jumps
at the bound: the pathwise derivative of -log pi(a(eps)) misses that jump and is a biased estimator of dH/dtheta
(a user's closed form: dH/dmu = +2.87 exact vs -2.24 pathwise at mu = 0.9, log sigma = -2). The `closed_form`
estimator puts H(mu, sigma) itself in the objective. Checked here in float64 against scipy quadrature:
- H equals the quadrature entropy and the Monte-Carlo mean of -log pi of the policy's own samples;
- the mean over many eps draws of each estimator's gradient w.r.t. (mu, log sigma) against central finite
  differences of the quadrature entropy: `closed_form` matches at every point, `pathwise` misses at (0.9, -2);
- float32 stays finite with finite gradients for mu far outside the box and sigma at its floor;
- model_objective's gradient on a 1-step problem with alpha > 0 equals the exact gradient in expectation.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, stats

from mairl_jax.config import PolicyConfig
from mairl_jax.nets.policy import Policy, censored_entropy
from mairl_jax.core.rollout import PathwiseSpec, ReplayFns, model_objective
from mairl_jax.types import Rollout

POINTS = [(0.9, -2.0), (0.95, -3.0), (0.0, 0.0), (-0.9, -2.0), (1.5, -1.0)]
DRAWS = 200_000


def _quad(fn, mu: float, log_std: float) -> float:
    """E[fn(a)] of a = clip(u, -1, 1), u ~ N(mu, sigma^2), by adaptive quadrature inside plus the two masses;
    fn(a, logpdf) gets the interior density's log too (for the entropy)."""
    s = np.exp(log_std)
    log_lo, log_hi = stats.norm.logcdf((-1 - mu) / s), stats.norm.logsf((1 - mu) / s)
    inside = integrate.quad(lambda x: np.exp(stats.norm.logpdf(x, mu, s)) * fn(x, stats.norm.logpdf(x, mu, s)),
                            -1.0, 1.0, points=[mu] if -1 < mu < 1 else None, limit=500, epsabs=1e-13,
                            epsrel=1e-12)[0]
    return np.exp(log_lo) * fn(-1.0, log_lo) + np.exp(log_hi) * fn(1.0, log_hi) + inside


def _entropy_quad(mu, log_std):
    return _quad(lambda x, logp: -logp, mu, log_std)


def _fd_grad(fn, mu, log_std, h=1e-5):
    """Central differences of fn(mu, log_std) -> float: (d/dmu, d/dlog_std)."""
    return np.array([(fn(mu + h, log_std) - fn(mu - h, log_std)) / (2 * h),
                     (fn(mu, log_std + h) - fn(mu, log_std - h)) / (2 * h)])


def _policy(estimator: str, bound: str = "clip", act_dim: int = 1) -> Policy:
    return Policy(PolicyConfig(hidden=4, depth=1, action_bound=bound, entropy_estimator=estimator), act_dim,
                  discrete=False)


def _params_at(policy: Policy, mu, log_std, dtype=jnp.float64):
    """Params whose Gaussian is (mu, log_std) [da] at every state: the head's kernel 0, its bias (mu, log_std)."""
    params = policy.init(jax.random.PRNGKey(0), 1)
    params = jax.tree.map(lambda x: jnp.asarray(x, dtype), params)
    mlp = dict(params["params"]["MLP_0"])
    raw = jnp.asarray(log_std, dtype) - policy.cfg.init_log_std
    mlp["Dense_1"] = {"kernel": jnp.zeros_like(mlp["Dense_1"]["kernel"]),
                      "bias": jnp.concatenate([jnp.atleast_1d(jnp.asarray(mu, dtype)), jnp.atleast_1d(raw)])}
    return {**params, "params": {"MLP_0": mlp}}


def _head_grad(grads) -> np.ndarray:
    """d/d(mu, log_std) of a scalar of params built by _params_at (1 action dim): the head bias's gradient."""
    return np.asarray(grads["params"]["MLP_0"]["Dense_1"]["bias"])


def _mean_entropy_grad(estimator: str, mu: float, log_std: float, draws: int = DRAWS, seed: int = 0):
    """(mean over eps draws of the estimator's d(-objective log pi)/d(mu, log sigma) [2], its standard error [2])."""
    policy = _policy(estimator)
    eps = jax.random.normal(jax.random.PRNGKey(seed), (draws, 1), jnp.float64)
    obs = jnp.zeros((draws, 1), jnp.float64)
    per_sample = jax.vmap(jax.grad(lambda p, o, e: -policy.act_terms(p, o, e)[2]), (None, 0, 0))
    g = np.asarray(per_sample(_params_at(policy, mu, log_std), obs, eps)["params"]["MLP_0"]["Dense_1"]["bias"])
    return g.mean(0), g.std(0) / np.sqrt(draws)


@pytest.mark.parametrize("mu,log_std", POINTS + [(0.999, -5.0), (3.0, -0.5), (-1.2, 1.0)])
def test_closed_form_equals_quadrature_and_monte_carlo(mu, log_std):
    with jax.enable_x64(True):
        h = float(censored_entropy(jnp.float64(mu), jnp.float64(log_std)))
        assert h == pytest.approx(_entropy_quad(mu, log_std), abs=1e-9)
        # the policy's own samples: E[-log pi(a)] = H (the objective's value stays unbiased)
        policy = _policy("closed_form")
        eps = jax.random.normal(jax.random.PRNGKey(1), (DRAWS, 1), jnp.float64)
        _, logp, logp_obj = policy.act_terms(_params_at(policy, mu, log_std), jnp.zeros((DRAWS, 1)), eps)
        nlp = -np.asarray(logp)
        assert abs(nlp.mean() - h) < 5 * nlp.std() / np.sqrt(DRAWS) + 1e-9
        np.testing.assert_allclose(-np.asarray(logp_obj), h, rtol=1e-12)


@pytest.mark.parametrize("mu,log_std", POINTS)
def test_closed_form_gradient_matches_finite_differences(mu, log_std):
    with jax.enable_x64(True):
        ref = _fd_grad(_entropy_quad, mu, log_std)
        exact = np.array(jax.grad(censored_entropy, (0, 1))(jnp.float64(mu), jnp.float64(log_std)))
        np.testing.assert_allclose(exact, ref, rtol=1e-6, atol=1e-6)
        mean, _ = _mean_entropy_grad("closed_form", mu, log_std)  # the estimator as the objective uses it
        np.testing.assert_allclose(mean, ref, rtol=1e-6, atol=1e-6)


def test_closed_form_is_the_default():
    from mairl_jax.config import preset_config

    assert PolicyConfig().entropy_estimator == "closed_form"
    assert preset_config("pointmass", "cpu").policy.entropy_estimator == "closed_form"


def test_the_pathwise_estimator_is_biased_near_the_bound():
    # the user's numbers at (0.9, -2): exact (+2.87, +1.06), pathwise mean (-2.24, +0.55)
    with jax.enable_x64(True):
        ref = _fd_grad(_entropy_quad, 0.9, -2.0)
        np.testing.assert_allclose(ref, [2.867, 1.057], atol=2e-3)
        old, se = _mean_entropy_grad("pathwise", 0.9, -2.0)
        new, _ = _mean_entropy_grad("closed_form", 0.9, -2.0)
        assert np.all(np.abs(old - ref) > np.maximum(20 * se, 0.3)), (old, ref, se)
        np.testing.assert_allclose(old, [-2.24, 0.55], atol=0.05)
        np.testing.assert_allclose(new, ref, atol=1e-6)
        # (0.95, -3): +11.7 exact vs about -4.8 pathwise
        old, se = _mean_entropy_grad("pathwise", 0.95, -3.0)
        assert old[0] < 0 < _fd_grad(_entropy_quad, 0.95, -3.0)[0] and abs(old[0] + 4.8) < 10 * se[0] + 0.1, old
        # far from the bound the pathwise estimator is fine: the same check then passes for it
        old, se = _mean_entropy_grad("pathwise", 0.0, -2.0)
        np.testing.assert_allclose(old, _fd_grad(_entropy_quad, 0.0, -2.0), atol=max(5 * se.max(), 1e-6))


def test_float32_is_finite_far_outside_the_box_and_at_the_std_floor():
    mus = np.array([-1e4, -30.0, -5.0, -1.001, -1.0, -0.999, 0.0, 0.9, 0.999, 1.0, 1.001, 2.0, 30.0, 1e4, 1e30])
    mus, ls = (x.ravel() for x in np.meshgrid(mus, [-5.0, -3.0, 0.0, 1.0]))
    values_and_grads = jax.jit(jax.vmap(jax.value_and_grad(censored_entropy, (0, 1))))
    h, g = values_and_grads(jnp.asarray(mus, jnp.float32), jnp.asarray(ls, jnp.float32))
    assert h.dtype == jnp.float32 and np.all(np.isfinite(h)) and np.all(np.isfinite(np.asarray(g)))
    with jax.enable_x64(True):
        h64, g64 = values_and_grads(jnp.asarray(mus, jnp.float64), jnp.asarray(ls, jnp.float64))
    np.testing.assert_allclose(h, h64, atol=2e-5)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g64), rtol=1e-4, atol=2e-3)
    # mu far outside: all mass at one bound, H -> 0; sigma -> 0 inside: the Gaussian's differential entropy
    np.testing.assert_allclose(censored_entropy(jnp.array([50.0, -50.0]), jnp.array([0.0, 0.0])), 0.0, atol=1e-6)
    np.testing.assert_allclose(censored_entropy(jnp.array(0.0), jnp.array(-5.0)), -5.0 + 0.5 * np.log(2 * np.pi * np.e),
                               rtol=1e-6)


def test_objective_log_pi_per_dimension():
    """auto: the closed form on the clipped dimension only, the sample log pi on the tanh one; pathwise: the
    sample log pi everywhere; the sample log pi (D's, the rollout's) is the same for both estimators."""
    key = jax.random.PRNGKey(3)
    obs, eps = jax.random.normal(key, (64, 1)), jax.random.normal(jax.random.fold_in(key, 1), (64, 2))
    new, old = _policy("closed_form", "auto", 2), _policy("pathwise", "auto", 2)
    params = _params_at(new, jnp.array([0.9, 0.2]), jnp.array([-2.0, -1.0]), jnp.float32)
    params = {**params, "action_box": {"clip": jnp.array([1.0, 0.0])}}
    a, logp, logp_obj = new.act_terms(params, obs, eps)
    a_old, logp_old, logp_obj_old = old.act_terms(params, obs, eps)
    np.testing.assert_array_equal(a, a_old)
    np.testing.assert_array_equal(logp, logp_old)
    np.testing.assert_array_equal(logp_obj_old, logp_old)
    np.testing.assert_array_equal(new.act(params, obs, eps)[1], logp)
    np.testing.assert_allclose(new.log_prob(params, obs, a), logp, rtol=1e-5, atol=1e-5)
    u1 = 0.2 + np.exp(-1.0) * eps[:, 1]
    tanh_logp = -0.5 * eps[:, 1] ** 2 + 1.0 - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(u1) ** 2)
    np.testing.assert_allclose(logp_obj, -censored_entropy(jnp.float32(0.9), jnp.float32(-2.0)) + tanh_logp,
                               rtol=1e-4, atol=1e-4)


class _UnitNorm:
    delta_std = 1.0  # model_objective reads it for its error metric only


@pytest.mark.parametrize("mu,log_std", [(0.9, -2.0), (-0.5, -0.5)])
def test_model_objective_gradient_is_unbiased_with_entropy(mu, log_std):
    """T = 1, s = 0, s' = s + a, f = -(s' - 0.3)^2, alpha = 0.5: J = E[f(clip(u))] + alpha H exactly, so the
    mean over N envs of model_objective's gradient w.r.t. (mu, log sigma) must equal the finite differences of
    the quadrature of that J; the old pathwise entropy term misses it near the bound."""
    alpha, n = 0.5, DRAWS

    def exact_j(m, ls):
        return _quad(lambda x, logp: -(x - 0.3) ** 2 - alpha * logp, m, ls)

    def grad_of(estimator):
        policy = _policy(estimator)
        eps = jax.random.normal(jax.random.PRNGKey(5), (1, n, 1), jnp.float64)
        params = _params_at(policy, mu, log_std)
        obs = jnp.zeros((1, n, 1))
        act, logp = policy.act(params, obs[0], eps[0])
        z = jnp.zeros((1, n))
        rollout = Rollout(obs=obs, act=act[None], eps=eps, logp=logp[None], next_obs=obs + act[None], reward=z,
                          term=z, trunc=z)
        spec = PathwiseSpec(gamma=0.9, entropy_weight=alpha)

        def j(p):
            fns = ReplayFns(act=lambda s, e: policy.act_terms(p, s, e), next=lambda c, s, a: (c, s + a),
                            f=lambda s, a, s2, term: -(s2[:, 0] - 0.3) ** 2)
            return model_objective(fns, rollout, _UnitNorm(), jnp.zeros((n, 1)), spec)[0]

        value, grads = jax.value_and_grad(j)(params)
        return float(value), _head_grad(grads)

    with jax.enable_x64(True):
        ref = _fd_grad(exact_j, mu, log_std)
        value, new = grad_of("closed_form")
        assert value == pytest.approx(exact_j(mu, log_std), abs=0.01)
        # the per-sample gradient of f(clip(u)) is bounded by 2 * 1.3 * (1, |eps|): its standard error < 0.01
        np.testing.assert_allclose(new, ref, atol=0.03)
        if mu == 0.9:
            _, old = grad_of("pathwise")
            assert np.abs(old - ref).max() > 1.0, (old, ref)
