"""Hand-computed discriminator/reward values, attention that attends, Gumbel straight-through gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mairl_jax.config import DiscConfig, DynamicsConfig, PolicyConfig
from mairl_jax.nets.discriminator import AirlDiscriminator, bce_loss, generator_reward, logit
from mairl_jax.nets.dynamics import DynamicsModel
from mairl_jax.nets.policy import Policy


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


@pytest.mark.parametrize("bound", ["tanh", "clip", "none", "auto"])
def test_gaussian_log_prob_matches_sampled_log_prob(bound):
    policy = Policy(PolicyConfig(hidden=8, action_bound=bound), 3, discrete=False)
    p = policy.init(jax.random.PRNGKey(0), 4)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 4))
    a, lp = policy.act(p, obs, 2.0 * policy.noise(jax.random.PRNGKey(2), (64,)))  # wide noise: many at a bound
    np.testing.assert_allclose(policy.log_prob(p, obs, a), lp, rtol=1e-3, atol=1e-3)
    if bound != "none":
        assert np.all(np.abs(np.asarray(a)) <= 1.0)
    if bound in ("clip", "auto"):  # auto without expert actions clips every dimension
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


def _frame_policies(act_std):
    """(framed, unframed) policies and their params from one key, for an expert with action std act_std [2]."""
    from mairl_jax.nets import normalizer

    acts = jnp.stack([0.1 + act_std * s for s in (-1.0, 1.0)])  # mean 0.1, std act_std per dimension
    norm = normalizer.fit(jnp.zeros((2, 3)), acts, jnp.zeros((2, 3)))
    out = []
    for frame in ("expert", "none"):
        policy = Policy(PolicyConfig(hidden=8, action_bound="none", mean_frame=frame), 2, discrete=False)
        out.append((policy, policy.init(jax.random.PRNGKey(0), 3, norm)))
    return out


def test_mean_frame_starts_at_the_expert_marginal_and_moves_in_expert_units():
    """The framed policy starts at the expert's action marginal like the unframed one (same network: its mean is
    center + act_std * (the unframed mean - center), the same std); one Adam step moves its mean by about act_std
    times as much (Adam's steps are ~lr per parameter in both; within a factor 2.5, as the dimensions share
    the hidden layers), and never moves the frame itself."""
    import optax

    act_std = jnp.array([0.02, 0.5])
    (pf, framed), (pn, plain) = _frame_policies(act_std)
    obs = jax.random.normal(jax.random.PRNGKey(1), (32, 3))
    eps = pf.noise(jax.random.PRNGKey(2), (32,))
    center = framed["mean_frame"]["center"]
    np.testing.assert_allclose(center, 0.1, rtol=1e-5)
    np.testing.assert_allclose(framed["mean_frame"]["scale"], act_std, rtol=1e-5)
    mu_f, mu_n = pf.mode(framed, obs), pn.mode(plain, obs)
    np.testing.assert_allclose(mu_f, center + act_std * (mu_n - center), rtol=1e-4, atol=1e-6)
    spread = lambda policy, params: pf.act(params, obs, eps)[0] - policy.mode(params, obs)
    np.testing.assert_allclose(spread(pf, framed), spread(pn, plain), rtol=1e-4, atol=1e-6)

    def step(policy, params):
        loss = lambda p: -jnp.mean(policy.mode(p, obs) @ jnp.ones(2))  # push every mean up
        tx = optax.adam(1e-2)
        upd, _ = tx.update(jax.grad(loss)(params), tx.init(params), params)
        new = optax.apply_updates(params, upd)
        return new, jnp.mean(policy.mode(new, obs) - policy.mode(params, obs), axis=0)

    new_framed, moved_framed = step(pf, framed)
    _, moved_plain = step(pn, plain)
    ratio = np.asarray(moved_framed / moved_plain)  # shared hidden layers: act_std only to within a factor 2.5
    assert np.all(ratio > act_std / 2.5) and np.all(ratio < act_std * 2.5), ratio
    for name in ("center", "scale"):
        np.testing.assert_array_equal(new_framed["mean_frame"][name], framed["mean_frame"][name])


def test_configs_saved_without_mean_frame_load_unframed_and_presets_frame_continuous():
    from mairl_jax.config import from_dict, preset_config, to_dict

    d = to_dict(preset_config("pointmass", "cpu"))
    assert d["policy"]["mean_frame"] == "expert"
    del d["policy"]["mean_frame"]
    assert from_dict(d).policy.mean_frame == "none"


def test_auto_bound_clips_the_dimensions_where_the_expert_is_at_the_bound_and_squashes_the_rest():
    from mairl_jax.nets import normalizer

    expert_act = jnp.array([[1.0, 0.3], [-0.2, -0.4], [0.5, 0.1]])  # dim 0 reaches +1, dim 1 is interior
    norm = normalizer.fit(jnp.zeros((3, 4)), expert_act, jnp.zeros((3, 4)))
    make = lambda bound: Policy(PolicyConfig(hidden=8, action_bound=bound), 2, discrete=False)
    auto = make("auto")
    p = auto.init(jax.random.PRNGKey(0), 4, norm, expert_act)
    np.testing.assert_array_equal(p["action_box"]["clip"], [1.0, 0.0])
    plain = {"params": p["params"]}
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 4))
    eps = 3.0 * auto.noise(jax.random.PRNGKey(2), (64,))
    a, lp = auto.act(p, obs, eps)
    for dim, bound in ((0, "clip"), (1, "tanh")):
        ref = make(bound)
        ra, _ = ref.act(plain, obs, eps)
        np.testing.assert_allclose(a[:, dim], ra[:, dim], rtol=1e-6)
        np.testing.assert_allclose(auto.mode(p, obs)[:, dim], ref.mode(plain, obs)[:, dim], rtol=1e-6)
    assert np.any(np.abs(np.asarray(a[:, 0])) == 1.0) and np.all(np.abs(np.asarray(a[:, 1])) < 1.0)
    np.testing.assert_allclose(auto.log_prob(p, obs, a), lp, rtol=1e-3, atol=1e-3)
