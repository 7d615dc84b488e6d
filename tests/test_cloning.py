"""Behavioural cloning of a Policy (mairl_jax/cloning.py) and MAIRL's optional warm start with it."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry
from mairl_jax import data
from mairl_jax.cloning import bc_loss
from mairl_jax.config import preset_config
from mairl_jax.rollout import collect
from mairl_jax.validate import check_config
from mairl_jax.trainer import Mairl


def _init(bc_steps: int, bc_weight: float = 0.0):
    cfg = preset_config("pointmass", "tiny", reward_input="s,a")
    cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, bc_init_steps=bc_steps, bc_batch=64,
                                                              bc_weight=bc_weight))
    env = registry.make("pointmass")
    expert = data.to_transitions(env.generate_demos(0, 4))
    algo = Mairl(cfg, env)
    return algo, jax.jit(algo.init)(jax.random.PRNGKey(0), expert), expert


def test_bc_init_clones_the_expert_and_leaves_the_rest_of_the_init_alone():
    """With bc_init_steps the initial policy explains the expert's actions far better than the expert's action
    marginal does (NLL lower by > 1 nat per action), and D, F, the env states and the normaliser are those of the
    plain init (its own key stream); the policy's optimiser state is fresh."""
    algo, plain, expert = _init(0)
    _, cloned, _ = _init(300)
    nll = lambda st: float(bc_loss(st.policy_params, algo.policy, st.norm, expert)[0])
    assert nll(cloned) < nll(plain) - 1.0, (nll(cloned), nll(plain))
    for field in ("disc_params", "dyn_params", "norm", "env_state"):
        for a, b in zip(jax.tree.leaves(getattr(plain, field)), jax.tree.leaves(getattr(cloned, field))):
            np.testing.assert_array_equal(a, b)
    fresh = algo.optimizers()[0].init(cloned.policy_params)
    for a, b in zip(jax.tree.leaves(fresh), jax.tree.leaves(cloned.policy_opt)):
        np.testing.assert_array_equal(a, b)
    moved = [bool(jnp.any(a != b)) for a, b in
             zip(jax.tree.leaves(plain.policy_params["params"]), jax.tree.leaves(cloned.policy_params["params"]))]
    assert all(moved), moved


def test_bc_weight_adds_lambda_T_times_the_bc_gradient():
    """policy.bc_weight: the policy's gradient is the pathwise one plus lambda * T * grad NLL(expert batch)."""
    lam = 0.5
    algo, state, expert = _init(0, bc_weight=lam)
    _, rollout = collect(algo.env, algo.policy, state.norm, state.policy_params, state.env_state,
                         jax.random.PRNGKey(1), algo.cfg.train.horizon)
    batch = data.sample(jax.random.PRNGKey(2), expert, 64)
    g_pathwise, _ = algo.policy_grad(state, rollout)
    g_both, m = algo.policy_grad(state, rollout, batch)
    g_bc = jax.grad(lambda p: bc_loss(p, algo.policy, state.norm, batch)[0])(state.policy_params)
    t = rollout.obs.shape[0]
    for both, pw, bc in zip(*(jax.tree.leaves(g) for g in (g_both, g_pathwise, g_bc))):
        np.testing.assert_allclose(both, pw + lam * t * bc, rtol=1e-4, atol=1e-5)
    assert float(optax_norm(g_bc)) > 0 and "bc_nll" in m


def test_bc_weight_in_training_and_its_validation():
    algo, state, expert = _init(0, bc_weight=1.0)
    _, m = jax.jit(algo.update)(state, expert)
    assert np.isfinite(float(m["bc_nll"])) and np.isfinite(float(m["policy_loss"]))
    gail = dataclasses.replace(algo.cfg, algo="gail")
    try:
        check_config(gail)
    except ValueError as e:
        assert str(e).startswith("--policy.bc-weight 1.0: only for --algo mairl / mgail")
    else:
        raise AssertionError("bc_weight with gail passed validation")


def optax_norm(tree):
    return jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree.leaves(tree)))
