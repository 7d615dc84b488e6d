"""experiments/transfer.py and GridWorld's blocked cells: the changed dynamics, the frozen-D pathwise learner."""
import jax
import jax.numpy as jnp
import numpy as np

from envs import gridworld as gw
from experiments import transfer
from mairl_jax import data
from mairl_jax.run import evaluate
from mairl_jax.reuse import reward
from mairl_jax.config import preset_config
from mairl_jax.reuse.saved_run import SavedRun
from mairl_jax.core.trainer import Mairl

WALL = (2, 7, 12)


def test_blocked_cells_are_walls():
    free, walled = gw.transition_table(), gw.transition_table(WALL)
    # cell 1 (row 0, col 1) moving right would enter cell 2: it stays put; other moves are unchanged
    assert free[1, 2] == 2 and walled[1, 2] == 1
    changed = free != walled
    assert set(map(int, free[changed])) <= set(WALL)
    np.testing.assert_array_equal(walled[changed], np.nonzero(changed)[0])
    env = gw.make_gridworld(blocked=WALL)
    starts = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 2000)).inner
    assert not np.isin(np.asarray(starts), WALL).any() and len(np.unique(np.asarray(starts))) == 22
    s = env.reset(jax.random.PRNGKey(2)).replace(inner=jnp.int32(1), obs=jax.nn.one_hot(1, 25))
    _, out = env.step(s, jnp.eye(5)[2])  # right, into the wall
    assert int(jnp.argmax(out.next_obs)) == 1


def test_the_wall_hurts_the_unretrained_expert():
    env, source = gw.make_gridworld(blocked=WALL), gw.make_gridworld()
    refs = transfer.references(env, source, 0.9, jax.random.PRNGKey(0), 2000)
    assert refs["random"] < refs["source_expert"] < refs["expert"]
    assert (refs["source_expert"] - refs["random"]) / (refs["expert"] - refs["random"]) < 0.97


def test_pathwise_learner_keeps_the_reward_frozen():
    cfg = preset_config("gridworld", "tiny", reward_input="s")
    source_env, env = gw.make_gridworld(), gw.make_gridworld(blocked=WALL)
    pi = gw.expert_policy(source_env, cfg.train.gamma)
    expert = data.to_transitions(data.from_episodes("gridworld", gw.sample_episodes(pi, source_env, 0, 20, 20)))
    algo = Mairl(cfg, source_env)
    state = jax.jit(algo.init)(jax.random.PRNGKey(0), expert)
    state = state.replace(disc_ema=jax.tree.map(lambda x: x + 0.1, state.disc_ema))  # "learned": not the init
    r = reward.from_run(SavedRun(run_dir=None, cfg=cfg, env=source_env, state=state, step=0))
    policy, out = transfer.learn_pathwise(cfg, r, env, expert, 20, seed=3)
    for a, b in zip(jax.tree.leaves(out.disc_params), jax.tree.leaves(r.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(out.iteration) == 20
    start = jax.jit(Mairl(transfer.pathwise_config(cfg, 20, 3), env).init)(jax.random.PRNGKey(3), expert)
    moved = [float(jnp.max(jnp.abs(a - b))) for a, b in
             zip(jax.tree.leaves(out.policy_params), jax.tree.leaves(start.policy_params))]
    assert max(moved) > 1e-3  # the policy trained while D stayed frozen
    ret = float(evaluate.episode_returns(env, evaluate.policy_act_fn(policy, out.policy_params, out.norm, True),
                                         jax.random.PRNGKey(4), 50).mean())
    assert np.isfinite(ret)
