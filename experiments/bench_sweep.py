"""Benchmark of the vmapped seed sweep: wall time for 1, 8 and 32 seeds, with and without compilation.

    python -m experiments.bench_sweep --env halfcheetah --preset paper --seeds 1,8,32 --out bench.json \
        [--chunks 3] [--devices N] [--finalize-seeds 2] [any mairl_jax.cli flag, e.g. --train.num_envs 128]

For each seed count S it builds the sweep's program (mairl_jax.sweep.SeedSweep: vmapped over seeds, sharded
over the devices) and times, with ahead-of-time compilation so compile and run are apart:

    init_compile_s / init_run_s    the vmapped init
    chunk_compile_s / eval_compile_s   the training chunk and the per-chunk evaluation
    run_s                          `--chunks` chunks, each followed by the evaluation (as in the sweep loop)
    wall_incl_compile_s            all of the above;  wall_excl_compile_s: init_run_s + run_s
    per_seed_*                     the two walls divided by S
    iters_per_s, env_steps_per_s   of all seeds together, from run_s

`--finalize-seeds K` also times runner.finalize (final evaluation, plots, summary) for K seeds of the last S,
in a temporary directory: per seed, as the sweep runs it after training.

The persistent compilation cache is switched off, so compile times are cold. Writes JSON to --out and prints it.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path


def _block(tree):
    import jax

    return jax.block_until_ready(tree)


def bench_one(cfg, num_seeds: int, chunks: int, devices, eval_chunks: bool = True) -> dict:
    """Timings of one seed count (see the module docstring)."""
    import numpy as np

    from mairl_jax import data
    from mairl_jax.run.inputs import expert_demos, make_env
    from mairl_jax.sweep.command import SeedSweep
    from mairl_jax.core.trainer import Mairl

    env = make_env(cfg)
    algo = Mairl(cfg, env)
    program = SeedSweep(algo, data.to_transitions(expert_demos(cfg, env)), num_seeds, devices)
    out = {"seeds": num_seeds, "computed_seeds": program.num_computed, "devices": program.num_devices}

    t = time.perf_counter()
    init = program.init.lower(program.key_init, program.expert).compile()
    out["init_compile_s"] = time.perf_counter() - t
    t = time.perf_counter()
    state = _block(init(program.key_init, program.expert))
    out["init_run_s"] = time.perf_counter() - t

    t = time.perf_counter()
    chunk = program.chunk.lower(state, program.expert).compile()
    out["chunk_compile_s"] = time.perf_counter() - t
    t = time.perf_counter()
    evaluate = program.evaluate.lower(state, program.key_eval, 0).compile() if eval_chunks else None
    out["eval_compile_s"] = time.perf_counter() - t

    it = 0
    t = time.perf_counter()
    for _ in range(chunks):
        state, _ = chunk(state, program.expert)
        it += cfg.train.iters_per_chunk
        if eval_chunks:  # to host, as the sweep loop does on its evaluated chunks
            returns = np.asarray(evaluate(state, program.key_eval, it))
    _block(state)
    run_s = time.perf_counter() - t
    iters = chunks * cfg.train.iters_per_chunk
    out.update({
        "chunks": chunks, "iterations": iters, "run_s": run_s,
        "wall_incl_compile_s": out["init_compile_s"] + out["init_run_s"] + out["chunk_compile_s"]
        + out["eval_compile_s"] + run_s,
        "wall_excl_compile_s": out["init_run_s"] + run_s,
        "iters_per_s": iters / run_s if run_s > 0 else None,
        "env_steps_per_s": num_seeds * iters * cfg.train.num_envs * cfg.train.horizon / run_s if run_s > 0 else None,
        "return_mean": float(returns[:num_seeds].mean()) if chunks and eval_chunks else None,
    })
    out["per_seed_incl_compile_s"] = out["wall_incl_compile_s"] / num_seeds
    out["per_seed_excl_compile_s"] = out["wall_excl_compile_s"] / num_seeds
    out["_state"] = (program, state)
    return out


def bench_finalize(cfg, program, state, seeds: int) -> list[float]:
    """Seconds of runner.finalize for each of the first `seeds` seeds (files go to a temporary directory)."""
    import dataclasses

    import jax

    from mairl_jax.run.logging import JsonlSink
    from mairl_jax.run.runner import finalize
    from mairl_jax.sweep.command import seed_keys
    from mairl_jax.core.trainer import Mairl

    times = []
    seeds = program.local_seeds()[:seeds]
    key_eval = seed_keys(seeds)[1]
    with tempfile.TemporaryDirectory() as tmp:
        for i, k in enumerate(seeds):
            c = dataclasses.replace(cfg, seed=k, run_dir=str(Path(tmp) / f"seed_{k}"))
            Path(c.run_dir).mkdir(parents=True)
            sink = JsonlSink(Path(c.run_dir) / "metrics.jsonl", None)
            t = time.perf_counter()
            finalize(c, Mairl(c, program.algo.env), program.seed_state(state, k), sink, jax.numpy.asarray(key_eval[i]))
            times.append(time.perf_counter() - t)
    return times


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="1,8,32", help="comma-separated seed counts")
    p.add_argument("--out", required=True, help="JSON output path")
    p.add_argument("--chunks", type=int, default=3, help="timed chunks per seed count (after compilation)")
    p.add_argument("--devices", type=int, default=None, help="use the first N devices (default all)")
    p.add_argument("--no-eval", action="store_true", help="time the chunks alone (no evaluation after each)")
    p.add_argument("--finalize-seeds", type=int, default=2, help="seeds whose runner.finalize is timed (0: none)")
    args, cli_argv = p.parse_known_args(argv)
    counts = [int(s) for s in args.seeds.split(",") if s.strip()]

    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    from mairl_jax.cli import parse

    cfg = parse(cli_argv)
    devices = jax.devices()[: args.devices] if args.devices else jax.devices()
    report = {
        "env": cfg.env, "preset": cfg.preset, "cli_args": cli_argv, "backend": jax.default_backend(),
        "device_kind": devices[0].device_kind, "num_devices": len(devices), "jax_version": jax.__version__,
        "host": platform.node(), "iters_per_chunk": cfg.train.iters_per_chunk, "num_envs": cfg.train.num_envs,
        "horizon": cfg.train.horizon, "results": [],
    }
    last = None
    for s in counts:
        print(f"bench: {s} seeds ...", file=sys.stderr, flush=True)
        last = None  # free the previous seed count's state first
        r = bench_one(cfg, s, args.chunks, devices, not args.no_eval)
        last = r.pop("_state")
        report["results"].append(r)
        print(json.dumps(r), file=sys.stderr, flush=True)
    if args.finalize_seeds > 0 and last is not None:
        report["finalize_s_per_seed"] = bench_finalize(cfg, *last, args.finalize_seeds)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
