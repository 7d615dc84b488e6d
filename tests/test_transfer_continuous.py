"""The continuous reward-transfer experiment (experiments/transfer_continuous.py): the changed-dynamics variant
really changes the dynamics on both backends, the relabel wrapper's reward is the loaded reward, and the script
runs end to end on a tiny budget (MAIRL_SLOW_TESTS=1)."""
from __future__ import annotations

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import SLOW

pytest.importorskip("brax")
pytest.importorskip("mujoco")

from envs import registry  # noqa: E402
from envs.brax_envs import VARIANTS  # noqa: E402

warnings.filterwarnings("ignore")
HEAVY = dict(VARIANTS["halfcheetah_heavy"][1])


def _masses(mj_model):
    import mujoco

    return {mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_BODY, i): (float(mj_model.body_mass[i]),
                                                                        np.array(mj_model.body_inertia[i]))
            for i in range(1, mj_model.nbody)}


def _one_step(env, key=jax.random.PRNGKey(3)):
    """(obs0 [do], next_obs [do]) of one step from reset(key) with a fixed action."""
    s = env.reset(key)
    _, out = env.step(s, 0.5 * jnp.ones(env.spec.act_dim))
    return np.asarray(s.obs), np.asarray(out.next_obs)


@pytest.fixture(scope="module")
def native_pair():
    return registry.make("halfcheetah", backend="native"), registry.make("halfcheetah_heavy", backend="native")


def test_heavy_variant_scales_the_named_masses_on_both_backends(native_pair):
    base, heavy = native_pair
    mjx_heavy = registry.make("halfcheetah_heavy", backend="mjx")
    m0 = _masses(base.model)
    for model in (heavy.model, heavy.sys.mj_model, mjx_heavy.sys.mj_model):
        m1 = _masses(model)
        for body, (mass, inertia) in m0.items():
            factor = HEAVY.get(body, 1.0)
            assert m1[body][0] == pytest.approx(factor * mass), body
            np.testing.assert_allclose(m1[body][1], factor * inertia, rtol=1e-12)
    # the MJX System itself (what mjx.step reads), with derived constants recomputed (subtree mass of the world)
    extra = (HEAVY["torso"] - 1) * m0["torso"][0]
    assert float(mjx_heavy.sys.body_mass[1]) == pytest.approx(HEAVY["torso"] * m0["torso"][0], rel=1e-6)
    assert float(mjx_heavy.sys.body_subtreemass[0]) == pytest.approx(14.0 + extra, rel=1e-6)
    assert float(mjx_heavy.sys.link.inertia.mass[0]) == pytest.approx(HEAVY["torso"] * m0["torso"][0], rel=1e-6)
    assert heavy.model.opt.timestep == base.model.opt.timestep


def test_heavy_variant_changes_one_step_and_a_factor_one_rebuild_does_not(native_pair):
    from envs.engines import make

    base, heavy = native_pair
    same = make("halfcheetah", backend="native", mass_scale=(("torso", 1.0),))  # the rebuild path alone
    o0, n0 = _one_step(base)
    o1, n1 = _one_step(heavy)
    o2, n2 = _one_step(same)
    np.testing.assert_array_equal(o0, o1)  # the same reset state: only the physics differs
    np.testing.assert_array_equal(n0, n2)
    assert np.abs(n1 - n0).max() > 1e-3


def test_relabel_reward_equals_the_loaded_reward_function(native_pair):
    from mairl_jax.reuse import reward
    from mairl_jax.config import preset_config
    from mairl_jax.nets.discriminator import AirlDiscriminator
    from mairl_jax.nets.normalizer import fit

    _, env = native_pair
    cfg = preset_config("halfcheetah", "tiny", reward_input="s")
    disc = AirlDiscriminator(cfg.disc, True, cfg.train.gamma)
    do, da = env.spec.obs_dim, env.spec.act_dim
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    obs, act = jax.random.normal(k[0], (64, do)), jax.random.uniform(k[1], (64, da), minval=-1, maxval=1)
    score, state_only = reward.SCORERS["airl"](cfg, "g")
    r = reward.LearnedReward(params=disc.init(k[2], do, da), norm=fit(obs, act, obs, enabled=True), score=score,
                             kind="g", state_only=state_only)
    wrapped = reward.relabel(env, r)
    s = env.reset(k[3])
    a = 0.3 * jnp.ones(da)
    _, out = wrapped.step(s, a)
    _, true_out = env.step(s, a)
    expect = r(s.obs, a, true_out.next_obs, true_out.term)
    assert float(out.reward) == pytest.approx(float(expect), rel=1e-6)
    assert abs(float(out.reward) - float(true_out.reward)) > 1e-6  # it really is relabelled
    assert float(r(s.obs, -a, true_out.next_obs)) == pytest.approx(float(expect), rel=1e-6)  # state only


@SLOW  # 65 CPU-s on the 2-core CI machine: native-env programs miss the persistent compile cache
def test_script_end_to_end_tiny(tmp_path):
    from experiments import transfer_continuous as tc

    out = tmp_path / "t.json"
    rec = tc.main(["--sources", "airl_s", "--preset", "tiny", "--source-iterations", "2", "--source-minutes", "1",
                   "--ppo-iterations", "20", "--eval-episodes", "2", "--expert-minutes", "0",
                   "--diag-envs", "0", "--root", str(tmp_path / "runs"), "--out", str(out)])
    on_disk = json.loads(out.read_text())
    assert on_disk["summary"] == rec["summary"]
    assert on_disk["mass_scale"] == [list(p) for p in VARIANTS["halfcheetah_heavy"][1]]
    row = rec["runs"]["airl_s"]
    assert row["reward_state_only"] and row["ppo"]["iterations"] == 20 and row["ppo"]["env_steps"] > 0
    refs = rec["references"]
    assert refs["reference_best"] == refs["ppo_true_reward"]["1.0"]["return_mean_action"]
    s = rec["summary"]["airl_s"]
    expect = (row["ppo"]["return_mean_action"] - refs["random"]) / (refs["reference_best"] - refs["random"])
    assert s["normalized_mean_action"] == pytest.approx(expect)
    assert all(np.isfinite(v) for k, v in s.items() if k != "label")
    assert out.with_suffix(".png").stat().st_size > 0 and "| AIRL(s) |" in out.with_suffix(".md").read_text()


@SLOW
def test_pathwise_learner_keeps_the_source_reward_frozen(tmp_path, monkeypatch):
    """--learner pathwise: MAIRL's trainer re-trains on the changed env with D's parameters exactly the source's."""
    from experiments import transfer_continuous as tc
    from mairl_jax.reuse.saved_run import open_run

    seen = {}
    real = tc.train_pathwise

    def spy(run, env, args, seed):
        algo, state, curve = real(run, env, args, seed)
        diff = lambda x, y: max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y)))
        # D's learning rate is 0; its EMA (the reward) can move by float rounding of the average only
        seen["drift"] = max(diff(state.disc_params, run.state.disc_ema), diff(state.disc_ema, run.state.disc_ema))
        return algo, state, curve

    monkeypatch.setattr(tc, "train_pathwise", spy)
    rec = tc.main(["--sources", "mairl_s", "--preset", "tiny", "--source-iterations", "2", "--source-minutes", "1",
                   "--ppo-iterations", "4", "--eval-episodes", "2", "--expert-minutes", "0", "--diag-envs", "0",
                   "--learner", "pathwise", "--root", str(tmp_path / "runs"), "--out", str(tmp_path / "t.json")])
    row = rec["runs"]["mairl_s@pathwise"]
    assert row["learner"] == "pathwise" and row["ppo"]["iterations"] >= 4 and seen["drift"] < 1e-6, seen
    assert open_run(row["source_dir"]).cfg.algo == "mairl"
    assert all(np.isfinite(v) for k, v in rec["summary"]["mairl_s@pathwise"].items() if k != "label")
