"""Where an iteration's time goes: pure simulation, the training chunk and each piece of one MAIRL iteration,
same env, batch and device, one process. Each figure is printed the moment it is measured.

    python -m experiments.bench_throughput --env halfcheetah [--backend mjx|native] [--chunks 2] [--no-parts]
        [--out FILE.json] [cli flags, e.g. --preset gpu --train.num-envs 1024 --train.iters-per-chunk 5]

Printed (one `name: value` line each, then one JSON line with everything):
- `sim_compile_s`, `sim_steps_per_s`: jit(lax.scan(T steps of vmap(env.step))) over N envs with uniform random
  actions, after compile, timed over at least 2 s (the direct probe of the env);
  `brax_sim_steps_per_s`: the same probe on brax's own `envs.get_environment(env, backend='mjx')` where it exists
  and the backend is MJX, as an outside reference;
- `chunk_compile_s`, `iter_s`, `train_steps_per_s`, `throughput_ratio` (training / pure simulation): the jitted
  training chunk (collect + buffer + F + D + policy updates), compiled ahead of time, then `--chunks` chunks;
- with parts (default): `part_<name>_s`, the seconds of each piece of one iteration run alone (collect, K_F
  model updates, K_D discriminator updates, U policy updates, one learning-curve evaluation of the sampled and the
  mean action), and `parts_sum_s`, to be compared with `iter_s` (the cost model of docs/DESIGN.md).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax

from mairl_jax import data
from mairl_jax.run import evaluate
from mairl_jax.cli import parse
from mairl_jax.run.inputs import expert_demos, make_env
from mairl_jax.core.rollout import collect
from mairl_jax.core.trainer import Mairl

RECORD: dict = {}


def report(name: str, value) -> None:
    """Prints one figure at once and keeps it for the JSON record."""
    RECORD[name] = value
    print(f"{name}: {value:.4g}" if isinstance(value, float) else f"{name}: {value}", flush=True)


def timed(fn, *args, min_s: float = 2.0, reps: int = 3) -> tuple[float, float]:
    """(compile + first call seconds, seconds per call after it): fn is jitted, called until min_s and reps."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    n, t0 = 0, time.perf_counter()
    while n < reps or time.perf_counter() - t0 < min_s:
        jax.block_until_ready(fn(*args))
        n += 1
    return first, (time.perf_counter() - t0) / n


def sim_probe(env, num_envs: int, horizon: int) -> tuple[float, float]:
    """(compile + first call s, env steps/s) of random-action rollouts [horizon, num_envs] of env."""
    act_dim = env.action_size if hasattr(env, "action_size") else env.spec.act_dim

    @jax.jit
    def roll(states, key):
        def step(s, k):
            s = jax.vmap(env.step)(s, jax.random.uniform(k, (num_envs, act_dim), minval=-1.0, maxval=1.0))
            return s, None
        return jax.lax.scan(step, states, jax.random.split(key, horizon))[0]

    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    first, per_call = timed(roll, states, jax.random.PRNGKey(1))
    return first, num_envs * horizon / per_call


class _OursStepOnly:
    """Our env with step() returning the state only (the probe's step signature)."""

    def __init__(self, env):
        self.env, self.spec = env, env.spec

    def reset(self, key):
        return self.env.reset(key)

    def step(self, state, action):
        return self.env.step(state, action)[0]


def brax_reference(cfg, num_envs: int, horizon: int) -> None:
    """brax's own MJX env through the same probe (skipped where brax has no env of that name)."""
    try:
        from brax import envs as brax_envs

        env = brax_envs.get_environment(cfg.env, backend="mjx")
    except Exception as err:  # noqa: BLE001 - an outside reference only: say why it is missing and go on
        report("brax_sim_skipped", f"{type(err).__name__}: {str(err).splitlines()[0][:80]}")
        return
    report("brax_sim_steps_per_s", sim_probe(env, num_envs, horizon)[1])


def train_chunks(algo: Mairl, expert, chunks: int):
    """Times the training chunk: compile (ahead of time), then `chunks` chunks. Returns the state."""
    t = algo.cfg.train
    state = jax.jit(algo.init)(jax.random.PRNGKey(algo.cfg.seed), expert)
    t0 = time.perf_counter()
    chunk = algo.make_chunk().lower(state, expert).compile()
    report("chunk_compile_s", time.perf_counter() - t0)
    state, _ = chunk(state, expert)  # the first chunk runs the warm-up too; timed apart
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(chunks):
        state, _ = chunk(state, expert)
    jax.block_until_ready(state)
    iter_s = (time.perf_counter() - t0) / (chunks * t.iters_per_chunk)
    report("iter_s", iter_s)
    report("train_steps_per_s", t.num_envs * t.horizon / iter_s)
    return state


def parts(algo: Mairl, state, expert) -> None:
    """Seconds of each piece of one iteration, each jitted alone, on a trained state."""
    cfg, t = algo.cfg, algo.cfg.train
    key = jax.random.PRNGKey(3)
    col = jax.jit(lambda s, k: collect(algo.env, algo.policy, s.norm, s.policy_params, s.env_state, k, t.horizon))
    _, rollout = col(state, key)
    pieces = {
        "collect": (col, state, key),
        "dynamics": (jax.jit(algo.update_dynamics), state, key),
        "disc": (jax.jit(algo.update_disc), state, key, expert),
    }
    if t.gradient != "sim":
        pieces["policy"] = (jax.jit(algo.update_policy), state, rollout, expert)
    total = 0.0
    for name, (fn, *args) in pieces.items():
        first, per_call = timed(fn, *args, min_s=1.0)
        report(f"part_{name}_s", per_call)
        report(f"part_{name}_compile_s", first)
        total += per_call
    report("parts_sum_s", total)
    policy_act = lambda det: evaluate.policy_act_fn(algo.policy, state.policy_params, state.norm, det)
    eval_fn = jax.jit(lambda k1, k2: evaluate.episode_returns_pair(algo.env, policy_act(False), policy_act(True), k1, k2,
                                                                   t.eval_episodes))
    first, per_call = timed(eval_fn, *jax.random.split(key), min_s=0.0, reps=1)
    report("part_eval_s", per_call)
    report("eval_per_iter_s", per_call / (t.eval_every * t.iters_per_chunk))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--chunks", type=int, default=2)
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-parts", action="store_true", help="skip the per-piece timings")
    ap.add_argument("--backend", choices=("mjx", "native"), default=None,
                    help="physics of the brax env (default: the config's)")
    args, rest = ap.parse_known_args()
    cfg = parse(rest)
    if args.backend is not None:
        cfg = dataclasses.replace(cfg, backend=args.backend)
    t = cfg.train
    report("device", str(jax.devices()[0].device_kind))
    for name, value in (("env", cfg.env), ("preset", cfg.preset), ("backend", cfg.backend), ("num_envs", t.num_envs),
                        ("horizon", t.horizon), ("policy_updates", cfg.policy.updates_per_iter),
                        ("disc_updates", cfg.disc.updates_per_iter), ("dyn_updates", cfg.dynamics.updates_per_iter),
                        ("batch", cfg.disc.batch), ("gradient", t.gradient), ("load_avg_1min", os.getloadavg()[0])):
        report(name, value)
    env = make_env(cfg)
    first, rate = sim_probe(_OursStepOnly(env), t.num_envs, t.horizon)
    report("sim_compile_s", first)
    report("sim_steps_per_s", rate)
    if cfg.backend in ("mjx", "auto") and jax.default_backend() == "gpu":
        brax_reference(cfg, t.num_envs, t.horizon)
    expert = data.to_transitions(expert_demos(cfg, env))
    algo = Mairl(cfg, env)
    state = train_chunks(algo, expert, args.chunks)
    report("throughput_ratio", RECORD["train_steps_per_s"] / rate)
    if not args.no_parts:
        parts(algo, state, expert)
    print(json.dumps(RECORD), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(RECORD, f, indent=2)


if __name__ == "__main__":
    main()
