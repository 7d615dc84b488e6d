"""Seed sweeps: `python -m mairl_jax.sweep --env ENV --algo mairl --seeds 8 [--grid key=v1,v2 ...] --run-dir DIR`.

Every other flag is a flag of `python -m mairl_jax.cli` (`--preset tiny`, `--train.iterations 20`, ...).

Seeds are one vmapped axis of ONE jitted training program per grid point. The algorithm is its
`loop.Harness` (`dispatch.harness_for`: mairl, or mgail; any Harness with a vmappable `program`), and the host
loop is `loop.drive` with loop's rows, halt check, checkpoints, budget, signals and per-seed `loop.finalize`:

* seed k uses exactly the keys of a single run: `key_init, key_eval = split(PRNGKey(k))` (loop.train). The
  initial state is bitwise that of `python -m mairl_jax.cli --seed k`; after training it is NOT bitwise equal
  (so neither is summary.json's state_digest): XLA compiles the batched program differently (measured on CPU:
  optax Adam's update is 1 ulp off under vmap, sharded or not), and Adam amplifies such noise in parameters
  whose true gradient is zero (softmax-invariant biases). What tests/test_sweep.py checks instead: the
  collected data (replay buffer, env states, PRNG keys, counters) stays bitwise equal, and the learned policy,
  reward and model agree within float tolerance. Two sweeps on the same devices are bitwise equal, padded or not.
* the state is `vmap(program.init)` and the chunk `jit(vmap(program.chunk))` (sweep.program.SeedSweep), with
  the seed axis (the leading axis of every state leaf) sharded over the devices of a 1-D Mesh named 'seed'
  (`NamedSharding(mesh, P('seed'))`); the program's data (the expert) is replicated. No pmap.
* a seed count that is not a multiple of the device count is PADDED: seeds S..S_pad-1 are computed with the
  others (they are ordinary seeds, so the real seeds are unaffected) and dropped; the log says which.
* `--devices N` uses only the first N devices (single process); default all of them.
* `--compile-cache DIR|off`: the persistent compilation cache (mairl_jax.run.compile_cache: default under the
  user's cache directory, unless JAX_COMPILATION_CACHE_DIR is set): finalize's per-seed evaluation programs and reruns load from it.

Grid: `--grid key=v1,v2` (repeatable; the grid is the Cartesian product) takes dotted Config keys
(`train.entropy_weight=0.1,1.0`, `disc.lr=1e-3,3e-4`); values are parsed by the CLI exactly like
`--key value`. Every grid point runs as its own program, one after another (hyperparameters are not vmapped:
a value that changes shapes needs a program of its own anyway, and one path for all keys keeps a grid point
identical to a plain sweep with that flag).

Files, per grid point `DIR/<point>/` (`<point>` is `base` without --grid, else `key=value__key=value`):

    config.json          the sweep's config (seed-independent part + seeds); a changed rerun fails with a diff
    checkpoints/         the vmapped state every train.checkpoint_every chunks (CheckpointStore); a rerun resumes
    demos.npz            GridWorld: the generated demonstrations (one copy for all seeds)
    seed_<k>/            a single run's files: config.json (with seed k), metrics.jsonl, summary.json
                         (state_digest included), learning_curve.png (+ reward_heatmaps.png on GridWorld),
                         written by loop.finalize on seed k's slice of the state; brax envs: rollout.html
                         in the first seed's only (one mean-action episode each costs T sequential steps)
    sweep.json           mean, std (population, ddof=0), min, max and per-seed values of every numeric summary
                         metric (over the finite values; a non-finite value is listed as null), digests, timing
    learning_curves.png  return_mean over iterations: mean and min-max band over seeds (plots.seed_band)

A seed whose policy updates stay non-finite for train.max_nonfinite iterations does not stop the sweep (a
single run would halt): it is reported once on the console and listed under `halted` in sweep.json.
SIGTERM/SIGINT checkpoint the vmapped state and exit 130; train.max_minutes stops at a chunk boundary and
finalizes every seed (both from loop.drive, as for a single run).

Multi-host: jax.distributed.initialize() is called only when a cluster is detected from the environment
(SLURM with SLURM_NTASKS > 1, Open MPI's mpirun, or JAX_COORDINATOR_ADDRESS with JAX_NUM_PROCESSES and
JAX_PROCESS_ID). The mesh spans all processes' devices; each process writes only the seed directories of its
addressable shards; process 0 writes the grid point's files, reading the other seeds' summary.json through
the (assumed shared) file system. Checkpoints are single-process only (CheckpointStore needs fully addressable
arrays): with several processes they are skipped with a warning.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from mairl_jax import algos
from mairl_jax.sweep.flags import GridPoint, SweepArgs, SweepError, cluster_detected, grid_points, maybe_initialize_distributed, parse_args
from mairl_jax.sweep.program import SeedSweep, local_rows, padded_count, seed_keys  # noqa: F401  (re-exported)
from mairl_jax.sweep.results import SWEEP_FORMAT, aggregate, write_point_results  # noqa: F401  (re-exported)


# --------------------------------------------------------------------------------------------------------------
# The host loop of one grid point
# --------------------------------------------------------------------------------------------------------------

def _log(msg: str) -> None:
    import jax

    if jax.process_index() == 0:
        print(msg, flush=True)


def sweep_root(args: SweepArgs) -> Path:
    """DIR: --run-dir, default runs/sweep-<env>-<algo>."""
    if args.run_dir:
        return Path(args.run_dir)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default="gridworld")
    pre.add_argument("--algo", default="mairl")
    known, _ = pre.parse_known_args(list(args.cli_argv))
    return Path(f"runs/sweep-{known.env}-{known.algo}")


def point_config(args: SweepArgs, point: GridPoint):
    """The Config of a grid point (seed 0, run_dir = the grid point's directory)."""
    from mairl_jax.cli import parse

    cfg = parse(list(args.cli_argv) + point.argv())
    return dataclasses.replace(cfg, seed=0, run_dir=str(sweep_root(args) / point.name))


def enable_compile_cache(args: SweepArgs) -> str | None:
    """The persistent compilation cache (process-wide; called by main only; compile_cache.enable): the
    training program and the evaluation programs of a rerun or resume load from it. Returns its directory."""
    from mairl_jax.run import compile_cache

    return compile_cache.enable(args.compile_cache)


def prepare_point_dir(cfg, args: SweepArgs, point: GridPoint, num_computed: int, multi: bool) -> Path:
    """rundir.prepare_dir of the grid point: config.json = the seed-independent config + the sweep's seeds."""
    import jax

    from mairl_jax.config import to_dict
    from mairl_jax.store.rundir import config_defaults, prepare_dir

    as_dict = to_dict(dataclasses.replace(cfg, force_new=False))
    as_dict.pop("seed")
    record = {"sweep": {"seeds": args.seeds, "computed_seeds": num_computed,
                        "grid_point": dict(point.overrides)}, "config": as_dict}
    return prepare_dir(cfg.run_dir, record, cfg.force_new and not multi, ("sweep.json", "learning_curves.png"),
                       write=jax.process_index() == 0, missing_as=config_defaults("config."))


def _devices(args: SweepArgs, multi: bool) -> list:
    import jax

    if args.devices is not None and multi:
        raise SweepError("--devices is for a single process; with several processes the mesh spans all devices")
    devices = jax.devices()
    if args.devices is not None:
        if args.devices > len(devices):
            raise SweepError(f"--devices {args.devices}: only {len(devices)} devices")
        devices = devices[:args.devices]
    return devices


def run_point(args: SweepArgs, point: GridPoint) -> dict | None:
    """Trains (or resumes) every seed of one grid point through loop.drive; returns sweep.json's content (None
    off process 0). Seed k's rows, halt check and final files are loop's (metrics_row, halt_reason, finalize)."""
    import jax

    from mairl_jax.run import loop
    from mairl_jax.baselines.dispatch import harness_for
    from mairl_jax.run.inputs import load_expert
    from mairl_jax.run.logging import Progress
    from mairl_jax.store.rundir import prepare_run_dir

    clock0 = time.time()
    cfg = point_config(args, point)
    t = cfg.train
    loop.check_schedule(cfg, SweepError)
    multi = jax.process_count() > 1
    devices = _devices(args, multi)
    num_computed = padded_count(args.seeds, len(devices))
    point_dir = prepare_point_dir(cfg, args, point, num_computed, multi)
    env, demos, expert = load_expert(cfg, point_dir if jax.process_index() == 0 else None)
    harness = harness_for(cfg, env, demos, expert)
    if harness.program is None:
        raise SweepError(f"--algo {cfg.algo} has no vmappable program (sweepable: "
                         f"{', '.join(algos.supporting(algos.SWEEP))}); run it with mairl_jax.cli")
    _log(f"== {point.name}: {args.seeds} seeds on {len(devices)} {devices[0].platform} device(s)"
         f" in {jax.process_count()} process(es) -> {point_dir}")
    if num_computed > args.seeds:
        _log(f"padding {args.seeds} seeds to {num_computed} (a multiple of {len(devices)} devices): seeds "
             f"{args.seeds}..{num_computed - 1} are computed and dropped")
    program = SeedSweep(None, None, args.seeds, devices, harness=harness)
    local = program.local_seeds()
    seed_cfgs = {k: dataclasses.replace(cfg, seed=k, run_dir=str(point_dir / f"seed_{k}")) for k in local}
    for c in seed_cfgs.values():
        prepare_run_dir(c)

    state, store, restored = program.init_state(), None, False
    if multi:
        warnings.warn("several processes: the sweep writes no checkpoints (single-process only)", stacklevel=2)
    else:
        state, store, restored = loop.restore(point_dir, t.keep_checkpoints, state, _iteration)
    start_it = _iteration(state)
    sinks = {k: loop.open_sink(c.run_dir, start_it if restored else None) for k, c in seed_cfgs.items()}
    halted: dict[int, int] = {}
    progress = Progress(t.iterations, start_it, sys.stdout)

    def prepare(state):
        step, compile_s = program.compiled_step(state)
        progress.compiled(compile_s)
        return step
    with_reward = loop.recovers_reward(env, harness)

    def on_chunk(state, m, it, elapsed):
        returns = None
        if loop.eval_due(t, it):
            sampled, mean = (local_rows(r) for r in program.eval_pair(state, it))
            returns = {k: (sampled[k], mean[k]) for k in sampled}
        m_rows = {name: local_rows(v) for name, v in m.items()}
        steps = local_rows(state.env_steps)
        streak = local_rows(harness.nonfinite_streak(state)) if harness.nonfinite_streak is not None else {}
        now = elapsed()
        for k in local:
            extra = loop.reward_metrics(seed_cfgs[k], env, harness, program.seed_state(state, k))[0] \
                if with_reward else {}
            sink, wall0 = sinks[k]
            sink.write(loop.metrics_row(it, steps[k], {name: v[k] for name, v in m_rows.items()},
                                        None if returns is None else returns[k], wall0 + now, extra))
            reason = loop.halt_reason(t, int(streak[k])) if streak else None
            if reason is not None and k not in halted:
                halted[k] = it
                print(f"warning: seed {k}: {reason} at iteration {it}; it keeps training with the others and is "
                      "listed under 'halted'", flush=True)
        shown, means = {}, (None,)
        if returns is not None:
            means = _seed_stats({k: float(r[0].mean()) for k, r in returns.items()}, args.seeds, multi)
            mean_action = _seed_stats({k: float(r[1].mean()) for k, r in returns.items()}, args.seeds, multi)
            shown = {"return_mean": means[0], "return_min": means[1], "return_max": means[2],
                     "return_mean_action": mean_action[0]}
        for name in ("disc_loss", "dyn_loss", "model_err"):
            if name in m_rows:
                shown[name] = float(np.mean([m_rows[name][k][-1] for k in local]))
        if jax.process_index() == 0:
            progress.update(it, shown)
        return means[0]

    save = None if store is None else (lambda it, s, score: loop.save_checkpoint(store, it, s, score))
    try:
        state, train_wall = loop.drive(t, state, prepare, _iteration, on_chunk, save,
                                       loop.compiling_message(cfg) if jax.process_index() == 0 else "", clock0)
    finally:
        if store is not None:
            store.close()
        for sink, _ in sinks.values():
            sink.close()

    key_eval = dict(zip(range(program.num_computed), seed_keys(range(program.num_computed))[1]))
    final = [local_rows(r) for r in program.final_returns(state)]  # every seed in one evaluation program
    for k, seed_state in program.seed_states(state):
        loop.finalize(seed_cfgs[k], env, demos, seed_state, harness, sinks[k][0].rows, jax.numpy.asarray(key_eval[k]),
                      returns=(final[0][k], final[1][k]), compile_s=progress.compile_s, rollout=k == local[0])
    if multi:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(f"mairl_sweep_finalized_{point.name}")
    if jax.process_index() != 0:
        return None
    record = {
        "env": cfg.env, "algo": cfg.algo, "grid_point": point.name,
        "overrides": dict(point.overrides), "seeds": list(range(args.seeds)), "computed_seeds": program.num_computed,
        "padded_seeds": list(range(args.seeds, program.num_computed)), "devices": program.num_devices,
        "processes": jax.process_count(), "iterations": _iteration(state), "train_wall_s": train_wall,
        "resumed_from": start_it if restored else None, "halted": {str(k): v for k, v in sorted(halted.items())},
    }
    return write_point_results(point_dir, record, args.seeds, f"{cfg.algo} {point.name}")


def _iteration(state) -> int:
    """The iteration count of the seeds (the same for every seed) held by this process."""
    return int(min(local_rows(state.iteration).values()))


def _seed_stats(values: dict[int, float], num_seeds: int, multi: bool) -> tuple[float, float, float]:
    """(mean, min, max) over the real seeds of all processes; `values` holds every row this process computes."""
    arr = np.asarray(sorted(values.items()), np.float64).reshape(-1, 2)  # (seed, value); same length on every process
    if multi:
        from jax.experimental import multihost_utils

        arr = np.asarray(multihost_utils.process_allgather(arr)).reshape(-1, 2)
    vals = arr[arr[:, 0] < num_seeds, 1]
    return float(vals.mean()), float(vals.min()), float(vals.max())


def sweep(args: SweepArgs) -> list[dict]:
    """Every grid point, one after another. Returns the sweep.json contents (process 0)."""
    points = grid_points(args.grid)
    if len(points) > 1:
        _log(f"grid: {len(points)} points, run one after another")
    return [r for r in (run_point(args, p) for p in points) if r is not None]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (as mairl_jax.cli: 2 bad input, 3 the run stopped, 4 the run
    directory cannot be written, 130 interrupted)."""
    from mairl_jax import cli, validate
    from mairl_jax.run import memory

    argv = sys.argv[1:] if argv is None else list(argv)

    def checks():
        args = parse_args(argv, doc=__doc__)
        points = grid_points(args.grid)  # bad --grid specs fail before anything starts
        maybe_initialize_distributed()
        for point in points:  # every grid point's config and input files, before anything is written
            cfg = point_config(args, point)
            validate.check_config(cfg)
            validate.check_inputs(cfg)
            memory.check(cfg, seeds=memory.sweep_seeds_per_device(args.seeds, args.devices))
        validate.check_run_dir(sweep_root(args))
        enable_compile_cache(args)
        return args

    try:
        args, code = cli.checked(checks)
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if code:
        return code
    results, code = cli.run_reported(lambda: sweep(args), SweepError, run_dir=sweep_root(args))
    if code:
        return code
    for r in results:
        m = r["metrics"]
        shown = " ".join(f"{k}={m[k]['mean']:.4g}±{m[k]['std']:.2g}" for k in
                         ("normalized_return", "return_mean", "reward_pearson", "reward_epic")
                         if k in m and m[k]["mean"] is not None)
        print(f"sweep {r['grid_point']}: {len(r['seeds'])} seeds {shown}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
