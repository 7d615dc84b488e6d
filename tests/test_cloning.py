"""Behavioural cloning of a Policy (mairl_jax/core/cloning.py): MAIRL's BC term and the expert term."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry
from mairl_jax import data
from mairl_jax.core.cloning import bc_loss
from mairl_jax.config import preset_config
from mairl_jax.core.rollout import collect
from mairl_jax.validate import check_config
from mairl_jax.core.trainer import Mairl, airl_logits


def _init(bc_weight: float = 0.0, expert_term_weight: float = 0.0):
    cfg = preset_config("pointmass", "tiny", reward_input="s,a")
    cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, bc_batch=64,
                                                              bc_weight=bc_weight,
                                                              expert_term_weight=expert_term_weight))
    env = registry.make("pointmass")
    expert = data.to_transitions(env.generate_demos(0, 4))
    algo = Mairl(cfg, env)
    return algo, jax.jit(algo.init)(jax.random.PRNGKey(0), expert), expert


def test_bc_weight_adds_lambda_T_times_the_bc_gradient():
    """policy.bc_weight: the policy's gradient is the pathwise one plus lambda * T * grad NLL(expert batch)."""
    lam = 0.5
    algo, state, expert = _init(bc_weight=lam)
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
    algo, state, expert = _init(bc_weight=1.0)
    _, m = jax.jit(algo.update)(state, expert)
    assert np.isfinite(float(m["bc_nll"])) and np.isfinite(float(m["policy_loss"]))
    gail = dataclasses.replace(algo.cfg, algo="gail")
    try:
        check_config(gail)
    except ValueError as e:
        assert str(e).startswith("--policy.bc-weight 1.0: only for --algo mairl / mgail")
    else:
        raise AssertionError("bc_weight with gail passed validation")


def test_expert_term_is_D_weighted_bc_under_the_current_D():
    """policy.expert_term_weight w: the gradient is the pathwise one plus w * T * grad mean softplus(l_E), and that
    equals w * T * mean(D_E * grad NLL(a_E | s_E)) with D_E = sigmoid(f - log pi) of the CURRENT D (not its EMA)."""
    w = 0.7
    algo, state, expert = _init(expert_term_weight=w)
    # a D that is not at its init (where f is ~0 everywhere), and an EMA that differs from it
    state = state.replace(disc_params=jax.tree.map(lambda x: x + 0.3, state.disc_params))
    _, rollout = collect(algo.env, algo.policy, state.norm, state.policy_params, state.env_state,
                         jax.random.PRNGKey(1), algo.cfg.train.horizon)
    batch = data.sample(jax.random.PRNGKey(2), expert, 64)
    g_pathwise, _ = algo.policy_grad(state, rollout)
    g_both, m = algo.policy_grad(state, rollout, batch)

    def weighted_nll(p):
        d_e = jax.nn.sigmoid(airl_logits(state.disc_params, algo.disc, algo.policy, state.policy_params, state.norm,
                                         batch))
        return -jnp.mean(d_e * algo.policy.log_prob(p, state.norm.obs(batch.obs), batch.act))

    g_weighted = jax.grad(weighted_nll)(state.policy_params)
    t = rollout.obs.shape[0]
    for both, pw, g_e in zip(*(jax.tree.leaves(g) for g in (g_both, g_pathwise, g_weighted))):
        np.testing.assert_allclose(both, pw + w * t * g_e, rtol=1e-4, atol=1e-5)
    assert float(optax_norm(g_weighted)) > 0 and float(m["expert_term"]) > 0 and "bc_nll" not in m


def test_expert_term_raises_the_expert_likelihood_and_its_validation():
    """A few policy updates with the expert term alone (no D updates in between) lower NLL(a_E | s_E); the term is
    refused for algorithms whose D has no log pi in its logit."""
    algo, state, expert = _init(expert_term_weight=1.0)
    nll = lambda st: float(bc_loss(st.policy_params, algo.policy, st.norm, expert)[0])
    step = jax.jit(lambda st, b: algo.apply_policy_grad(st, jax.grad(
        lambda p: algo.expert_side_loss(st, p, b)[0])(st.policy_params))[0])
    moved = state.replace(iteration=jnp.int32(algo.cfg.train.warmup_iters))
    for i in range(20):
        moved = step(moved, data.sample(jax.random.PRNGKey(i), expert, 64))
    assert nll(moved) < nll(state) - 0.2, (nll(moved), nll(state))
    # (the term inside a whole update, in every gradient mode: tests/test_mujoco_modes.py)
    for other in ("mgail", "gail"):
        try:
            check_config(dataclasses.replace(algo.cfg, algo=other))
        except ValueError as e:
            assert str(e).startswith("--policy.expert-term-weight 1.0: only for --algo mairl"), str(e)
        else:
            raise AssertionError(f"expert_term_weight with {other} passed validation")


def optax_norm(tree):
    return jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree.leaves(tree)))


def test_expert_term_is_mairls_default_on_continuous_envs_only():
    """MAIRL's continuous presets but `paper` switch the expert term on at the game's weight; GridWorld, the baselines (through
    their own presets and the CLI) and an explicit 0 (the paper's MAIRL) leave it off, and every one validates."""
    from mairl_jax import cli
    from mairl_jax import algos
    from mairl_jax.baselines import dispatch

    for env, preset in (("pointmass", "cpu"), ("ur5_grasp", "ours"), ("halfcheetah", "tiny"), ("ant", "gpu")):
        assert preset_config(env, preset).policy.expert_term_weight == 1.0, (env, preset)
    for env in ("gridworld", "ur5_grasp", "halfcheetah"):  # the paper's MAIRL has no expert term
        assert preset_config(env, "paper").policy.expert_term_weight == 0.0, env
    for algo in sorted(set(algos.names()) - {"mairl"}):
        cfg = dispatch.config_for(algo, "pointmass", "cpu")
        assert cfg.policy.expert_term_weight == 0.0, algo
        check_config(cfg)
    assert cli.parse(["--env", "pointmass", "--algo", "mgail"]).policy.expert_term_weight == 0.0
    assert cli.parse(["--env", "pointmass"]).policy.expert_term_weight == 1.0
    assert cli.parse(["--env", "pointmass", "--policy.expert-term-weight", "0"]).policy.expert_term_weight == 0.0
