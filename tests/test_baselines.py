"""Baselines on the GridWorld: PPO pieces, GAIL/AIRL/GAN-GCL/MGAIL/BC learning thresholds, the shared harness.

Learning tests train through each baseline's Harness (init + jitted chunks, one compile each) and score the
final policy EXACTLY (tabular policy from the network's action probabilities on the 25 cells, exact expected
return), normalised by the exact expert and uniform-random returns: (R - R_rand) / (R_exp - R_rand).
"""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import gridworld as gw
from envs.base import EnvSpec, EnvState, StepOut
from mairl_jax import data
from mairl_jax.run import evaluate
from mairl_jax.nets import normalizer
from mairl_jax.baselines import adversarial_ppo as gail
from mairl_jax.baselines import bc, dispatch, gan_gcl, mgail
from mairl_jax.baselines.ppo import Ppo, gae, ppo_config
from mairl_jax.nets.policy import Policy
from mairl_jax.run.inputs import expert_demos, make_env

SUMMARY_KEYS = {"env", "algo", "reward_input", "seed", "iterations", "env_steps", "wall_s", "return_mean",
                "return_std", "return_mean_action", "expert_return", "random_return", "normalized_return",
                "normalized_return_mean_action", "state_digest", "demos_digest", "compile_s"}


@pytest.fixture(scope="module")
def world():
    cfg = dispatch.config_for("gail", "gridworld", "tiny")
    env = make_env(cfg)
    demos = expert_demos(cfg, env)
    rmap = env.reward_map.ravel()
    ret = lambda pi: gw.exact_return(np.asarray(pi, np.float64), rmap, env.episode_length)
    r_exp, r_rand = ret(gw.expert_policy(env, cfg.train.gamma)), ret(np.full((25, 5), 0.2))
    return {"env": env, "demos": demos, "expert": data.to_transitions(demos),
            "score": lambda pi: (ret(pi) - r_rand) / (r_exp - r_rand)}


def _probs(policy: Policy, params, norm) -> np.ndarray:
    return np.asarray(policy.probs(params, norm.obs(jnp.eye(25))), np.float64)


def _train(h: dispatch.Harness, iterations: int, seed: int = 0):
    state = h.init(jax.random.PRNGKey(seed))
    while int(state.iteration) < iterations:
        state, metrics = h.chunk(state)
    return state, {k: float(np.asarray(v)[-1]) for k, v in metrics.items()}


def _recovery(world, learned) -> dict:
    from mairl_jax.run.evaluate import reward_recovery

    return reward_recovery(world["env"].reward_map.ravel(), np.asarray(learned, np.float64), 0.9)


# --- pieces ------------------------------------------------------------------------------------------------
def test_gae_hand_computed():
    # T = 3, one env, gamma = 0.5, lambda = 1, V = 1 everywhere, r = (1, 2, 3), the episode truncates at t = 1.
    # delta = r + 0.5 * V(s') - V(s) = (0.5, 1.5, 2.5) (truncation still bootstraps from V(s')).
    # A_2 = 2.5; A_1 = 1.5 (done at t = 1 stops the recursion); A_0 = 0.5 + 0.5 * 1.5 = 1.25.
    r = jnp.array([[1.0], [2.0], [3.0]])
    ones, zero = jnp.ones_like(r), jnp.zeros_like(r)
    adv, ret = gae(r, ones, ones, zero, zero.at[1, 0].set(1.0), gamma=0.5, lam=1.0)
    np.testing.assert_allclose(adv[:, 0], [1.25, 1.5, 2.5], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [2.25, 2.5, 3.5], rtol=1e-6)
    # A termination also zeroes the bootstrap: delta_2 = 3 + 0 - 1 = 2.
    adv_t, _ = gae(r, ones, ones, zero.at[2, 0].set(1.0), zero, gamma=0.5, lam=1.0)
    assert float(adv_t[2, 0]) == pytest.approx(2.0)


def test_gail_reward_is_minus_log_one_minus_d():
    disc = gail.GailDiscriminator(dispatch.config_for("gail").disc)
    params = disc.init(jax.random.PRNGKey(0), 25, 5)
    obs, act = jnp.eye(25)[:5] * 3.0, jnp.eye(5)
    d = jax.nn.sigmoid(disc.logit(params, obs, act))
    np.testing.assert_allclose(disc.reward(params, obs, act), -jnp.log1p(-d), rtol=1e-5)
    assert np.all(np.asarray(disc.h(params, obs)) == 0.0)


def test_gan_gcl_importance_weighted_log_z():
    cfg = dispatch.config_for("gan_gcl", "gridworld", "tiny")
    policy = Policy(cfg.policy, 5, True)
    critic = gan_gcl.GanGclCritic(cfg.disc, policy, horizon=4, num_segments=3, entropy_weight=0.5)
    params, pol_params = critic.init(jax.random.PRNGKey(0), 25, 5), policy.init(jax.random.PRNGKey(1), 25)
    key_s, key_a = jax.random.split(jax.random.PRNGKey(2))
    obs = jax.nn.one_hot(jax.random.randint(key_s, (4, 3), 0, 25), 25)
    act = jax.nn.one_hot(jax.random.randint(key_a, (4, 3), 0, 5), 5)
    norm = normalizer.fit(jnp.zeros((2, 25)), jnp.zeros((2, 5)), jnp.zeros((2, 25)), enabled=False)
    logits, log_z = critic.segment_logits(params, pol_params, norm, obs, act)
    neg_e = np.asarray(critic.state_reward(params, obs)).sum(0)  # -E(tau) [3]
    log_q = np.asarray(policy.log_prob(pol_params, obs, act)).sum(0)
    # log Z = log (1/M) sum_j exp(-E_j) / q_j; logit = -E - log Z - log q.
    assert float(log_z) == pytest.approx(float(np.log(np.mean(np.exp(neg_e - log_q)))), rel=1e-5)
    np.testing.assert_allclose(logits, neg_e - float(log_z) - log_q, rtol=1e-5, atol=1e-5)


def test_ppo_true_reward_vmapped_over_seeds(world):
    cfg = dispatch.config_for("gail", "gridworld", "tiny")
    env, policy = world["env"], Policy(cfg.policy, 5, True)
    ppo = Ppo(ppo_config(cfg, ent_coef=0.01, lr=1e-3), policy, env)
    norm = normalizer.fit(world["expert"].obs, world["expert"].act, world["expert"].next_obs, enabled=False)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    one_seed = lambda k: jax.lax.scan(lambda s, _: ppo.iterate(s), ppo.init(k, norm), None, length=20)[0]
    train = jax.jit(jax.vmap(one_seed))
    states = train(keys)
    again = train(keys)
    for i in range(2):
        params = jax.tree.map(lambda x: x[i], states.policy_params)
        # The true reward's optimum beats the soft expert (greedy to the 1.0 peak); half-way is far from random.
        assert world["score"](_probs(policy, params, norm)) > 0.8
    leaves = jax.tree.leaves(states.policy_params)
    assert all(np.array_equal(a, b) for a, b in zip(leaves, jax.tree.leaves(again.policy_params)))  # key-only
    assert not np.allclose(leaves[0][0], leaves[0][1])  # seeds differ


@dataclasses.dataclass(frozen=True)
class PointMass:
    """Continuous probe: x in R^2, x' = x + 0.2 a, reward -|x|^2, 20-step episodes from x ~ U[-1, 1]^2."""

    @property
    def spec(self):
        return EnvSpec("point", 2, 2, discrete=False, episode_length=20)

    def reset(self, key):
        key, k = jax.random.split(key)
        return EnvState(obs=jax.random.uniform(k, (2,), minval=-1, maxval=1), t=jnp.int32(0), key=key, inner=None)

    def step(self, state, action):
        nxt = state.obs + 0.2 * jnp.clip(action, -1, 1)
        t = state.t + 1
        trunc = (t >= 20).astype(jnp.float32)
        fresh = self.reset(state.key)
        done = trunc > 0
        new = EnvState(obs=jnp.where(done, fresh.obs, nxt), t=jnp.where(done, 0, t), key=fresh.key, inner=None)
        return new, StepOut(next_obs=nxt, reward=-jnp.sum(state.obs**2), term=jnp.float32(0), trunc=trunc)


def test_ppo_gaussian_policy_learns_point_mass():
    cfg = dispatch.config_for("gail", "gridworld", "tiny")
    env, policy = PointMass(), Policy(cfg.policy, 2, False)  # tanh-squashed Gaussian
    ppo = Ppo(ppo_config(cfg, lr=1e-3, gamma=0.95), policy, env)
    norm = normalizer.fit(jnp.zeros((2, 2)), jnp.zeros((2, 2)), jnp.zeros((2, 2)), enabled=False)
    state, _ = ppo.make_chunk(30)(ppo.init(jax.random.PRNGKey(0), norm))
    act = evaluate.policy_act_fn(policy, state.policy_params, norm, False)
    # Staying put from U[-1, 1]^2 returns -20 * E|x|^2 = -13.3; walking to 0 at speed 0.2 costs about -1.3.
    assert float(evaluate.episode_returns(env, act, jax.random.PRNGKey(1), 500).mean()) > -4.0


# --- learning thresholds (tiny presets) --------------------------------------------------------------------
def test_bc_reaches_expert(world):
    cfg = dispatch.config_for("bc", "gridworld", "tiny")
    h = bc.harness(cfg, world["env"], world["expert"])
    state, m = _train(h, cfg.train.iterations)
    score = world["score"](_probs(bc.Bc(cfg, world["env"]).policy, state.policy_params, state.norm))
    assert score >= 0.8, (score, m)


def test_gail_reaches_expert(world):
    cfg = dispatch.config_for("gail", "gridworld", "tiny")
    h = gail.harness(cfg, world["env"], world["expert"])
    state, m = _train(h, cfg.train.iterations)
    score = world["score"](_probs(Policy(cfg.policy, 5, True), state.ppo.policy_params, state.ppo.norm))
    assert score >= 0.8, (score, m)
    assert h.learned_reward is None


def test_airl_ppo_learns_policy_and_reward(world):
    cfg = dispatch.config_for("airl", "gridworld", "tiny", reward_input="s")
    h = gail.harness(cfg, world["env"], world["expert"])
    state, m = _train(h, cfg.train.iterations)
    score = world["score"](_probs(Policy(cfg.policy, 5, True), state.ppo.policy_params, state.ppo.norm))
    rec = _recovery(world, h.learned_reward(state))
    assert score >= 0.5 and rec["reward_pearson"] >= 0.5, (score, rec, m)


def test_gan_gcl_learns_policy_and_reward(world):
    cfg = dispatch.config_for("gan_gcl", "gridworld", "tiny")
    h = gan_gcl.harness(cfg, world["env"], world["demos"], world["expert"])
    state, m = _train(h, cfg.train.iterations)
    score = world["score"](_probs(Policy(cfg.policy, 5, True), state.ppo.policy_params, state.ppo.norm))
    rec = _recovery(world, h.learned_reward(state))
    assert score >= 0.5 and rec["reward_pearson"] >= 0.5, (score, rec, m)


def test_mgail_learns(world):
    cfg = dispatch.config_for("mgail", "gridworld", "tiny")
    h = mgail.harness(cfg, world["env"], world["expert"])
    state, m = _train(h, cfg.train.iterations)
    score = world["score"](_probs(mgail.Mgail(cfg, world["env"]).policy, state.policy_params, state.norm))
    assert score >= 0.5, (score, m)
    assert int(state.nonfinite) == 0


# --- the harness end to end -------------------------------------------------------------------------------
def test_bc_run_directory(tmp_path):
    cfg = dataclasses.replace(dispatch.config_for("bc", "gridworld", "tiny", run_dir=str(tmp_path / "bc")),
                              train=dataclasses.replace(dispatch.config_for("bc", "gridworld", "tiny").train,
                                                        iterations=400))
    summary = dispatch.runner_for("bc")(cfg)
    run = tmp_path / "bc"
    for name in ("config.json", "metrics.jsonl", "learning_curve.png", "summary.json", "demos.npz"):
        assert (run / name).exists(), name
    assert set(summary) == SUMMARY_KEYS  # BC learns no reward: no reward_pearson / reward_epic
    assert json.loads((run / "summary.json").read_text()) == summary
    assert summary["iterations"] == 400 and summary["env_steps"] == 0 and summary["normalized_return"] >= 0.8
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [200, 400]
    assert (run / "checkpoints" / "step_400").is_dir()


def test_maxent_irl_runner(tmp_path):
    cfg = dispatch.config_for("maxent_irl", "gridworld", "tiny", run_dir=str(tmp_path / "maxent"))
    summary = dispatch.runner_for("maxent_irl")(cfg)
    assert set(summary) == SUMMARY_KEYS | {"reward_pearson", "reward_epic"}
    assert summary["reward_pearson"] > 0.9 and summary["normalized_return"] > 0.8
    assert (tmp_path / "maxent" / "reward_heatmaps.png").exists()


def test_dispatch_presets_and_errors():
    with pytest.raises(ValueError, match="unknown baseline"):
        dispatch.runner_for("nope")
    cfg = dispatch.config_for("gail", "gridworld", "paper")
    assert cfg.train.iterations == gail.PRESETS[("gail", "gridworld", "paper")]["train"]["iterations"]
    # A field set away from MAIRL's default (as on the command line) survives the preset.
    from mairl_jax.config import preset_config

    mine = preset_config("gridworld", "paper", algo="gail")
    mine = dataclasses.replace(mine, train=dataclasses.replace(mine.train, iterations=40))
    assert dispatch.with_preset(mine).train.iterations == 40
    assert dispatch.with_preset(dispatch.with_preset(mine)) == dispatch.with_preset(mine)
    with pytest.raises(Exception, match="reward-input s"):
        gan_gcl.run(dispatch.config_for("gan_gcl", reward_input="s,a", run_dir="/nonexistent/x"))
