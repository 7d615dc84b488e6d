"""Train a PPO expert on CPU with NATIVE MuJoCo (C engine) and record the demonstrations through OUR BraxEnv (MJX).

    python -m experiments.train_expert_cpu --env halfcheetah [ant] --max-minutes 30 [--episodes 50]
        [--out-dir mairl_jax/data/experts] [--out FILE.npz] [--params FILE.pkl] [--sim-threads 1] [--tiny]
    python -m experiments.train_expert_cpu --env halfcheetah --check-sim 30     # native vs MJX, JSON
    python -m experiments.train_expert_cpu --list-envs                          # every env --env takes

Any registered env trains (envs.registry; nothing here is keyed by an env's name): an env that takes a `backend`
(brax's envs, their variants, UR5) trains on backend 'native' and is recorded on 'mjx' (BraxEnv), a pure-JAX env
(pointmass, gridworld) trains and records on itself. Episode lengths default to the env's own time limit.

Why: brax PPO on MJX runs at ~1,000 env steps/s on the 2-core CPU dev machine; MuJoCo's C engine simulates the
very same MjModel at ~30,000 env steps/s per core. So the expert is trained natively and only the
demonstrations are recorded on MJX, with experiments.train_expert's recorder (make_recorder, split_episodes,
returns_stats, save_demos): the demos, their returns and the random-policy returns in the meta all come from
envs.brax_envs.BraxEnv, exactly as experiments/train_expert.py makes them.

Per env, writes under --out-dir:
  <env>.npz                 demonstrations (mairl_jax.data format 1), --episodes episodes of the deterministic
                            policy, at most --episode-length steps each, recorded with BraxEnv on MJX (pure-JAX
                            envs: on the env itself)
  <env>_meta.json           train_expert.py's keys (expert_return / random_return {mean, std, min, max,
                            mean_length, terminated, episodes} from the MJX recording, ppo, eval_curve, wall_s,
                            device, versions, ...) plus trained_on='cpu', trainer, train_simulator,
                            native_expert_return (same policy, same episode count, native engine),
                            sim_check_one_step (native one-step prediction of the recorded MJX transitions)
  <env>_cpu_ppo_params.pkl  pickle (PARAMS_FORMAT): config, policy_config, policy_params, value_params, norm
                            (the normaliser's arrays), train_info. `--params FILE` re-records without training.
  <env>_expert.html         brax viewer of the first expert episode (skipped, with a warning, if rendering fails)

Native simulator: envs.native_mujoco.NativeVecEnv, a numpy-facing batch of envs.native_mujoco.NativeEnv (the
project's one native simulator): the brax env's own reset / step / reward / observation code in JAX with its physics
(n_frames substeps with ctrl = action) stepped by MuJoCo's C engine in a mujoco.batch.Batch, on the brax env's own
MjModel (System.mj_model) with the System's solver options copied over (brax's mjx ant sets Newton, 1 iteration, 4
line-search steps and no Euler damping through sys.tree_replace, which does not touch mj_model). Generic, so every
brax env with an mjx backend trains here (one set of PPO defaults for all). Before this simulator was shared, this
script had its own per-env numpy re-implementation of halfcheetah / ant (measured, 64 envs, 2-core machine, idle:
halfcheetah 35k env steps/s on 1 thread; the shared one adds one jitted JAX call per step, see docs/RESULTS.md
"Native MuJoCo backend (CPU)"). BraxEnv's time limit: truncation at episode_length, auto-reset.

Match with MJX (sim_match, --check-sim; tests/test_train_expert_cpu.py and tests/test_native_mujoco.py). The shared
simulator, same reset keys (so the same initial states, from brax's own reset code), same uniform random actions,
MJX in float64: identical observations and rewards (after the float32 cast) over 10 steps for halfcheetah, hopper,
walker2d, humanoid, reacher, inverted_(double_)pendulum and ant with a converged solver. Measured earlier with this
script's previous simulator, same (qpos, qvel), 4 envs, 50 steps, no resets: MJX in float64 (JAX_ENABLE_X64=1) vs
native: halfcheetah max |obs diff| 8e-7 .. 2e-6, |reward diff| 6e-8 .. 1e-7 (the float32 cast of the native obs);
ant with a converged solver on both sides (50 iterations): 5e-7 / 1e-7, 88 terminations, all at the same steps. Ant
with brax's mjx options (1 Newton iteration, 4 line-search steps): 5e-7 for the first 5 steps, then O(1) apart at a
contact change (MJX's and MuJoCo C's partial solves differ). That 1-iteration solve is far from converged, so the
native engine keeps brax's options: with them it tracks float32 MJX for a median 9.5 steps (first error > 1e-2, 32
envs, smooth random actions) where a converged native solve departs at step 1. MJX float32 (what the recording uses)
vs native, halfcheetah: 1e-6 .. 2e-5 after 1-2 steps, 5e-4 .. 3e-3 after 3-10, O(1) after ~30 (two seeds): the
dynamics are chaotic, and a 1e-6 perturbation of qpos grows the same way in the native engine alone. The float32
check that stays meaningful is one step at a time: from each MJX-recorded s_t, native(s_t, a_t) vs the recorded
s_{t+1} (meta sim_check_one_step; the obs does not carry the solver warmstart, zero natively: halfcheetah expert,
50k transitions, max 5.5e-3, mean 3.2e-5; ant, whose 1-iteration solve depends strongly on the warmstart: max 14,
mean 1.6e-2).

PPO (train_ppo): the project's PPO, mairl_jax.baselines.ppo.Ppo (collect through the env inside jit, GAE
bootstrapped from V(true s_{t+1}) at time limits, clipped surrogate, value MSE, entropy bonus, Adam with global-norm
clipping), with the project's policy (mairl_jax.nets.policy.Policy: a clipped Gaussian with a state-dependent std on
continuous envs, Bernoulli on EnvSpec.binary_actions, categorical on discrete envs; mairl_jax.nets.networks.MLP) and
normaliser (mairl_jax.nets.normalizer: fit to num_envs x explore_steps random-action transitions, then fixed; the
identity for one-hot envs). The host adds what Ppo leaves to its caller: rewards divided by the running std of the
discounted return (RunningMeanStd), the wall-clock guard (`--max-minutes`, compile included, stops at the first
iteration past it and keeps the latest parameters), evaluation and logging. One PPOConfig for every env: ReLU MLPs
(64, 64) for policy and value, discount 0.99, GAE(0.95), 64 envs x 64-step unrolls (4,096 steps per update), 10
epochs of 8 minibatches, lr 3e-4 (constant), clip 0.2, value cost 0.5, entropy 1e-3, grad-norm clip 0.5; the flags
--num-timesteps, --num-envs, --train-seed override it.

The measurements below were made with this script's previous PPO (its own numpy loop, networks and running
observation normaliser, lr decay, per-env settings: halfcheetah and ant seed 1, ant entropy 0 and 50M steps;
commit 445aa2e), which produced the shipped halfcheetah and ant experts; the generic trainer has not been run
to convergence yet.

Measured (this 2-core CPU, another job using ~1 core throughout; --max-minutes 30, 50 demo episodes x 1000):
  halfcheetah seed 0: 20.0M steps in 1216 s (16.4k env steps/s end to end; sim alone 34k/s; time split sim
    587 s, policy inference 203 s, updates 380 s). Deterministic native return (16 eps) 5414 at 1.6M steps
    (2 min), 6115 at 3.4M, ~6700-7200 from 7M on. MJX-recorded expert 6624 +- 2126 (42 episodes 7256-7753,
    8 flipped onto the back within ~60 steps: 1705-1856), native 6989 +- 1764; random -286 +- 84.
  halfcheetah seed 1 (the default): 20.0M steps in 1308 s (15.3k steps/s); native 6758 at 2.0M steps, 8312
    at 5.8M, 9635 at 11.4M, 9912 final. MJX-recorded expert 9722 +- 1095 (49 episodes 7701-10734, 1 flipped
    at step 470: 3499), native 9778 +- 1404; random -286 +- 84. Recording (compile + 2 x 50 x 1000 MJX
    steps): 100-130 s.
  ant seed 1: 20.7M steps in 1801 s (stopped by the guard; 11.5k steps/s). Native deterministic return 1806
    at 1.4M steps, 2264 at 3.8M, 2971-3260 at 12-14M, 2510 final (16 eps, large spread). MJX-recorded expert
    2639 +- 1516 (32 of 50 episodes run 1000 steps at 3086-4075; 18 terminate, 12 by jumping above the
    healthy z 1.0 and 6 by falling below 0.2, 7 of them within 25 steps), native 2565 +- 1373; random
    -12 +- 17 (all terminate, mean length 28). Recording 39 s.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import sys
import time
import warnings
from typing import Any

import numpy as np

from envs import registry
from envs.native_mujoco import NativeEnv, NativeVecEnv, brax_env, native_model  # noqa: F401  (the native simulator)
from mairl_jax.run.inputs import EXPERTS_DIR

PARAMS_FORMAT = "train_expert_cpu.ppo/2"


# ==================================================================================================
# PPO: mairl_jax.baselines.ppo.Ppo on any registered env
# ==================================================================================================
@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """One set of defaults for every env (the CLI's --num-timesteps / --num-envs / --train-seed override it)."""

    num_timesteps: int = 20_000_000  # upper bound; --max-minutes usually stops first
    num_envs: int = 64
    unroll_length: int = 64  # batch per update = num_envs * unroll_length
    num_epochs: int = 10
    num_minibatches: int = 8
    discounting: float = 0.99
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-3
    clip_eps: float = 0.2
    value_cost: float = 0.5
    max_grad_norm: float = 0.5
    normalize_rewards: bool = True  # divide rewards by the running std of the discounted return
    hidden: int = 64  # policy and value MLPs: depth x hidden tanh units
    depth: int = 2
    init_log_std: float = 0.0  # on top of the exploration actions' std (Policy.init with the normaliser)
    explore_steps: int = 64  # random-action steps per env that the observation normaliser is fit to
    episode_length: int | None = None  # training episodes; None: the env's own time limit (a truncation)
    eval_envs: int = 16
    eval_every_s: float = 120.0
    seed: int = 0


TINY_OVERRIDES = dict(num_timesteps=4096, num_envs=8, unroll_length=16, num_epochs=2, num_minibatches=2,
                      explore_steps=16, eval_envs=2, eval_every_s=1e9)
TINY_EPISODES, TINY_EPISODE_LENGTH = 2, 20  # as experiments.train_expert --tiny (capped at the env's time limit)
TINY_TRAIN_EPISODE_LENGTH = 64


def default_episode_length(env_name: str) -> int:
    """The env's own time limit (building a brax env only traces its reset)."""
    return int(registry.make(env_name).spec.episode_length)


def make_env(env_name: str, engine: str, episode_length: int, sim_threads: int = 1):
    """Registered env `env_name` with time limit episode_length. engine 'train': backend 'native' where the env
    takes a backend (brax / UR5; pure-JAX envs ignore it), 'record': backend 'mjx' there (BraxEnv)."""
    kw = {"episode_length": int(episode_length)}
    if "backend" in registry.info(env_name).options:
        kw["backend"] = "native" if engine == "train" else "mjx"
    env = registry.make(env_name, **kw)
    if isinstance(env, NativeEnv) and int(sim_threads) != env.sim.nthread:
        env.sim.nthread, env.sim._batches = int(sim_threads), {}  # batches keep no state between calls
    return env


def make_policy_def(cfg: PPOConfig, env):
    """mairl_jax.nets.policy.Policy of `env` (binary action dimensions Bernoulli) with cfg's network."""
    from mairl_jax.config import PolicyConfig
    from mairl_jax.nets.policy import Policy

    return Policy.for_env(PolicyConfig(hidden=cfg.hidden, depth=cfg.depth, init_log_std=cfg.init_log_std,
                                       binary_actions="env"), env)


def fit_normalizer(env, key, cfg: PPOConfig):
    """mairl_jax.nets.normalizer of num_envs x explore_steps random-action transitions (the identity for one-hot envs)."""
    from mairl_jax.nets import normalizer

    tr = normalizer.exploration(env, key, cfg.num_envs, cfg.explore_steps)
    return normalizer.fit(tr.obs, tr.act, tr.next_obs, enabled=not env.spec.discrete)


@dataclasses.dataclass(frozen=True)
class Trained:
    """What train_ppo trains: the policy (mairl_jax.nets.policy.Policy) with its parameters, and the value net's."""

    policy: Any
    policy_params: Any
    value_params: Any


@dataclasses.dataclass(frozen=True)
class Expert:
    """What acts (policy_params): the Policy, its parameters and the observation normaliser (mairl_jax.nets.normalizer)."""

    policy: Any
    params: Any
    norm: Any


def policy_params(trained: Trained, norm) -> Expert:
    """The Expert of a training result (train_ppo's first two values)."""
    return Expert(trained.policy, trained.policy_params, norm)


def policy_factory(policy, norm):
    """brax-style make_policy(params, deterministic)(obs [B, do], key) -> (action [B, da], {}) of a Policy with
    normaliser `norm`, as experiments.train_expert.make_recorder calls it."""
    def make_policy(params, deterministic: bool = False):
        def act(obs, key):
            obs_n = norm.obs(obs)
            if deterministic:
                return policy.mode(params, obs_n), {}
            return policy.act(params, obs_n, policy.noise(key, obs.shape[:1]))[0], {}
        return act
    return make_policy


class RunningMeanStd:
    """Running mean / variance (float64, parallel-batch Welford update), as brax's / gym's normalisers."""

    def __init__(self, shape):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(-1, *self.mean.shape)
        b_mean, b_var, n = x.mean(0), x.var(0), x.shape[0]
        delta, tot = b_mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / tot
        m2 = self.var * self.count + b_var * n + np.square(delta) * self.count * n / tot
        self.var, self.count = m2 / tot, tot

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + 1e-8)


def episode_returns(env, expert: Expert, episodes: int, seed: int, deterministic: bool = True) -> list[float]:
    """Each of `episodes` envs' first episode (mairl_jax.run.evaluate.episode_returns; the mean action if
    deterministic): [episodes]."""
    import jax

    from mairl_jax.run import evaluate

    fn = jax.jit(lambda p, k: evaluate.episode_returns(
        env, evaluate.policy_act_fn(expert.policy, p, expert.norm, deterministic), k, episodes))
    return np.asarray(fn(expert.params, jax.random.PRNGKey(seed)), np.float64).tolist()


def evaluate_native(env_name: str, expert: Expert, num_envs: int, episode_length: int, seed: int,
                    deterministic: bool = True) -> list[float]:
    """episode_returns on the training engine of `env_name` (native MuJoCo where the env takes a backend):
    each of num_envs envs' FIRST episode (to termination or the time limit), [num_envs]."""
    return episode_returns(make_env(env_name, "train", episode_length), expert, num_envs, seed, deterministic)


def train_ppo(env_name: str, cfg: PPOConfig, max_minutes: float | None, log=print, sim_threads: int = 1,
              log_every_s: float = 5.0):
    """Ppo on the training engine of `env_name` (make_env). Stops at num_timesteps or, at the first update past
    max_minutes of wall clock, keeping the latest parameters. Returns (Trained, the normaliser, info)."""
    import jax
    import jax.numpy as jnp

    from mairl_jax.baselines.ppo import Ppo, PpoConfig

    t0 = time.perf_counter()
    episode_length = cfg.episode_length or default_episode_length(env_name)
    env = make_env(env_name, "train", episode_length, sim_threads)
    policy = make_policy_def(cfg, env)
    ppo = Ppo(PpoConfig(num_envs=cfg.num_envs, horizon=cfg.unroll_length, gamma=cfg.discounting,
                        gae_lambda=cfg.gae_lambda, clip=cfg.clip_eps, epochs=cfg.num_epochs,
                        minibatches=cfg.num_minibatches, lr=cfg.learning_rate, max_grad_norm=cfg.max_grad_norm,
                        vf_coef=cfg.value_cost, ent_coef=cfg.entropy_cost, value_hidden=cfg.hidden,
                        value_depth=cfg.depth), policy, env)
    key_norm, key_init = jax.random.split(jax.random.PRNGKey(cfg.seed))
    norm = fit_normalizer(env, key_norm, cfg)
    state = ppo.init(key_init, norm)

    @jax.jit
    def iteration(state, reward_scale):
        state, rollout = ppo.collect(state)
        state, m = ppo.update(state, rollout, rollout.reward / reward_scale)
        return state, m, (rollout.reward, jnp.maximum(rollout.term, rollout.trunc))

    T, N = cfg.unroll_length, cfg.num_envs
    ret_rms = RunningMeanStd(())
    disc_ret, ep_ret, ep_len = np.zeros(N), np.zeros(N), np.zeros(N, np.int64)
    steps = N * cfg.explore_steps  # the normaliser's random-action steps count as env steps
    budget_s = None if max_minutes is None else 60.0 * max_minutes
    finished, curve = [], []  # (step, return, length) of completed training episodes (stochastic policy)
    t_iter = 0.0
    compile_s = None
    t_last_log = t_last_eval = time.perf_counter()
    stopped_early, it, metrics = False, 0, {}

    def do_eval(tag):
        t = time.perf_counter()
        rets = episode_returns(env, Expert(policy, state.policy_params, norm), cfg.eval_envs, seed=10_000 + it)
        recent = [r for _, r, _ in finished[-2 * N:]]
        row = dict(step=int(steps), wall_s=round(time.perf_counter() - t0, 1),
                   eval_return=float(np.mean(rets)), eval_return_std=float(np.std(rets)),
                   train_return=float(np.mean(recent)) if recent else None,
                   sps=round(steps / max(time.perf_counter() - t0, 1e-9)), eval_s=round(time.perf_counter() - t, 2))
        curve.append(row)
        log(f"  [{tag}] step {steps:>11,d}  det. return {row['eval_return']:9.1f} +- {row['eval_return_std']:6.1f} "
            f"({cfg.eval_envs} eps)  wall {row['wall_s']:7.1f}s")

    while steps < cfg.num_timesteps:
        elapsed = time.perf_counter() - t0
        if budget_s is not None and elapsed > budget_s:
            stopped_early = True
            log(f"  wall-clock budget of {max_minutes} min spent: stopped at {steps:,d} steps")
            break
        scale = float(ret_rms.std) if cfg.normalize_rewards else 1.0
        ta = time.perf_counter()
        state, m, (rew, done) = iteration(state, jnp.float32(scale))
        rew, done, metrics = jax.device_get((rew, done, m))
        metrics = {k: float(v) for k, v in metrics.items()}
        if compile_s is None:
            compile_s = time.perf_counter() - ta
        else:
            t_iter += time.perf_counter() - ta
        for t in range(T):  # the running return statistics and the finished training episodes, on the host
            disc_ret = disc_ret * cfg.discounting + rew[t]
            ret_rms.update(disc_ret)
            ep_ret += rew[t]
            ep_len += 1
            ended = done[t] > 0
            for i in np.flatnonzero(ended):
                finished.append((steps + (t + 1) * N, float(ep_ret[i]), int(ep_len[i])))
            disc_ret[ended], ep_ret[ended], ep_len[ended] = 0.0, 0.0, 0
        steps += T * N
        it += 1

        now = time.perf_counter()
        if it == 1 or now - t_last_eval > cfg.eval_every_s:
            do_eval("eval")
            t_last_eval = time.perf_counter()
        if now - t_last_log > log_every_s:
            t_last_log = now
            elapsed = now - t0
            sps = steps / elapsed
            eta = (cfg.num_timesteps - steps) / max(sps, 1e-9)
            if budget_s is not None:
                eta = min(eta, budget_s - elapsed)
            recent = [r for _, r, _ in finished[-2 * N:]]
            log(f"  step {steps:>11,d}  {sps:7,.0f} steps/s  train ep return "
                f"{(np.mean(recent) if recent else float('nan')):8.1f} ({len(finished)} eps)  "
                f"kl {metrics['ppo_approx_kl']:.4f}  wall {elapsed:6.0f}s  ETA {max(eta, 0):5.0f}s")
    do_eval("final")
    info = dict(train_wall_s=time.perf_counter() - t0, trained_steps=int(steps), stopped_early=stopped_early,
                iterations=it, episode_length=int(episode_length), eval_curve=curve,
                train_episodes=[dict(step=s, ret=round(r, 2), len=n) for s, r, n in finished][-200:],
                timing_s=dict(iterations=round(t_iter, 1), first_iteration_incl_compile=round(compile_s or 0.0, 1)),
                last_update_metrics=metrics)
    return Trained(policy, state.policy_params, state.value_params), norm, info


def _numpy(tree):
    import jax

    return jax.tree_util.tree_map(np.asarray, tree)


def save_params(path: str, env_name: str, trained: Trained, norm, info: dict, cfg: PPOConfig) -> None:
    """Pickle: format, env, config, policy_config, policy_params, value_params, norm (the Normalizer's fields)
    and train_info (numpy arrays only); load_params / restore read it back."""
    blob = dict(format=PARAMS_FORMAT, env=env_name, config=dataclasses.asdict(cfg),
                policy_config=dataclasses.asdict(trained.policy.cfg),
                policy_params=_numpy(trained.policy_params), value_params=_numpy(trained.value_params),
                norm={f.name: np.asarray(getattr(norm, f.name)) for f in dataclasses.fields(norm)},
                train_info={k: info[k] for k in ("train_wall_s", "trained_steps", "stopped_early", "eval_curve")})
    with open(path, "wb") as f:
        pickle.dump(blob, f)


def load_params(path: str) -> dict:
    """The blob save_params wrote (restore makes the policy of it)."""
    with open(path, "rb") as f:
        blob = pickle.load(f)
    if blob.get("format") != PARAMS_FORMAT:
        raise ValueError(f"{path}: not a {PARAMS_FORMAT} params file (format {blob.get('format')!r})")
    return blob


def restore(blob: dict, env) -> Expert:
    """The Expert of a load_params blob, for `env`."""
    import jax
    import jax.numpy as jnp

    from mairl_jax.config import PolicyConfig
    from mairl_jax.nets.normalizer import Normalizer
    from mairl_jax.nets.policy import Policy

    policy = Policy.for_env(PolicyConfig(**blob["policy_config"]), env)
    norm = Normalizer(**{k: jnp.asarray(v) for k, v in blob["norm"].items()})
    return Expert(policy, jax.tree_util.tree_map(jnp.asarray, blob["policy_params"]), norm)


# ==================================================================================================
# Recording a pure-JAX env (brax envs use experiments.train_expert.record_demos on MJX)
# ==================================================================================================
def _first_episodes(rec) -> list:
    """Per-step records [T, E, ...] -> each env's FIRST episode (experiments.train_expert.first_episodes)."""
    from experiments.train_expert import first_episodes

    return first_episodes(rec)


def record_jax_env(env_name: str, env, expert: Expert, episodes: int, args) -> dict:
    """`episodes` deterministic-policy and random episodes through `env` itself, the demo npz (args.out or
    OUT_DIR/<env>.npz); the dict experiments.train_expert.write_meta takes (no html: not a brax env)."""
    import jax

    from mairl_jax import data
    from mairl_jax.run import evaluate

    t_rec = time.perf_counter()
    steps = env.spec.episode_length

    def rollout(act_fn, key):
        key_reset, key_act = jax.random.split(key)
        state0 = jax.vmap(env.reset)(jax.random.split(key_reset, episodes))

        def body(state, key_t):
            action = act_fn(state.obs, key_t)
            nstate, out = jax.vmap(env.step)(state, action)
            return nstate, dict(obs=state.obs, act=action, rew=out.reward, next_obs=out.next_obs, term=out.term,
                                done=jax.numpy.maximum(out.term, out.trunc))

        return jax.lax.scan(body, state0, jax.random.split(key_act, steps))[1]

    key_expert, key_random = jax.random.split(jax.random.PRNGKey(args.seed))
    expert_fn = evaluate.policy_act_fn(expert.policy, expert.params, expert.norm, True)
    expert_eps = _first_episodes(jax.jit(lambda k: rollout(expert_fn, k))(key_expert))
    random_eps = _first_episodes(jax.jit(lambda k: rollout(evaluate.random_act_fn(env.spec), k))(key_random))
    npz_path = args.out if args.out else os.path.join(args.out_dir, f"{env_name}.npz")
    os.makedirs(os.path.dirname(os.path.abspath(npz_path)), exist_ok=True)
    data.save(npz_path, data.from_episodes(env_name, expert_eps))
    return dict(expert_eps=expert_eps, random_eps=random_eps, npz_path=npz_path,
                backend=getattr(env, "backend", "jax"), html_path=None, record_wall_s=time.perf_counter() - t_rec)


# ==================================================================================================
# Sim check on the recording: one-step native prediction of the MJX-recorded transitions
# ==================================================================================================
def one_step_check(env_name: str, episodes, chunk: int = 1000) -> dict:
    """For every recorded transition (s_t, a_t, s_{t+1}) of the MJX recording, set the native simulator to
    s_t (x/y position are not observed; the dynamics are translation invariant, so they are set to 0), apply
    a_t and compare with the recorded s_{t+1}. No chaotic error growth here: this is the per-step model
    mismatch (float32 MJX vs float64 MuJoCo C, plus solver warmstart, which the obs does not carry). Only for
    observations laid out as concat(qpos[k:], qvel) (k = nq + nv - obs_dim), checked by rebuilding the first
    chunk's observations from the state set; otherwise {'skipped': reason}."""
    obs = np.concatenate([o[:-1] for o, _, _, _ in episodes])
    nxt = np.concatenate([o[1:] for o, _, _, _ in episodes])
    act = np.concatenate([a for _, a, _, _ in episodes])
    n = min(chunk, obs.shape[0])
    sim = NativeVecEnv(env_name, n, episode_length=10 ** 9)
    nq, nv = sim.model.nq, sim.model.nv
    skip = nq + nv - obs.shape[1]
    if not 0 <= skip <= nq:
        return dict(skipped=f"the {env_name} observation is not qpos[k:] + qvel ({obs.shape[1]} vs nq {nq}, nv {nv})")
    errs = []
    for i in range(0, obs.shape[0] - n + 1, n):
        o = obs[i:i + n].astype(np.float64)
        qpos = np.concatenate([np.zeros((n, skip)), o[:, :nq - skip]], 1)
        sim.set_state(np.arange(n), qpos, o[:, nq - skip:])
        if i == 0:
            rebuilt = float(np.abs(sim._obs() - o).max())
            if rebuilt > 1e-5 * max(1.0, float(np.abs(o).max())):
                return dict(skipped=f"the {env_name} observation does not determine the simulator state (rebuilt "
                                    f"from qpos[{skip}:] + qvel it differs by {rebuilt:.2e})")
        pred, _, _ = sim.physics_step(act[i:i + n])
        errs.append(np.abs(pred - nxt[i:i + n]))
    e = np.concatenate(errs)
    scale = np.abs(nxt).max()
    return dict(transitions=int(e.shape[0]), max_abs=float(e.max()), mean_abs=float(e.mean()),
                p99_abs=float(np.quantile(e.max(1), 0.99)), obs_abs_max=float(scale))


# ==================================================================================================
# Native vs MJX: the same start state, the same actions
# ==================================================================================================
def sim_match(env_name: str, steps: int = 30, num_envs: int = 4, seed: int = 0,
              solver_iterations: int | None = None) -> dict:
    """envs.native_mujoco.match_mjx (NativeEnv vs BraxEnv on MJX from the same reset keys with the same random
    actions; float64 MJX under JAX_ENABLE_X64=1), in this script's --check-sim format: obs_err [steps + 1]
    (the reset observation first), rew_err [steps], done_mismatch, dones."""
    from envs.native_mujoco import match_mjx

    r = match_mjx(env_name, steps, num_envs, seed=seed, solver_iterations=solver_iterations)
    return dict(env=env_name, x64=r["x64"], steps=steps, num_envs=num_envs, solver_iterations=r["solver_iterations"],
                obs_err=[r["obs0_err"]] + r["obs_err"], rew_err=r["rew_err"], done_mismatch=[r["term_mismatch"]],
                dones=r["terms"], obs_abs_max=r["obs_abs_max"], rew_abs_max=r["rew_abs_max"],
                mjx_compile_run_s=r["mjx_s"])


# ==================================================================================================
# Driver
# ==================================================================================================
def ppo_config(args) -> PPOConfig:
    cfg = PPOConfig()
    if args.tiny:
        cfg = dataclasses.replace(cfg, **TINY_OVERRIDES)
    if args.num_timesteps is not None:
        cfg = dataclasses.replace(cfg, num_timesteps=int(args.num_timesteps))
    if args.num_envs is not None:
        cfg = dataclasses.replace(cfg, num_envs=int(args.num_envs))
    if args.train_seed is not None:
        cfg = dataclasses.replace(cfg, seed=int(args.train_seed))
    return cfg


def run_one(env_name: str, args, log=print) -> dict:
    import mujoco

    from experiments.train_expert import record_demos, write_meta

    t_start = time.perf_counter()
    os.makedirs(args.out_dir, exist_ok=True)
    cfg = ppo_config(args)
    own_length = default_episode_length(env_name)
    if args.tiny and cfg.episode_length is None:
        cfg = dataclasses.replace(cfg, episode_length=min(own_length, TINY_TRAIN_EPISODE_LENGTH))
    episode_length = args.episode_length or (min(own_length, TINY_EPISODE_LENGTH) if args.tiny else own_length)
    episodes = args.episodes if args.episodes is not None else (TINY_EPISODES if args.tiny else 50)
    params_path = os.path.join(args.out_dir, f"{env_name}_cpu_ppo_params.pkl")
    train_env = make_env(env_name, "train", episode_length, args.sim_threads)
    native = isinstance(train_env, NativeEnv)

    if args.params:
        blob = load_params(args.params)
        if blob["env"] != env_name:
            raise SystemExit(f"{args.params}: params of env {blob['env']!r}, not {env_name!r}")
        cfg = PPOConfig(**blob["config"])
        expert = restore(blob, train_env)
        info = blob.get("train_info") or dict(train_wall_s=0.0, trained_steps=None, stopped_early=None,
                                              eval_curve=[])
        params_path = os.path.abspath(args.params)
        log(f"[{env_name}] recording with {args.params} (no training)")
    else:
        engine = f"native MuJoCo {mujoco.__version__}" if native else f"{type(train_env).__name__} (JAX)"
        log(f"[{env_name}] {engine} on CPU; PPO {json.dumps(dataclasses.asdict(cfg))}")
        trained, norm, info = train_ppo(env_name, cfg, args.max_minutes, log=log, sim_threads=args.sim_threads)
        save_params(params_path, env_name, trained, norm, info, cfg)
        expert = policy_params(trained, norm)

    # Deterministic return on the training engine over the same episode count and length as the recording.
    t_nat = time.perf_counter()
    native_rets = episode_returns(train_env, expert, episodes, seed=args.seed + 1)
    native_eval_s = time.perf_counter() - t_nat
    log(f"[{env_name}] deterministic return on the training engine {np.mean(native_rets):.1f} +- "
        f"{np.std(native_rets):.1f} ({episodes} eps x {episode_length} steps, {native_eval_s:.1f}s)")

    # brax / UR5 envs: record through OUR BraxEnv on MJX with the recorder of experiments.train_expert.
    rec_env = make_env(env_name, "record", episode_length)
    if hasattr(rec_env, "brax_env"):
        rec = record_demos(env_name, rec_env, policy_factory(expert.policy, expert.norm), expert.params, episodes,
                           args)
    else:
        rec = record_jax_env(env_name, rec_env, expert, episodes, args)
    if native and hasattr(rec_env, "brax_env"):
        check = one_step_check(env_name, rec["expert_eps"])
    else:
        check = dict(skipped=f"{env_name} trains and records on the same engine")
    if "skipped" in check:
        log(f"[{env_name}] one-step native vs MJX check skipped: {check['skipped']}")
    else:
        log(f"[{env_name}] one-step native vs MJX-recorded s_t+1 over {check['transitions']} transitions: "
            f"max abs {check['max_abs']:.2e}, mean abs {check['mean_abs']:.2e} (|obs| <= {check['obs_abs_max']:.1f})")

    nat = np.asarray(native_rets)
    train_simulator = (f"native MuJoCo {mujoco.__version__} (C engine, mujoco.batch.Batch, float64) on the brax "
                       "env's own MjModel (System.mj_model + System.opt)") if native else \
        f"{type(train_env).__name__} (JAX, the env itself)"
    extra = dict(
        params_file=os.path.abspath(params_path),
        params_format=PARAMS_FORMAT,
        ppo=dict(dataclasses.asdict(cfg), trained_steps=info["trained_steps"],
                 stopped_early=info["stopped_early"], max_train_minutes=args.max_minutes,
                 algorithm="PPO (mairl_jax.baselines.ppo.Ppo with mairl_jax.nets.policy.Policy and mairl_jax.nets.normalizer; "
                           "reward scaled by the running std of the discounted return)"),
        eval_curve=info["eval_curve"],
        wall_s=dict(ppo=round(info["train_wall_s"], 1), native_eval=round(native_eval_s, 1),
                    record=round(rec["record_wall_s"], 1), total=round(time.perf_counter() - t_start, 1)),
        # Specific to this script: where and how the expert was trained.
        trained_on="cpu",
        trainer="experiments.train_expert_cpu",
        train_simulator=train_simulator,
        record_simulator="MJX via envs.brax_envs.BraxEnv (float32)" if hasattr(rec_env, "brax_env") else
        train_simulator,
        native_expert_return=dict(mean=float(nat.mean()), std=float(nat.std()), min=float(nat.min()),
                                  max=float(nat.max()), episodes=int(nat.size)),
        sim_check_one_step=check,
        train_timing_s=info.get("timing_s"),
        cpu_count=os.cpu_count(),
    )
    return write_meta(env_name, episodes, episode_length, args, rec, extra, log)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", nargs="+", default=["halfcheetah"], help="registered envs (--list-envs)")
    p.add_argument("--list-envs", action="store_true", help="print the envs --env takes and exit")
    p.add_argument("--max-minutes", type=float, default=30.0,
                   help="wall-clock guard on PPO (compile included): stop at the next update past it; <= 0: none")
    p.add_argument("--num-timesteps", type=int, default=None, help="PPO env steps (default 20M)")
    p.add_argument("--num-envs", type=int, default=None, help="parallel envs (default 64)")
    p.add_argument("--train-seed", type=int, default=None, help="PPO seed (default 0)")
    p.add_argument("--sim-threads", type=int, default=1, help="threads of the native mujoco.batch.Batch")
    p.add_argument("--episodes", type=int, default=None, help="demonstration episodes (default 50; tiny 2)")
    p.add_argument("--episode-length", type=int, default=None,
                   help="steps per demo episode (default the env's time limit; tiny at most 20)")
    p.add_argument("--out-dir", default=str(EXPERTS_DIR))
    p.add_argument("--out", default=None, help="demo .npz path (single --env only; default OUT_DIR/<env>.npz)")
    p.add_argument("--params", default=None, help="record with this params file instead of training")
    p.add_argument("--seed", type=int, default=0, help="seed of the recording rollouts")
    p.add_argument("--no-html", action="store_true", help="skip the html rendering of an expert episode")
    p.add_argument("--tiny", action="store_true", help="smoke test: a few thousand PPO steps, 2 short episodes")
    p.add_argument("--check-sim", type=int, default=None, metavar="STEPS",
                   help="only compare native vs MJX for STEPS steps per --env, print JSON and exit (float64 MJX "
                        "with JAX_ENABLE_X64=1)")
    p.add_argument("--check-iterations", type=int, default=None, help="with --check-sim: solver iterations")
    args = p.parse_args(argv)
    if args.list_envs:
        return args
    unknown = [e for e in args.env if e not in registry.names()]
    if unknown:
        p.error(f"unknown env {', '.join(unknown)}; known: {', '.join(registry.names())}")
    if (args.out or args.params) and len(args.env) > 1:
        p.error("--out / --params need a single --env")
    if args.max_minutes is not None and args.max_minutes <= 0:
        args.max_minutes = None
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.list_envs:
        print("\n".join(registry.names()))
        return 0
    warnings.filterwarnings("ignore", message=".*not actively being maintained.*")
    if args.check_sim is not None:
        for name in args.env:
            print(json.dumps(sim_match(name, args.check_sim, solver_iterations=args.check_iterations)), flush=True)
        return 0
    metas = [run_one(name, args, log=lambda s: print(s, flush=True)) for name in args.env]
    print(json.dumps({m["env"]: dict(expert=m["expert_return"]["mean"], random=m["random_return"]["mean"],
                                     native_expert=m["native_expert_return"]["mean"], wall_s=m["wall_s"]["total"])
                      for m in metas}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
