"""Tests of the tabular GridWorld IRL baselines and the plotting helpers."""
import numpy as np
import pytest

from envs.gridworld import (
    exact_return,
    expert_policy,
    make_gridworld,
    sample_episodes,
    soft_value_iteration,
    transition_table,
)
from mairl_jax.run import plots
from mairl_jax.baselines.tabular import episodes_to_indices, lp_irl, maxent_irl
from mairl_jax.run.metrics import epic_distance, pearson, state_reward_to_sas


@pytest.fixture(scope="module")
def demos():
    env = make_gridworld()
    return env, sample_episodes(expert_policy(env), env, seed=0, episodes=1000, steps=20)


def _epic(r, true):
    return epic_distance(state_reward_to_sas(r, 5), state_reward_to_sas(true, 5), 0.9)


def test_episodes_to_indices(demos):
    env, eps = demos
    s, a = episodes_to_indices(eps)
    assert s.shape == a.shape == (1000, 20)
    nxt = transition_table()
    assert np.array_equal(nxt[s[:, :-1], a[:, :-1]], s[:, 1:])
    s2, a2 = episodes_to_indices((s, a))
    assert np.array_equal(s2, s) and np.array_equal(a2, a)


def test_maxent_irl_recovers_map(demos):
    env, eps = demos
    true = env.reward_map.ravel()
    r = maxent_irl(eps, gamma=0.9, temperature=1.0)
    assert r.shape == (25,)
    assert pearson(r, true) >= 0.9
    assert _epic(r, true) <= 0.25
    # deterministic, and the same from index arrays
    np.testing.assert_array_equal(r, maxent_irl(episodes_to_indices(eps)))


def test_lp_irl_greedy_beats_random(demos):
    env, eps = demos
    true = env.reward_map.ravel()
    r = lp_irl(eps, gamma=0.9)
    assert r.shape == (25,) and np.all(np.abs(r) <= 1.0 + 1e-9)
    _, _, q = soft_value_iteration(r, 0.9, 1.0)
    greedy = np.eye(5)[q.argmax(1)]
    random_ret = exact_return(np.full((25, 5), 0.2), true, 20)
    assert exact_return(greedy, true, 20) > random_ret
    np.testing.assert_array_equal(r, lp_irl(eps, gamma=0.9))


def _png_ok(p):
    data = open(p, "rb").read()
    return len(data) > 100 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_plots_write_png(tmp_path):
    true = make_gridworld().reward_map
    learned = 2 * true + 0.1 * np.random.default_rng(0).normal(size=(5, 5))
    assert _png_ok(plots.reward_heatmaps(true, learned, tmp_path / "h.png", title="maxent"))
    assert _png_ok(plots.reward_heatmaps(true, np.zeros((5, 5)), tmp_path / "h0.png"))
    rows = [{"iteration": i, "return_mean": float(i) ** 0.5, "loss": 1.0 / (i + 1)} for i in range(10)]
    rows.append({"iteration": 10})
    assert _png_ok(plots.learning_curve(rows, tmp_path / "c.png", keys=("return_mean", "loss", "absent")))
    assert _png_ok(plots.learning_curve([], tmp_path / "c0.png"))
    curves = {"mairl": np.random.default_rng(1).normal(size=(3, 8)), "bc": np.arange(8.0)}
    assert _png_ok(plots.seed_band(curves, np.arange(8), tmp_path / "sub" / "b.png", ylabel="return"))
    assert _png_ok(plots.seed_band({}, [], tmp_path / "b0.png", ylabel="return"))
