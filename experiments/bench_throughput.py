"""Training-loop env steps/s next to pure simulation steps/s, same env, batch and device, one process.

    python -m experiments.bench_throughput --env halfcheetah [--backend mjx|native] [--preset paper] [--chunks 3]
        [--out FILE.json] [cli flags]

--backend native: the brax env on MuJoCo's C engine (envs/native_mujoco.py) for collection and evaluation;
the default is the config's backend (mjx).

Pure simulation: vmap(N) x lax.scan(T) of env.step with uniform random actions (jitted, timed after compile).
Training: the MAIRL jitted chunk (collect + buffer + F + D + pathwise policy update), timed after compile.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax

from mairl_jax import data, evaluate
from mairl_jax.cli import parse
from mairl_jax.inputs import expert_demos, make_env
from mairl_jax.trainer import Mairl


def pure_sim_steps_per_s(env, num_envs: int, horizon: int, reps: int = 5, min_s: float = 3.0) -> tuple[float, float]:
    """(wall-clock, process-CPU-time) env steps/s of random-action rollouts [horizon, num_envs], after compile.
    The CPU-time rate is the robust one when other jobs share the cores (it counts all threads of this process,
    so on an idle multi-core machine it is below the wall-clock rate)."""
    act_fn = evaluate.random_act_fn(env.spec)

    @jax.jit
    def roll(states, key):
        def step(s, k):
            s, out = jax.vmap(env.step)(s, act_fn(s.obs, k))
            return s, out.reward
        return jax.lax.scan(step, states, jax.random.split(key, horizon))

    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    states, r = roll(states, jax.random.PRNGKey(1))
    jax.block_until_ready(r)
    t0, c0 = time.time(), time.process_time()
    i = 0
    while i < reps or time.time() - t0 < min_s:  # at least `reps` rollouts and min_s seconds
        states, r = roll(states, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(r)
        i += 1
    n = i * num_envs * horizon
    return n / (time.time() - t0), n / (time.process_time() - c0)


def train_steps_per_s(cfg, env, chunks: int) -> tuple[float, float, float]:
    """(env steps/s of the training chunk after compile, the same per process CPU second, compile+first chunk
    seconds)."""
    expert = data.to_transitions(expert_demos(cfg, env))
    algo = Mairl(cfg, env)
    state = algo.init(jax.random.PRNGKey(cfg.seed), expert)
    chunk = algo.make_chunk()
    t0 = time.time()
    state, _ = chunk(state, expert)
    jax.block_until_ready(state)
    first = time.time() - t0
    t0, c0 = time.time(), time.process_time()
    for _ in range(chunks):
        state, _ = chunk(state, expert)
    jax.block_until_ready(state)
    t = cfg.train
    n = chunks * t.iters_per_chunk * t.num_envs * t.horizon
    return n / (time.time() - t0), n / (time.process_time() - c0), first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--chunks", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--backend", choices=("mjx", "native"), default=None,
                    help="physics of the brax env (default: the config's, mjx)")
    args, rest = ap.parse_known_args()
    cfg = parse(rest)
    if args.backend is not None:
        cfg = dataclasses.replace(cfg, backend=args.backend)
    env = make_env(cfg)
    t = cfg.train
    sim, sim_cpu = pure_sim_steps_per_s(env, t.num_envs, t.horizon)
    train, train_cpu, first = train_steps_per_s(cfg, env, args.chunks)
    rec = {"env": cfg.env, "backend": cfg.backend, "gradient": t.gradient, "num_envs": t.num_envs, "horizon": t.horizon,
           "device": str(jax.devices()[0].device_kind), "pure_sim_steps_per_s": sim, "train_steps_per_s": train,
           "throughput_ratio": train / sim, "compile_and_first_chunk_s": first,
           "pure_sim_steps_per_cpu_s": sim_cpu, "train_steps_per_cpu_s": train_cpu,
           "load_avg_1min": os.getloadavg()[0], "cpu_count": os.cpu_count()}
    print(json.dumps(rec), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rec, f, indent=2)


if __name__ == "__main__":
    main()
