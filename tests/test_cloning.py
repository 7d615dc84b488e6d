"""Behavioural cloning of a Policy (mairl_jax/cloning.py) and MAIRL's optional warm start with it."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry
from mairl_jax import data
from mairl_jax.cloning import bc_loss
from mairl_jax.config import preset_config
from mairl_jax.trainer import Mairl


def _init(bc_steps: int):
    cfg = preset_config("pointmass", "tiny", reward_input="s,a")
    cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, bc_init_steps=bc_steps, bc_batch=64))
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
