"""Run named CLI variants side by side (one subprocess each, pinned to its own cores) and tabulate their summaries.

    python -m experiments.ablate --env pointmass --algo mairl --base "--reward-input s,a" \
        --variant default= --variant lr1e-3="--policy.lr 1e-3" --seeds 0 1 --parallel 4 --threads 2 \
        --out docs/results/ablation_pointmass.json

Each (variant, seed) is `python -m mairl_jax.cli --env ENV --algo ALGO BASE VARIANT --seed S --run-dir
ROOT/<variant>-s<seed> --force-new`, with JAX restricted to --threads CPU threads (taskset + XLA flags) so that
parallel runs do not steal each other's cores. Writes {variant: {seed: summary subset}, ...} as JSON and prints a
table (normalized return of the stochastic and the mean-action policy, wall seconds).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from experiments import provenance

KEYS = ("normalized_return", "normalized_return_mean_action", "return_mean", "wall_s", "env_steps")


def run_one(args, name: str, flags: str, seed: int, cores: list[int]) -> dict:
    """One CLI run on `cores`; returns the summary subset (or {'error': tail of stderr})."""
    run_dir = Path(args.root) / f"{name}-s{seed}"
    cmd = [sys.executable, "-m", "mairl_jax.cli", "--env", args.env, "--algo", args.algo, *shlex.split(args.base),
           *shlex.split(flags), "--seed", str(seed), "--run-dir", str(run_dir), "--force-new"]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": f"--xla_force_host_platform_device_count=1 "
           f"--xla_cpu_multi_thread_eigen={'true' if args.threads > 1 else 'false'}"}
    if hasattr(os, "sched_setaffinity"):
        cmd = ["taskset", "-c", ",".join(map(str, cores)), *cmd]
    t0 = time.time()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    (Path(args.root) / f"{name}-s{seed}.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        return {"error": (proc.stderr or proc.stdout).strip().splitlines()[-1:], "rc": proc.returncode}
    summary = json.loads((run_dir / "summary.json").read_text())
    return {**{k: summary.get(k) for k in KEYS}, "process_s": time.time() - t0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True)
    p.add_argument("--algo", default="mairl")
    p.add_argument("--base", default="", help="flags shared by every variant")
    p.add_argument("--variant", action="append", default=[], help="NAME=FLAGS (FLAGS may be empty)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--parallel", type=int, default=1)
    p.add_argument("--threads", type=int, default=2, help="CPU cores per run")
    p.add_argument("--first-core", type=int, default=0, help="pin runs to cores from this one on")
    p.add_argument("--root", default="runs/ablate")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    variants = dict(v.split("=", 1) for v in (args.variant or ["default="]))
    jobs = [(n, f, s) for n, f in variants.items() for s in args.seeds]
    Path(args.root).mkdir(parents=True, exist_ok=True)
    ncpu = os.cpu_count() or 1
    slots: queue.Queue = queue.Queue()  # disjoint core sets, one per concurrent run
    for i in range(args.parallel):
        slots.put([(args.first_core + i * args.threads + c) % ncpu for c in range(args.threads)])

    def pinned(n, f, s):
        cores = slots.get()
        try:
            return run_one(args, n, f, s, cores)
        finally:
            slots.put(cores)

    with ThreadPoolExecutor(args.parallel) as pool:
        futs = {pool.submit(pinned, n, f, s): (n, s) for n, f, s in jobs}
        results: dict = {}
        for fut, (n, s) in futs.items():
            results.setdefault(n, {})[str(s)] = r = fut.result()
            print(f"{n:24s} seed {s}: " + (" ".join(f"{k}={r[k]:.3g}" for k in KEYS[:2] + ("wall_s",) if r.get(k) is not None)
                                           or str(r)), flush=True)
    record = {"env": args.env, "algo": args.algo, "base": args.base, "variants": variants, "results": results,
              "commit": provenance.git_commit(), "device": provenance.device()}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
