"""The policy family gives the shipped experts' actions real probability (issue: clipped +-1 expert actions).

Under the INITIAL policy of the continuous presets (`auto` bound: clipped where the expert reaches +-1, tanh where
it stays inside, as UR5's slow experts do), on the shipped HalfCheetah / Ant / UR5 demonstrations:
- HalfCheetah: the mean -log pi of expert actions is at most 2x the mean -log pi of the policy's own samples.
  That ratio is only meaningful where -log pi is well away from 0: Ant's expert acts with std 0.1-0.5, so its
  densities exceed 1 and -log pi is ~0.3-0.7 nats for 8 components. The unit-free form checked on both envs:
  expert actions are on average at most 2x less likely PER COMPONENT than the policy's own samples
  (mean log-likelihood gap <= act_dim * log 2);
- log pi alone does not decide D's expert accuracy at iteration 0: as a classifier of expert vs policy
  (threshold on -log pi, which is D's logit when f = 0), its ROC AUC stays far from 1.
The tanh-squashed policy fails both (expert log pi ~ -120), which the last test checks, so the thresholds can fail.
"""
import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from mairl_jax import data
from mairl_jax.nets import normalizer
from mairl_jax.config import preset_config
from mairl_jax.nets.policy import Policy
from mairl_jax.run.inputs import EXPERTS_DIR

EXPERTS = EXPERTS_DIR
DIMS = {"halfcheetah": (17, 6), "ant": (27, 8), "ur5_reach": (15, 6), "ur5_grasp": (21, 7)}


def _neg_logp(env: str, bound: str, n: int = 4096):
    """(-log pi of n expert actions, -log pi of the policy's own actions at the same states) under the init policy."""
    obs_dim, act_dim = DIMS[env]
    demos = data.load(EXPERTS / f"{env}.npz", obs_dim=obs_dim, act_dim=act_dim, env=env)
    exp = data.to_transitions(demos)
    idx = np.random.default_rng(0).choice(exp.obs.shape[0], n, replace=False)
    obs, act = exp.obs[idx], exp.act[idx]
    cfg = preset_config(env, "cpu")
    policy = Policy(dataclasses.replace(cfg.policy, action_bound=bound), act_dim, discrete=False)
    norm = normalizer.fit(exp.obs, exp.act, exp.next_obs)
    params = policy.init(jax.random.PRNGKey(0), obs_dim, norm, exp.act)
    obs_n = norm.obs(obs)
    own, own_logp = policy.act(params, obs_n, policy.noise(jax.random.PRNGKey(1), (n,)))
    np.testing.assert_allclose(policy.log_prob(params, obs_n, own), own_logp, rtol=1e-4, atol=1e-4)
    return -np.asarray(policy.log_prob(params, obs_n, act)), -np.asarray(own_logp)


def _auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(score of a positive > score of a negative) (+ half the ties)."""
    scores = np.concatenate([pos, neg])
    ranks = np.argsort(np.argsort(scores, kind="stable"), kind="stable") + 1.0
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


@pytest.mark.parametrize("env", sorted(DIMS))
def test_expert_actions_are_likely_under_the_initial_policy(env):
    expert_nlp, own_nlp = _neg_logp(env, preset_config(env, "cpu").policy.action_bound)
    assert np.all(np.isfinite(expert_nlp))
    assert expert_nlp.mean() - own_nlp.mean() <= DIMS[env][1] * np.log(2.0), (expert_nlp.mean(), own_nlp.mean())
    if env == "halfcheetah":
        assert expert_nlp.mean() <= 2.0 * own_nlp.mean(), (expert_nlp.mean(), own_nlp.mean())


@pytest.mark.parametrize("env", sorted(DIMS))
def test_log_pi_alone_does_not_separate_expert_from_policy(env):
    expert_nlp, own_nlp = _neg_logp(env, preset_config(env, "cpu").policy.action_bound)
    auc = _auc(expert_nlp, own_nlp)  # D's logit at f = 0 is -log pi: expert "wins" where -log pi is larger
    assert max(auc, 1 - auc) < 0.8, auc


def test_tanh_squash_fails_the_same_checks():
    expert_nlp, own_nlp = _neg_logp("halfcheetah", "tanh")
    assert expert_nlp.mean() > 2.0 * own_nlp.mean() and _auc(expert_nlp, own_nlp) > 0.95
