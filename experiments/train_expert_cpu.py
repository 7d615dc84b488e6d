"""Train a PPO expert on CPU with NATIVE MuJoCo (C engine) and record the demonstrations through OUR BraxEnv (MJX).

    python -m experiments.train_expert_cpu --env halfcheetah [ant] --max-minutes 30 [--episodes 50]
        [--out-dir experiments/experts] [--out FILE.npz] [--params FILE.pkl] [--sim-threads 1] [--tiny]
    python -m experiments.train_expert_cpu --env halfcheetah --check-sim 30     # native vs MJX, JSON

Why: brax PPO on MJX runs at ~1,000 env steps/s on the 2-core CPU dev machine; MuJoCo's C engine simulates the
very same MjModel at ~30,000 env steps/s per core. So the expert is trained natively and only the
demonstrations are recorded on MJX, with experiments.train_expert's recorder (make_recorder, split_episodes,
returns_stats, save_demos): the demos, their returns and the random-policy returns in the meta all come from
envs.brax_envs.BraxEnv, exactly as experiments/train_expert.py makes them.

Per env, writes under --out-dir:
  <env>.npz                 demonstrations (mairl_jax.data format 1), --episodes episodes of the deterministic
                            policy, at most --episode-length steps each, recorded with BraxEnv on MJX
  <env>_meta.json           train_expert.py's keys (expert_return / random_return {mean, std, min, max,
                            mean_length, terminated, episodes} from the MJX recording, ppo, eval_curve, wall_s,
                            device, versions, ...) plus trained_on='cpu', trainer, train_simulator,
                            native_expert_return (same policy, same episode count, native engine),
                            sim_check_one_step (native one-step prediction of the recorded MJX transitions)
  <env>_cpu_ppo_params.pkl  pickle: policy_params (obs normaliser mean/std + actor; what make_policy takes),
                            value net, config, training summary. `--params FILE` re-records without training.
  <env>_expert.html         brax viewer of the first expert episode (skipped, with a warning, if rendering fails)

Native simulator: envs.native_mujoco.NativeVecEnv, a numpy-facing batch of envs.native_mujoco.NativeEnv (the
project's one native simulator): the brax env's own reset / step / reward / observation code in JAX with its
physics (n_frames substeps with ctrl = action) stepped by MuJoCo's C engine in a mujoco.batch.Batch, on the brax
env's own MjModel (System.mj_model) with the System's solver options copied over (brax's mjx ant sets Newton, 1
iteration, 4 line-search steps and no Euler damping through sys.tree_replace, which does not touch mj_model).
Generic, so every brax env with an mjx backend trains here (hopper and walker2d have PPO_CONFIGS; untuned). Before
this simulator was shared, this script had its own per-env numpy re-implementation of halfcheetah / ant (measured,
64 envs, 2-core machine, idle: halfcheetah 35k env steps/s on 1 thread; the shared one adds one jitted JAX call
per step, see docs/RESULTS.md "Native MuJoCo backend (CPU)"). BraxEnv's time limit: truncation at episode_length,
auto-reset.

Match with MJX (sim_match, --check-sim; tests/test_train_expert_cpu.py and tests/test_native_mujoco.py). The
shared simulator, same reset keys (so the same initial states, from brax's own reset code), same uniform random
actions, MJX in float64: identical observations and rewards (after the float32 cast) over 10 steps for
halfcheetah, hopper, walker2d, humanoid, reacher, inverted_(double_)pendulum and ant with a converged solver.
Measured earlier with this script's previous simulator, same (qpos, qvel), 4 envs, 50 steps, no resets: MJX in float64 (JAX_ENABLE_X64=1) vs native: halfcheetah max
|obs diff| 8e-7 .. 2e-6, |reward diff| 6e-8 .. 1e-7 (the float32 cast of the native obs); ant with a converged
solver on both sides (50 iterations): 5e-7 / 1e-7, 88 terminations, all at the same steps. Ant with brax's
mjx options (1 Newton iteration, 4 line-search steps): 5e-7 for the first 5 steps, then O(1) apart at a
contact change (MJX's and MuJoCo C's partial solves differ). That 1-iteration solve is far from converged, so
the native engine keeps brax's options: with them it tracks float32 MJX for a median 9.5 steps (first error >
1e-2, 32 envs, smooth random actions) where a converged native solve departs at step 1. MJX float32 (what
the recording uses) vs native, halfcheetah: 1e-6 .. 2e-5 after 1-2 steps, 5e-4 .. 3e-3 after 3-10, O(1) after
~30 (two seeds): the dynamics are chaotic, and a 1e-6 perturbation of qpos grows the same way in the native
engine alone. The
float32 check that stays meaningful is one step at a time: from each MJX-recorded s_t, native(s_t, a_t) vs
the recorded s_{t+1} (meta sim_check_one_step; the obs does not carry the solver warmstart, zero natively:
halfcheetah expert, 50k transitions, max 5.5e-3, mean 3.2e-5; ant, whose 1-iteration solve depends strongly
on the warmstart: max 14, mean 1.6e-2).

PPO (train_ppo): the project's PPO (mairl_jax.baselines.ppo: gae, ppo_objective, minibatch_epochs) on this
script's numpy env loop and networks, one jitted update per iteration (num_epochs x num_minibatches Adam steps
in a lax.scan). Gaussian policy with state-independent log std, actions clipped to [-1, 1] for the env (the
log-prob is of the unclipped sample), deterministic policy = clip(mean); tanh MLPs (64, 64) for policy and
value, orthogonal init; observation normalisation (running mean/std, clipped to +-10, saved with the params and
applied inside make_policy); reward normalisation by the running std of the discounted return; GAE(0.95);
time-limit truncations bootstrapped with V(true s_{t+1}); clipped surrogate 0.2, value cost 0.5, entropy 1e-3,
grad-norm clip 0.5, lr 3e-4 decayed linearly to 0 over max(steps / num_timesteps, wall / max_minutes).
64 envs x 64-step unrolls (4,096 steps per update), 10 epochs of 8 minibatches. These are CleanRL-style
settings (discount 0.99, many epochs on small batches) rather than brax's (0.95, huge batches): on 64 envs the
batch is 80x smaller than brax's, so samples are reused more. `--max-minutes` (default 30, compile included)
stops at the first update past the budget and keeps the latest parameters. ant: the same, entropy cost 0,
50M steps (the guard stops it first). The run is deterministic while the step fraction drives the lr decay
(throughput > num_timesteps / (60 max_minutes), 11.1k steps/s for halfcheetah's defaults); below that the
wall clock does and runs differ.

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

import numpy as np

from envs.native_mujoco import NativeVecEnv, brax_env, native_model  # noqa: E402,F401  (the native simulator)

# Envs whose observation is concat(qpos[k:], qvel) (k below): one_step_check rebuilds the engine state from a
# recorded observation for those; other envs' observations (hopper / walker2d: torso z from the body position,
# clipped velocities) do not determine the state, and the check is skipped.
OBS_QPOS_SKIP = {"halfcheetah": 1, "ant": 2}


# ==================================================================================================
# PPO (JAX update, numpy env)
# ==================================================================================================
@dataclasses.dataclass
class PPOConfig:
    num_timesteps: int = 20_000_000  # upper bound; --max-minutes usually stops first
    num_envs: int = 64
    unroll_length: int = 64  # batch per update = num_envs * unroll_length
    num_epochs: int = 10
    num_minibatches: int = 8
    discounting: float = 0.99
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4
    anneal_lr: bool = True  # linear decay to 0 over max(steps / num_timesteps, wall / max_minutes)
    entropy_cost: float = 1e-3
    clip_eps: float = 0.2
    value_cost: float = 0.5
    max_grad_norm: float = 0.5
    normalize_rewards: bool = True  # divide rewards by the running std of the discounted return
    init_log_std: float = -0.5
    policy_hidden: tuple = (64, 64)
    value_hidden: tuple = (64, 64)
    episode_length: int = 1000  # training episodes (native); the time limit is a truncation (bootstrapped)
    eval_envs: int = 16
    eval_every_s: float = 120.0
    seed: int = 0


# halfcheetah seed 1: of the two seeds run (30-minute guard, 20M steps each), seed 0 reached 6624 on MJX with 8 of
# 50 episodes flipped onto the back, seed 1 9722 with 1 (see the module docstring).
PPO_CONFIGS = {
    "halfcheetah": PPOConfig(seed=1),
    "ant": PPOConfig(num_timesteps=50_000_000, entropy_cost=0.0, seed=1),
    # Not tuned or run to convergence yet (the generic native simulator covers them; --tiny is tested).
    "hopper": PPOConfig(num_timesteps=10_000_000),
    "walker2d": PPOConfig(num_timesteps=20_000_000),
}
TINY_OVERRIDES = dict(num_timesteps=4096, num_envs=8, unroll_length=16, num_epochs=2, num_minibatches=2,
                      episode_length=64, eval_envs=2, eval_every_s=1e9)
TINY_EPISODES, TINY_EPISODE_LENGTH = 2, 20  # as experiments.train_expert --tiny
PARAMS_FORMAT = "train_expert_cpu.ppo/1"


def _mlp_init(key, sizes, out_scale):
    import jax
    import jax.numpy as jnp

    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        gain = out_scale if i == len(sizes) - 2 else np.sqrt(2.0)
        w = jax.nn.initializers.orthogonal(gain)(k, (n_in, n_out), jnp.float32)
        layers.append({"w": w, "b": jnp.zeros((n_out,), jnp.float32)})
    return layers


def _mlp(layers, x):
    import jax.numpy as jnp

    for i, layer in enumerate(layers):
        x = x @ layer["w"] + layer["b"]
        if i < len(layers) - 1:
            x = jnp.tanh(x)
    return x


def init_params(key, obs_dim: int, act_dim: int, cfg: PPOConfig) -> dict:
    import jax
    import jax.numpy as jnp

    kp, kv = jax.random.split(key)
    return {
        "policy": _mlp_init(kp, (obs_dim, *cfg.policy_hidden, act_dim), 0.01),
        "log_std": jnp.full((act_dim,), cfg.init_log_std, jnp.float32),
        "value": _mlp_init(kv, (obs_dim, *cfg.value_hidden, 1), 1.0),
    }


OBS_CLIP = 10.0


def normalize_obs(obs, mean, std):
    import jax.numpy as jnp

    return jnp.clip((obs - mean) / std, -OBS_CLIP, OBS_CLIP)


def make_policy(params, deterministic: bool = False):
    """brax-style policy factory, as experiments.train_expert.make_recorder calls it:
    make_policy(params, deterministic)(obs [B, obs_dim], key) -> (action [B, act_dim] in [-1, 1], {}).
    params: {'obs_mean', 'obs_std', 'policy', 'log_std'} (the observation normaliser is part of the policy)."""
    import jax
    import jax.numpy as jnp

    def policy(obs, key):
        mu = _mlp(params["policy"], normalize_obs(obs, params["obs_mean"], params["obs_std"]))
        if deterministic:
            return jnp.clip(mu, -1.0, 1.0), {}
        a = mu + jnp.exp(params["log_std"]) * jax.random.normal(key, mu.shape)
        return jnp.clip(a, -1.0, 1.0), {}

    return policy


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


def _gaussian_logp(mu, log_std, a):
    import jax.numpy as jnp

    return jnp.sum(-0.5 * jnp.square((a - mu) / jnp.exp(log_std)) - log_std - 0.5 * np.log(2 * np.pi), -1)


def build_fns(cfg: PPOConfig):
    """(act, value, update) jitted. act(params, obs_mean, obs_std, obs_raw, key) -> (sample, logp, value,
    obs_norm); value(params, obs_norm) -> V; update(params, opt_state, batch, key, lr) -> (params, opt_state,
    metrics): num_epochs x num_minibatches Adam steps on the clipped PPO objective, in one lax.scan."""
    import jax
    import jax.numpy as jnp
    import optax

    from mairl_jax.baselines import ppo

    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.scale_by_adam(eps=1e-5))

    @jax.jit
    def act(params, obs_mean, obs_std, obs_raw, key):
        x = normalize_obs(obs_raw, obs_mean, obs_std)
        mu = _mlp(params["policy"], x)
        a = mu + jnp.exp(params["log_std"]) * jax.random.normal(key, mu.shape)
        return a, _gaussian_logp(mu, params["log_std"], a), _mlp(params["value"], x)[:, 0], x

    @jax.jit
    def value(params, obs_norm):
        return _mlp(params["value"], obs_norm)[:, 0]

    def loss_fn(params, b):
        """mairl_jax.baselines.ppo's objective on this trainer's networks (closed-form Gaussian entropy)."""
        logp = _gaussian_logp(_mlp(params["policy"], b["obs"]), params["log_std"], b["act"])
        v = _mlp(params["value"], b["obs"])[:, 0]
        entropy = jnp.sum(params["log_std"] + 0.5 * np.log(2 * np.pi * np.e))
        loss, m = ppo.ppo_objective(logp, b["logp"], b["adv"], v, b["ret"], entropy, cfg.clip_eps, cfg.value_cost,
                                    cfg.entropy_cost)
        return loss, {"policy_loss" if k == "pg_loss" else k: x for k, x in m.items()}

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    @jax.jit
    def update(params, opt_state, batch, key, lr):
        def minibatch(carry, b):  # one Adam step at the annealed learning rate lr
            params, opt_state = carry
            (_, aux), grads = grad_fn(params, b)
            upd, opt_state = tx.update(grads, opt_state, params)
            return (jax.tree_util.tree_map(lambda p, u: p - lr * u, params, upd), opt_state), aux

        (params, opt_state), aux = ppo.minibatch_epochs(minibatch, (params, opt_state), batch, key, cfg.num_epochs,
                                                        cfg.num_minibatches)
        return params, opt_state, jax.tree_util.tree_map(jnp.mean, aux)

    return act, value, update, tx


def gae(rew, val, next_val, done, gamma, lam):
    """[T, N] numpy arrays -> (advantages, returns) [T, N] in their dtype, by mairl_jax.baselines.ppo.gae.

    next_val[t] = V(s_{t+1}) of the same episode (ignored where done[t]: truncation bootstraps are already
    folded into rew, so every done stops the recursion and zeroes the bootstrap, as a termination does there).
    """
    import jax

    from mairl_jax.baselines import ppo

    with jax.enable_x64(np.asarray(rew).dtype == np.float64):  # float64 inputs stay float64 (tests compare to 1e-10)
        adv, ret = ppo.gae(rew, val, next_val, done, np.zeros_like(done), gamma, lam)
        return np.asarray(adv), np.asarray(ret)


def policy_params(params: dict, obs_rms: RunningMeanStd) -> dict:
    """The pytree make_policy takes (numpy float32): normaliser + actor."""
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), dict(
        obs_mean=obs_rms.mean, obs_std=obs_rms.std, policy=params["policy"], log_std=params["log_std"]))


_POLICY_CACHE: dict = {}


def _jitted_policy(deterministic: bool):
    import jax

    if deterministic not in _POLICY_CACHE:
        _POLICY_CACHE[deterministic] = jax.jit(lambda p, o, k: make_policy(p, deterministic)(o, k)[0])
    return _POLICY_CACHE[deterministic]


def evaluate_native(env_name: str, pparams: dict, num_envs: int, episode_length: int, seed: int,
                    deterministic: bool = True) -> list[float]:
    """Each of num_envs envs' FIRST episode (to termination or the time limit) with the native simulator:
    returns [num_envs]."""
    import jax

    sim = NativeVecEnv(env_name, num_envs, episode_length=episode_length, seed=seed)
    pol = _jitted_policy(deterministic)
    key = jax.random.PRNGKey(seed)
    obs = sim._obs()
    ret = np.zeros(num_envs)
    alive = np.ones(num_envs, bool)
    for _ in range(episode_length):
        key, k = jax.random.split(key)
        a = np.asarray(pol(pparams, obs, k))
        obs, r, term, trunc, _ = sim.step(a)
        ret += np.where(alive, r, 0.0)
        alive &= ~(term | trunc)
        if not alive.any():
            break
    return ret.tolist()


def train_ppo(env_name: str, cfg: PPOConfig, max_minutes: float | None, log=print, sim_threads: int = 1,
              log_every_s: float = 5.0):
    """PPO on NativeVecEnv. Returns (params, obs_rms, info). Stops at num_timesteps or, at the first update
    boundary past max_minutes of wall clock, keeping the latest parameters."""
    import jax
    import jax.numpy as jnp

    t0 = time.perf_counter()
    sim = NativeVecEnv(env_name, cfg.num_envs, episode_length=cfg.episode_length, seed=cfg.seed,
                       nthread=sim_threads)
    act_fn, value_fn, update_fn, tx = build_fns(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    key, k_init = jax.random.split(key)
    params = init_params(k_init, sim.obs_dim, sim.act_dim, cfg)
    opt_state = tx.init(params)
    obs_rms = RunningMeanStd((sim.obs_dim,))
    ret_rms = RunningMeanStd(())
    disc_ret = np.zeros(cfg.num_envs)
    T, N = cfg.unroll_length, cfg.num_envs
    budget_s = None if max_minutes is None else 60.0 * max_minutes

    # Warm up the observation normaliser with one unroll of uniform random actions (counted as env steps).
    obs = sim._obs()
    warm = [obs]
    rng = np.random.default_rng(cfg.seed)
    for _ in range(T):
        obs, *_ = sim.step(rng.uniform(-1, 1, (N, sim.act_dim)))
        warm.append(obs)
    obs_rms.update(np.concatenate(warm))
    sim.reset_all()
    obs = sim._obs()
    steps = T * N

    ep_ret = np.zeros(N)
    ep_len = np.zeros(N, np.int64)
    finished = []  # (step, return, length) of completed training episodes (stochastic policy)
    curve = []
    t_sim = t_policy = t_update = 0.0
    t_last_log = t_last_eval = time.perf_counter()
    stopped_early, iteration, metrics = False, 0, {}
    compile_s = None

    def do_eval(tag):
        t = time.perf_counter()
        rets = evaluate_native(env_name, policy_params(params, obs_rms), cfg.eval_envs, cfg.episode_length,
                               seed=10_000 + iteration)
        recent = [r for _, r, _ in finished[-2 * N:]]
        row = dict(step=int(steps), wall_s=round(time.perf_counter() - t0, 1),
                   eval_return=float(np.mean(rets)), eval_return_std=float(np.std(rets)),
                   train_return=float(np.mean(recent)) if recent else None,
                   sps=round(steps / max(time.perf_counter() - t0, 1e-9)), eval_s=round(time.perf_counter() - t, 2))
        curve.append(row)
        log(f"  [{tag}] step {steps:>11,d}  det. native return {row['eval_return']:9.1f} +- "
            f"{row['eval_return_std']:6.1f} ({cfg.eval_envs} eps)  wall {row['wall_s']:7.1f}s")

    while steps < cfg.num_timesteps:
        elapsed = time.perf_counter() - t0
        if budget_s is not None and elapsed > budget_s:
            stopped_early = True
            log(f"  wall-clock budget of {max_minutes} min spent: stopped at {steps:,d} steps")
            break
        frac = steps / cfg.num_timesteps
        if budget_s is not None:
            frac = max(frac, elapsed / budget_s)
        lr = cfg.learning_rate * (max(1.0 - frac, 0.0) if cfg.anneal_lr else 1.0)

        mean32, std32 = obs_rms.mean.astype(np.float32), obs_rms.std.astype(np.float32)
        b_obs = np.zeros((T, N, sim.obs_dim), np.float32)
        b_raw = np.zeros((T, N, sim.obs_dim), np.float32)
        b_act = np.zeros((T, N, sim.act_dim), np.float32)
        b_logp, b_val, b_rew, b_done = (np.zeros((T, N), np.float32) for _ in range(4))
        b_next_val = np.zeros((T, N), np.float32)
        for t in range(T):
            ta = time.perf_counter()
            key, k = jax.random.split(key)
            a, logp, v, x = jax.device_get(act_fn(params, mean32, std32, obs, k))
            tb = time.perf_counter()
            obs_next, r, term, trunc, true_next = sim.step(np.clip(a, -1.0, 1.0))
            tc = time.perf_counter()
            t_policy += tb - ta
            t_sim += tc - tb
            b_obs[t], b_raw[t], b_act[t], b_logp[t], b_val[t] = x, obs, a, logp, v
            done = term | trunc
            ep_ret += r
            ep_len += 1
            disc_ret = disc_ret * cfg.discounting + r
            ret_rms.update(disc_ret)
            r_scaled = r / ret_rms.std if cfg.normalize_rewards else r
            if trunc.any():  # time limit: bootstrap with V(true s_{t+1})
                ids = np.flatnonzero(trunc)
                xn = np.clip((true_next[ids] - mean32) / std32, -OBS_CLIP, OBS_CLIP)
                r_scaled = r_scaled.copy()
                r_scaled[ids] += cfg.discounting * np.asarray(value_fn(params, xn))
            b_rew[t], b_done[t] = r_scaled, done
            for i in np.flatnonzero(done):
                finished.append((steps + (t + 1) * N, float(ep_ret[i]), int(ep_len[i])))
            ep_ret[done], ep_len[done], disc_ret[done] = 0.0, 0, 0.0
            obs = obs_next
        steps += T * N
        last_val = np.asarray(value_fn(params, np.clip((obs - mean32) / std32, -OBS_CLIP, OBS_CLIP)))
        b_next_val[:-1], b_next_val[-1] = b_val[1:], last_val
        adv, ret = gae(b_rew, b_val, b_next_val, b_done, cfg.discounting, cfg.gae_lambda)
        batch = dict(obs=b_obs.reshape(T * N, -1), act=b_act.reshape(T * N, -1), logp=b_logp.reshape(-1),
                     adv=adv.reshape(-1), ret=ret.reshape(-1))
        ta = time.perf_counter()
        key, k = jax.random.split(key)
        params, opt_state, metrics = update_fn(params, opt_state, batch, k, jnp.float32(lr))
        metrics = {k_: float(v_) for k_, v_ in jax.device_get(metrics).items()}
        dt_update = time.perf_counter() - ta
        if compile_s is None:
            compile_s = dt_update
        else:
            t_update += dt_update
        obs_rms.update(b_raw)  # the normaliser follows the data (after the update, which used the old stats)
        iteration += 1

        now = time.perf_counter()
        if iteration == 1:
            do_eval("eval")
            t_last_eval = time.perf_counter()
        elif now - t_last_eval > cfg.eval_every_s:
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
                f"kl {metrics['approx_kl']:.4f}  std {np.exp(np.asarray(params['log_std'])).mean():.3f}  "
                f"lr {lr:.1e}  wall {elapsed:6.0f}s  ETA {max(eta, 0):5.0f}s", )
    do_eval("final")
    train_wall_s = time.perf_counter() - t0
    info = dict(train_wall_s=train_wall_s, trained_steps=int(steps), stopped_early=stopped_early,
                iterations=iteration, eval_curve=curve,
                train_episodes=[dict(step=s, ret=round(r, 2), len=l) for s, r, l in finished][-200:],
                timing_s=dict(sim=round(t_sim, 1), policy=round(t_policy, 1), update=round(t_update, 1),
                              first_update_incl_compile=round(compile_s or 0.0, 1)),
                native_env_steps_per_s_sim_only=round(steps / max(t_sim, 1e-9)),
                last_update_metrics=metrics)
    return params, obs_rms, info


def save_params(path: str, env_name: str, params: dict, obs_rms: RunningMeanStd, cfg: PPOConfig) -> None:
    import jax

    blob = dict(format=PARAMS_FORMAT, env=env_name, config=dataclasses.asdict(cfg),
                policy_params=policy_params(params, obs_rms),
                value=jax.tree_util.tree_map(np.asarray, params["value"]),
                obs_rms=dict(mean=obs_rms.mean, var=obs_rms.var, count=obs_rms.count))
    with open(path, "wb") as f:
        pickle.dump(blob, f)


def load_params(path: str) -> dict:
    """The blob save_params wrote; blob['policy_params'] goes to make_policy."""
    with open(path, "rb") as f:
        blob = pickle.load(f)
    if blob.get("format") != PARAMS_FORMAT:
        raise ValueError(f"{path}: not a {PARAMS_FORMAT} params file (format {blob.get('format')!r})")
    return blob


# ==================================================================================================
# Sim check on the recording: one-step native prediction of the MJX-recorded transitions
# ==================================================================================================
def one_step_check(env_name: str, episodes, chunk: int = 1000) -> dict:
    """For every recorded transition (s_t, a_t, s_{t+1}) of the MJX recording, set the native simulator to
    s_t (x/y position are not observed; the dynamics are translation invariant, so they are set to 0), apply
    a_t and compare with the recorded s_{t+1}. No chaotic error growth here: this is the per-step model
    mismatch (float32 MJX vs float64 MuJoCo C, plus solver warmstart, which the obs does not carry). Envs not
    in OBS_QPOS_SKIP: {'skipped': reason}."""
    if env_name not in OBS_QPOS_SKIP:
        return dict(skipped=f"the {env_name} observation does not determine the simulator state")
    skip = OBS_QPOS_SKIP[env_name]
    obs = np.concatenate([o[:-1] for o, _, _, _ in episodes])
    nxt = np.concatenate([o[1:] for o, _, _, _ in episodes])
    act = np.concatenate([a for _, a, _, _ in episodes])
    n = min(chunk, obs.shape[0])
    sim = NativeVecEnv(env_name, n, episode_length=10 ** 9)
    nq = sim.model.nq
    errs = []
    for i in range(0, obs.shape[0] - n + 1, n):
        o = obs[i:i + n].astype(np.float64)
        qpos = np.concatenate([np.zeros((n, skip)), o[:, :nq - skip]], 1)
        sim.set_state(np.arange(n), qpos, o[:, nq - skip:])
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
def ppo_config(env_name: str, args) -> PPOConfig:
    cfg = dataclasses.replace(PPO_CONFIGS[env_name])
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
    import jax
    import jax.numpy as jnp

    from envs.brax_envs import BraxEnv
    from experiments.train_expert import record_demos, write_meta

    t_start = time.perf_counter()
    os.makedirs(args.out_dir, exist_ok=True)
    cfg = ppo_config(env_name, args)
    episode_length = args.episode_length or (TINY_EPISODE_LENGTH if args.tiny else 1000)
    episodes = args.episodes if args.episodes is not None else (TINY_EPISODES if args.tiny else 50)
    params_path = os.path.join(args.out_dir, f"{env_name}_cpu_ppo_params.pkl")

    if args.params:
        blob = load_params(args.params)
        if blob["env"] != env_name:
            raise SystemExit(f"{args.params}: params of env {blob['env']!r}, not {env_name!r}")
        pparams = blob["policy_params"]
        cfg = PPOConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in blob["config"].items()})
        info = blob.get("train_info") or dict(train_wall_s=0.0, trained_steps=None, stopped_early=None,
                                              eval_curve=[])
        params_path = os.path.abspath(args.params)
        log(f"[{env_name}] recording with {args.params} (no training)")
    else:
        log(f"[{env_name}] native MuJoCo {__import__('mujoco').__version__} on CPU; PPO "
            f"{json.dumps(dataclasses.asdict(cfg))}")
        params, obs_rms, info = train_ppo(env_name, cfg, args.max_minutes, log=log, sim_threads=args.sim_threads)
        pparams = policy_params(params, obs_rms)
        save_params(params_path, env_name, params, obs_rms, cfg)
        with open(params_path, "rb") as f:  # keep the training summary with the params (re-record: --params)
            blob = pickle.load(f)
        blob["train_info"] = {k: info[k] for k in ("train_wall_s", "trained_steps", "stopped_early", "eval_curve")}
        with open(params_path, "wb") as f:
            pickle.dump(blob, f)

    # Native deterministic return over the same number of episodes and episode length as the recording.
    t_nat = time.perf_counter()
    native_rets = evaluate_native(env_name, pparams, episodes, episode_length, seed=args.seed + 1)
    native_eval_s = time.perf_counter() - t_nat
    log(f"[{env_name}] native deterministic return {np.mean(native_rets):.1f} +- {np.std(native_rets):.1f} "
        f"({episodes} eps x {episode_length} steps, {native_eval_s:.1f}s)")

    # Record through OUR BraxEnv on MJX with the recorder of experiments.train_expert.
    rec_env = BraxEnv(env_name, backend="mjx", episode_length=episode_length)
    jparams = jax.tree_util.tree_map(jnp.asarray, pparams)
    rec = record_demos(env_name, rec_env, make_policy, jparams, episodes, args)
    check = one_step_check(env_name, rec["expert_eps"])
    if "skipped" in check:
        log(f"[{env_name}] one-step native vs MJX check skipped: {check['skipped']}")
    else:
        log(f"[{env_name}] one-step native vs MJX-recorded s_t+1 over {check['transitions']} transitions: "
            f"max abs {check['max_abs']:.2e}, mean abs {check['mean_abs']:.2e} (|obs| <= {check['obs_abs_max']:.1f})")

    nat = np.asarray(native_rets)
    extra = dict(
        params_file=os.path.abspath(params_path),
        params_format=PARAMS_FORMAT,
        ppo=dict(dataclasses.asdict(cfg), trained_steps=info["trained_steps"],
                 stopped_early=info["stopped_early"], max_train_minutes=args.max_minutes,
                 algorithm="PPO (this script: JAX update, Gaussian policy with clipped actions, obs/reward "
                           "normalisation, GAE, truncation bootstrap)"),
        eval_curve=info["eval_curve"],
        wall_s=dict(ppo=round(info["train_wall_s"], 1), native_eval=round(native_eval_s, 1),
                    record=round(rec["record_wall_s"], 1), total=round(time.perf_counter() - t_start, 1)),
        # Specific to this script: where and how the expert was trained.
        trained_on="cpu",
        trainer="experiments.train_expert_cpu",
        train_simulator=f"native MuJoCo {__import__('mujoco').__version__} (C engine, mujoco.batch.Batch, float64)"
                        f" on the brax env's own MjModel (System.mj_model + System.opt)",
        record_simulator="MJX via envs.brax_envs.BraxEnv (float32)",
        native_expert_return=dict(mean=float(nat.mean()), std=float(nat.std()), min=float(nat.min()),
                                  max=float(nat.max()), episodes=int(nat.size)),
        sim_check_one_step=check,
        train_timing_s=info.get("timing_s"),
        native_env_steps_per_s_sim_only=info.get("native_env_steps_per_s_sim_only"),
        cpu_count=os.cpu_count(),
    )
    return write_meta(env_name, episodes, episode_length, args, rec, extra, log)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", nargs="+", default=["halfcheetah"], choices=sorted(PPO_CONFIGS))
    p.add_argument("--max-minutes", type=float, default=30.0,
                   help="wall-clock guard on PPO (compile included): stop at the next update past it; <= 0: none")
    p.add_argument("--num-timesteps", type=int, default=None, help="PPO env steps (default per env, see PPO_CONFIGS)")
    p.add_argument("--num-envs", type=int, default=None, help="parallel native envs (default 64)")
    p.add_argument("--train-seed", type=int, default=None, help="PPO seed (default per env)")
    p.add_argument("--sim-threads", type=int, default=1, help="threads of the native mujoco.batch.Batch")
    p.add_argument("--episodes", type=int, default=None, help="demonstration episodes (default 50; tiny 2)")
    p.add_argument("--episode-length", type=int, default=None, help="steps per demo episode (default 1000; tiny 20)")
    p.add_argument("--out-dir", default=os.path.join("experiments", "experts"))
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
    if (args.out or args.params) and len(args.env) > 1:
        p.error("--out / --params need a single --env")
    if args.max_minutes is not None and args.max_minutes <= 0:
        args.max_minutes = None
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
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
