"""critic.kind td_lambda: the TD(lambda) targets, V's fit, and V inside the trainer (GridWorld, tiny)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mairl_jax import data, validate
from mairl_jax.store.checkpoint import CheckpointStore
from mairl_jax.config import CriticConfig, preset_config
from mairl_jax.nets.critic import Critic, lambda_returns
from mairl_jax.run.inputs import expert_demos, make_env
from mairl_jax.core.trainer import Mairl

GAMMA, LAM = 0.9, 0.7


def _naive_lambda_return(r, v_next, term, done, t):
    """G^lambda_t of one env from its definition: (1 - lam) sum_n lam^(n-1) G^(n) over the n-step returns that
    stay in the episode and the rollout, the last one taking the remaining weight lam^(L-1)."""
    steps = len(r)
    end = next((u for u in range(t, steps) if done[u]), steps - 1)  # last step of this episode in the rollout
    length = end - t + 1

    def n_step(n):
        g = sum(GAMMA**k * r[t + k] for k in range(n))
        last = t + n - 1
        return g + GAMMA**n * (1 - term[last]) * v_next[last]

    mix = sum((1 - LAM) * LAM ** (n - 1) * n_step(n) for n in range(1, length))
    return mix + LAM ** (length - 1) * n_step(length)


def test_lambda_returns_match_their_definition():
    rng = np.random.default_rng(0)
    t, n = 9, 4
    r, v = rng.normal(size=(t, n)), rng.normal(size=(t, n))
    term = np.zeros((t, n)); term[3, 0] = 1; term[8, 2] = 1
    trunc = np.zeros((t, n)); trunc[5, 1] = 1; trunc[2, 3] = 1; trunc[6, 3] = 1
    done = np.maximum(term, trunc)
    got = np.asarray(lambda_returns(*(jnp.asarray(x, jnp.float32) for x in (r, v, term, done)), GAMMA, LAM))
    want = np.array([[_naive_lambda_return(r[:, j], v[:, j], term[:, j], done[:, j], i) for j in range(n)]
                     for i in range(t)])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_lambda_zero_is_the_one_step_target():
    rng = np.random.default_rng(1)
    r, v = (jnp.asarray(rng.normal(size=(6, 3)), jnp.float32) for _ in range(2))
    term = jnp.zeros((6, 3)).at[2, 1].set(1.0)
    got = lambda_returns(r, v, term, term, GAMMA, 0.0)
    np.testing.assert_allclose(got, r + GAMMA * (1 - term) * v, rtol=1e-6)


def test_fit_brings_v_to_its_targets_in_return_units():
    critic = Critic(CriticConfig(updates_per_iter=300, lr=3e-3), gamma=0.99)
    obs = jax.random.normal(jax.random.PRNGKey(0), (256, 3))
    targets = 100.0 * jnp.tanh(obs @ jnp.array([1.0, -0.5, 0.2])) + 40.0  # returns of ~1 per step at gamma 0.99
    params = critic.init(jax.random.PRNGKey(1), 3)
    params, _, first = critic.fit(params, critic.optimizer().init(params), obs, targets)
    final = critic.loss(params, obs, targets)
    assert float(final) < 0.02 * float(first)
    assert float(jnp.mean(jnp.abs(critic.value(params, obs) - targets))) < 5.0


@pytest.fixture(scope="module")
def trained():
    """Tiny GridWorld MAIRL with the critic: state after init and after 8 iterations, metrics [8]."""
    cfg = dataclasses.replace(preset_config("gridworld", "tiny"), critic=CriticConfig(kind="td_lambda"))
    env = make_env(cfg)
    expert = data.to_transitions(expert_demos(cfg, env))
    algo = Mairl(cfg, env)
    state0 = jax.jit(algo.init)(jax.random.PRNGKey(0), expert)
    update = jax.jit(algo.update)
    state, rows = state0, []
    for _ in range(8):
        state, m = update(state, expert)
        rows.append(m)
    return algo, state0, state, {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_trainer_fits_the_critic_and_reports_it(trained):
    _, state0, state, m = trained
    assert state0.critic_params is not None and state0.critic_opt is not None
    moved = sum(float(jnp.sum(jnp.abs(a - b))) for a, b in
                zip(jax.tree.leaves(state.critic_params), jax.tree.leaves(state0.critic_params)))
    assert moved > 0
    assert np.all(np.isfinite(m["critic_loss"])) and np.all(np.isfinite(m["critic_target"]))
    assert m["critic_loss"][-1] < m["critic_loss"][0]


def test_critic_changes_the_policy_update(trained):
    """The same state and rollout give another policy gradient with the critic than without it."""
    from mairl_jax.core.rollout import collect

    algo, _, state, _ = trained
    _, rollout = collect(algo.env, algo.policy, state.norm, state.policy_params, state.env_state,
                         jax.random.PRNGKey(5), algo.cfg.train.horizon)
    with_v, _ = algo.policy_grad(state, rollout)
    off = Mairl(dataclasses.replace(algo.cfg, critic=CriticConfig(kind="none")), algo.env)
    without, _ = off.policy_grad(state, rollout)
    diff = jax.tree.map(lambda a, b: jnp.sum((a - b) ** 2), with_v, without)
    assert float(sum(jax.tree.leaves(diff))) > 1e-10


def test_a_state_with_the_critic_round_trips_a_checkpoint(trained, tmp_path):
    _, _, state, _ = trained
    with CheckpointStore(tmp_path / "ckpt") as store:
        store.save(8, state, metrics={"return_mean": 0.0}, score=0.0)
        back = store.restore(8, state)
    for a, b in zip(jax.tree.leaves(back.critic_params), jax.tree.leaves(state.critic_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_off_by_default():
    cfg = preset_config("halfcheetah", "cpu")
    assert cfg.critic.kind == "none" and Mairl(cfg, None).critic is None


@pytest.mark.parametrize("algo, gradient, ok", [("mairl", "model", True), ("mgail", "imagined", True),
                                                ("airl", "model", False), ("mairl", "sim", False)])
def test_critic_is_refused_where_no_pathwise_objective_takes_it(algo, gradient, ok):
    cfg = preset_config("pointmass", "cpu", algo=algo)
    cfg = dataclasses.replace(cfg, critic=CriticConfig(kind="td_lambda"),
                              train=dataclasses.replace(cfg.train, gradient=gradient))
    if ok:
        validate.check_config(cfg)
    else:
        with pytest.raises(ValueError, match="--critic.kind td_lambda: only for"):
            validate.check_config(cfg)
