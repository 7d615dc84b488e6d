"""The dynamics study's metric code on tiny linear systems (experiments/dynamics_study.py)."""
import jax
import jax.numpy as jnp
import numpy as np

from experiments import dynamics_study as ds  # its metrics live in experiments/dynamics_metrics.py
from mairl_jax.config import DynamicsConfig

A = jnp.array([[1.0, 0.1], [-0.2, 0.9]])
B = jnp.array([[0.0], [0.5]])


def _linear_segments(n=3, length=12, seed=0):
    """True segments of s' = A s + B a: obs [n, length + 1, 2], act [n, length, 1]."""
    rng = np.random.default_rng(seed)
    act = jnp.asarray(rng.normal(size=(n, length, 1)), jnp.float32)
    s = jnp.asarray(rng.normal(size=(n, 2)), jnp.float32)
    obs = [s]
    for t in range(length):
        s = s @ A.T + act[:, t] @ B.T
        obs.append(s)
    return jnp.stack(obs, 1), act


def test_open_loop_error_of_the_exact_model_is_zero_and_of_a_biased_one_grows_as_k_squared():
    obs, act = _linear_segments()
    std = jnp.array([2.0, 0.5])
    exact = lambda c, s, a: (c, s @ A.T + a @ B.T)
    err = np.asarray(ds.open_loop_errors(exact, jnp.zeros((3, 0)), obs, act, std))
    assert err.shape == (12, 3) and np.max(err) < 1e-10
    # Identity dynamics with a model that adds 0.1 to s_0 every step: after k steps the error is (0.1 k / 2)^2 / 2.
    still_obs = jnp.broadcast_to(obs[:, :1], obs.shape)
    drift = lambda c, s, a: (c, s + jnp.array([0.1, 0.0]))
    err = np.asarray(ds.open_loop_errors(drift, jnp.zeros((3, 0)), still_obs, act, std))
    k = np.arange(1, 13)
    np.testing.assert_allclose(err[:, 0], (0.1 * k / 2.0) ** 2 / 2, rtol=1e-4)
    summary = ds.k_step_summary(err, ks=(1, 5, 10, 25))
    assert set(summary) == {"1", "5", "10"}  # k beyond the segment length is left out
    np.testing.assert_allclose(summary["5"]["mean"], (0.5 / 2) ** 2 / 2, rtol=1e-4)


def test_k_step_summary_counts_diverged_segments():
    err = np.array([[1.0, np.inf, np.nan]])
    s = ds.k_step_summary(err, ks=(1,))["1"]
    assert s["nonfinite"] == 2 and s["mean"] is None and s["median"] is None


def test_jacobian_error_is_zero_for_the_true_linear_dynamics_and_relative_for_a_wrong_one():
    env_fn = lambda s, a: s @ A.T + a @ B.T
    obs, act = _linear_segments(n=4)
    s, a = obs[:, 0], act[:, 0]
    scale_s, scale_a = jnp.array([1.0, 3.0]), jnp.array([0.5])
    jac = lambda f: ds.jacobians(lambda i, x, y: f(x, y), s, a, scale_s, scale_a)
    env_j = jac(env_fn)
    assert env_j[0].shape == (4, 2, 2) and env_j[1].shape == (4, 2, 1)
    # In coordinates x / scale: d(s'_0 / 1) / d(s_1 / 3) = A[0, 1] * 3 / 1.
    np.testing.assert_allclose(env_j[0][0, 0, 1], 0.3, rtol=1e-5)
    exact = ds.jacobian_errors(jac(env_fn), env_j)
    for v in exact.values():
        assert v.shape == (4,) and float(jnp.max(v)) < 1e-6
    # A model with twice the action effect: ||2B - B|| / ||B|| = 1; the state part is still exact.
    wrong = ds.jacobian_errors(jac(lambda x, y: x @ A.T + 2 * y @ B.T), env_j)
    np.testing.assert_allclose(wrong["a"], 1.0, rtol=1e-5)
    assert float(jnp.max(wrong["s"])) < 1e-6
    # A model that predicts no change (dF/ds = I): s_delta error is exactly 1, the plain error is smaller.
    still = ds.jacobian_errors(jac(lambda x, y: x + 0 * y.sum()), env_j)
    np.testing.assert_allclose(still["s_delta"], 1.0, rtol=1e-5)
    assert float(jnp.max(still["s"])) < 1.0


def test_split_holds_out_whole_episodes_of_every_source():
    obs, act = _linear_segments(n=6, length=20)
    eps = ds.Episodes([np.asarray(o) for o in obs], [np.asarray(a) for a in act], ["expert"] * 3 + ["policy"] * 3)
    sp = ds.split(eps, test_fraction=0.34, seg_len=10, seq_len=4, seed=0)
    assert sorted(sp.test_source.tolist()) == ["expert"] * 2 + ["policy"] * 2  # one episode of each, 2 segments
    assert sp.train.obs.shape == (80, 2) and sp.test_obs.shape == (4, 11, 2)
    train_rows = {tuple(np.round(r, 5)) for r in np.asarray(sp.train.obs)}
    assert not any(tuple(np.round(r, 5)) in train_rows for r in sp.test_obs[:, 0])
    # GRU windows never cross an episode boundary: 4 episodes of 20 steps, 17 windows of 4 each.
    assert len(sp.window_starts) == 4 * 17
    np.testing.assert_allclose(sp.train.next_obs[:-1][np.asarray(sp.train.obs[1:] == sp.train.next_obs[:-1]).all(1)].shape[0], 76)


def test_matched_models_are_within_ten_percent_and_an_mlp_learns_linear_dynamics():
    models = ds.matched_models(DynamicsConfig(d_model=8, heads=2, hidden=8, loss="mse"), 2, 1)
    target = ds.n_params(models["attention"])
    for name in ("mlp", "gru"):
        assert abs(ds.n_params(models[name]) - target) <= 0.1 * target, name
        assert models[name].cfg.hidden != 8  # the width was searched, not left at the attention's decoder width
    obs, act = _linear_segments(n=8, length=30)
    eps = ds.Episodes([np.asarray(o) for o in obs], [np.asarray(a) for a in act], ["expert"] * 8)
    sp = ds.split(eps, 0.25, 10, 4, seed=1)
    from mairl_jax.nets import normalizer
    norm = normalizer.fit(sp.train.obs, sp.train.act, sp.train.next_obs)
    model = models["mlp"]
    params, curve = ds.train_model(model, sp, norm, jax.random.PRNGKey(0), updates=120, batch=32, lr=1e-2)
    assert curve[-20:].mean() < 0.1 * curve[:5].mean()
    init = model.init(jax.random.PRNGKey(0))
    err = lambda p: np.asarray(ds.open_loop_errors(ds.model_step(model, p, norm), model.initial_carry((sp.test_obs.shape[0],)),
                                                   jnp.asarray(sp.test_obs), jnp.asarray(sp.test_act), norm.obs_std))
    assert err(params)[0].mean() < 0.1 * err(init)[0].mean()
