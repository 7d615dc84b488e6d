"""mairl_jax.reuse.reward / mairl_jax.reuse.actor: the README example runs on a real (tiny) run dir; the loaded reward is the
one the trainer used; the loaded policy reproduces the run's own evaluation; baselines' run dirs load too."""
import dataclasses
import functools
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mairl_jax.reuse import actor, reward
from mairl_jax.run import evaluate, inputs, loop, runner
from mairl_jax.baselines import dispatch
from mairl_jax.config import preset_config
from mairl_jax.core.rollout import collect, network_fns
from mairl_jax.reuse.saved_run import RunDirError, open_run
from mairl_jax.core.trainer import Mairl

ROOT = Path(__file__).resolve().parent.parent
README_RUN = "runs/pointmass-mairl-s0"  # the run dir the README example names (relative to the cwd)


def readme_example() -> str:
    """The python block of README.md's section on reusing a learned reward and policy."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Reusing a learned reward and policy", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def tiny(cfg, iterations=2):
    t = dataclasses.replace(cfg.train, iterations=iterations, iters_per_chunk=2, eval_episodes=3)
    return dataclasses.replace(cfg, train=t)


@pytest.fixture(scope="module")
def mairl_run(tmp_path_factory):
    """A MAIRL(s) pointmass run of 2 iterations (one chunk) at README_RUN under a temporary cwd."""
    cwd = tmp_path_factory.mktemp("reuse")
    cfg = tiny(preset_config("pointmass", "tiny", reward_input="s", run_dir=str(cwd / README_RUN)))
    summary = runner.run(cfg)
    return cwd, cfg, summary


def test_readme_example_runs(mairl_run, monkeypatch):
    cwd, _, _ = mairl_run
    code = readme_example()
    assert len(code.strip().splitlines()) == 5 and README_RUN in code
    monkeypatch.chdir(cwd)
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    r, pi, state, out = ns["r"], ns["pi"], ns["state"], ns["out"]
    assert out.reward.shape == () and np.isfinite(float(out.reward))
    # the relabelled step's reward is r of the transition it made; the true reward is something else
    env = ns["env"]
    s0 = env.reset(jax.random.PRNGKey(0))
    a = pi.act(s0.obs, jax.random.PRNGKey(1))
    _, true_out = env.inner.step(s0, a)
    np.testing.assert_allclose(float(out.reward), float(r(s0.obs, a, true_out.next_obs)), rtol=1e-6)
    assert abs(float(out.reward) - float(true_out.reward)) > 1e-3


def test_loaded_reward_is_the_trainers(mairl_run):
    _, cfg, _ = mairl_run
    run = open_run(cfg.run_dir)
    assert run.step == 2
    algo = Mairl(cfg, run.env)
    st = run.state
    _, batch = collect(run.env, algo.policy, st.norm, st.policy_params, st.env_state, jax.random.PRNGKey(3), 8)
    # the reward the pathwise objective replays: f of the current D on raw (s, a, s', term)
    fns = network_fns(st.policy_params, st.dyn_params, st.disc_params, st.norm, algo.policy, algo.dynamics, algo.disc)
    want_f = fns.f(batch.obs, batch.act, batch.next_obs, batch.term)
    got_f = reward.from_run(run, kind="f", params="current")(batch.obs, batch.act, batch.next_obs, batch.term)
    np.testing.assert_allclose(np.asarray(got_f), np.asarray(want_f), rtol=1e-5, atol=1e-6)
    # the reported reward: g of the EMA, state-only (the action is ignored)
    g = reward.load(cfg.run_dir)
    want_g = algo.disc.g(st.disc_ema, st.norm.obs(batch.obs), st.norm.act(batch.act))
    np.testing.assert_allclose(np.asarray(g(batch.obs, batch.act, batch.next_obs)), np.asarray(want_g), rtol=1e-5,
                               atol=1e-6)
    other_act = jnp.flip(batch.act, -1)
    np.testing.assert_array_equal(np.asarray(g(batch.obs, other_act, batch.next_obs)),
                                  np.asarray(g(batch.obs, batch.act, batch.next_obs)))
    # EMA and current D differ after training: the two choices are not the same function
    cur = reward.from_run(run, kind="g", params="current")(batch.obs, batch.act, batch.next_obs)
    assert float(jnp.max(jnp.abs(cur - want_g))) > 1e-6
    # jittable with the reward as an argument
    jitted = jax.jit(lambda rf, o, a, o2: rf(o, a, o2))(g, batch.obs, batch.act, batch.next_obs)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(want_g), rtol=1e-5, atol=1e-6)


def test_loaded_policy_reproduces_the_runs_evaluation(mairl_run):
    _, cfg, summary = mairl_run
    pi = actor.load(cfg.run_dir)
    env = inputs.make_env(cfg)
    # loop.finalize's evaluation keys
    key_eval = jax.random.split(jax.random.PRNGKey(cfg.seed))[1]
    _, k_sto, k_det = jax.random.split(jax.random.fold_in(key_eval, 10**6), 3)
    n = cfg.train.eval_episodes
    det = evaluate.episode_returns(env, lambda obs, k: pi.mode(obs), k_det, n)
    sto = evaluate.episode_returns(env, pi.act, k_sto, n)
    np.testing.assert_allclose(float(det.mean()), summary["return_mean_action"], rtol=1e-5)
    np.testing.assert_allclose(float(sto.mean()), summary["return_mean"], rtol=1e-5)


def _init_run(root: Path, algo: str, env: str, reward_input: str):
    """A run dir of `algo` holding its freshly initialised state as a checkpoint (written through the loop)."""
    make = preset_config if algo == "mairl" else functools.partial(dispatch.config_for, algo)
    cfg = make(env, "tiny", reward_input=reward_input, run_dir=str(root / f"{env}-{algo}"))
    cfg = dataclasses.replace(cfg, demo_episodes=4)
    cfg, env_obj, demos, expert = dispatch.start(cfg)
    harness = dispatch.harness_for(cfg, env_obj, demos, expert)
    state = harness.init(jax.random.PRNGKey(7))
    _, store, _ = loop.restore(cfg.run_dir, 3, state)
    loop.save_checkpoint(store, 0, state, 0.0)
    store.close()
    return cfg, env_obj, harness, state


@pytest.mark.parametrize("algo,env,reward_input", [
    ("airl", "pointmass", "s,a"), ("gail", "pointmass", "s,a"), ("gan_gcl", "pointmass", "s"),
    ("mairl", "gridworld", "s"), ("bc", "pointmass", "s,a")])
def test_baseline_run_dirs_load(tmp_path, algo, env, reward_input):
    cfg, env_obj, harness, state = _init_run(tmp_path, algo, env, reward_input)
    run = open_run(cfg.run_dir)  # what actor.load / reward.load open (once here: the test's time is compiles)
    pi = actor.from_run(run)
    s = jax.vmap(env_obj.reset)(jax.random.split(jax.random.PRNGKey(0), 6))
    key = jax.random.PRNGKey(1)
    np.testing.assert_array_equal(np.asarray(pi.mode(s.obs)), np.asarray(harness.act_fn(state, True)(s.obs, key)))
    np.testing.assert_array_equal(np.asarray(pi.act(s.obs, key)), np.asarray(harness.act_fn(state, False)(s.obs, key)))
    if algo == "bc":
        with pytest.raises(RunDirError, match="^error: bc learns no reward"):
            reward.from_run(run)
        return
    a = pi.act(s.obs, key)
    s2, out = jax.vmap(env_obj.step)(s, a)
    r = reward.from_run(run, kind="f", params="current")(s.obs, a, out.next_obs, out.term)
    if hasattr(state, "ppo"):  # PPO's reward is the critic's: the learned reward minus alpha log pi
        logp = pi.log_prob(s.obs, a)
        want = _critic_reward(cfg, env_obj, state, s.obs, a, out.next_obs, out.term, logp)
        np.testing.assert_allclose(np.asarray(r - cfg.train.entropy_weight * logp), np.asarray(want), rtol=1e-5,
                                   atol=1e-5)
    else:  # trainer-based (MAIRL on GridWorld, MGAIL): the replayed f at one-hot / raw inputs
        from mairl_jax.baselines.mgail import Mgail
        algo_obj = (Mgail if algo == "mgail" else Mairl)(cfg, env_obj)
        fns = network_fns(state.policy_params, state.dyn_params, state.disc_params, state.norm, algo_obj.policy,
                          algo_obj.dynamics, algo_obj.disc)
        np.testing.assert_allclose(np.asarray(r), np.asarray(fns.f(s.obs, a, out.next_obs, out.term)), rtol=1e-5,
                                   atol=1e-6)


def _critic_reward(cfg, env, state, obs, act, next_obs, term, logp):
    """The reward gail.AdversarialPpo.update hands PPO, from the baseline's own critic."""
    from mairl_jax.baselines import adversarial_ppo as gail
    from mairl_jax.baselines import gan_gcl
    from mairl_jax.nets.discriminator import AirlDiscriminator
    from mairl_jax.nets.policy import Policy

    policy = Policy(cfg.policy, env.spec.act_dim, env.spec.discrete)
    if cfg.algo == "gail":
        critic = gail.GailCritic(gail.GailDiscriminator(cfg.disc), cfg.disc.batch, cfg.train.entropy_weight)
    elif cfg.algo == "airl":
        critic = gail.AirlCritic(AirlDiscriminator(cfg.disc, cfg.reward_input == "s", cfg.train.gamma), policy,
                                 cfg.disc.batch, cfg.train.entropy_weight)
    else:
        critic = gan_gcl.GanGclCritic(cfg.disc, policy, cfg.train.horizon, cfg.train.num_envs, cfg.train.entropy_weight)
    return critic.reward(state.disc_params, state.ppo.norm, obs, act, next_obs, term, logp)


def test_bad_run_dirs_are_one_line_errors(tmp_path):
    with pytest.raises(RunDirError, match="^error: .*no config.json"):
        reward.load(tmp_path)
    cfg = preset_config("pointmass", "tiny", run_dir=str(tmp_path / "r"))
    dispatch.start(dataclasses.replace(cfg, algo="mairl"))  # config.json, no checkpoint
    with pytest.raises(RunDirError, match="^error: .*checkpoint"):
        actor.load(tmp_path / "r")


def test_brax_relabel():
    pytest.importorskip("brax")
    from brax import envs as brax_envs

    benv = brax_envs.get_environment("fast")

    @dataclasses.dataclass(frozen=True)
    class _Linear:  # a LearnedReward stand-in with the same call signature
        def __call__(self, obs, act, next_obs, term=0.0):
            return jnp.sum(next_obs, -1) - 3.0 * jnp.sum(act, -1)

    wrapped = reward.brax_relabel(benv, _Linear())
    s = wrapped.reset(jax.random.PRNGKey(0))
    a = jnp.full((benv.action_size,), 0.5)
    s2 = wrapped.step(s, a)
    np.testing.assert_allclose(float(s2.reward), float(jnp.sum(s2.obs) - 1.5 * benv.action_size), rtol=1e-6)
    np.testing.assert_allclose(float(s2.info["true_reward"]), float(benv.step(benv.reset(jax.random.PRNGKey(0)), a).reward))


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_mode, None if p.is_dir() else p.read_bytes())
            for p in sorted(root.rglob("*"))}


def test_loading_never_writes_into_the_run_dir_and_skips_a_damaged_newest_step(tmp_path):
    """A damaged newest step is skipped for the older good one, not renamed: the run dir is left as it was (a
    read-only run dir loads too)."""
    from mairl_jax.store.digest import state_digest

    cfg, env_obj, harness, state = _init_run(tmp_path, "mairl", "gridworld", "s")
    run = Path(cfg.run_dir)
    _, store, _ = loop.restore(run, 3, state)
    later = state.replace(iteration=state.iteration + 5)
    loop.save_checkpoint(store, 5, later, 0.0)
    store.close()
    (run / "checkpoints" / "step_5" / "meta.json").write_text("{damaged")
    before = _tree(run)
    modes = {p: p.stat().st_mode for p in [run, *run.rglob("*")] if p.is_dir()}
    for p in modes:
        p.chmod(0o555)  # read-only (root writes anyway: the tree comparison is what proves it)
    try:
        with pytest.warns(UserWarning, match="step 5 is damaged; loaded step 0"):
            loaded = open_run(run)
    finally:
        for p, mode in modes.items():
            p.chmod(mode)
    assert loaded.step == 0 and state_digest(loaded.state) == state_digest(state)
    assert _tree(run) == before


def test_sweep_dirs_load_a_seed_and_name_the_seed_dirs(tmp_path):
    """A sweep's seed dir loads that seed's slice of the grid point's vmapped checkpoint; the grid point itself is
    one line naming its seed dirs."""
    from mairl_jax.sweep import command as sweep_module
    from mairl_jax.store.digest import state_digest
    from mairl_jax.store.rundir import prepare_run_dir
    from mairl_jax.sweep.flags import GridPoint, parse_args
    from mairl_jax.sweep.program import SeedSweep

    args = parse_args(["--seeds", "2", "--run-dir", str(tmp_path / "sw"), "--env", "gridworld", "--preset", "tiny",
                       "--demo-episodes", "4"])
    point = GridPoint()
    cfg = sweep_module.point_config(args, point)
    point_dir = sweep_module.prepare_point_dir(cfg, args, point, 2, False)
    env_obj, demos, expert = inputs.load_expert(cfg, point_dir)
    harness = dispatch.harness_for(cfg, env_obj, demos, expert)
    program = SeedSweep(None, None, 2, jax.devices()[:1], harness=harness)
    for k in range(2):
        prepare_run_dir(dataclasses.replace(cfg, seed=k, run_dir=str(point_dir / f"seed_{k}")))
    state = program.init_state()
    _, store, _ = loop.restore(point_dir, 3, state, sweep_module._iteration)
    loop.save_checkpoint(store, 0, state, 0.0)
    store.close()

    with pytest.raises(RunDirError, match=r"^error: .*base is a sweep's grid point, not one run; load one of its "
                                          r"seed dirs: .*base/seed_0, .*base/seed_1$"):
        open_run(point_dir)
    run = open_run(point_dir / "seed_1")
    assert run.cfg.seed == 1 and run.step == 0
    assert state_digest(run.state) == state_digest(jax.tree_util.tree_map(lambda x: np.asarray(x)[1], state))
    pi = actor.from_run(run)  # usable as a single run's
    obs = jax.vmap(env_obj.reset)(jax.random.split(jax.random.PRNGKey(0), 3)).obs
    assert pi.mode(obs).shape == (3, env_obj.spec.act_dim)


@pytest.mark.parametrize("text,message", [("{not json", "cannot read .*config.json"),
                                          ("[1, 2]", "cannot read .*config.json: expected a JSON object"),
                                          ('{"algo": "mairl", "nope": 1}', "cannot read .*config.json: .*nope")])
def test_a_garbage_config_is_one_line_for_the_loaders(tmp_path, text, message):
    (tmp_path / "config.json").write_text(text)
    for load in (reward.load, actor.load):
        with pytest.raises(RunDirError, match=f"^error: {message}") as info:
            load(tmp_path)
        assert "\n" not in str(info.value)
