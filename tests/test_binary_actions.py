"""Bernoulli action dimensions of a continuous policy (EnvSpec.binary_actions, policy.binary_actions `env`)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mairl_jax.nets import normalizer
from mairl_jax.config import PolicyConfig, from_dict, preset_config, to_dict
from mairl_jax.nets.policy import Policy, logistic_from_normal

CFG = PolicyConfig(hidden=8, action_bound="auto", mean_frame="expert", binary_actions="env")


def _policy_and_params(p_on=0.25, n=400):
    """A 3-dim policy whose dim 1 is binary, initialised at an expert that turns it on a fraction p_on of steps."""
    key = jax.random.PRNGKey(0)
    on = jnp.arange(n) < int(p_on * n)
    expert_act = jnp.stack([jax.random.uniform(key, (n,), minval=-0.5, maxval=0.5), jnp.where(on, 1.0, -1.0),
                            jnp.full((n,), 0.2)], axis=1)
    norm = normalizer.fit(jnp.zeros((n, 4)), expert_act, jnp.zeros((n, 4)))
    policy = Policy(CFG, 3, discrete=False, binary=(1,))
    return policy, policy.init(jax.random.PRNGKey(1), 4, norm, expert_act), expert_act


def test_binary_dimension_samples_plus_minus_one_at_the_experts_rate_and_log_prob_matches():
    policy, params, _ = _policy_and_params(p_on=0.25)
    obs = jnp.zeros((20000, 4))
    a, logp = policy.act(params, obs, policy.noise(jax.random.PRNGKey(2), (20000,)))
    assert set(np.unique(np.asarray(a[:, 1]))) == {-1.0, 1.0}
    # the initial logit is logit(0.25) (the output layer starts near 0): samples on at that rate
    assert abs(float(jnp.mean(a[:, 1] > 0)) - 0.25) < 0.02
    np.testing.assert_allclose(policy.log_prob(params, obs, a), logp, atol=1e-3)  # tanh dims: arctanh round trip
    # log pi(on) - log pi(off), other dimensions fixed, is the logit: log(0.25 / 0.75)
    flip = lambda v: policy.log_prob(params, obs[:8], a[:8].at[:, 1].set(v))
    np.testing.assert_allclose(flip(1.0) - flip(-1.0), np.log(0.25 / 0.75), atol=2e-3)
    assert np.all(np.asarray(policy.mode(params, obs)[:, 1]) == -1.0)


def test_the_pathwise_gradient_reaches_a_binary_dimension():
    """d(reward)/d(logit) through the straight-through sample is positive when the reward prefers +1."""
    policy, params, _ = _policy_and_params(p_on=0.5)
    obs = jnp.zeros((256, 4))
    eps = policy.noise(jax.random.PRNGKey(3), (256,))
    reward = lambda p: jnp.mean(policy.act(p, obs, eps)[0][:, 1])  # prefers suction on
    g = jax.grad(reward)(params)["params"]["MLP_0"]
    last = max((k for k in g if k.startswith("Dense_")), key=lambda k: int(k[len("Dense_"):]))
    assert float(g[last]["bias"][1]) > 1e-3  # the binary logit's bias is pushed up
    assert float(jnp.abs(g[last]["bias"][3 + 1])) == 0.0  # its log-std slot is unused


def test_the_sample_is_the_inverse_cdf_of_the_stored_noise_and_logistic_noise_is_logistic():
    """Replaying stored eps replays the sample because it is a fixed function of eps: on exactly where
    Phi(eps) > P(off) = sigmoid(-logit) (the logistic draw log u - log(1 - u) of u = Phi(eps) exceeds -logit)."""
    policy, params, _ = _policy_and_params()
    obs = jax.random.normal(jax.random.PRNGKey(4), (4096, 4))
    eps = policy.noise(jax.random.PRNGKey(5), (4096,))
    logit = policy._gaussian(params, obs)[0][:, 1]
    on = np.asarray(policy.act(params, obs, eps)[0][:, 1]) > 0
    want = np.asarray(jax.scipy.special.ndtr(eps[:, 1]) > jax.nn.sigmoid(-logit))
    assert np.mean(on != want) < 1e-3 and 0.1 < on.mean() < 0.9  # ties only at float rounding
    z = np.asarray(logistic_from_normal(jax.random.normal(jax.random.PRNGKey(6), (200000,))))
    assert np.all(np.isfinite(z))
    assert abs(z.std() - np.pi / np.sqrt(3.0)) < 0.02 and abs(np.median(z)) < 0.02  # logistic(0, 1)


def test_without_binary_dimensions_the_policy_is_unchanged():
    policy, params, _ = _policy_and_params()
    gauss = dataclasses.replace(policy, binary=())
    obs = jax.random.normal(jax.random.PRNGKey(7), (16, 4))
    eps = policy.noise(jax.random.PRNGKey(8), (16,))
    a_b, _ = policy.act(params, obs, eps)
    a_g, _ = gauss.act(params, obs, eps)
    np.testing.assert_array_equal(np.delete(np.asarray(a_b), 1, axis=1), np.delete(np.asarray(a_g), 1, axis=1))
    assert not np.all(np.isin(np.asarray(a_g[:, 1]), [-1.0, 1.0]))


def test_configs_saved_without_the_field_load_gaussian_and_continuous_presets_use_the_env():
    d = to_dict(preset_config("pointmass", "cpu"))
    assert d["policy"]["binary_actions"] == "env"
    del d["policy"]["binary_actions"]
    assert from_dict(d).policy.binary_actions == "none"


@pytest.mark.parametrize("setting, expected", [("env", (6,)), ("none", ())])
def test_ur5_grasp_declares_its_suction_binary(setting, expected):
    from envs import registry

    env = registry.make("ur5_grasp")
    assert env.spec.binary_actions == (6,)
    cfg = dataclasses.replace(CFG, binary_actions=setting)
    assert Policy.for_env(cfg, env).binary == expected


@pytest.mark.parametrize("setting", ["env", "none"])
def test_ur5_grasp_expert_suction_is_plus_minus_one_for_a_bernoulli_policy(setting):
    """The shipped expert commands suction +-0.5; the Bernoulli policy emits +-1, so its expert transitions carry
    the sign (what the env reads); the demonstrations themselves (and their digest) stay the file's."""
    from mairl_jax import data
    from mairl_jax.run.inputs import EXPERTS_DIR, load_expert

    cfg = dataclasses.replace(preset_config("ur5_grasp", "tiny"), backend="native")
    cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, binary_actions=setting))
    _, demos, expert = load_expert(cfg, None)
    shipped = data.load(EXPERTS_DIR / "ur5_grasp.npz")
    assert data.digest(demos) == data.digest(shipped)
    suction, joints = np.asarray(expert.act[:, 6]), np.asarray(expert.act[:, :6])
    np.testing.assert_array_equal(joints, shipped.act[:, :6])
    want = np.sign(shipped.act[:, 6]) if setting == "env" else shipped.act[:, 6]
    np.testing.assert_array_equal(suction, want)
    assert set(np.unique(np.abs(shipped.act[:, 6]))) == {0.5}  # what makes the mapping matter
