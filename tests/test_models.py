"""Hand-computed discriminator/reward values, attention that attends, Gumbel straight-through gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mairl_jax.config import DiscConfig, DynamicsConfig, PolicyConfig
from mairl_jax.discriminator import AirlDiscriminator, bce_loss, generator_reward, logit
from mairl_jax.dynamics import DynamicsModel
from mairl_jax.policy import Policy


def _constant_disc(b_g, b_h, gamma):
    """A discriminator whose g == b_g and h == b_h everywhere (all weights zero)."""
    disc = AirlDiscriminator(DiscConfig(hidden=4), state_only=True, gamma=gamma)
    params = jax.tree.map(jnp.zeros_like, disc.init(jax.random.PRNGKey(0), 2, 1))
    params["params"]["g"]["Dense_2"]["bias"] = jnp.array([b_g])
    params["params"]["h"]["Dense_2"]["bias"] = jnp.array([b_h])
    return disc, params


def test_hand_computed_f_logit_and_reward():
    disc, p = _constant_disc(0.5, 2.0, 0.9)
    s = jnp.ones((2, 2))
    f = disc.f(p, s, jnp.zeros((2, 1)), s, jnp.array([0.0, 1.0]))
    # not terminal: 0.5 + 0.9 * 2 - 2 = 0.3; terminal (h(s') zeroed): 0.5 - 2 = -1.5
    np.testing.assert_allclose(f, [0.3, -1.5], atol=1e-6)
    logp = jnp.array([-1.2, -1.2])
    np.testing.assert_allclose(logit(f, logp), [1.5, -0.3], atol=1e-6)
    # r_hat = f - 0.1 * logp = 0.3 + 0.12
    np.testing.assert_allclose(generator_reward(f, logp, 0.1)[0], 0.42, atol=1e-6)
    # alpha = 1 gives log D - log(1 - D) with D = sigmoid(logit)
    d = jax.nn.sigmoid(logit(f, logp))
    np.testing.assert_allclose(generator_reward(f, logp, 1.0), jnp.log(d) - jnp.log1p(-d), atol=1e-5)


def test_bce_loss_values():
    # Both logits 0: each BCE term is log 2.
    np.testing.assert_allclose(bce_loss(jnp.zeros(3), jnp.zeros(3)), np.log(2.0), atol=1e-6)
    # Confident and right -> ~0; confident and wrong -> large.
    assert float(bce_loss(jnp.full(3, 20.0), jnp.full(3, -20.0))) < 1e-6
    assert float(bce_loss(jnp.full(3, -20.0), jnp.full(3, 20.0))) > 19.0


@pytest.mark.parametrize("embedding", ["mlp", "affine"])
def test_attention_output_depends_on_every_state_dimension(embedding):
    model = DynamicsModel(DynamicsConfig(kind="attention", d_model=16, heads=4, hidden=16, embedding=embedding), 4, 2,
                           discrete=False)
    p = model.init(jax.random.PRNGKey(1))
    c = model.initial_carry(())
    s, a = jnp.array([0.1, -0.3, 0.5, 0.2]), jnp.array([0.3, -0.1])
    _, base, _ = model.apply(p, c, s, a)
    _, moved, _ = model.apply(p, c, s.at[2].add(1.0), a)
    changed = np.abs(np.asarray(moved - base))
    # Output 0 changes although only s_2 changed: the tokens attend across state dimensions.
    assert changed[0] > 1e-4 and changed[1] > 1e-4
    _, act_moved, _ = model.apply(p, c, s, a.at[1].add(1.0))
    assert np.all(np.abs(np.asarray(act_moved - base)) > 1e-5)


def test_gumbel_straight_through_is_one_hot_with_nonzero_gradient():
    policy = Policy(PolicyConfig(hidden=8), 5, discrete=True)
    p = policy.init(jax.random.PRNGKey(0), 3)
    obs = jnp.array([[0.2, -0.1, 0.4]])
    g = policy.noise(jax.random.PRNGKey(3), (1,))
    a, _ = policy.act(p, obs, g)
    assert float(a.sum()) == 1.0 and set(np.unique(np.asarray(a))) <= {0.0, 1.0}
    w = jnp.arange(5.0)
    grads = jax.grad(lambda q: jnp.sum(policy.act(q, obs, g)[0] * w))(p)
    assert max(float(jnp.abs(x).max()) for x in jax.tree.leaves(grads)) > 1e-6
    grad_obs = jax.grad(lambda o: jnp.sum(policy.act(p, o, g)[0] * w))(obs)
    assert float(jnp.abs(grad_obs).max()) > 1e-8


@pytest.mark.parametrize("bound", ["tanh", "clip", "none"])
def test_gaussian_log_prob_matches_sampled_log_prob(bound):
    policy = Policy(PolicyConfig(hidden=8, action_bound=bound), 3, discrete=False)
    p = policy.init(jax.random.PRNGKey(0), 4)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 4))
    a, lp = policy.act(p, obs, 2.0 * policy.noise(jax.random.PRNGKey(2), (64,)))  # wide noise: many at a bound
    np.testing.assert_allclose(policy.log_prob(p, obs, a), lp, rtol=1e-3, atol=1e-3)
    if bound != "none":
        assert np.all(np.abs(np.asarray(a)) <= 1.0)
    if bound == "clip":
        assert np.mean(np.abs(np.asarray(a)) == 1.0) > 0.2


def test_censored_gaussian_is_a_distribution_on_the_box():
    """Density inside (-1, 1) integrates with the two tail masses at the bounds to 1, for any mu, sigma."""
    policy = Policy(PolicyConfig(hidden=8, action_bound="clip"), 1, discrete=False)
    p = policy.init(jax.random.PRNGKey(0), 2)
    obs = jnp.array([[3.0, -2.0]])
    xs = jnp.linspace(-1 + 1e-5, 1 - 1e-5, 20001)[:, None]
    dens = jnp.exp(jax.vmap(lambda a: policy.log_prob(p, obs, a[None]))(xs))[:, 0]
    inside = float(jnp.trapezoid(dens, xs[:, 0]))
    tails = float((jnp.exp(policy.log_prob(p, obs, jnp.ones((1, 1)))) + jnp.exp(policy.log_prob(p, obs, -jnp.ones((1, 1)))))[0])
    assert abs(inside + tails - 1.0) < 1e-3, (inside, tails)
